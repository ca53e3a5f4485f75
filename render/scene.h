/*
 * scene.h -- the renderer's internal scene description (not public).
 *
 * scene.c turns JSON into an rt_desc: validated, with every object already
 * in world space (transforms applied, curved primitives tessellated, boxes
 * and quads turned into triangles). Only full spheres stay analytic.
 * build.c turns an rt_desc into an Embree scene; trace.c shades with it.
 */
#ifndef RT_SCENE_H
#define RT_SCENE_H

#include <stdint.h>

#include "render.h"
#include "vec.h"

typedef struct rt_material {
    vec3 diffuse;       /* diffuse_color, kd (default 0.78 grey) */
    vec3 specular;      /* specular_color, ks (default 0.2 grey) */
    float hardness;     /* specular_hardness (default 1000) */
    float mirror;       /* mirror_reflectivity (default 0) */
    int use_fresnel;    /* use_fresnel (default 0) */
    float ior;          /* ior (default 1.45) */
    float transmission; /* transmission (default 0) */
} rt_material;

typedef struct rt_light {
    vec3 pos;
    vec3 color;
    float energy;
} rt_light;

typedef struct rt_camera {
    vec3 pos;
    /* Camera-to-world rotation, row-major; columns are the camera's right
     * (+X), up (+Y) and back (+Z) axes: it looks down its local -Z. */
    float rot[3][3];
    float tan_half_fov_x;   /* horizontal fit */
} rt_camera;

enum rt_obj_kind { RT_OBJ_SPHERE, RT_OBJ_MESH };

/*
 * A triangle mesh in world space. pos has 3*nverts floats plus one padding
 * float (Embree reads 16 bytes per vertex); normals is NULL (face normals)
 * or 3*nverts floats of unit vertex normals; idx has 3*ntris indices, each
 * < nverts. Triangles are counter-clockwise seen from outside.
 */
typedef struct rt_mesh {
    float *pos;
    float *normals;
    uint32_t *idx;
    uint32_t nverts, ntris;
} rt_mesh;

typedef struct rt_object {
    enum rt_obj_kind kind;
    uint32_t material;      /* index into rt_desc.materials */
    vec3 center;            /* RT_OBJ_SPHERE, world space */
    float radius;           /* RT_OBJ_SPHERE, > 0 */
    rt_mesh mesh;           /* RT_OBJ_MESH */
} rt_object;

typedef struct rt_desc {
    int width, height;
    int spp;
    int depth;              /* maximum recursion depth, >= 0 */
    vec3 ambient;
    vec3 background;
    uint32_t seed;          /* render.seed: changes the sampling pattern */
    rt_camera camera;
    rt_light *lights;
    uint32_t nlights;
    rt_material *materials;
    uint32_t nmaterials;
    rt_object *objects;
    uint32_t nobjects;
    uint64_t ntriangles;    /* sum over meshes */
} rt_desc;

/*
 * Parses and validates JSON text into *d (zeroed by the caller or not: it
 * is overwritten). Overrides in ov (may be NULL) are applied and checked
 * against the same limits. On failure fills err (first error, with name,
 * line:column and JSON path), frees what it allocated, returns -1.
 */
int scene_parse(const char *json, size_t len, const char *name,
                rt_resolve_fn resolve, void *resolve_ctx,
                const rt_overrides *ov, rt_desc *d, rt_error *err);

/* Frees what scene_parse allocated in d; safe on a zeroed rt_desc. */
void scene_desc_free(rt_desc *d);

#endif
