/*
 * trace.c -- the Whitted integrator: what a ray sees.
 *
 * Owns shading (the simpleRT model: point lights with shadow rays,
 * Lambert + Blinn-Phong, ambient where no light reaches, mirror reflection
 * with a fixed or Schlick reflectivity, Snell refraction with total internal
 * reflection) and the tile loop. Rays are traced and shaded in groups (see
 * "Rays travel together" below), so Embree sees packets, not single rays.
 * Intersection is Embree's (spheres: sphere.c); the camera and the sample
 * pattern are camera.c's. docs/RENDERING.md states the model and where it
 * differs from the seed.
 */
#include <assert.h>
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

/*
 * Rays travel together. Up to WIDE rays are shaded as one group and handed
 * to Embree as dense packets of PK, its widest packet. A group's members
 * are fixed by the image alone (the samples of one BLOCK x BLOCK pixel
 * block in pixel-major order, then the lanes of a parent group that spawn a
 * child), never by the tile or the thread, so every ray meets the same
 * companions and takes the same path through Embree on every run: images
 * stay bit-identical across tile sizes, orders and thread counts.
 */
#define PK 16
#define WIDE 64
#define BLOCK 8

typedef struct group {
    int n;                  /* rays 0..n-1 are live */
    vec3 o[WIDE], d[WIDE];
} group;

static void group_trace(const rt_scene *s, const group *g, int depth,
                        vec3 *out, rt_stats *st);

/*
 * Where the ray (o, d) meets the triangle (a, b, c) that Embree says it
 * hits: barycentrics u (of b) and v (of c), and the unit geometric normal
 * (b - a) x (c - a), Embree's own orientation. Embree reports these too,
 * but its kernels round differently on each ISA (FMA or not, 4, 8 or 16
 * lanes), and the last bit of u or v moves the shading point: worked out
 * here by one scalar routine (Moeller-Trumbore), a hit shades the same on
 * every CPU. A ray in the triangle's plane, where the determinant
 * vanishes, takes the centroid.
 */
static void tri_hit(const float *a, const float *b, const float *c, vec3 o,
                    vec3 d, float *u, float *v, vec3 *ng)
{
    vec3 va = v3(a[0], a[1], a[2]);
    vec3 e1 = v3_sub(v3(b[0], b[1], b[2]), va);
    vec3 e2 = v3_sub(v3(c[0], c[1], c[2]), va);
    vec3 s = v3_sub(o, va);
    vec3 p = v3_cross(d, e2), q = v3_cross(s, e1);
    float det = v3_dot(e1, p);
    float inv = 1.0f / det;
    float bu = v3_dot(s, p) * inv, bv = v3_dot(d, q) * inv;

    if (!(fabsf(det) > 0.0f) || !isfinite(bu) || !isfinite(bv))
        bu = bv = 1.0f / 3.0f;
    *u = bu;
    *v = bv;
    *ng = v3_norm(v3_cross(e1, e2));
}

/* Fills h from lane k of an Embree packet hit of the ray (o, d). */
static void hit_resolve(const rt_scene *s, const struct RTCRayHit16 *rh, int k,
                        vec3 o, vec3 d, hit *h)
{
    const rt_object *obj = &s->d.objects[rh->hit.geomID[k]];
    vec3 ng;

    h->m = &s->d.materials[obj->material];
    if (obj->kind == RT_OBJ_SPHERE) {
        /* Project onto the sphere: exact up to rounding whatever t was. */
        vec3 p = v3_madd(o, d, rh->ray.tfar[k]);
        ng = v3_norm(v3_sub(p, obj->center));
        h->p = v3_madd(obj->center, ng, obj->radius);
        h->n = ng;
    } else {
        const rt_mesh *m = &obj->mesh;
        const uint32_t *tri = m->idx + 3 * (size_t)rh->hit.primID[k];
        const float *a = m->pos + 3 * (size_t)tri[0];
        const float *b = m->pos + 3 * (size_t)tri[1];
        const float *c = m->pos + 3 * (size_t)tri[2];
        float u, v, w;
        tri_hit(a, b, c, o, d, &u, &v, &ng);
        w = 1.0f - u - v;
        /* barycentric point: its error scales with the vertices, not with
         * the distance the ray travelled */
        h->p = v3(w * a[0] + u * b[0] + v * c[0],
                  w * a[1] + u * b[1] + v * c[1],
                  w * a[2] + u * b[2] + v * c[2]);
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

/* Sets lane k of a packet ray. */
static void lane_set(struct RTCRay16 *r, int k, vec3 o, vec3 d, float tfar)
{
    r->org_x[k] = o.x;
    r->org_y[k] = o.y;
    r->org_z[k] = o.z;
    r->dir_x[k] = d.x;
    r->dir_y[k] = d.y;
    r->dir_z[k] = d.z;
    r->tnear[k] = 0.0f;
    r->tfar[k] = tfar;
    r->time[k] = 0.0f;
    r->mask[k] = 0xffffffffu;
    r->id[k] = 0;
    r->flags[k] = 0;
}

/*
 * Fills lanes m..PK-1 of a packet with rays that are off in every way
 * Embree may look at them, and valid[] with the mask of lanes 0..m-1.
 * Only AVX-512 has native 16-wide kernels; on every narrower ISA
 * rtcIntersect16 and rtcOccluded16 hand the packet to Embree's ray-stream
 * code, which ignores the valid mask and takes a lane as live when its
 * tnear <= tfar (then asserts that a live lane is finite, with tnear >= 0).
 * So an idle lane must be a whole, finite ray with tnear > tfar; stale or
 * uninitialised lanes made every ISA but AVX-512 abort.
 */
static void lanes_idle(struct RTCRay16 *r, int m, int *valid)
{
    for (int k = 0; k < PK; k++) {
        valid[k] = k < m ? -1 : 0;
        if (k >= m)
            lane_set(r, k, v3(0, 0, 0), v3(0, 0, 1), -INFINITY);
    }
}

/*
 * First hits of the rays of g: h[k], with hitmask[k] set where ray k hit
 * something. The rays of a group share a direction or a point more often
 * than not (a pixel block, the reflections off one surface, the rays
 * toward one light), so Embree traverses them as coherent packets.
 */
static int group_intersect(const rt_scene *s, const group *g, hit *h,
                           int *hitmask)
{
    struct RTCIntersectContext ctx;
    _Alignas(64) struct RTCRayHit16 rh;
    _Alignas(64) int valid[PK];
    int nhit = 0;

    rtcInitIntersectContext(&ctx);
    ctx.flags = RTC_INTERSECT_CONTEXT_FLAG_COHERENT;
    for (int c = 0; c < g->n; c += PK) {
        int m = g->n - c < PK ? g->n - c : PK;
        for (int k = 0; k < m; k++)
            lane_set(&rh.ray, k, g->o[c + k], g->d[c + k], INFINITY);
        lanes_idle(&rh.ray, m, valid);
        for (int k = 0; k < PK; k++) {
            rh.hit.geomID[k] = RTC_INVALID_GEOMETRY_ID;
            rh.hit.instID[0][k] = RTC_INVALID_GEOMETRY_ID;
        }
        rtcIntersect16(valid, s->scn, &ctx, &rh);
        for (int k = 0; k < m; k++) {
            hitmask[c + k] = rh.hit.geomID[k] != RTC_INVALID_GEOMETRY_ID;
            if (hitmask[c + k]) {
                hit_resolve(s, &rh, k, g->o[c + k], g->d[c + k], &h[c + k]);
                nhit++;
            }
        }
    }
    return nhit;
}

static int v3_is_zero(vec3 a)
{
    return a.x == 0.0f && a.y == 0.0f && a.z == 0.0f;
}

/* What a hit gets from one light of radiance li along ldir, if the shadow
 * ray finds the way clear. */
static vec3 light_term(const rt_material *m, const hit *h, vec3 d, vec3 li,
                       vec3 ldir, float ndotl)
{
    vec3 c = v3_scale(v3_mul(m->diffuse, li), ndotl);
    if (v3_is_zero(m->specular))
        return c;
    vec3 hv = v3_norm(v3_sub(ldir, d));
    float ndoth = v3_dot(h->n, hv);
    if (ndoth > 0.0f)
        c = v3_add(c, v3_scale(v3_mul(m->specular, li),
                               powf(ndoth, m->hardness)));
    return c;
}

/*
 * Direct light for the rays of g that hit (h[k]): diffuse and specular
 * from every light the point sees, ambient where none does. The shadow
 * rays toward one light go to Embree in dense packets. Adds to c[k].
 */
static void shade_direct(const rt_scene *s, const group *g, const hit *h,
                         const int *hitmask, vec3 *c, rt_stats *st)
{
    struct RTCIntersectContext ctx;
    _Alignas(64) struct RTCRay16 sr;
    _Alignas(64) int valid[PK];
    vec3 origin[WIDE], term[PK], lrad[PK], ldir[PK];
    float ndotl[PK];
    int lane[PK], have[PK];
    int lit[WIDE];

    rtcInitIntersectContext(&ctx);
    ctx.flags = RTC_INTERSECT_CONTEXT_FLAG_COHERENT;
    for (int k = 0; k < g->n; k++) {
        lit[k] = 0;
        if (hitmask[k])
            origin[k] = offset_point(h[k].p, h[k].ng);
    }
    for (uint32_t i = 0; i < s->d.nlights; i++) {
        const rt_light *l = &s->d.lights[i];
        int m = 0;

        for (int k = 0; k <= g->n; k++) {
            if (k < g->n && hitmask[k]) {
                vec3 lv = v3_sub(l->pos, h[k].p);
                float d2 = v3_len2(lv);
                float dist = sqrtf(d2);
                vec3 ld = v3_scale(lv, 1.0f / dist);
                float nl = v3_dot(h[k].n, ld);
                /* skip a light behind the shading or the true surface */
                if (d2 > 0.0f && nl > 0.0f && v3_dot(h[k].ng, ld) > 0.0f) {
                    const rt_material *mt = h[k].m;
                    vec3 li = v3_scale(l->color, l->energy / d2);
                    /* A black surface whose highlight rounds to nothing
                     * here (glass away from the highlight) gets nothing
                     * from this light, shadowed or not, and no ambient
                     * either way: its shadow ray would change no bit.
                     * Other surfaces work out the term only if lit. */
                    int known = v3_is_zero(mt->diffuse);
                    if (known)
                        term[m] = light_term(mt, &h[k], g->d[k], li, ld, nl);
                    if (!known || !v3_is_zero(term[m])) {
                        have[m] = known;
                        lrad[m] = li;
                        ldir[m] = ld;
                        ndotl[m] = nl;
                        lane[m] = k;
                        lane_set(&sr, m, origin[k], ld, dist);
                        m++;
                    }
                }
            }
            if (m == PK || (k == g->n && m > 0)) {
                lanes_idle(&sr, m, valid);
                st->shadow += (uint64_t)m;
                rtcOccluded16(valid, s->scn, &ctx, &sr);
                for (int j = 0; j < m; j++) {
                    if (sr.tfar[j] < 0.0f)  /* Embree marks occlusion with -inf */
                        continue;
                    int q = lane[j];
                    lit[q] = 1;
                    if (!have[j])
                        term[j] = light_term(h[q].m, &h[q], g->d[q], lrad[j],
                                             ldir[j], ndotl[j]);
                    c[q] = v3_add(c[q], term[j]);
                }
                m = 0;
            }
        }
    }
    for (int k = 0; k < g->n; k++)
        if (hitmask[k] && !lit[k])
            c[k] = v3_add(c[k], v3_mul(h[k].m->diffuse, s->d.ambient));
}

/*
 * What the rays of g see, into out[0..n-1]: the first hit of each, its
 * direct light, then (with depth left) the refracted and the reflected rays
 * of all of them as two child groups, added in that order.
 */
static void group_trace(const rt_scene *s, const group *g, int depth,
                        vec3 *out, rt_stats *st)
{
    int hitmask[WIDE];
    hit h[WIDE];

    int nhit = group_intersect(s, g, h, hitmask);
    for (int k = 0; k < g->n; k++)
        out[k] = hitmask[k] ? v3(0, 0, 0) : s->d.background;
    if (!nhit)
        return;
    shade_direct(s, g, h, hitmask, out, st);
    if (depth <= 0)
        return;

    /* the weights of each lane's two children, then the children */
    group child;
    float refr_w[WIDE], refl_w[WIDE];
    int refr_of[WIDE], refl_of[WIDE];
    vec3 refl_o[WIDE], refl_d[WIDE];
    vec3 res[WIDE];
    int nrefl = 0;

    child.n = 0;
    for (int k = 0; k < g->n; k++) {
        if (!hitmask[k])
            continue;
        const rt_material *m = h[k].m;
        vec3 d = g->d[k];
        float cos_i = -v3_dot(h[k].n, d);
        float kr = m->use_fresnel ? optics_schlick(m->ior, fabsf(cos_i)) : m->mirror;
        float rw = kr;

        if (m->transmission > 0.0f) {
            float share = (1.0f - kr) * m->transmission;
            float r = h[k].inside ? m->ior : 1.0f / m->ior;    /* n1 / n2 */
            vec3 dt;
            if (!optics_refract(d, h[k].n, r, &dt)) {
                rw += share;    /* total internal reflection: all of it */
            } else if (share > 0.0f) {
                int j = child.n++;
                child.o[j] = spawn_origin(&h[k], dt);
                child.d[j] = dt;
                refr_w[j] = share;
                refr_of[j] = k;
            }
        }
        if (rw > 0.0f) {
            vec3 dr = optics_reflect(d, h[k].n);
            int j = nrefl++;
            refl_o[j] = spawn_origin(&h[k], dr);
            refl_d[j] = dr;
            refl_w[j] = rw;
            refl_of[j] = k;
        }
    }
    if (child.n) {
        st->refraction += (uint64_t)child.n;
        group_trace(s, &child, depth - 1, res, st);
        for (int j = 0; j < child.n; j++)
            out[refr_of[j]] = v3_add(out[refr_of[j]], v3_scale(res[j], refr_w[j]));
    }
    if (nrefl) {
        child.n = nrefl;
        memcpy(child.o, refl_o, (size_t)nrefl * sizeof refl_o[0]);
        memcpy(child.d, refl_d, (size_t)nrefl * sizeof refl_d[0]);
        st->reflection += (uint64_t)nrefl;
        group_trace(s, &child, depth - 1, res, st);
        for (int j = 0; j < nrefl; j++)
            out[refl_of[j]] = v3_add(out[refl_of[j]], v3_scale(res[j], refl_w[j]));
    }
}

void rt_trace(const rt_scene *s, const float org[3], const float dir[3],
              int depth, float rgb[3], rt_stats *stats)
{
    rt_stats local = {0};
    group g;
    vec3 c;

    assert(s->scn);
    g.n = 1;
    g.o[0] = v3(org[0], org[1], org[2]);
    g.d[0] = v3(dir[0], dir[1], dir[2]);
    group_trace(s, &g, depth, &c, stats ? stats : &local);
    rgb[0] = c.x;
    rgb[1] = c.y;
    rgb[2] = c.z;
}

/*
 * Renders the whole BLOCK x BLOCK pixel block at (bx, by), clipped to the
 * frame, into sum[] (row-major within the block). The block, not the tile,
 * is the unit, so a tile that cuts a block still gets the same pixels.
 */
static void render_block(const rt_scene *s, int bx, int by, vec3 *sum,
                         rt_stats *st)
{
    const rt_desc *d = &s->d;
    int bw = d->width - bx < BLOCK ? d->width - bx : BLOCK;
    int bh = d->height - by < BLOCK ? d->height - by : BLOCK;
    int np = bw * bh, n = d->spp;
    rt_rng rng[BLOCK * BLOCK];
    group g;
    int pix[WIDE];
    vec3 res[WIDE];
    float xy[2 * RT_SPP_STACK];

    for (int p = 0; p < np; p++) {
        rng_seed(&rng[p], (uint32_t)(bx + p % bw), (uint32_t)(by + p / bw), d->seed);
        sum[p] = v3(0, 0, 0);
    }
    for (int base = 0; base < n; base += RT_SPP_STACK) {
        int k = n - base < RT_SPP_STACK ? n - base : RT_SPP_STACK;
        /* strata span the whole pixel sample set only when it fits one
         * batch; beyond that, each batch is stratified itself */
        /* samples in pixel-major order, WIDE to a group; each pixel's
         * samples are summed in their own order */
        g.n = 0;
        for (int p = 0; p < np; p++) {
            camera_samples(&rng[p], k, xy);
            for (int i = 0; i < k; i++) {
                int j = g.n++;
                camera_ray(&d->camera, d->width, d->height,
                           (float)(bx + p % bw) + xy[2 * i],
                           (float)(by + p / bw) + xy[2 * i + 1],
                           &g.o[j], &g.d[j]);
                pix[j] = p;
                if (g.n == WIDE || (p == np - 1 && i == k - 1)) {
                    st->camera += (uint64_t)g.n;
                    group_trace(s, &g, d->depth, res, st);
                    for (int q = 0; q < g.n; q++)
                        sum[pix[q]] = v3_add(sum[pix[q]], res[q]);
                    g.n = 0;
                }
            }
        }
    }
}

int rt_render_tile(const rt_scene *s, int x0, int y0, int w, int h,
                   float *rgba, rt_stats *stats, const atomic_int *cancel)
{
    int rc = 0;
    rt_stats st = {0};
    assert(s->scn);     /* a scene rt_scene_check made has no BVH to trace */
    float inv = 1.0f / (float)s->d.spp;
    vec3 sum[BLOCK * BLOCK];

    /* denormals only slow shading down; every tracing thread flushes them */
    _MM_SET_FLUSH_ZERO_MODE(_MM_FLUSH_ZERO_ON);
    _MM_SET_DENORMALS_ZERO_MODE(_MM_DENORMALS_ZERO_ON);

    for (int by = y0 - y0 % BLOCK; by < y0 + h && rc == 0; by += BLOCK) {
        for (int bx = x0 - x0 % BLOCK; bx < x0 + w; bx += BLOCK) {
            if (cancel && atomic_load_explicit(cancel, memory_order_relaxed)) {
                rc = -1;
                break;
            }
            int bw = s->d.width - bx < BLOCK ? s->d.width - bx : BLOCK;
            int bh = s->d.height - by < BLOCK ? s->d.height - by : BLOCK;

            render_block(s, bx, by, sum, &st);
            for (int y = by; y < by + bh; y++) {
                if (y < y0 || y >= y0 + h)
                    continue;
                for (int x = bx; x < bx + bw; x++) {
                    if (x < x0 || x >= x0 + w)
                        continue;
                    vec3 c = sum[(y - by) * bw + (x - bx)];
                    float *out = rgba + 4 * ((size_t)(y - y0) * (size_t)w +
                                             (size_t)(x - x0));
                    out[0] = c.x * inv;
                    out[1] = c.y * inv;
                    out[2] = c.z * inv;
                    out[3] = 1.0f;
                }
            }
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
