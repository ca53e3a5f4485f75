/*
 * sphere.c -- analytic spheres as Embree user geometry.
 *
 * Embree traverses the BVH and calls these functions for the spheres whose
 * boxes a ray enters; they solve the ray-sphere quadratic for a whole packet
 * at once. Embree's own sphere points go through its curve machinery, which
 * costs a packet about 30 ns a ray even where every ray misses; a plain
 * quadratic per lane is several times cheaper, and it is what lets a scene
 * of a few spheres trace at the speed of a scene of a few triangles.
 *
 * The hit reports t and the unnormalised normal p - c; trace.c projects the
 * point back onto the sphere, so the error of t never reaches shading.
 */
#include <math.h>

#include "rt.h"

static void sphere_bounds(const struct RTCBoundsFunctionArguments *a)
{
    const rt_object *o = a->geometryUserPtr;
    /* a hair of slack: the box must hold every rounded surface point */
    float r = o->radius * (1.0f + 1e-6f);

    a->bounds_o->lower_x = o->center.x - r;
    a->bounds_o->lower_y = o->center.y - r;
    a->bounds_o->lower_z = o->center.z - r;
    a->bounds_o->upper_x = o->center.x + r;
    a->bounds_o->upper_y = o->center.y + r;
    a->bounds_o->upper_z = o->center.z + r;
}

/*
 * The nearest t in (tnear, tfar) where the ray (o, d), d of unit length,
 * meets the sphere, or -1. The discriminant comes from the distance of the
 * centre to the line (Haines et al., "Precision Improvements for Ray /
 * Sphere Intersection", Ray Tracing Gems, 2019) and the near root from the
 * product of the roots, so neither cancels for small or distant spheres.
 */
static float sphere_hit(const rt_object *s, float ox, float oy, float oz,
                        float dx, float dy, float dz, float tnear, float tfar)
{
    float fx = ox - s->center.x, fy = oy - s->center.y, fz = oz - s->center.z;
    float b = fx * dx + fy * dy + fz * dz;          /* = -t of the closest point */
    float lx = fx - b * dx, ly = fy - b * dy, lz = fz - b * dz;
    float r2 = s->radius * s->radius;
    float disc = r2 - (lx * lx + ly * ly + lz * lz);
    if (disc < 0.0f)
        return -1.0f;
    float c = fx * fx + fy * fy + fz * fz - r2;     /* > 0: the origin is outside */
    float q = -b - copysignf(sqrtf(disc), b);
    float t0, t1;
    if (q == 0.0f) {
        t0 = t1 = 0.0f;
    } else {
        t0 = c / q;
        t1 = q;
        if (t0 > t1) {
            float t = t0;
            t0 = t1;
            t1 = t;
        }
    }
    if (t0 > tnear && t0 < tfar)
        return t0;
    if (t1 > tnear && t1 < tfar)
        return t1;
    return -1.0f;
}

/* Embree's packets of run-time width N are structures of arrays; the C API
 * leaves the indexing to the caller. Field f of lane i is at f*N + i. */
enum { R_OX, R_OY, R_OZ, R_TNEAR, R_DX, R_DY, R_DZ, R_TIME, R_TFAR };
enum { H_NGX, H_NGY, H_NGZ, H_U, H_V, H_PRIM, H_GEOM, H_INST };

static float sphere_lane(const rt_object *s, const float *ray, unsigned N,
                         unsigned i)
{
    return sphere_hit(s, ray[R_OX * N + i], ray[R_OY * N + i], ray[R_OZ * N + i],
                      ray[R_DX * N + i], ray[R_DY * N + i], ray[R_DZ * N + i],
                      ray[R_TNEAR * N + i], ray[R_TFAR * N + i]);
}

static void sphere_intersect(const struct RTCIntersectFunctionNArguments *a)
{
    const rt_object *s = a->geometryUserPtr;
    unsigned N = a->N;
    float *ray = (float *)a->rayhit;
    float *hit = ray + 12 * N;          /* RTCHitN follows the 12 ray fields */
    unsigned *hitu = (unsigned *)hit;

    for (unsigned i = 0; i < N; i++) {
        if (a->valid[i] != -1)
            continue;
        float t = sphere_lane(s, ray, N, i);
        if (t < 0.0f)
            continue;
        ray[R_TFAR * N + i] = t;
        hit[H_NGX * N + i] = ray[R_OX * N + i] + t * ray[R_DX * N + i] - s->center.x;
        hit[H_NGY * N + i] = ray[R_OY * N + i] + t * ray[R_DY * N + i] - s->center.y;
        hit[H_NGZ * N + i] = ray[R_OZ * N + i] + t * ray[R_DZ * N + i] - s->center.z;
        hit[H_U * N + i] = 0.0f;
        hit[H_V * N + i] = 0.0f;
        hitu[H_PRIM * N + i] = a->primID;
        hitu[H_GEOM * N + i] = a->geomID;
        hitu[H_INST * N + i] = a->context->instID[0];
    }
}

static void sphere_occluded(const struct RTCOccludedFunctionNArguments *a)
{
    const rt_object *s = a->geometryUserPtr;
    unsigned N = a->N;
    float *ray = (float *)a->ray;

    for (unsigned i = 0; i < N; i++)
        if (a->valid[i] == -1 && sphere_lane(s, ray, N, i) >= 0.0f)
            ray[R_TFAR * N + i] = -INFINITY;
}

RTCGeometry sphere_geometry(RTCDevice device, const rt_object *o)
{
    RTCGeometry g = rtcNewGeometry(device, RTC_GEOMETRY_TYPE_USER);
    if (!g)
        return NULL;
    rtcSetGeometryUserPrimitiveCount(g, 1);
    rtcSetGeometryUserData(g, (void *)o);
    rtcSetGeometryBoundsFunction(g, sphere_bounds, NULL);
    rtcSetGeometryIntersectFunction(g, sphere_intersect);
    rtcSetGeometryOccludedFunction(g, sphere_occluded);
    return g;
}
