/*
 * trace.c -- the Whitted integrator: what a ray sees.
 *
 * Owns shading (the simpleRT model: point lights with shadow rays,
 * Lambert + Blinn-Phong, ambient where no light reaches, mirror reflection
 * with a fixed or Schlick reflectivity, Snell refraction with total internal
 * reflection) and the tile loop. Intersection is Embree's; the camera and the
 * sample pattern are camera.c's. docs/RENDERING.md states the model and
 * where it differs from the seed.
 */
#include <math.h>
#include <string.h>
#include <xmmintrin.h>
#include <pmmintrin.h>

#include "optics.h"
#include "rt.h"

/* What a hit looks like to the shader. */
typedef struct hit {
    vec3 p;         /* hit point, recomputed from the surface (not o + t*d) */
    vec3 ng;        /* unit geometric normal, facing the incoming ray */
    vec3 n;         /* unit shading normal, same side as ng */
    int inside;     /* the ray arrived from the back side */
    const rt_material *m;
} hit;

/*
 * Moves p off the surface along n by a few float ULPs of p's own magnitude
 * (with a small absolute step near the origin, where ULPs vanish). The
 * spawned ray then starts on the right side whatever the scene's scale:
 * a fixed epsilon is either too small for large coordinates (acne) or too
 * large for small ones (light leaks). After Wachter and Binder, "A Fast and
 * Robust Method for Avoiding Self-Intersection", Ray Tracing Gems (2019).
 */
static float offset1(float p, float n)
{
    const float near_origin = 1.0f / 32.0f;
    const float abs_step = 1.0f / 65536.0f;
    const float ulp_step = 256.0f;

    if (fabsf(p) < near_origin)
        return p + abs_step * n;
    int32_t bits;
    memcpy(&bits, &p, sizeof bits);
    int32_t delta = (int32_t)(ulp_step * n);
    bits += (p < 0.0f) ? -delta : delta;
    float r;
    memcpy(&r, &bits, sizeof r);
    return r;
}

static vec3 offset_point(vec3 p, vec3 n)
{
    return v3(offset1(p.x, n.x), offset1(p.y, n.y), offset1(p.z, n.z));
}

/* Where a secondary ray along dir starts: off the side of the true
 * surface it leaves through. (A shading normal can bend a mirror ray under
 * the geometric surface; it then continues on the inner side.) */
static vec3 spawn_origin(const hit *h, vec3 dir)
{
    return offset_point(h->p, v3_dot(dir, h->ng) >= 0.0f ? h->ng : v3_neg(h->ng));
}

static void ray_setup(struct RTCRay *r, vec3 o, vec3 d, float tfar)
{
    r->org_x = o.x;
    r->org_y = o.y;
    r->org_z = o.z;
    r->dir_x = d.x;
    r->dir_y = d.y;
    r->dir_z = d.z;
    r->tnear = 0.0f;
    r->tfar = tfar;
    r->time = 0.0f;
    r->mask = 0xffffffffu;
    r->id = 0;
    r->flags = 0;
}

/* Fills h from an Embree hit of the ray (o, d). */
static void hit_resolve(const rt_scene *s, const struct RTCRayHit *rh, vec3 o, vec3 d,
                        hit *h)
{
    const rt_object *obj = &s->d.objects[rh->hit.geomID];
    vec3 ng;

    h->m = &s->d.materials[obj->material];
    if (obj->kind == RT_OBJ_SPHERE) {
        /* Project onto the sphere: exact up to rounding whatever t was. */
        vec3 p = v3_madd(o, d, rh->ray.tfar);
        ng = v3_norm(v3_sub(p, obj->center));
        h->p = v3_madd(obj->center, ng, obj->radius);
        h->n = ng;
    } else {
        const rt_mesh *m = &obj->mesh;
        const uint32_t *tri = m->idx + 3 * (size_t)rh->hit.primID;
        float u = rh->hit.u, v = rh->hit.v, w = 1.0f - u - v;
        const float *a = m->pos + 3 * (size_t)tri[0];
        const float *b = m->pos + 3 * (size_t)tri[1];
        const float *c = m->pos + 3 * (size_t)tri[2];
        /* barycentric point: its error scales with the vertices, not with
         * the distance the ray travelled */
        h->p = v3(w * a[0] + u * b[0] + v * c[0],
                  w * a[1] + u * b[1] + v * c[1],
                  w * a[2] + u * b[2] + v * c[2]);
        ng = v3_norm(v3(rh->hit.Ng_x, rh->hit.Ng_y, rh->hit.Ng_z));
        if (m->normals) {
            const float *na = m->normals + 3 * (size_t)tri[0];
            const float *nb = m->normals + 3 * (size_t)tri[1];
            const float *nc = m->normals + 3 * (size_t)tri[2];
            h->n = v3_norm(v3(w * na[0] + u * nb[0] + v * nc[0],
                              w * na[1] + u * nb[1] + v * nc[1],
                              w * na[2] + u * nb[2] + v * nc[2]));
            if (v3_dot(h->n, ng) < 0.0f)    /* normals against the winding */
                h->n = v3_neg(h->n);
        } else {
            h->n = ng;
        }
    }
    h->inside = v3_dot(ng, d) > 0.0f;
    if (h->inside) {
        ng = v3_neg(ng);
        h->n = v3_neg(h->n);
    }
    h->ng = ng;
}

static vec3 trace(const rt_scene *s, vec3 o, vec3 d, int depth, rt_stats *st);

/* Direct light: diffuse and specular from every light the point sees,
 * ambient where none does. */
static vec3 shade_direct(const rt_scene *s, const hit *h, vec3 d, rt_stats *st)
{
    const rt_material *m = h->m;
    vec3 c = v3(0, 0, 0);
    vec3 origin = offset_point(h->p, h->ng);
    int lit = 0;
    struct RTCIntersectContext ctx;

    rtcInitIntersectContext(&ctx);
    for (uint32_t i = 0; i < s->d.nlights; i++) {
        const rt_light *l = &s->d.lights[i];
        vec3 lv = v3_sub(l->pos, h->p);
        float dist2 = v3_len2(lv);
        if (!(dist2 > 0.0f))
            continue;
        float dist = sqrtf(dist2);
        vec3 ldir = v3_scale(lv, 1.0f / dist);
        float ndotl = v3_dot(h->n, ldir);
        if (ndotl <= 0.0f)          /* the light is behind the surface */
            continue;
        if (v3_dot(h->ng, ldir) <= 0.0f)
            continue;               /* ... of the true surface */
        struct RTCRay sr;
        ray_setup(&sr, origin, ldir, dist);
        st->shadow++;
        rtcOccluded1(s->scn, &ctx, &sr);
        if (sr.tfar < 0.0f)         /* Embree marks occlusion with -inf */
            continue;
        lit = 1;
        vec3 li = v3_scale(l->color, l->energy / dist2);
        c = v3_add(c, v3_scale(v3_mul(m->diffuse, li), ndotl));
        vec3 hv = v3_norm(v3_sub(ldir, d));
        float ndoth = v3_dot(h->n, hv);
        if (ndoth > 0.0f && (m->specular.x > 0 || m->specular.y > 0 ||
                             m->specular.z > 0))
            c = v3_add(c, v3_scale(v3_mul(m->specular, li),
                                   powf(ndoth, m->hardness)));
    }
    if (!lit)
        c = v3_add(c, v3_mul(m->diffuse, s->d.ambient));
    return c;
}

static vec3 shade(const rt_scene *s, const hit *h, vec3 d, int depth,
                  rt_stats *st)
{
    const rt_material *m = h->m;
    vec3 c = shade_direct(s, h, d, st);
    if (depth <= 0)
        return c;

    float cos_i = -v3_dot(h->n, d);
    float kr = m->use_fresnel ? optics_schlick(m->ior, fabsf(cos_i)) : m->mirror;
    float refl_w = kr;

    if (m->transmission > 0.0f) {
        float share = (1.0f - kr) * m->transmission;
        float r = h->inside ? m->ior : 1.0f / m->ior;   /* n1 / n2 */
        vec3 dt;
        if (!optics_refract(d, h->n, r, &dt)) {
            refl_w += share;    /* total internal reflection: all of it */
        } else if (share > 0.0f) {
            st->refraction++;
            c = v3_add(c, v3_scale(trace(s, spawn_origin(h, dt), dt,
                                         depth - 1, st), share));
        }
    }
    if (refl_w > 0.0f) {
        vec3 dr = optics_reflect(d, h->n);
        st->reflection++;
        c = v3_add(c, v3_scale(trace(s, spawn_origin(h, dr), dr,
                                     depth - 1, st), refl_w));
    }
    return c;
}

static vec3 trace(const rt_scene *s, vec3 o, vec3 d, int depth, rt_stats *st)
{
    struct RTCIntersectContext ctx;
    struct RTCRayHit rh;
    hit h;

    rtcInitIntersectContext(&ctx);
    ray_setup(&rh.ray, o, d, INFINITY);
    rh.hit.geomID = RTC_INVALID_GEOMETRY_ID;
    rh.hit.instID[0] = RTC_INVALID_GEOMETRY_ID;
    rtcIntersect1(s->scn, &ctx, &rh);
    if (rh.hit.geomID == RTC_INVALID_GEOMETRY_ID)
        return s->d.background;
    hit_resolve(s, &rh, o, d, &h);
    return shade(s, &h, d, depth, st);
}

void rt_trace(const rt_scene *s, const float org[3], const float dir[3],
              int depth, float rgb[3], rt_stats *stats)
{
    rt_stats local = {0};
    vec3 c = trace(s, v3(org[0], org[1], org[2]), v3(dir[0], dir[1], dir[2]),
                   depth, stats ? stats : &local);
    rgb[0] = c.x;
    rgb[1] = c.y;
    rgb[2] = c.z;
}

int rt_render_tile(const rt_scene *s, int x0, int y0, int w, int h,
                   float *rgba, rt_stats *stats, const atomic_int *cancel)
{
    int rc = 0;
    rt_stats st = {0};
    int n = s->d.spp;
    float xy[2 * RT_SPP_STACK];
    float inv = 1.0f / (float)n;

    /* denormals only slow shading down; every tracing thread flushes them */
    _MM_SET_FLUSH_ZERO_MODE(_MM_FLUSH_ZERO_ON);
    _MM_SET_DENORMALS_ZERO_MODE(_MM_DENORMALS_ZERO_ON);

    for (int y = 0; y < h; y++) {
        if (cancel && atomic_load_explicit(cancel, memory_order_relaxed)) {
            rc = -1;
            break;
        }
        for (int x = 0; x < w; x++) {
            int px = x0 + x, py = y0 + y;
            rt_rng rng;
            vec3 sum = v3(0, 0, 0);

            rng_seed(&rng, (uint32_t)px, (uint32_t)py, s->d.seed);
            for (int base = 0; base < n; base += RT_SPP_STACK) {
                int k = n - base < RT_SPP_STACK ? n - base : RT_SPP_STACK;
                /* strata span the whole pixel sample set only when it fits
                 * one batch; beyond that, each batch is stratified itself */
                camera_samples(&rng, k, xy);
                for (int i = 0; i < k; i++) {
                    vec3 o, d;
                    camera_ray(&s->d.camera, s->d.width, s->d.height,
                               (float)px + xy[2 * i], (float)py + xy[2 * i + 1],
                               &o, &d);
                    st.camera++;
                    sum = v3_add(sum, trace(s, o, d, s->d.depth, &st));
                }
            }
            float *out = rgba + 4 * ((size_t)y * (size_t)w + (size_t)x);
            out[0] = sum.x * inv;
            out[1] = sum.y * inv;
            out[2] = sum.z * inv;
            out[3] = 1.0f;
        }
    }
    if (stats) {
        stats->camera += st.camera;
        stats->shadow += st.shadow;
        stats->reflection += st.reflection;
        stats->refraction += st.refraction;
    }
    return rc;
}
