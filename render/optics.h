/*
 * optics.h -- the renderer's closed-form optics, as pure inline functions
 * (shared by trace.c and the unit tests, which check them against textbook
 * values).
 */
#ifndef RT_OPTICS_H
#define RT_OPTICS_H

#include "vec.h"

/* Mirror direction of unit d about unit n: d - 2(d.n)n. */
static inline vec3 optics_reflect(vec3 d, vec3 n)
{
    return v3_norm(v3_madd(d, n, -2.0f * v3_dot(d, n)));
}

/*
 * Snell refraction of unit d through a surface with unit normal n facing
 * the incoming ray (d.n <= 0), r = n1/n2. Stores the unit transmitted
 * direction in *t and returns 1, or returns 0 under total internal
 * reflection (cos_t^2 < 0).
 */
static inline int optics_refract(vec3 d, vec3 n, float r, vec3 *t)
{
    float cos_i = -v3_dot(n, d);
    float cos_t2 = 1.0f - r * r * (1.0f - cos_i * cos_i);
    if (cos_t2 < 0.0f)
        return 0;
    *t = v3_norm(v3_add(v3_scale(d, r), v3_scale(n, r * cos_i - sqrtf(cos_t2))));
    return 1;
}

/* Schlick's approximation of the Fresnel reflectance of a surface of index
 * ior (against vacuum), given |cos| of the incidence angle. */
static inline float optics_schlick(float ior, float cos_abs)
{
    float r0 = (1.0f - ior) / (1.0f + ior);
    r0 *= r0;
    float k = 1.0f - cos_abs;
    float k2 = k * k;
    return r0 + (1.0f - r0) * k2 * k2 * k;
}

#endif
