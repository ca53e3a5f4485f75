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

/* Embree's packets of run-time width N are structures of arrays; the C API
 * leaves the indexing to the caller. Field f of lane i is at f*N + i. */
enum { R_OX, R_OY, R_OZ, R_TNEAR, R_DX, R_DY, R_DZ, R_TIME, R_TFAR };
enum { H_NGX, H_NGY, H_NGZ, H_U, H_V, H_PRIM, H_GEOM, H_INST };

#define MAXN 16             /* Embree's widest packet */

/*
 * For lanes 0..N-1 of the packet ray: the nearest t in (tnear, tfar) where
 * the ray (o, d), d of unit length, meets the sphere, or -1. The
 * discriminant comes from the distance of the centre to the line (Haines
 * et al., "Precision Improvements for Ray / Sphere Intersection", Ray
 * Tracing Gems, 2019) and the near root from the product of the roots, so
 * neither cancels for small or distant spheres. Every lane is computed
 * without branches, which lets the compiler run four at a time; the
 * caller ignores the lanes Embree did not ask for. A tangent or degenerate
 * lane (q == 0) yields roots of 0, inf or NaN that fail both range tests.
 */
static inline void sphere_lanes(const rt_object *s, const float *ray,
                                unsigned N, float *restrict t)
{
    float cx = s->center.x, cy = s->center.y, cz = s->center.z;
    float r2 = s->radius * s->radius;

    for (unsigned i = 0; i < N; i++) {
        float dx = ray[R_DX * N + i], dy = ray[R_DY * N + i], dz = ray[R_DZ * N + i];
        float fx = ray[R_OX * N + i] - cx, fy = ray[R_OY * N + i] - cy;
        float fz = ray[R_OZ * N + i] - cz;
        float tn = ray[R_TNEAR * N + i], tf = ray[R_TFAR * N + i];
        float b = fx * dx + fy * dy + fz * dz;      /* = -t of the closest point */
        float lx = fx - b * dx, ly = fy - b * dy, lz = fz - b * dz;
        float disc = r2 - (lx * lx + ly * ly + lz * lz);
        float c = fx * fx + fy * fy + fz * fz - r2; /* > 0: the origin is outside */
        float q = -b - copysignf(sqrtf(disc > 0.0f ? disc : 0.0f), b);
        float t0 = c / q, t1 = q;
        float lo = t0 < t1 ? t0 : t1, hi = t0 < t1 ? t1 : t0;
        float r = (hi > tn && hi < tf) ? hi : -1.0f;
        r = (lo > tn && lo < tf) ? lo : r;
        t[i] = disc < 0.0f ? -1.0f : r;
    }
}

/* sphere_lanes with a fixed count for Embree's usual widths. */
static void sphere_packet(const rt_object *s, const float *ray, unsigned N,
                          float *t)
{
    switch (N) {
    case 16: sphere_lanes(s, ray, 16, t); break;
    case 8: sphere_lanes(s, ray, 8, t); break;
    case 4: sphere_lanes(s, ray, 4, t); break;
    default: sphere_lanes(s, ray, N, t); break;
    }
}

static void sphere_intersect(const struct RTCIntersectFunctionNArguments *a)
{
    const rt_object *s = a->geometryUserPtr;
    unsigned N = a->N;
    float *ray = (float *)a->rayhit;
    float *hit = ray + 12 * N;          /* RTCHitN follows the 12 ray fields */
    unsigned *hitu = (unsigned *)hit;
    float tv[MAXN];

    if (N > MAXN)
        return;                         /* Embree never sends wider packets */
    sphere_packet(s, ray, N, tv);
    for (unsigned i = 0; i < N; i++) {
        if (a->valid[i] != -1 || tv[i] < 0.0f)
            continue;
        float t = tv[i];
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
    float tv[MAXN];

    if (N > MAXN)
        return;
    sphere_packet(s, ray, N, tv);
    for (unsigned i = 0; i < N; i++)
        if (a->valid[i] == -1 && tv[i] >= 0.0f)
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
