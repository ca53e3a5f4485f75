/*
 * shapes.c -- tessellation of the scene format's primitives, and moving
 * meshes into world space.
 *
 * Every shape is built in its local frame exactly as scenes/README.md
 * describes it, counter-clockwise seen from outside (the outward geometric
 * normal decides inside from outside when refracting). Curved surfaces get
 * analytic unit vertex normals; where a curved surface meets a flat cap the
 * cap has its own vertices (same positions, computed by the same
 * expression, so the seam is watertight) carrying the flat normal.
 * Full turns share the seam column instead of duplicating it.
 *
 * This file does not parse, does not know the scene-wide limits and does
 * not decide when a sphere may stay analytic: scene.c does.
 */
#include <assert.h>
#include <math.h>
#include <stdlib.h>
#include <string.h>

#include "limits.h"
#include "shapes.h"

#define PI 3.14159265358979323846

/* Sequential writer into a mesh allocated with the exact counts. */
struct out {
    float *pos, *nrm;
    uint32_t *idx;
    uint32_t nv, nt;
};

static uint32_t put_v(struct out *o, double x, double y, double z,
                      double nx, double ny, double nz)
{
    float *p = o->pos + 3 * (size_t)o->nv;

    p[0] = (float)x;
    p[1] = (float)y;
    p[2] = (float)z;
    if (o->nrm) {
        float *n = o->nrm + 3 * (size_t)o->nv;
        n[0] = (float)nx;
        n[1] = (float)ny;
        n[2] = (float)nz;
    }
    return o->nv++;
}

static void put_t(struct out *o, uint32_t a, uint32_t b, uint32_t c)
{
    uint32_t *t = o->idx + 3 * (size_t)o->nt++;

    t[0] = a;
    t[1] = b;
    t[2] = c;
}

static int is_full(const shapes_spec *s)
{
    return s->phimax >= 360.0f;
}

/* Steps around: `segments` for a full turn, proportionally fewer (at least
 * one) for a partial one. */
static uint32_t steps_phi(const shapes_spec *s)
{
    double n;

    if (is_full(s))
        return (uint32_t)s->segments;
    n = ceil((double)s->segments * s->phimax / 360.0 - 1e-9);
    return n < 1.0 ? 1u : (uint32_t)n;
}

/* Vertex columns: a full turn reuses column 0 as its last one. */
static uint32_t columns(const shapes_spec *s)
{
    return is_full(s) ? steps_phi(s) : steps_phi(s) + 1;
}

/* Polar angles of the sphere's cut: theta0 at zmax, theta1 at zmin. */
static void sphere_theta(const shapes_spec *s, double *t0, double *t1)
{
    double a = (double)s->zmax / s->radius, b = (double)s->zmin / s->radius;

    *t0 = a >= 1.0 ? 0.0 : acos(a < -1.0 ? -1.0 : a);
    *t1 = b <= -1.0 ? PI : acos(b > 1.0 ? 1.0 : b);
}

static uint32_t sphere_rows(const shapes_spec *s)
{
    double t0, t1, n;

    sphere_theta(s, &t0, &t1);
    n = ceil(0.5 * s->segments * (t1 - t0) / PI - 1e-9);
    return n < 1.0 ? 1u : (uint32_t)n;
}

void shapes_count(const shapes_spec *s, uint64_t *nverts, uint64_t *ntris)
{
    uint64_t nphi = steps_phi(s), ncol = columns(s), v = 0, t = 0;

    switch (s->kind) {
    case SHAPES_PLANE:
        v = 4, t = 2;
        break;
    case SHAPES_BOX:
        v = 8, t = 12;
        break;
    case SHAPES_DISC:
        if (s->inner_radius > 0.0f)
            v = 2 * ncol, t = 2 * nphi;
        else
            v = 1 + ncol, t = nphi;
        break;
    case SHAPES_CYLINDER:
        v = 2 * ncol, t = 2 * nphi;
        if (s->caps)
            v += 2 * (1 + ncol), t += 2 * nphi;
        break;
    case SHAPES_CONE:
        v = ncol + nphi, t = nphi;
        if (s->caps)
            v += 1 + ncol, t += nphi;
        break;
    case SHAPES_SPHERE: {
        uint64_t rows = sphere_rows(s);
        v = (rows + 1) * ncol;
        t = 2 * rows * nphi;
        if (s->zmax >= s->radius)
            t -= nphi;          /* one triangle per quad at a pole */
        if (s->zmin <= -s->radius)
            t -= nphi;
        break;
    }
    }
    *nverts = v;
    *ntris = t;
}

static int has_normals(const shapes_spec *s)
{
    return s->kind == SHAPES_CYLINDER || s->kind == SHAPES_CONE ||
           s->kind == SHAPES_SPHERE;
}

/* Angle of column j; the last column of a partial turn is exactly phimax. */
static void ring_dir(const shapes_spec *s, uint32_t j, double *c, double *sn)
{
    double phi = (double)s->phimax * (PI / 180.0) * j / steps_phi(s);

    *c = cos(phi);
    *sn = sin(phi);
}

/* Column after j, wrapping on a full turn. */
static uint32_t next_col(const shapes_spec *s, uint32_t j)
{
    return is_full(s) && j + 1 == steps_phi(s) ? 0 : j + 1;
}

/* A ring of columns at height z and radius r with normal (nx, ny, nz)
 * per column: radial (scaled by nr) plus nz. Returns the first index. */
static uint32_t ring(struct out *o, const shapes_spec *s, double r, double z,
                     double nr, double nz)
{
    uint32_t first = o->nv, j, ncol = columns(s);
    double c, sn;

    for (j = 0; j < ncol; j++) {
        ring_dir(s, j, &c, &sn);
        put_v(o, r * c, r * sn, z, nr * c, nr * sn, nz);
    }
    return first;
}

/* A flat fan at height z facing +Z (up) or -Z, closing radius r. */
static void cap(struct out *o, const shapes_spec *s, double r, double z,
                int up)
{
    double nz = up ? 1.0 : -1.0;
    uint32_t c = put_v(o, 0, 0, z, 0, 0, nz), j, nphi = steps_phi(s);
    uint32_t r0 = ring(o, s, r, z, 0.0, nz);

    for (j = 0; j < nphi; j++) {
        if (up)
            put_t(o, c, r0 + j, r0 + next_col(s, j));
        else
            put_t(o, c, r0 + next_col(s, j), r0 + j);
    }
}

/*
 * Quads between row i and row i+1 (rows of `columns` vertices from base)
 * where moving down a row and then along a column turns outward, i.e.
 * (down x along) points out. skip_top / skip_bottom drop the triangle that
 * collapses when the upper / lower row is a single point (a pole).
 */
static void strip(struct out *o, const shapes_spec *s, uint32_t top,
                  uint32_t bottom, int skip_top, int skip_bottom)
{
    uint32_t j, k, nphi = steps_phi(s);

    for (j = 0; j < nphi; j++) {
        k = next_col(s, j);
        if (!skip_bottom)
            put_t(o, top + j, bottom + j, bottom + k);
        if (!skip_top)
            put_t(o, top + j, bottom + k, top + k);
    }
}

static void build_box(struct out *o, const shapes_spec *s)
{
    /* corner i has x, y, z high when bit 0, 1, 2 is set */
    static const uint8_t tri[12][3] = {
        {0, 4, 6}, {0, 6, 2},   /* -X */
        {1, 3, 7}, {1, 7, 5},   /* +X */
        {0, 1, 5}, {0, 5, 4},   /* -Y */
        {2, 6, 7}, {2, 7, 3},   /* +Y */
        {0, 2, 3}, {0, 3, 1},   /* -Z */
        {4, 5, 7}, {4, 7, 6},   /* +Z */
    };
    double hx = 0.5 * s->size[0], hy = 0.5 * s->size[1], hz = 0.5 * s->size[2];
    int i;

    for (i = 0; i < 8; i++)
        put_v(o, i & 1 ? hx : -hx, i & 2 ? hy : -hy, i & 4 ? hz : -hz, 0, 0, 0);
    for (i = 0; i < 12; i++)
        put_t(o, tri[i][0], tri[i][1], tri[i][2]);
}

static void build_disc(struct out *o, const shapes_spec *s)
{
    uint32_t outer, inner;

    if (s->inner_radius <= 0.0f) {
        cap(o, s, s->radius, 0.0, 1);
        return;
    }
    /* rows: inner then outer; moving outward then along turns +Z */
    inner = ring(o, s, s->inner_radius, 0.0, 0.0, 1.0);
    outer = ring(o, s, s->radius, 0.0, 0.0, 1.0);
    strip(o, s, inner, outer, 0, 0);
}

static void build_cylinder(struct out *o, const shapes_spec *s)
{
    /* rows from zmax down to zmin: (down x along) is radial, outward */
    uint32_t top = ring(o, s, s->radius, s->zmax, 1.0, 0.0);
    uint32_t bottom = ring(o, s, s->radius, s->zmin, 1.0, 0.0);

    strip(o, s, top, bottom, 0, 0);
    if (s->caps) {
        cap(o, s, s->radius, s->zmax, 1);
        cap(o, s, s->radius, s->zmin, 0);
    }
}

static void build_cone(struct out *o, const shapes_spec *s)
{
    double r = s->radius, h = s->height, l = sqrt(r * r + h * h);
    double nr = h / l, nz = r / l, c, sn;
    uint32_t base = ring(o, s, r, 0.0, nr, nz), j, nphi = steps_phi(s);

    /* one apex vertex per step, carrying the normal of the step's middle */
    for (j = 0; j < nphi; j++) {
        double phi = (double)s->phimax * (PI / 180.0) * (j + 0.5) / nphi;
        c = cos(phi);
        sn = sin(phi);
        put_v(o, 0, 0, h, nr * c, nr * sn, nz);
    }
    for (j = 0; j < nphi; j++)
        put_t(o, base + j, base + next_col(s, j), base + columns(s) + j);
    if (s->caps)
        cap(o, s, r, 0.0, 0);
}

static void build_sphere(struct out *o, const shapes_spec *s)
{
    uint32_t rows = sphere_rows(s), i, prev = 0, cur;
    double t0, t1, r = s->radius;
    int top_pole = s->zmax >= s->radius, bottom_pole = s->zmin <= -s->radius;

    sphere_theta(s, &t0, &t1);
    for (i = 0; i <= rows; i++) {
        double th = i == rows ? t1 : t0 + (t1 - t0) * i / rows;
        double z = r * cos(th), rho = r * sin(th);

        if ((i == 0 && top_pole) || (i == rows && bottom_pole)) {
            z = i == 0 ? r : -r;    /* exact, so the pole is one point */
            rho = 0.0;
        }
        /* rows go down in theta: (down x along) is the outward radial */
        cur = ring(o, s, rho, z, rho / r, z / r);
        if (i > 0)
            strip(o, s, prev, cur, i == 1 && top_pole,
                  i == rows && bottom_pole);
        prev = cur;
    }
}

int shapes_mesh_alloc(rt_mesh *m, uint64_t nverts, uint64_t ntris,
                      int normals)
{
    memset(m, 0, sizeof *m);
    m->pos = malloc((3 * nverts + 1) * sizeof *m->pos);
    /* at least one element each: malloc(0) may return NULL */
    m->idx = malloc((ntris ? 3 * ntris : 1) * sizeof *m->idx);
    if (normals)
        m->normals = malloc((nverts ? 3 * nverts : 1) * sizeof *m->normals);
    if (!m->pos || !m->idx || (normals && !m->normals))
        goto fail;
    m->pos[3 * nverts] = 0.0f;
    m->nverts = (uint32_t)nverts;
    m->ntris = (uint32_t)ntris;
    return 0;
fail:
    shapes_mesh_free(m);
    return -1;
}

void shapes_mesh_free(rt_mesh *m)
{
    free(m->pos);
    free(m->normals);
    free(m->idx);
    memset(m, 0, sizeof *m);
}

int shapes_build(const shapes_spec *s, rt_mesh *m)
{
    uint64_t nv, nt;
    struct out o;

    shapes_count(s, &nv, &nt);
    if (shapes_mesh_alloc(m, nv, nt, has_normals(s)) < 0)
        return -1;
    o.pos = m->pos;
    o.nrm = m->normals;
    o.idx = m->idx;
    o.nv = o.nt = 0;
    switch (s->kind) {
    case SHAPES_PLANE: {
        double hx = 0.5 * s->size[0], hy = 0.5 * s->size[1];
        put_v(&o, -hx, -hy, 0, 0, 0, 0);
        put_v(&o, hx, -hy, 0, 0, 0, 0);
        put_v(&o, hx, hy, 0, 0, 0, 0);
        put_v(&o, -hx, hy, 0, 0, 0, 0);
        put_t(&o, 0, 1, 2);
        put_t(&o, 0, 2, 3);
        break;
    }
    case SHAPES_BOX:
        build_box(&o, s);
        break;
    case SHAPES_DISC:
        build_disc(&o, s);
        break;
    case SHAPES_CYLINDER:
        build_cylinder(&o, s);
        break;
    case SHAPES_CONE:
        build_cone(&o, s);
        break;
    case SHAPES_SPHERE:
        build_sphere(&o, s);
        break;
    }
    /* the counts above and the builders must agree exactly */
    assert(o.nv == nv && o.nt == nt);
    return 0;
}

int shapes_transform(rt_mesh *m, const shapes_xf *x)
{
    size_t i, n = m->nverts;

    for (i = 0; i < n; i++) {
        float *p = m->pos + 3 * i;
        double px = p[0], py = p[1], pz = p[2], w[3];
        int k;

        for (k = 0; k < 3; k++) {
            w[k] = x->m[k][0] * px + x->m[k][1] * py + x->m[k][2] * pz + x->t[k];
            if (!(fabs(w[k]) <= RT_MAX_COORD))      /* also catches NaN */
                return -1;
            p[k] = (float)w[k];
        }
    }
    if (m->normals) {
        for (i = 0; i < n; i++) {
            float *q = m->normals + 3 * i;
            double nx = q[0], ny = q[1], nz = q[2], w[3], l;
            int k;

            for (k = 0; k < 3; k++)
                w[k] = x->nm[k][0] * nx + x->nm[k][1] * ny + x->nm[k][2] * nz;
            l = sqrt(w[0] * w[0] + w[1] * w[1] + w[2] * w[2]);
            if (!(l > 0.0) || !isfinite(l))
                return -1;
            for (k = 0; k < 3; k++)
                q[k] = (float)(w[k] / l);
        }
    }
    if (x->det < 0.0) {
        for (i = 0; i < m->ntris; i++) {
            uint32_t *t = m->idx + 3 * i, tmp = t[1];
            t[1] = t[2];
            t[2] = tmp;
        }
    }
    return 0;
}
