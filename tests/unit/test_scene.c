/*
 * test_scene.c -- unit tests of the scene parser (render/scene.c), the
 * tessellation it uses (render/shapes.c) and the mesh file
 * (render/meshfile.c).
 *
 * Usage: test_scene [BAD_SCENE_DIR]   (default tests/bad-scenes)
 *
 * Besides the checks on good scenes, every NAME.json in BAD_SCENE_DIR must
 * be rejected with an error containing the one line of NAME.expect. Binary
 * mesh attachments, which a corpus file cannot carry, are tested here with
 * an in-memory resolve callback.
 */
#include <dirent.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "render/jsonloc.h"
#include "render/limits.h"
#include "render/meshfile.h"
#include "render/scene.h"
#include "tests/test.h"

static const char *corpus_dir = "tests/bad-scenes";

/* ---- helpers -------------------------------------------------------- */

/* In-memory attachments for the resolve callback. */
struct blob {
    const char *name;
    const void *data;
    size_t size;
};

struct blobs {
    struct blob b[4];
    int n;
};

static int resolve_mem(void *ctx, const char *name, const void **data,
                       size_t *size, rt_error *err)
{
    struct blobs *bl = ctx;
    int i;

    for (i = 0; i < bl->n; i++) {
        if (strcmp(bl->b[i].name, name) == 0) {
            *data = bl->b[i].data;
            *size = bl->b[i].size;
            return 0;
        }
    }
    snprintf(err->msg, sizeof err->msg, "no attachment named %s", name);
    return -1;
}

static int parse_ov(const char *json, const rt_overrides *ov, struct blobs *bl,
                    rt_desc *d, rt_error *e)
{
    return scene_parse(json, strlen(json), "t.json", bl ? resolve_mem : NULL,
                       bl, ov, d, e);
}

static int parse(const char *json, rt_desc *d, rt_error *e)
{
    return parse_ov(json, NULL, NULL, d, e);
}

/* Parses json expecting failure with `needle` in the message. */
static void expect_fail(const char *json, struct blobs *bl, const char *needle)
{
    rt_desc d;
    rt_error e;
    int rc = parse_ov(json, NULL, bl, &d, &e);

    CHECK(rc == -1);
    CHECK_STR_CONTAINS(e.msg, needle);
    if (rc == 0)
        scene_desc_free(&d);
}

#define CAM "\"camera\": {\"position\": [0, -10, 0], \"look_at\": [0, 0, 0]}"

static vec3 vpos(const rt_mesh *m, uint32_t i)
{
    return v3(m->pos[3 * i], m->pos[3 * i + 1], m->pos[3 * i + 2]);
}

static vec3 vnrm(const rt_mesh *m, uint32_t i)
{
    return v3(m->normals[3 * i], m->normals[3 * i + 1], m->normals[3 * i + 2]);
}

static vec3 face_normal(const rt_mesh *m, uint32_t t)
{
    const uint32_t *ix = m->idx + 3 * t;
    vec3 a = vpos(m, ix[0]), b = vpos(m, ix[1]), c = vpos(m, ix[2]);

    return v3_cross(v3_sub(b, a), v3_sub(c, a));
}

/*
 * Checks the invariants every mesh must keep: indices in range, padding
 * float 0, unit normals that agree with the winding (non-degenerate
 * triangles), and, for a closed convex shape around `centre`, every
 * triangle facing away from it. Returns the number of bad triangles.
 */
static int check_mesh(const rt_mesh *m, int convex, vec3 centre)
{
    uint32_t t, k, badn = 0;

    CHECK(m->pos[3 * m->nverts] == 0.0f);
    for (t = 0; t < 3 * m->ntris; t++)
        CHECK(m->idx[t] < m->nverts);
    if (m->normals)
        for (k = 0; k < m->nverts; k++)
            CHECK_NEAR(v3_len(vnrm(m, k)), 1.0, 1e-5);
    for (t = 0; t < m->ntris; t++) {
        const uint32_t *ix = m->idx + 3 * t;
        vec3 n = face_normal(m, t), mid;
        if (v3_len(n) < 1e-12f)
            continue;
        mid = v3_scale(v3_add(v3_add(vpos(m, ix[0]), vpos(m, ix[1])),
                              vpos(m, ix[2])), 1.0f / 3);
        if (m->normals) {
            vec3 s = v3_add(v3_add(vnrm(m, ix[0]), vnrm(m, ix[1])),
                            vnrm(m, ix[2]));
            if (v3_dot(s, n) <= 0.0f)
                badn++;
        }
        if (convex && v3_dot(n, v3_sub(mid, centre)) <= 0.0f)
            badn++;
    }
    CHECK(badn == 0);
    return (int)badn;
}

/* ---- good scenes ---------------------------------------------------- */

TEST(test_defaults)
{
    rt_desc d;
    rt_error e;
    int rc = parse("{\"camera\": {\"position\": [1, 2, 3], "
                   "\"rotation\": [0, 0, 0]}, \"objects\": []}", &d, &e);

    CHECK(rc == 0);
    if (rc)
        return;
    CHECK(d.width == 480 && d.height == 270);
    CHECK(d.spp == 1 && d.depth == 4 && d.seed == 0);
    CHECK(d.ambient.x == 0 && d.background.z == 0);
    CHECK(d.nlights == 0 && d.nobjects == 0 && d.nmaterials == 0);
    CHECK(d.ntriangles == 0);
    CHECK_NEAR(d.camera.pos.z, 3, 0);
    CHECK_NEAR(d.camera.tan_half_fov_x, 18.0 / 50.0, 1e-6);
    CHECK_NEAR(d.camera.rot[0][0], 1, 1e-6);
    CHECK_NEAR(d.camera.rot[1][1], 1, 1e-6);
    CHECK_NEAR(d.camera.rot[2][2], 1, 1e-6);
    CHECK_NEAR(d.camera.rot[0][1], 0, 1e-6);
    scene_desc_free(&d);
    scene_desc_free(&d);    /* zeroed: a no-op */
}

TEST(test_camera_rotation)
{
    rt_desc d;
    rt_error e;
    int rc = parse("{\"camera\": {\"position\": [10.035, 7.743, 3.776], "
                   "\"rotation\": [1.4055, 0, 2.1866], \"lens\": 35}}", &d, &e);
    int i, j;

    CHECK(rc == 0);
    if (rc)
        return;
    /* view direction R (0, 0, -1) is minus the third column */
    /* the reference (-0.807, -0.566, -0.165) is rounded (its length is
     * 0.9994); exactly it is (-0.8052, -0.5697, -0.1645), 0.3 deg away */
    CHECK_NEAR(-d.camera.rot[0][2], -0.807, 5e-3);
    CHECK_NEAR(-d.camera.rot[1][2], -0.566, 5e-3);
    CHECK_NEAR(-d.camera.rot[2][2], -0.165, 5e-3);
    CHECK_NEAR(-d.camera.rot[0][2], -0.80518, 1e-4);
    CHECK_NEAR(-d.camera.rot[1][2], -0.56974, 1e-4);
    CHECK_NEAR(-d.camera.rot[2][2], -0.16454, 1e-4);
    /* orthonormal and right-handed: right x up = back */
    for (i = 0; i < 3; i++) {
        for (j = 0; j < 3; j++) {
            double s = 0;
            int k;
            for (k = 0; k < 3; k++)
                s += d.camera.rot[k][i] * d.camera.rot[k][j];
            CHECK_NEAR(s, i == j, 1e-5);
        }
    }
    /* rotation (pi/2, 0, 0) turns the camera from looking down to +Y */
    CHECK_NEAR(d.camera.tan_half_fov_x, 18.0 / 35.0, 1e-6);
    scene_desc_free(&d);
    rc = parse("{\"camera\": {\"position\": [0, 0, 0], "
               "\"rotation\": [1.5707963267948966, 0, 0]}}", &d, &e);
    CHECK(rc == 0);
    CHECK_NEAR(-d.camera.rot[1][2], 1, 1e-6);     /* looks along +Y */
    CHECK_NEAR(d.camera.rot[2][1], 1, 1e-6);      /* up is +Z */
    scene_desc_free(&d);
}

TEST(test_look_at)
{
    rt_desc d;
    rt_error e;
    int rc = parse("{\"camera\": {\"position\": [0, -10, 0], "
                   "\"look_at\": [0, 0, 0], \"fov\": 90}}", &d, &e);

    CHECK(rc == 0);
    if (rc)
        return;
    CHECK_NEAR(d.camera.rot[0][0], 1, 1e-6);      /* right = +X */
    CHECK_NEAR(d.camera.rot[2][1], 1, 1e-6);      /* up = +Z */
    CHECK_NEAR(-d.camera.rot[1][2], 1, 1e-6);     /* looks along +Y */
    CHECK_NEAR(d.camera.tan_half_fov_x, 1, 1e-6);
    scene_desc_free(&d);
    /* a tilted up hint is made orthogonal */
    rc = parse("{\"camera\": {\"position\": [5, 5, 5], \"look_at\": [0, 0, 0],"
               "\"up\": [0, 1, 1]}}", &d, &e);
    CHECK(rc == 0);
    CHECK_NEAR(-d.camera.rot[0][2], -0.57735, 1e-5);
    CHECK_NEAR(d.camera.rot[0][1] * -d.camera.rot[0][2] +
               d.camera.rot[1][1] * -d.camera.rot[1][2] +
               d.camera.rot[2][1] * -d.camera.rot[2][2], 0, 1e-6);
    scene_desc_free(&d);
}

TEST(test_render_and_lights)
{
    rt_desc d;
    rt_error e;
    int rc = parse("{\"tessera\": 1, \"_note\": \"ignored\", \"render\": "
                   "{\"width\": 64, \"height\": 32, \"spp\": 16, \"depth\": 0,"
                   " \"ambient\": [0.1, 0.2, 0.3], \"background\": [1, 1, 1],"
                   " \"seed\": 4294967295}, " CAM ", \"lights\": ["
                   "{\"position\": [1, 2, 3]}, {\"type\": \"point\", "
                   "\"position\": [0, 0, 9], \"color\": [1, 0.5, 0], "
                   "\"energy\": 500, \"_x\": 1}]}", &d, &e);

    CHECK(rc == 0);
    if (rc) {
        fprintf(stderr, "%s\n", e.msg);
        return;
    }
    CHECK(d.width == 64 && d.height == 32 && d.spp == 16 && d.depth == 0);
    CHECK(d.seed == 4294967295u);
    CHECK_NEAR(d.ambient.y, 0.2, 1e-7);
    CHECK(d.nlights == 2);
    CHECK_NEAR(d.lights[0].energy, 10, 0);
    CHECK_NEAR(d.lights[0].color.y, 1, 0);
    CHECK_NEAR(d.lights[1].energy, 500, 0);
    CHECK_NEAR(d.lights[1].color.y, 0.5, 0);
    CHECK_NEAR(d.lights[1].pos.z, 9, 0);
    scene_desc_free(&d);
}

TEST(test_materials)
{
    rt_desc d;
    rt_error e;
    int rc = parse("{" CAM ", \"materials\": {\"_c\": 0, \"glass\": "
                   "{\"ior\": 1.5, \"transmission\": 0.9, \"use_fresnel\": true},"
                   " \"red\": {\"diffuse_color\": [0.8, 0, 0], "
                   "\"mirror_reflectivity\": 0.25, \"specular_hardness\": 50,"
                   " \"specular_color\": [1, 1, 1]}},"
                   "\"objects\": [{\"type\": \"sphere\", \"material\": \"red\"},"
                   "{\"type\": \"sphere\"}, {\"type\": \"sphere\", \"material\":"
                   " {\"mirror_reflectivity\": 1}}, {\"type\": \"sphere\"},"
                   "{\"type\": \"sphere\", \"material\": \"glass\"}]}", &d, &e);
    const rt_material *m;

    CHECK(rc == 0);
    if (rc) {
        fprintf(stderr, "%s\n", e.msg);
        return;
    }
    CHECK(d.nobjects == 5);
    CHECK(d.nmaterials == 4);   /* glass, red, default, inline */
    m = &d.materials[d.objects[4].material];
    CHECK_NEAR(m->ior, 1.5, 1e-7);
    CHECK_NEAR(m->transmission, 0.9, 1e-7);
    CHECK(m->use_fresnel == 1);
    CHECK_NEAR(m->diffuse.x, 0.78, 1e-7);
    m = &d.materials[d.objects[0].material];
    CHECK_NEAR(m->diffuse.x, 0.8, 1e-7);
    CHECK_NEAR(m->diffuse.y, 0, 0);
    CHECK_NEAR(m->mirror, 0.25, 0);
    CHECK_NEAR(m->hardness, 50, 0);
    CHECK_NEAR(m->specular.z, 1, 0);
    /* objects without a material share one default entry */
    CHECK(d.objects[1].material == d.objects[3].material);
    m = &d.materials[d.objects[1].material];
    CHECK_NEAR(m->diffuse.z, 0.78, 1e-7);
    CHECK_NEAR(m->specular.x, 0.2, 1e-7);
    CHECK_NEAR(m->hardness, 1000, 0);
    CHECK_NEAR(m->mirror, 0, 0);
    CHECK(m->use_fresnel == 0);
    CHECK_NEAR(m->ior, 1.45, 1e-7);
    CHECK_NEAR(m->transmission, 0, 0);
    m = &d.materials[d.objects[2].material];
    CHECK_NEAR(m->mirror, 1, 0);
    scene_desc_free(&d);
}

TEST(test_every_object_type)
{
    static const char *json =
        "{" CAM ", \"objects\": ["
        "{\"type\": \"sphere\", \"center\": [1, 2, 3], \"radius\": 0.5},"
        "{\"type\": \"sphere\", \"zmax\": 0, \"segments\": 16},"
        "{\"type\": \"sphere\", \"zmin\": -0.5, \"zmax\": 0.5, \"phimax\": 270},"
        "{\"type\": \"plane\", \"size\": [4, 2]},"
        "{\"type\": \"box\", \"size\": [1, 2, 3]},"
        "{\"type\": \"disc\", \"radius\": 2, \"segments\": 8},"
        "{\"type\": \"disc\", \"radius\": 2, \"inner_radius\": 1},"
        "{\"type\": \"cylinder\", \"segments\": 12},"
        "{\"type\": \"cylinder\", \"caps\": true, \"phimax\": 90, \"zmin\": 0},"
        "{\"type\": \"cone\", \"height\": 3, \"segments\": 10},"
        "{\"type\": \"cone\", \"cap\": true, \"segments\": 10},"
        "{\"type\": \"mesh\", \"vertices\": [0, 0, 0, 1, 0, 0, 0, 1, 0],"
        " \"triangles\": [0, 1, 2]},"
        "{\"type\": \"mesh\", \"vertices\": [0, 0, 0, 1, 0, 0, 0, 1, 0, 1, 1, 0],"
        " \"triangles\": [0, 1, 2, 2, 1, 3], \"normals\": [0, 0, 2, 0, 0, 1,"
        " 0, 0, 1, 0, 0, 1]},"
        "{\"type\": \"mesh\", \"vertices\": [], \"triangles\": []}"
        "]}";
    rt_desc d;
    rt_error e;
    uint64_t sum = 0;
    uint32_t i;
    int rc = parse(json, &d, &e);

    CHECK(rc == 0);
    if (rc) {
        fprintf(stderr, "%s\n", e.msg);
        return;
    }
    CHECK(d.nobjects == 14);
    CHECK(d.objects[0].kind == RT_OBJ_SPHERE);
    CHECK_NEAR(d.objects[0].center.y, 2, 0);
    CHECK_NEAR(d.objects[0].radius, 0.5, 0);
    for (i = 1; i < d.nobjects; i++) {
        CHECK(d.objects[i].kind == RT_OBJ_MESH);
        sum += d.objects[i].mesh.ntris;
        check_mesh(&d.objects[i].mesh, 0, v3(0, 0, 0));
    }
    CHECK(sum == d.ntriangles);
    /* bowl: 16 around, 4 rows (a quarter turn of 8), one pole row */
    CHECK(d.objects[1].mesh.ntris == 16 * 4 * 2 - 16);
    CHECK(d.objects[1].mesh.normals != NULL);
    CHECK(d.objects[3].mesh.ntris == 2 && d.objects[3].mesh.normals == NULL);
    CHECK(d.objects[4].mesh.ntris == 12 && d.objects[4].mesh.nverts == 8);
    check_mesh(&d.objects[4].mesh, 1, v3(0, 0, 0));
    CHECK(d.objects[5].mesh.ntris == 8 && d.objects[5].mesh.normals == NULL);
    CHECK(d.objects[6].mesh.ntris == 128);
    CHECK(d.objects[7].mesh.ntris == 24);
    CHECK(d.objects[8].mesh.ntris == 16 * 4);     /* 16 steps for 90 deg */
    CHECK(d.objects[9].mesh.ntris == 10);
    CHECK(d.objects[10].mesh.ntris == 20);
    check_mesh(&d.objects[10].mesh, 1, v3(0, 0, 0.5f));
    CHECK(d.objects[11].mesh.normals == NULL);
    CHECK_NEAR(d.objects[12].mesh.normals[2], 1, 1e-6);   /* renormalised */
    CHECK(d.objects[13].mesh.ntris == 0);
    /* every plane and disc faces +Z */
    CHECK(face_normal(&d.objects[3].mesh, 0).z > 0);
    CHECK(face_normal(&d.objects[5].mesh, 3).z > 0);
    CHECK(face_normal(&d.objects[6].mesh, 7).z > 0);
    /* cylinder side vertices lie on the radius, normals radial */
    for (i = 0; i < d.objects[7].mesh.nverts; i++) {
        vec3 p = vpos(&d.objects[7].mesh, i), n = vnrm(&d.objects[7].mesh, i);
        CHECK_NEAR(sqrt(p.x * p.x + p.y * p.y), 1, 1e-6);
        CHECK_NEAR(n.x * p.x + n.y * p.y, 1, 1e-5);
    }
    scene_desc_free(&d);
}

TEST(test_closed_shapes_outward)
{
    rt_desc d;
    rt_error e;
    uint32_t i;
    int rc = parse("{" CAM ", \"objects\": ["
                   "{\"type\": \"sphere\", \"transform\": {\"scale\": [1, 2, 3]},"
                   " \"segments\": 12},"
                   "{\"type\": \"cylinder\", \"caps\": true, \"segments\": 7},"
                   "{\"type\": \"cone\", \"cap\": true},"
                   "{\"type\": \"box\"}]}", &d, &e);

    CHECK(rc == 0);
    if (rc)
        return;
    check_mesh(&d.objects[0].mesh, 1, v3(0, 0, 0));
    check_mesh(&d.objects[1].mesh, 1, v3(0, 0, 0));
    check_mesh(&d.objects[2].mesh, 1, v3(0, 0, 0.5f));
    check_mesh(&d.objects[3].mesh, 1, v3(0, 0, 0));
    /* capped cylinder: 7 around, the side and two caps */
    CHECK(d.objects[1].mesh.ntris == 7 * 4);
    /* ellipsoid normals follow the inverse transpose: n ~ (x, y/4, z/9) */
    for (i = 0; i < d.objects[0].mesh.nverts; i++) {
        vec3 p = vpos(&d.objects[0].mesh, i), n = vnrm(&d.objects[0].mesh, i);
        vec3 w = v3_norm(v3(p.x, p.y / 4, p.z / 9));
        CHECK_NEAR(v3_dot(w, n), 1, 1e-4);
    }
    scene_desc_free(&d);
}

TEST(test_transforms)
{
    rt_desc d;
    rt_error e;
    const rt_mesh *m;
    int rc = parse("{" CAM ", \"objects\": ["
                   "{\"type\": \"sphere\", \"center\": [1, 0, 0], \"transform\":"
                   " {\"translate\": [0, 0, 5], \"rotate\": [0, 0, 1.5707963267948966],"
                   " \"scale\": 2}},"
                   "{\"type\": \"sphere\", \"transform\": {\"scale\": [1, 1, 2]}},"
                   "{\"type\": \"sphere\", \"transform\": {\"matrix\": "
                   "[0, -3, 0, 1,  3, 0, 0, 2,  0, 0, 3, 3,  0, 0, 0, 1]}},"
                   "{\"type\": \"plane\", \"transform\": {\"translate\": [0, 0, 1],"
                   " \"rotate\": [1.5707963267948966, 0, 0]}},"
                   "{\"type\": \"sphere\", \"transform\": {\"scale\": [-1, 1, 1]}}"
                   "]}", &d, &e);

    CHECK(rc == 0);
    if (rc) {
        fprintf(stderr, "%s\n", e.msg);
        return;
    }
    /* uniform scale stays analytic: centre (1,0,0) scaled to (2,0,0),
     * rotated to (0,2,0), moved up by 5 */
    CHECK(d.objects[0].kind == RT_OBJ_SPHERE);
    CHECK_NEAR(d.objects[0].radius, 2, 1e-6);
    CHECK_NEAR(d.objects[0].center.x, 0, 1e-6);
    CHECK_NEAR(d.objects[0].center.y, 2, 1e-6);
    CHECK_NEAR(d.objects[0].center.z, 5, 1e-6);
    /* non-uniform scale is tessellated with smooth normals */
    CHECK(d.objects[1].kind == RT_OBJ_MESH);
    CHECK(d.objects[1].mesh.normals != NULL);
    CHECK(d.objects[1].mesh.ntris == 64 * 32 * 2 - 2 * 64);
    CHECK(d.ntriangles == d.objects[1].mesh.ntris + 2);
    /* a rotation-and-scale matrix is still a similarity */
    CHECK(d.objects[2].kind == RT_OBJ_SPHERE);
    CHECK_NEAR(d.objects[2].radius, 3, 1e-6);
    CHECK_NEAR(d.objects[2].center.x, 1, 1e-6);
    CHECK_NEAR(d.objects[2].center.z, 3, 1e-6);
    /* the plane rotated a quarter turn about X faces -Y */
    m = &d.objects[3].mesh;
    CHECK_NEAR(v3_norm(face_normal(m, 0)).y, -1, 1e-6);
    CHECK_NEAR(vpos(m, 0).z, 1 - 1, 1e-6);  /* (-1,-1,0) -> (-1,0,-1)+1 */
    /* a mirrored sphere is still a sphere */
    CHECK(d.objects[4].kind == RT_OBJ_SPHERE);
    CHECK_NEAR(d.objects[4].radius, 1, 1e-6);
    scene_desc_free(&d);
}

TEST(test_mirror_keeps_outward)
{
    rt_desc d;
    rt_error e;
    uint32_t i;
    int rc = parse("{" CAM ", \"objects\": ["
                   "{\"type\": \"box\", \"transform\": {\"scale\": [-1, 1, 1],"
                   " \"translate\": [5, 0, 0]}},"
                   "{\"type\": \"box\", \"size\": [1, 2, 3], \"transform\": "
                   "{\"matrix\": [1, 0, 0, 0,  0, 1, 0, 0,  0, 0, -2, 4,  0, 0, 0, 1]}},"
                   "{\"type\": \"cylinder\", \"caps\": true, \"transform\": "
                   "{\"scale\": [1, -1, 2]}},"
                   "{\"type\": \"mesh\", \"vertices\": [0, 0, 0, 1, 0, 0, 0, 1, 0],"
                   " \"triangles\": [0, 1, 2], \"transform\": {\"scale\": [1, 1, -1]}}"
                   "]}", &d, &e);

    CHECK(rc == 0);
    if (rc)
        return;
    check_mesh(&d.objects[0].mesh, 1, v3(5, 0, 0));
    check_mesh(&d.objects[1].mesh, 1, v3(0, 0, 4));
    check_mesh(&d.objects[2].mesh, 1, v3(0, 0, 0));
    /* a flat triangle mirrored in z: its outside (+Z) becomes -Z, so the
     * winding must have been reversed although no vertex moved */
    CHECK(face_normal(&d.objects[3].mesh, 0).z < 0);
    for (i = 0; i < d.objects[2].mesh.nverts; i++)
        CHECK_NEAR(v3_len(vnrm(&d.objects[2].mesh, i)), 1, 1e-5);
    scene_desc_free(&d);
}

/* ---- binary meshes -------------------------------------------------- */

static void put32(unsigned char *b, uint32_t v)
{
    b[0] = (unsigned char)v;
    b[1] = (unsigned char)(v >> 8);
    b[2] = (unsigned char)(v >> 16);
    b[3] = (unsigned char)(v >> 24);
}

static void putf(unsigned char *b, float f)
{
    uint32_t u;

    memcpy(&u, &f, sizeof u);
    put32(b, u);
}

/* A TSRMESH1 quad (4 vertices, 2 triangles) into b; returns its size. */
static size_t make_quad(unsigned char *b, int normals)
{
    static const float pos[12] = {0, 0, 0, 1, 0, 0, 1, 1, 0, 0, 1, 0};
    static const uint32_t idx[6] = {0, 1, 2, 0, 2, 3};
    size_t o = 24;
    int i;

    memcpy(b, "TSRMESH1", 8);
    put32(b + 8, 4);
    put32(b + 12, 2);
    put32(b + 16, normals ? 1 : 0);
    put32(b + 20, 0);
    for (i = 0; i < 12; i++, o += 4)
        putf(b + o, pos[i]);
    if (normals)
        for (i = 0; i < 12; i++, o += 4)
            putf(b + o, i % 3 == 2 ? 1.0f : 0.0f);
    for (i = 0; i < 6; i++, o += 4)
        put32(b + o, idx[i]);
    return o;
}

#define MESH_SCENE(file) "{" CAM ", \"objects\": [{\"type\": \"mesh\", " \
    "\"file\": \"" file "\", \"transform\": {\"translate\": [10, 0, 0]}}]}"

TEST(test_binary_mesh)
{
    unsigned char a[256], b[256];
    struct blobs bl = {{{"a.tmsh", a, 0}, {"dir/b.tmsh", b, 0}}, 2};
    rt_desc d;
    rt_error e;
    int rc;

    bl.b[0].size = make_quad(a, 0);
    bl.b[1].size = make_quad(b, 1);
    CHECK(bl.b[0].size == 24 + 48 + 24 && bl.b[1].size == 24 + 96 + 24);
    rc = parse_ov("{" CAM ", \"objects\": [{\"type\": \"mesh\", \"file\": "
                  "\"a.tmsh\", \"transform\": {\"translate\": [10, 0, 0]}},"
                  "{\"type\": \"mesh\", \"file\": \"dir/b.tmsh\", \"transform\":"
                  " {\"scale\": [1, 1, -1]}}]}", NULL, &bl, &d, &e);
    CHECK(rc == 0);
    if (rc) {
        fprintf(stderr, "%s\n", e.msg);
        return;
    }
    CHECK(d.ntriangles == 4);
    CHECK(d.objects[0].mesh.nverts == 4 && d.objects[0].mesh.normals == NULL);
    CHECK_NEAR(vpos(&d.objects[0].mesh, 2).x, 11, 0);
    CHECK_NEAR(vpos(&d.objects[0].mesh, 2).y, 1, 0);
    CHECK(d.objects[0].mesh.idx[5] == 3);
    /* mirrored in z: normals flip, the winding follows them */
    CHECK_NEAR(vnrm(&d.objects[1].mesh, 0).z, -1, 0);
    CHECK(face_normal(&d.objects[1].mesh, 0).z < 0);
    check_mesh(&d.objects[1].mesh, 0, v3(0, 0, 0));
    scene_desc_free(&d);
}

TEST(test_binary_mesh_bad)
{
    static unsigned char b[256];
    struct blobs bl = {{{"m.tmsh", b, 0}}, 1};
    size_t n = make_quad(b, 0);
    const char *js = MESH_SCENE("m.tmsh");

    bl.b[0].size = n - 1;
    expect_fail(js, &bl, "t.json:1:98: objects[0].file: m.tmsh: expected "
                "96 bytes for 4 vertices and 2 triangles, got 95");
    bl.b[0].size = n + 4;
    expect_fail(js, &bl, "expected 96 bytes");
    bl.b[0].size = 10;
    expect_fail(js, &bl, "expected a TSRMESH1 mesh, got a file shorter");
    bl.b[0].size = 0;
    expect_fail(js, &bl, "expected a TSRMESH1 mesh");
    bl.b[0].size = n;
    b[7] = '2';
    expect_fail(js, &bl, "m.tmsh: expected a TSRMESH1 mesh, got another magic");
    b[7] = '1';
    put32(b + 8, RT_MAX_VERTICES + 1);
    expect_fail(js, &bl, "expected at most 16777216 vertices, got 16777217");
    put32(b + 8, 4);
    put32(b + 12, RT_MAX_TRIANGLES + 1);
    expect_fail(js, &bl, "expected at most 16777216 triangles, got 16777217");
    put32(b + 12, 2);
    put32(b + 16, 6);
    expect_fail(js, &bl, "expected flags 0 or 1, got 6");
    put32(b + 16, 0);
    put32(b + 20, 1);
    expect_fail(js, &bl, "expected reserved field 0, got 1");
    put32(b + 20, 0);
    put32(b + n - 4, 4);
    expect_fail(js, &bl, "expected vertex indices < 4, got 4 in triangle 1");
    put32(b + n - 4, 3);
    put32(b + 24 + 4, 0x7f800000u);     /* +inf */
    expect_fail(js, &bl, "expected finite positions");
    put32(b + 24 + 4, 0x7fc00000u);     /* NaN */
    expect_fail(js, &bl, "expected finite positions");
    putf(b + 24 + 4, 0);
    putf(b + 24, 1e7f);                 /* leaves +-1e7 after the move */
    expect_fail(js, &bl, "objects[0]: expected world-space coordinates");
    putf(b + 24, 0);
    /* the fixed buffer is fine again */
    {
        rt_desc d;
        rt_error e;
        CHECK(parse_ov(js, NULL, &bl, &d, &e) == 0);
        scene_desc_free(&d);
    }
    expect_fail(MESH_SCENE("other.tmsh"), &bl,
                "objects[0].file: cannot load \"other.tmsh\": no attachment "
                "named other.tmsh");
    expect_fail(MESH_SCENE("../m.tmsh"), &bl,
                "objects[0].file: expected a relative file name");
    expect_fail(MESH_SCENE("/etc/m.tmsh"), &bl, "expected a relative file");
    expect_fail(js, NULL, "cannot load \"m.tmsh\": no mesh files");
    /* normals: zero and non-finite ones */
    n = make_quad(b, 1);
    bl.b[0].size = n;
    putf(b + 24 + 48 + 12 + 8, 0);
    expect_fail(js, &bl, "expected nonzero normals, got a zero one at vertex 1");
    putf(b + 24 + 48 + 12 + 8, -INFINITY);
    expect_fail(js, &bl, "expected finite normals");
}

/* The writer (render/meshfile.c, as tools/mkmesh uses it) writes exactly
 * the bytes make_quad lays out by hand from scenes/README.md, and refuses
 * a mesh the reader would refuse. */
TEST(test_binary_mesh_write)
{
    static const float pos[12] = {0, 0, 0, 1, 0, 0, 1, 1, 0, 0, 1, 0};
    static const float nrm[12] = {0, 0, 1, 0, 0, 1, 0, 0, 1, 0, 0, 1};
    uint32_t idx[6] = {0, 1, 2, 0, 2, 3};
    unsigned char want[256], got[256];
    meshfile_info info = {4, 2, 1};
    float pos2[12], nrm2[12];
    uint32_t idx2[6];
    char why[MESHFILE_ERR_MAX];
    size_t n = make_quad(want, 1), len;
    FILE *f = tmpfile();

    CHECK(f != NULL);
    if (!f)
        return;
    CHECK(meshfile_size(4, 2, 1) == n);
    CHECK(meshfile_write(f, &info, pos, nrm, idx) == 0);
    rewind(f);
    len = fread(got, 1, sizeof got, f);
    CHECK(len == n && memcmp(got, want, n) == 0);
    memset(&info, 0, sizeof info);
    CHECK(meshfile_check(got, len, &info, why, sizeof why) == 0);
    CHECK(info.nverts == 4 && info.ntris == 2 && info.normals == 1);
    CHECK(meshfile_decode(got, &info, pos2, nrm2, idx2, why, sizeof why) == 0);
    CHECK(!memcmp(pos, pos2, sizeof pos) && !memcmp(nrm, nrm2, sizeof nrm) &&
          !memcmp(idx, idx2, sizeof idx));
    /* an index out of range, or a vertex count over the limit: nothing */
    rewind(f);
    idx[5] = 4;
    CHECK(meshfile_write(f, &info, pos, nrm, idx) == -1);
    idx[5] = 3;
    info.nverts = RT_MAX_VERTICES + 1;
    CHECK(meshfile_write(f, &info, pos, nrm, idx) == -1);
    CHECK(ftell(f) == 0);
    fclose(f);
}

/* A big binary mesh (a triangle strip grid) parses and transforms intact. */
TEST(test_binary_mesh_large)
{
    uint32_t nx = 300, ny = 300, nv = nx * ny, nt = 2 * (nx - 1) * (ny - 1);
    size_t size = 24 + 12 * (size_t)nv + 12 * (size_t)nt, o = 24;
    unsigned char *b = malloc(size);
    struct blobs bl = {{{"g.tmsh", NULL, 0}}, 1};
    uint32_t i, j;
    rt_desc d;
    rt_error e;

    CHECK(b != NULL);
    if (!b)
        return;
    memcpy(b, "TSRMESH1", 8);
    put32(b + 8, nv);
    put32(b + 12, nt);
    put32(b + 16, 0);
    put32(b + 20, 0);
    for (j = 0; j < ny; j++)
        for (i = 0; i < nx; i++, o += 12) {
            putf(b + o, (float)i);
            putf(b + o + 4, (float)j);
            putf(b + o + 8, 0);
        }
    for (j = 0; j + 1 < ny; j++)
        for (i = 0; i + 1 < nx; i++, o += 24) {
            uint32_t a = j * nx + i;
            put32(b + o, a);
            put32(b + o + 4, a + 1);
            put32(b + o + 8, a + nx + 1);
            put32(b + o + 12, a);
            put32(b + o + 16, a + nx + 1);
            put32(b + o + 20, a + nx);
        }
    CHECK(o == size);
    bl.b[0].data = b;
    bl.b[0].size = size;
    CHECK(parse_ov(MESH_SCENE("g.tmsh"), NULL, &bl, &d, &e) == 0);
    CHECK(d.ntriangles == nt);
    CHECK_NEAR(d.objects[0].mesh.pos[3 * (nv - 1)], 10 + nx - 1, 0);
    CHECK(d.objects[0].mesh.pos[3 * nv] == 0.0f);
    CHECK(face_normal(&d.objects[0].mesh, nt - 1).z > 0);
    scene_desc_free(&d);
    free(b);
}

/* The triangle limit holds over the whole scene: two meshes of just over
 * half of it each (all triangles on 3 vertices) fail at the second. */
TEST(test_scene_wide_limit)
{
    uint32_t nt = RT_MAX_TRIANGLES / 2 + 1;
    size_t size = 24 + 36 + 12 * (size_t)nt;
    unsigned char *b = calloc(1, size);
    struct blobs bl = {{{"h.tmsh", NULL, 0}}, 1};

    CHECK(b != NULL);
    if (!b)
        return;
    memcpy(b, "TSRMESH1", 8);
    put32(b + 8, 3);
    put32(b + 12, nt);
    bl.b[0].data = b;
    bl.b[0].size = size;
    expect_fail("{" CAM ", \"objects\": [{\"type\": \"mesh\", \"file\": "
                "\"h.tmsh\"},\n {\"type\": \"mesh\", \"file\": \"h.tmsh\"}]}",
                &bl, "t.json:2:27: objects[1].file: expected at most 16777216 "
                "triangles in the scene, got 16777218 with this object");
    free(b);
}

/* Builds "{CAM, PRE ITEM, ITEM, ... POST}" with n items; each '#' in
 * ITEM becomes the item's index. */
static char *repeat_scene(const char *pre, const char *item, const char *post,
                          int n)
{
    size_t cap = strlen(CAM) + strlen(pre) + strlen(post) + 16 +
                 (size_t)n * (strlen(item) + 12);
    char *b = malloc(cap), *q = b;
    int i;

    if (!b)
        return NULL;
    q += sprintf(q, "{" CAM ", %s", pre);
    for (i = 0; i < n; i++) {
        const char *c;
        if (i)
            q += sprintf(q, ", ");
        for (c = item; *c; c++) {
            if (*c == '#')
                q += sprintf(q, "%d", i);
            else
                *q++ = *c;
        }
    }
    sprintf(q, "%s}", post);
    return b;
}

/* A scene whose only values are the frame around an inline mesh of nv
 * zero vertex coordinates: { "tessera" 1 "camera" { "position" [ 0 -10 0 ]
 * "look_at" [ 0 0 0 ] } "objects" [ { "type" "mesh" "vertices" [ ... ]
 * "triangles" [ ] } ] } is 24 values besides them. */
static char *inline_mesh_scene(size_t nv)
{
    char *js = malloc(nv * 2 + 256);
    char *p = js + sprintf(js, "{\"tessera\": 1, " CAM ", \"objects\": "
                           "[{\"type\": \"mesh\", \"vertices\": [");
    for (size_t i = 0; i < nv; i++) {
        *p++ = i ? ',' : '0';
        if (i)
            *p++ = '0';
    }
    strcpy(p, "], \"triangles\": []}]}");
    return js;
}

TEST(test_json_value_limit)
{
    /* counted by hand: { "a" [ 1 -2.5e3 "x,y" ] "b" { "c" true "d" null } } */
    const char *t = "{\"a\": [1, -2.5e3, \"x,y\"], \"b\": {\"c\": true, "
                    "\"d\": null}}";
    CHECK(jsonloc_count_values(t, strlen(t), 100) == 12);
    CHECK(jsonloc_count_values(t, strlen(t), 5) == 6);   /* stops past 5 */
    const char *esc = "[\"a\\\"b[{\", 7]";           /* ["a\"b[{", 7] */
    CHECK(jsonloc_count_values(esc, strlen(esc), 100) == 3);

    /* 24 + 1999974 = 1999998 values: within the limit, and a valid mesh */
    char *js = inline_mesh_scene(1999974);
    rt_desc d;
    rt_error e;
    int rc = parse(js, &d, &e);
    CHECK(rc == 0);
    if (rc == 0)
        scene_desc_free(&d);
    free(js);
    /* 24 + 1999977 = 2000001: refused before parsing, pointing to files */
    js = inline_mesh_scene(1999977);
    expect_fail(js, NULL, "t.json: more than 2000000 JSON values");
    expect_fail(js, NULL, "binary mesh files");
    free(js);
}

TEST(test_counts_over_limits)
{
    char *js, *big;
    rt_desc d;
    rt_error e;

    js = repeat_scene("\"objects\": [", "{\"type\": \"plane\", \"_\": #}",
                      "]", RT_MAX_OBJECTS + 1);
    expect_fail(js, NULL, "objects: expected at most 65536 objects, got 65537");
    free(js);
    js = repeat_scene("\"lights\": [", "{\"position\": [#, 0, 0]}", "]",
                      RT_MAX_LIGHTS + 1);
    expect_fail(js, NULL, "lights: expected at most 1024 lights, got 1025");
    free(js);
    js = repeat_scene("\"materials\": {", "\"m#\": {}", "}",
                      RT_MAX_MATERIALS + 1);
    expect_fail(js, NULL, "materials: expected at most 65536 materials, got "
                "65537");
    free(js);
    /* named ones at the limit leave no room for an inline one */
    js = repeat_scene("\"materials\": {", "\"m#\": {}",
                      "}, \"objects\": [{\"type\": \"box\", \"material\": "
                      "\"m7\"}, {\"type\": \"box\"}]", RT_MAX_MATERIALS);
    expect_fail(js, NULL, "objects[1]: expected at most 65536 materials in "
                "the scene (named and inline), got more");
    free(js);
    /* exactly at the light limit is fine */
    js = repeat_scene("\"lights\": [", "{\"position\": [#, 0, 0]}", "]",
                      RT_MAX_LIGHTS);
    CHECK(parse(js, &d, &e) == 0);
    CHECK(d.nlights == RT_MAX_LIGHTS);
    CHECK_NEAR(d.lights[1023].pos.x, 1023, 0);
    scene_desc_free(&d);
    free(js);
    /* the text length is checked before anything is parsed */
    big = malloc((size_t)RT_MAX_SCENE_BYTES + 1);
    CHECK(big != NULL);
    if (big) {
        memset(big, ' ', (size_t)RT_MAX_SCENE_BYTES + 1);
        big[0] = '{';
        big[RT_MAX_SCENE_BYTES] = '}';
        CHECK(scene_parse(big, (size_t)RT_MAX_SCENE_BYTES + 1, "big.json", NULL,
                          NULL, NULL, &d, &e) == -1);
        CHECK_STR_CONTAINS(e.msg, "big.json: expected at most 67108864 bytes "
                           "of scene JSON, got 67108865");
        free(big);
    }
}

/* ---- overrides ------------------------------------------------------ */

TEST(test_overrides)
{
    static const char *js = "{\"render\": {\"width\": 100, \"height\": 50, "
                            "\"spp\": 4, \"depth\": 3}, " CAM "}";
    rt_overrides keep = {0, 0, 0, -1}, all = {640, 360, 64, 0};
    rt_overrides bad_spp = {0, 0, 5000, -1}, bad_w = {-1, 0, 0, -1};
    rt_overrides bad_d = {0, 0, 0, 17}, bad_d2 = {0, 0, 0, -2};
    rt_overrides bad_h = {0, 99999, 0, -1};
    rt_desc d;
    rt_error e;

    CHECK(parse_ov(js, &keep, NULL, &d, &e) == 0);
    CHECK(d.width == 100 && d.height == 50 && d.spp == 4 && d.depth == 3);
    scene_desc_free(&d);
    CHECK(parse_ov(js, &all, NULL, &d, &e) == 0);
    CHECK(d.width == 640 && d.height == 360 && d.spp == 64 && d.depth == 0);
    scene_desc_free(&d);
    CHECK(parse_ov(js, &bad_spp, NULL, &d, &e) == -1);
    CHECK_STR_CONTAINS(e.msg, "t.json: override spp: expected an integer "
                       "1..4096, got 5000");
    CHECK(parse_ov(js, &bad_w, NULL, &d, &e) == -1);
    CHECK_STR_CONTAINS(e.msg, "override width: expected an integer 1..16384, "
                       "got -1");
    CHECK(parse_ov(js, &bad_h, NULL, &d, &e) == -1);
    CHECK_STR_CONTAINS(e.msg, "override height: expected an integer 1..16384");
    CHECK(parse_ov(js, &bad_d, NULL, &d, &e) == -1);
    CHECK_STR_CONTAINS(e.msg, "override depth: expected an integer 0..16, "
                       "got 17");
    CHECK(parse_ov(js, &bad_d2, NULL, &d, &e) == -1);
    CHECK_STR_CONTAINS(e.msg, "override depth");
    CHECK(d.objects == NULL && d.nobjects == 0);   /* freed and zeroed */
}

/* ---- error reporting ------------------------------------------------ */

TEST(test_error_positions)
{
    /* columns count characters, escaped keys are matched decoded */
    expect_fail("{\"camera\": {\"position\": [0, 0, 0], \"rotation\": [0,0,0]},\n"
                " \"objects\": [{\"type\": \"sphere\", \"_\\u00e9\": \"\\u00e9\\u00e9\","
                " \"r\\u00e9\": 1}]}", NULL,
                "t.json:2:60: objects[0].r\xc3\xa9: expected one of type,");
    expect_fail("{\"camera\": {\"position\": [0, 0, 0], \"rotation\": [0,0,0]},"
                "\n \"objects\": [{\"type\": \"sphere\", \"_n\": \"\xc3\xa9\xc3\xa9\","
                " \"radius\": -1}]}", NULL,
                "t.json:2:55: objects[0].radius: expected a number > 0");
    /* the second of two equal-looking values is found by index */
    expect_fail("{" CAM ", \"objects\": [{\"type\": \"box\", \"size\": [1, 2, 3]},"
                "\n {\"type\": \"box\", \"size\": [1, [2], 3]}]}", NULL,
                "t.json:2:30: objects[1].size[1]: expected a number > 0 and "
                "<= 1e+07, got an array of 1");
    /* a missing key points at its object */
    expect_fail("{\"camera\":\n  {\"rotation\": [0, 0, 0]}}", NULL,
                "t.json:2:3: camera.position: expected an array of 3 numbers,"
                " got nothing");
    /* control characters in a key are not echoed */
    expect_fail("{\"a\\nb\": 1}", NULL, "t.json:1:2: a?b: expected one of");
}

/* Every truncation and many single-byte corruptions of a full scene must
 * be handled without a crash; truncations are all errors. */
TEST(test_no_crash_on_damage)
{
    static const char *js =
        "{\"tessera\": 1, \"render\": {\"width\": 8, \"height\": 8},"
        " \"camera\": {\"position\": [0, -5, 1], \"rotation\": [1.5, 0, 0]},"
        " \"lights\": [{\"position\": [0, 0, 5], \"energy\": 100}],"
        " \"materials\": {\"m\": {\"diffuse_color\": [1, 0, 0]}},"
        " \"objects\": [{\"type\": \"cylinder\", \"material\": \"m\","
        " \"caps\": true, \"segments\": 5, \"transform\": {\"scale\": [1, 2, 3]}},"
        " {\"type\": \"mesh\", \"vertices\": [0, 0, 0, 1, 0, 0, 0, 1, 0],"
        " \"triangles\": [0, 1, 2]}]}";
    static const char subst[] = "0-9e.\"{}[],: \\x";
    size_t len = strlen(js), i, k;
    char *buf = malloc(len + 1);
    int truncated_ok = 0, survived = 0;
    rt_desc d;
    rt_error e;

    CHECK(buf != NULL);
    if (!buf)
        return;
    for (i = 0; i < len; i++) {
        memcpy(buf, js, i);
        if (scene_parse(buf, i, "t", NULL, NULL, NULL, &d, &e) == 0) {
            truncated_ok++;
            scene_desc_free(&d);
        }
        CHECK(e.msg[0] != 0 || truncated_ok);
    }
    CHECK(truncated_ok == 0);
    for (i = 0; i < len; i++) {
        for (k = 0; k + 1 < sizeof subst; k++) {
            memcpy(buf, js, len);
            buf[i] = subst[k];
            if (scene_parse(buf, len, "t", NULL, NULL, NULL, &d, &e) == 0) {
                survived++;
                scene_desc_free(&d);
            } else {
                CHECK(strncmp(e.msg, "t:", 2) == 0);
            }
        }
    }
    CHECK(survived > 0);
    free(buf);
}

/* ---- the bad-scene corpus ------------------------------------------- */

static char *slurp(const char *path, size_t *len)
{
    FILE *f = fopen(path, "rb");
    char *b = NULL;
    long n;

    if (!f)
        return NULL;
    if (fseek(f, 0, SEEK_END) == 0 && (n = ftell(f)) >= 0 &&
        fseek(f, 0, SEEK_SET) == 0 && (b = malloc((size_t)n + 1)) != NULL) {
        *len = fread(b, 1, (size_t)n, f);
        b[*len] = '\0';
    }
    fclose(f);
    return b;
}

TEST(test_bad_scene_corpus)
{
    DIR *dir = opendir(corpus_dir);
    struct dirent *de;
    int cases = 0;

    CHECK(dir != NULL);
    if (!dir) {
        fprintf(stderr, "cannot open %s\n", corpus_dir);
        return;
    }
    while ((de = readdir(dir)) != NULL) {
        char path[4096], *json, *expect;
        size_t n = strlen(de->d_name), jlen, elen;
        rt_desc d;
        rt_error e;

        if (n < 6 || strcmp(de->d_name + n - 5, ".json") != 0)
            continue;
        snprintf(path, sizeof path, "%s/%s", corpus_dir, de->d_name);
        json = slurp(path, &jlen);
        snprintf(path, sizeof path, "%s/%.*s.expect", corpus_dir,
                 (int)(n - 5), de->d_name);
        expect = slurp(path, &elen);
        CHECK(json != NULL && expect != NULL);
        if (json && expect) {
            expect[strcspn(expect, "\n")] = '\0';
            CHECK(expect[0] != '\0');
            if (scene_parse(json, jlen, de->d_name, NULL, NULL, NULL, &d,
                            &e) == 0) {
                fprintf(stderr, "%s: accepted, expected an error with: %s\n",
                        de->d_name, expect);
                test_cur_failed++;
                scene_desc_free(&d);
            } else if (!strstr(e.msg, expect)) {
                fprintf(stderr, "%s: got \"%s\", expected it to contain "
                        "\"%s\"\n", de->d_name, e.msg, expect);
                test_cur_failed++;
            }
            cases++;
        }
        free(json);
        free(expect);
    }
    closedir(dir);
    CHECK(cases >= 30);
}

int main(int argc, char **argv)
{
    if (argc > 1)
        corpus_dir = argv[1];
    RUN(test_defaults);
    RUN(test_camera_rotation);
    RUN(test_look_at);
    RUN(test_render_and_lights);
    RUN(test_materials);
    RUN(test_every_object_type);
    RUN(test_closed_shapes_outward);
    RUN(test_transforms);
    RUN(test_mirror_keeps_outward);
    RUN(test_binary_mesh);
    RUN(test_binary_mesh_bad);
    RUN(test_binary_mesh_write);
    RUN(test_binary_mesh_large);
    RUN(test_scene_wide_limit);
    RUN(test_counts_over_limits);
    RUN(test_json_value_limit);
    RUN(test_overrides);
    RUN(test_error_positions);
    RUN(test_no_crash_on_damage);
    RUN(test_bad_scene_corpus);
    return test_summary("test_scene");
}
