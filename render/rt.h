/*
 * rt.h -- what the renderer's files share about a built scene (not public).
 *
 * build.c owns struct rt_scene and the Embree device; trace.c and camera.c
 * read it. Nothing here is visible to the daemon or the client.
 */
#ifndef RT_RT_H
#define RT_RT_H

#include <embree3/rtcore.h>

#include "scene.h"

/* Samples generated per batch in rt_render_tile (stack array size). */
#define RT_SPP_STACK 256

struct rt_scene {
    rt_desc d;              /* validated world-space description */
    RTCScene scn;           /* geometry i is object i (geomID == index) */
};

/* Camera ray for pixel (px, py) at sub-pixel offset (sx, sy) in [0,1)^2:
 * origin *o and unit direction *dir (camera.c). */
void camera_ray(const rt_camera *c, int width, int height,
                float px, float py, vec3 *o, vec3 *dir);

/* Per-pixel generator (camera.c): a PCG32 stream seeded from the pixel
 * coordinates and the scene seed, so samples never depend on scheduling. */
typedef struct rt_rng {
    uint64_t state, inc;
} rt_rng;

void rng_seed(rt_rng *r, uint32_t px, uint32_t py, uint32_t seed);
uint32_t rng_next(rt_rng *r);
float rng_float(rt_rng *r);     /* uniform in [0, 1) */

/* Sub-pixel sample positions for one pixel (camera.c): n stratified,
 * jittered points written to xy[2*n]. n == 1 gives the pixel centre. */
void camera_samples(rt_rng *r, int n, float *xy);

/* An analytic sphere as Embree user geometry (sphere.c); o must outlive
 * the geometry. NULL when Embree fails. */
RTCGeometry sphere_geometry(RTCDevice device, const rt_object *o);

#endif
