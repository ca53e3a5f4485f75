/*
 * desc_check.c -- what an accepted scene promises the rest of the renderer
 * (build.c, trace.c), checked on every rt_desc the scene and mesh harnesses
 * get from scene_parse: counts within limits.h, indices in range, every
 * number finite, coordinates within RT_MAX_COORD, unit normals and an
 * orthonormal camera. A broken promise aborts (fuzz.h).
 */
#include <math.h>

#include "render/limits.h"
#include "render/scene.h"
#include "tools/fuzz/fuzz.h"

static int fin3(vec3 v)
{
    return isfinite(v.x) && isfinite(v.y) && isfinite(v.z);
}

static int coord(float x)
{
    return isfinite(x) && fabsf(x) <= RT_MAX_COORD;
}

static int in01(float x)
{
    return x >= 0.0f && x <= 1.0f;
}

static void check_mesh(const rt_mesh *m)
{
    uint64_t i;

    FUZZ_ASSERT(m->nverts <= RT_MAX_VERTICES && m->ntris <= RT_MAX_TRIANGLES);
    FUZZ_ASSERT(m->nverts == 0 || m->pos);
    FUZZ_ASSERT(m->ntris == 0 || m->idx);
    for (i = 0; i < 3ull * m->nverts; i++)
        FUZZ_ASSERT(coord(m->pos[i]));
    for (i = 0; i < 3ull * m->ntris; i++)
        FUZZ_ASSERT(m->idx[i] < m->nverts);
    if (m->normals)
        for (i = 0; i < m->nverts; i++) {
            const float *n = m->normals + 3 * i;
            double l = sqrt((double)n[0] * n[0] + (double)n[1] * n[1] +
                            (double)n[2] * n[2]);

            FUZZ_ASSERT(fabs(l - 1.0) < 1e-3);
        }
}

void fuzz_check_desc(const rt_desc *d)
{
    uint64_t tris = 0, verts = 0;
    uint32_t i, j, k;

    FUZZ_ASSERT(d->width >= 1 && d->width <= RT_MAX_RESOLUTION);
    FUZZ_ASSERT(d->height >= 1 && d->height <= RT_MAX_RESOLUTION);
    FUZZ_ASSERT(d->spp >= 1 && d->spp <= RT_MAX_SPP);
    FUZZ_ASSERT(d->depth >= 0 && d->depth <= RT_MAX_DEPTH);
    FUZZ_ASSERT(fin3(d->ambient) && fin3(d->background));

    FUZZ_ASSERT(coord(d->camera.pos.x) && coord(d->camera.pos.y) &&
                coord(d->camera.pos.z));
    FUZZ_ASSERT(isfinite(d->camera.tan_half_fov_x) &&
                d->camera.tan_half_fov_x > 0.0f);
    for (j = 0; j < 3; j++)                 /* columns: unit, orthogonal */
        for (k = j; k < 3; k++) {
            double s = 0;

            for (i = 0; i < 3; i++)
                s += (double)d->camera.rot[i][j] * d->camera.rot[i][k];
            FUZZ_ASSERT(fabs(s - (j == k)) < 1e-3);
        }

    FUZZ_ASSERT(d->nlights <= RT_MAX_LIGHTS && (!d->nlights || d->lights));
    for (i = 0; i < d->nlights; i++) {
        const rt_light *l = &d->lights[i];

        FUZZ_ASSERT(coord(l->pos.x) && coord(l->pos.y) && coord(l->pos.z));
        FUZZ_ASSERT(fin3(l->color) && l->color.x >= 0 && l->color.y >= 0 &&
                    l->color.z >= 0);
        FUZZ_ASSERT(isfinite(l->energy) && l->energy >= 0);
    }

    FUZZ_ASSERT(d->nmaterials <= RT_MAX_MATERIALS &&
                (!d->nmaterials || d->materials));
    for (i = 0; i < d->nmaterials; i++) {
        const rt_material *m = &d->materials[i];

        FUZZ_ASSERT(fin3(m->diffuse) && fin3(m->specular));
        FUZZ_ASSERT(isfinite(m->hardness) && m->hardness >= 0);
        FUZZ_ASSERT(in01(m->mirror) && in01(m->transmission));
        FUZZ_ASSERT(m->ior >= RT_MIN_IOR && m->ior <= RT_MAX_IOR);
    }

    FUZZ_ASSERT(d->nobjects <= RT_MAX_OBJECTS &&
                (!d->nobjects || d->objects));
    for (i = 0; i < d->nobjects; i++) {
        const rt_object *o = &d->objects[i];

        FUZZ_ASSERT(o->material < d->nmaterials);
        if (o->kind == RT_OBJ_SPHERE) {
            FUZZ_ASSERT(coord(o->center.x) && coord(o->center.y) &&
                        coord(o->center.z));
            FUZZ_ASSERT(coord(o->radius) && o->radius > 0.0f);
            FUZZ_ASSERT(o->mesh.nverts == 0 && o->mesh.ntris == 0);
        } else {
            FUZZ_ASSERT(o->kind == RT_OBJ_MESH);
            check_mesh(&o->mesh);
            tris += o->mesh.ntris;
            verts += o->mesh.nverts;
        }
    }
    FUZZ_ASSERT(tris == d->ntriangles);
    FUZZ_ASSERT(tris <= RT_MAX_TRIANGLES && verts <= RT_MAX_VERTICES);
}
