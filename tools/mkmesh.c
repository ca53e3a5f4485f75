/*
 * mkmesh.c -- writes a large triangle-mesh scene for benchmarks and tests.
 *
 *   mkmesh [-n TRIANGLES] [-s SEED] -o DIR/NAME
 *
 * writes DIR/NAME.tmsh (the binary TSRMESH1 mesh of scenes/README.md) and
 * DIR/NAME.json (a scene that names it as "NAME.tmsh"). The mesh is a rock:
 * a latitude/longitude sphere whose radius is displaced by fractal gradient
 * noise, with smooth vertex normals taken from the displaced surface. The
 * scene puts it on a ground plane next to a mirror sphere, lit by two point
 * lights, so a render has camera, shadow and reflection rays.
 *
 * Output depends only on -n and -s: the noise uses its own PRNG, never
 * rand(), and render/meshfile.c writes the file little-endian whatever
 * the host.
 *
 * This file owns nothing the renderer uses; it shares render/limits.h and
 * the mesh writer, which refuses a mesh the renderer would refuse.
 */
#include <errno.h>
#include <math.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "render/limits.h"
#include "render/meshfile.h"

#define MKMESH_DEFAULT_TRIS   1000000ul
#define MKMESH_MIN_TRIS       32ul         /* an 4x8 grid: still a closed rock */
#define MKMESH_DEFAULT_SEED   0x7e55e4aul
#define MKMESH_RADIUS         1.0          /* rock radius before displacement */

/* --- PRNG and noise -------------------------------------------------- */

/* splitmix64: tiny, good enough to shuffle a permutation table. */
static uint64_t rng_next(uint64_t *state)
{
    uint64_t z = (*state += 0x9e3779b97f4a7c15ull);

    z = (z ^ (z >> 30)) * 0xbf58476d1ce4e5b9ull;
    z = (z ^ (z >> 27)) * 0x94d049bb133111ebull;
    return z ^ (z >> 31);
}

/* Gradient noise: a shuffled permutation of 256 and 12 edge gradients. */
typedef struct noise {
    uint8_t perm[512];
} noise;

static const double noise_grad[12][3] = {
    {1, 1, 0}, {-1, 1, 0}, {1, -1, 0}, {-1, -1, 0},
    {1, 0, 1}, {-1, 0, 1}, {1, 0, -1}, {-1, 0, -1},
    {0, 1, 1}, {0, -1, 1}, {0, 1, -1}, {0, -1, -1},
};

static void noise_init(noise *n, uint64_t seed)
{
    uint64_t st = seed;
    int i;

    for (i = 0; i < 256; i++)
        n->perm[i] = (uint8_t)i;
    for (i = 255; i > 0; i--) {     /* Fisher-Yates */
        int j = (int)(rng_next(&st) % (uint64_t)(i + 1));
        uint8_t t = n->perm[i];

        n->perm[i] = n->perm[j];
        n->perm[j] = t;
    }
    for (i = 0; i < 256; i++)
        n->perm[256 + i] = n->perm[i];
}

static double fade(double t)
{
    return t * t * t * (t * (t * 6 - 15) + 10);
}

static double lerp(double a, double b, double t)
{
    return a + (b - a) * t;
}

static double corner(const noise *n, int x, int y, int z,
                     double fx, double fy, double fz)
{
    const double *g = noise_grad[n->perm[x + n->perm[y + n->perm[z]]] % 12];

    return g[0] * fx + g[1] * fy + g[2] * fz;
}

/* Classic improved gradient noise in [-1, 1] (roughly), smooth (C2). */
static double noise_at(const noise *n, double x, double y, double z)
{
    double fx0 = floor(x), fy0 = floor(y), fz0 = floor(z);
    int x0 = (int)fx0 & 255, y0 = (int)fy0 & 255, z0 = (int)fz0 & 255;
    int x1 = (x0 + 1) & 255, y1 = (y0 + 1) & 255, z1 = (z0 + 1) & 255;
    double dx = x - fx0, dy = y - fy0, dz = z - fz0;
    double u = fade(dx), v = fade(dy), w = fade(dz);
    double a, b, c, d;

    a = lerp(corner(n, x0, y0, z0, dx, dy, dz),
             corner(n, x1, y0, z0, dx - 1, dy, dz), u);
    b = lerp(corner(n, x0, y1, z0, dx, dy - 1, dz),
             corner(n, x1, y1, z0, dx - 1, dy - 1, dz), u);
    c = lerp(corner(n, x0, y0, z1, dx, dy, dz - 1),
             corner(n, x1, y0, z1, dx - 1, dy, dz - 1), u);
    d = lerp(corner(n, x0, y1, z1, dx, dy - 1, dz - 1),
             corner(n, x1, y1, z1, dx - 1, dy - 1, dz - 1), u);
    return lerp(lerp(a, b, v), lerp(c, d, v), w);
}

/*
 * Radius of the rock along unit direction (x, y, z): broad lumps, then
 * ridged detail whose finest octave is about a few triangles wide at 1M
 * triangles, so larger meshes still show more detail than smaller ones.
 */
static double rock_radius(const noise *n, double x, double y, double z)
{
    double h = 0.0, amp = 0.16, f = 1.1;
    int o;

    for (o = 0; o < 3; o++) {       /* lumps */
        h += amp * noise_at(n, x * f + 31.7, y * f + 7.3, z * f + 3.1);
        amp *= 0.45;
        f *= 2.1;
    }
    for (o = 0; o < 5; o++) {       /* ridges: sharp creases, weathered */
        double r = 1.0 - fabs(noise_at(n, x * f, y * f + 11.9, z * f - 5.5));

        h += amp * (r * r - 0.45);
        amp *= 0.5;
        f *= 2.03;
    }
    return MKMESH_RADIUS * (1.0 + h);
}

/* --- mesh ------------------------------------------------------------ */

typedef struct mesh {
    uint32_t nu, nv;        /* columns around, rows pole to pole */
    uint32_t nverts, ntris;
    float *pos;             /* 3 * nverts */
    float *nrm;             /* 3 * nverts */
    uint32_t *idx;          /* 3 * ntris */
    double zmin;
} mesh;

/*
 * Picks the grid for about `want` triangles. A grid of nu columns and nv
 * rows has two pole fans and nv - 2 quad rows: 2 * nu * (nv - 1)
 * triangles, nu * (nv - 1) + 2 vertices. nu = 2 * nv keeps quads square
 * at the equator.
 */
static void mesh_grid(mesh *m, unsigned long want)
{
    double nv = (1.0 + sqrt(1.0 + (double)want)) / 2.0;

    m->nv = nv < 4.0 ? 4u : (uint32_t)(nv + 0.5);
    m->nu = 2u * m->nv;
    m->nverts = m->nu * (m->nv - 1) + 2;
    m->ntris = 2u * m->nu * (m->nv - 1);
}

static void mesh_free(mesh *m)
{
    free(m->pos);
    free(m->nrm);
    free(m->idx);
    memset(m, 0, sizeof(*m));
}

/* Vertex index of ring i (1 .. nv-1) and column j (wraps around). */
static uint32_t vid(const mesh *m, uint32_t i, uint32_t j)
{
    return 1u + (i - 1u) * m->nu + (j % m->nu);
}

static void put_tri(uint32_t **p, uint32_t a, uint32_t b, uint32_t c)
{
    (*p)[0] = a;
    (*p)[1] = b;
    (*p)[2] = c;
    *p += 3;
}

/*
 * Builds the displaced sphere: positions, counter-clockwise triangles seen
 * from outside, and area-weighted vertex normals of the displaced surface.
 * Vertex 0 is the north pole, the last one the south pole. Returns 0, or
 * -1 when memory runs out (m is then freed).
 */
static int mesh_build(mesh *m, uint64_t seed)
{
    noise nz;
    uint32_t i, j, t, last;
    uint32_t *ip;
    double zmin = 1e30;

    m->pos = malloc((size_t)m->nverts * 3 * sizeof(float));
    m->nrm = calloc((size_t)m->nverts * 3, sizeof(float));
    m->idx = malloc((size_t)m->ntris * 3 * sizeof(uint32_t));
    if (!m->pos || !m->nrm || !m->idx) {
        mesh_free(m);
        return -1;
    }
    noise_init(&nz, seed);

    last = m->nverts - 1;
    for (i = 0; i <= m->nv; i++) {
        double th = M_PI * i / m->nv;
        double st = sin(th), ct = cos(th);
        uint32_t ncol = (i == 0 || i == m->nv) ? 1 : m->nu;

        for (j = 0; j < ncol; j++) {
            double ph = 2.0 * M_PI * j / m->nu;
            double dx = st * cos(ph), dy = st * sin(ph), dz = ct;
            double r;
            uint32_t v = i == 0 ? 0 : i == m->nv ? last : vid(m, i, j);

            if (i == 0 || i == m->nv)
                dx = dy = 0.0;
            r = rock_radius(&nz, dx, dy, dz);
            m->pos[3 * v + 0] = (float)(r * dx);
            m->pos[3 * v + 1] = (float)(r * dy);
            m->pos[3 * v + 2] = (float)(r * dz);
            if (r * dz < zmin)
                zmin = r * dz;
        }
    }
    m->zmin = zmin;

    ip = m->idx;
    for (j = 0; j < m->nu; j++)                         /* north fan */
        put_tri(&ip, 0, vid(m, 1, j), vid(m, 1, j + 1));
    for (i = 1; i + 1 < m->nv; i++) {
        for (j = 0; j < m->nu; j++) {
            uint32_t a = vid(m, i, j), b = vid(m, i, j + 1);
            uint32_t c = vid(m, i + 1, j), d = vid(m, i + 1, j + 1);

            put_tri(&ip, a, c, d);
            put_tri(&ip, a, d, b);
        }
    }
    for (j = 0; j < m->nu; j++)                         /* south fan */
        put_tri(&ip, vid(m, m->nv - 1, j), last, vid(m, m->nv - 1, j + 1));

    /* The cross product's length is twice the area: summing unnormalised
     * face normals weights each face by its area. */
    for (t = 0; t < m->ntris; t++) {
        const uint32_t *tri = m->idx + 3 * t;
        const float *p0 = m->pos + 3 * tri[0];
        const float *p1 = m->pos + 3 * tri[1];
        const float *p2 = m->pos + 3 * tri[2];
        float e1[3], e2[3], fn[3];
        int k;

        for (k = 0; k < 3; k++) {
            e1[k] = p1[k] - p0[k];
            e2[k] = p2[k] - p0[k];
        }
        fn[0] = e1[1] * e2[2] - e1[2] * e2[1];
        fn[1] = e1[2] * e2[0] - e1[0] * e2[2];
        fn[2] = e1[0] * e2[1] - e1[1] * e2[0];
        for (k = 0; k < 3; k++) {
            m->nrm[3 * tri[0] + k] += fn[k];
            m->nrm[3 * tri[1] + k] += fn[k];
            m->nrm[3 * tri[2] + k] += fn[k];
        }
    }
    for (i = 0; i < m->nverts; i++) {
        float *n = m->nrm + 3 * i;
        const float *p = m->pos + 3 * i;
        double l = sqrt((double)n[0] * n[0] + (double)n[1] * n[1] +
                        (double)n[2] * n[2]);

        if (!(l > 1e-30)) {     /* degenerate neighbourhood: radial */
            n[0] = p[0];
            n[1] = p[1];
            n[2] = p[2];
            l = sqrt((double)n[0] * n[0] + (double)n[1] * n[1] +
                     (double)n[2] * n[2]);
        }
        n[0] = (float)(n[0] / l);
        n[1] = (float)(n[1] / l);
        n[2] = (float)(n[2] / l);
    }
    return 0;
}

/* --- output ---------------------------------------------------------- */

/*
 * Writes m as TSRMESH1 (render/meshfile.c) to `path`, through `path`.tmp
 * and a rename so that a failed run never leaves a truncated mesh behind.
 * Returns 0 or -1 with a message on stderr.
 */
static int write_tmsh(const char *path, const mesh *m)
{
    const meshfile_info info = {m->nverts, m->ntris, 1};  /* with normals */
    char tmp[4096];
    FILE *f;
    int bad;

    if (snprintf(tmp, sizeof(tmp), "%s.tmp", path) >= (int)sizeof(tmp)) {
        fprintf(stderr, "mkmesh: %s: path too long\n", path);
        return -1;
    }
    f = fopen(tmp, "wb");
    if (!f) {
        fprintf(stderr, "mkmesh: %s: %s\n", tmp, strerror(errno));
        return -1;
    }
    bad = meshfile_write(f, &info, m->pos, m->nrm, m->idx) != 0;
    if (fflush(f) != 0)
        bad = 1;
    if (bad) {
        fprintf(stderr, "mkmesh: %s: write failed: %s\n", tmp, strerror(errno));
        fclose(f);
        remove(tmp);
        return -1;
    }
    if (fclose(f) != 0) {
        fprintf(stderr, "mkmesh: %s: close failed: %s\n", tmp, strerror(errno));
        remove(tmp);
        return -1;
    }
    if (rename(tmp, path) != 0) {
        fprintf(stderr, "mkmesh: rename %s to %s: %s\n", tmp, path,
                strerror(errno));
        remove(tmp);
        return -1;
    }
    return 0;
}

/*
 * Writes the scene JSON naming the mesh file `meshname` (a bare name, found
 * next to the JSON). The rock is lifted so that it sinks a little into the
 * ground at z = 0. Returns 0 or -1 with a message on stderr.
 */
static int write_json(const char *path, const char *meshname, const mesh *m,
                      unsigned long want, uint64_t seed)
{
    char tmp[4096];
    FILE *f;
    double lift = -m->zmin - 0.04 * MKMESH_RADIUS;
    int bad = 0;

    if (snprintf(tmp, sizeof(tmp), "%s.tmp", path) >= (int)sizeof(tmp)) {
        fprintf(stderr, "mkmesh: %s: path too long\n", path);
        return -1;
    }
    f = fopen(tmp, "w");
    if (!f) {
        fprintf(stderr, "mkmesh: %s: %s\n", tmp, strerror(errno));
        return -1;
    }
    if (fprintf(f,
        "{\n"
        "  \"_comment\": \"Written by tools/mkmesh -n %lu -s %llu: a rock of "
        "%lu triangles (displaced sphere, smooth normals) on a ground plane "
        "beside a mirror sphere, two point lights. Benchmark scene for large "
        "meshes: camera, shadow and reflection rays.\",\n"
        "  \"tessera\": 1,\n"
        "  \"render\": {\"width\": 1920, \"height\": 1080, \"spp\": 1, "
        "\"depth\": 4,\n"
        "             \"ambient\": [0.03, 0.03, 0.035]},\n"
        "  \"camera\": {\"position\": [6.1, -4.7, 2.6], "
        "\"look_at\": [0.45, 0.3, 0.8], \"lens\": 40, "
        "\"sensor_width\": 36},\n"
        "  \"lights\": [\n"
        "    {\"position\": [5.0, -6.0, 7.5], \"color\": [1.0, 0.9, 0.78], "
        "\"energy\": 110},\n"
        "    {\"position\": [-7.0, -3.5, 6.0], \"color\": [0.55, 0.68, 1.0], "
        "\"energy\": 40}\n"
        "  ],\n"
        "  \"materials\": {\n"
        "    \"rock\": {\"diffuse_color\": [0.56, 0.43, 0.32], "
        "\"specular_color\": [0.18, 0.17, 0.15], \"specular_hardness\": 40},\n"
        "    \"ground\": {\"diffuse_color\": [0.42, 0.43, 0.45], "
        "\"specular_color\": [0, 0, 0]},\n"
        "    \"mirror\": {\"diffuse_color\": [0.02, 0.02, 0.02], "
        "\"specular_color\": [0.8, 0.8, 0.8], \"specular_hardness\": 600, "
        "\"mirror_reflectivity\": 0.9}\n"
        "  },\n"
        "  \"objects\": [\n"
        "    {\"type\": \"plane\", \"size\": [60, 60], "
        "\"material\": \"ground\"},\n"
        "    {\"type\": \"mesh\", \"file\": \"%s\", \"material\": \"rock\",\n"
        "     \"transform\": {\"translate\": [0, 0, %.6f]}},\n"
        "    {\"type\": \"sphere\", \"center\": [1.05, 1.75, 0.7], "
        "\"radius\": 0.7, \"material\": \"mirror\"}\n"
        "  ]\n"
        "}\n",
        want, (unsigned long long)seed, (unsigned long)m->ntris,
        meshname, lift) < 0)
        bad = 1;
    if (fflush(f) != 0 || ferror(f))
        bad = 1;
    if (fclose(f) != 0)
        bad = 1;
    if (bad) {
        fprintf(stderr, "mkmesh: %s: write failed: %s\n", tmp, strerror(errno));
        remove(tmp);
        return -1;
    }
    if (rename(tmp, path) != 0) {
        fprintf(stderr, "mkmesh: rename %s to %s: %s\n", tmp, path,
                strerror(errno));
        remove(tmp);
        return -1;
    }
    return 0;
}

/* --- command line ---------------------------------------------------- */

static void usage(FILE *f)
{
    fprintf(f,
        "usage: mkmesh [-n TRIANGLES] [-s SEED] -o DIR/NAME\n"
        "\n"
        "Writes DIR/NAME.tmsh, a binary TSRMESH1 mesh of about TRIANGLES\n"
        "triangles (a displaced sphere with smooth normals), and DIR/NAME.json,\n"
        "a scene that renders it (1920x1080, 1 spp, depth 4).\n"
        "\n"
        "  -n TRIANGLES  about how many triangles (default %lu, %lu .. %lu)\n"
        "  -s SEED       noise seed (default %lu); same seed, same mesh\n"
        "  -o DIR/NAME   output path without extension (required)\n"
        "  -h, --help    this text\n",
        MKMESH_DEFAULT_TRIS, MKMESH_MIN_TRIS,
        (unsigned long)RT_MAX_TRIANGLES - 2ul, MKMESH_DEFAULT_SEED);
}

/* Parses a decimal unsigned number into *v; returns 0 or -1. */
static int parse_ulong(const char *s, unsigned long long max,
                       unsigned long long *v)
{
    char *end;
    unsigned long long x;

    if (!s || *s < '0' || *s > '9')
        return -1;
    errno = 0;
    x = strtoull(s, &end, 10);
    if (errno != 0 || *end != '\0' || x > max)
        return -1;
    *v = x;
    return 0;
}

int main(int argc, char **argv)
{
    unsigned long long want = MKMESH_DEFAULT_TRIS, seed = MKMESH_DEFAULT_SEED;
    const char *outbase = NULL, *meshname;
    char jpath[4096], mpath[4096];
    mesh m;
    int i;

    for (i = 1; i < argc; i++) {
        const char *a = argv[i];
        const char *val = i + 1 < argc ? argv[i + 1] : NULL;

        if (!strcmp(a, "-h") || !strcmp(a, "--help")) {
            usage(stdout);
            return 0;
        } else if (!strcmp(a, "-n")) {
            /* Two more triangles come from the ground plane. */
            if (parse_ulong(val, RT_MAX_TRIANGLES - 2ull, &want) != 0 ||
                want < MKMESH_MIN_TRIS) {
                fprintf(stderr, "mkmesh: -n: expected a triangle count "
                        "%lu .. %lu, got %s\n", MKMESH_MIN_TRIS,
                        (unsigned long)RT_MAX_TRIANGLES - 2ul,
                        val ? val : "nothing");
                return 2;
            }
            i++;
        } else if (!strcmp(a, "-s")) {
            if (parse_ulong(val, UINT64_MAX, &seed) != 0) {
                fprintf(stderr, "mkmesh: -s: expected an unsigned integer, "
                        "got %s\n", val ? val : "nothing");
                return 2;
            }
            i++;
        } else if (!strcmp(a, "-o")) {
            if (!val || !*val) {
                fprintf(stderr, "mkmesh: -o: expected DIR/NAME\n");
                return 2;
            }
            outbase = val;
            i++;
        } else {
            fprintf(stderr, "mkmesh: unknown argument %s\n", a);
            usage(stderr);
            return 2;
        }
    }
    if (!outbase) {
        fprintf(stderr, "mkmesh: -o DIR/NAME is required (try --help)\n");
        return 2;
    }
    if (snprintf(jpath, sizeof(jpath), "%s.json", outbase) >=
            (int)sizeof(jpath) ||
        snprintf(mpath, sizeof(mpath), "%s.tmsh", outbase) >=
            (int)sizeof(mpath)) {
        fprintf(stderr, "mkmesh: %s: path too long\n", outbase);
        return 2;
    }
    meshname = strrchr(mpath, '/');
    meshname = meshname ? meshname + 1 : mpath;
    if (strlen(meshname) > RT_MAX_NAME || strchr(meshname, '"') ||
        strchr(meshname, '\\')) {
        fprintf(stderr, "mkmesh: %s: name must be at most %d characters "
                "without quotes or backslashes\n", meshname, RT_MAX_NAME);
        return 2;
    }

    memset(&m, 0, sizeof(m));
    mesh_grid(&m, (unsigned long)want);
    if (m.ntris > RT_MAX_TRIANGLES - 2u) {      /* rounding up near the cap */
        m.nv--;
        m.nu = 2u * m.nv;
        m.nverts = m.nu * (m.nv - 1) + 2;
        m.ntris = 2u * m.nu * (m.nv - 1);
    }
    if (mesh_build(&m, seed) != 0) {
        fprintf(stderr, "mkmesh: out of memory for %u triangles\n", m.ntris);
        return 1;
    }
    if (write_tmsh(mpath, &m) != 0 ||
        write_json(jpath, meshname, &m, (unsigned long)want, seed) != 0) {
        mesh_free(&m);
        return 1;
    }
    printf("mkmesh: wrote %s (%u vertices, %u triangles) and %s\n",
           mpath, m.nverts, m.ntris, jpath);
    mesh_free(&m);
    return 0;
}
