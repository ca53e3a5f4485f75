/*
 * scene.c -- the scene parser: JSON text in, a validated world-space
 * rt_desc out (the format is scenes/README.md).
 *
 * It owns reading the format strictly (unknown keys, wrong types and
 * out-of-range values are errors), every limit check of limits.h that a
 * scene can hit, and error messages of the form
 * "NAME:LINE:COL: json.path[3].key: expected ..., got ...".
 * Jansson keeps no positions of parsed values, so jsonloc.c re-scans the
 * (already valid) text along the JSON path of the offending value to find
 * its line and column. Only the first error is reported.
 *
 * It does not tessellate or transform geometry (shapes.c), decode binary
 * mesh files (meshfile.c), read files (the caller's resolve callback
 * does), or build anything for Embree (build.c).
 */
#include <assert.h>
#include <float.h>
#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include <jansson.h>

#include "jsonloc.h"
#include "limits.h"
#include "meshfile.h"
#include "scene.h"
#include "shapes.h"

#define PI 3.14159265358979323846

/* Deepest JSON path the format has: objects[i].transform.matrix[k]. */
#define PATH_DEPTH 8

typedef struct pctx {
    const char *text;
    size_t len;
    const char *name;
    rt_resolve_fn resolve;
    void *resolve_ctx;
    rt_desc *d;
    rt_error *err;
    int failed;
    jsonloc_step path[PATH_DEPTH];
    int depth;
    json_t *matmap;         /* material name -> index in d->materials */
    uint32_t matcap;
    long default_mat;       /* shared default material, or -1 */
    uint64_t nverts;        /* vertices over all meshes so far */
} pctx;

/* Bounds of a number; an open end excludes its value. */
struct range {
    double lo, hi;
    unsigned char lo_open, hi_open;
};

static const struct range R_COORD = {-RT_MAX_COORD, RT_MAX_COORD, 0, 0};
static const struct range R_POS = {0, RT_MAX_COORD, 1, 0};
static const struct range R_COLOR = {0, RT_MAX_COORD, 0, 0};
static const struct range R_UNIT = {0, 1, 0, 0};
static const struct range R_PHI = {0, 360, 1, 0};
static const struct range R_FOV = {RT_MIN_FOV, RT_MAX_FOV, 0, 0};
static const struct range R_ENERGY = {0, RT_MAX_ENERGY, 0, 0};
static const struct range R_HARD = {0, RT_MAX_HARDNESS, 0, 0};
static const struct range R_IOR = {RT_MIN_IOR, RT_MAX_IOR, 0, 0};

/* ---- errors and paths ----------------------------------------------- */

static void push_key(pctx *p, const char *key)
{
    assert(p->depth < PATH_DEPTH);
    p->path[p->depth].key = key;
    p->path[p->depth].index = 0;
    p->depth++;
}

static void push_index(pctx *p, size_t i)
{
    assert(p->depth < PATH_DEPTH);
    p->path[p->depth].key = NULL;
    p->path[p->depth].index = i;
    p->depth++;
}

static void pop(pctx *p)
{
    assert(p->depth > 0);
    p->depth--;
}

/* Appends s to b (size n, holding *used) with control characters shown
 * as '?': names and keys come from the peer. */
static void put_clean(char *b, size_t n, size_t *used, const char *s)
{
    for (; *s && *used + 1 < n; s++)
        b[(*used)++] = (unsigned char)*s < 0x20 || *s == 0x7F ? '?' : *s;
    b[*used] = '\0';
}

static void format_path(const pctx *p, char *b, size_t n)
{
    size_t used = 0;
    char tmp[32];
    int i;

    b[0] = '\0';
    for (i = 0; i < p->depth; i++) {
        if (p->path[i].key) {
            if (i > 0)
                put_clean(b, n, &used, ".");
            put_clean(b, n, &used, p->path[i].key);
        } else {
            snprintf(tmp, sizeof tmp, "[%zu]", p->path[i].index);
            put_clean(b, n, &used, tmp);
        }
    }
}

/*
 * Records the first error: "NAME:LINE:COL: PATH: message", located at the
 * current path's value (at_key: its key). Always returns -1.
 */
static int fail(pctx *p, int at_key, const char *fmt, ...)
    __attribute__((format(printf, 3, 4)));

static int fail(pctx *p, int at_key, const char *fmt, ...)
{
    char path[160], name[128];
    size_t used = 0, n, cap = sizeof p->err->msg;
    va_list ap;
    int line, col, k;

    if (p->failed)
        return -1;
    p->failed = 1;
    put_clean(name, sizeof name, &used, p->name);
    jsonloc_linecol(p->text, jsonloc_find(p->text, p->len, p->path, p->depth,
                                          at_key), &line, &col);
    format_path(p, path, sizeof path);
    k = snprintf(p->err->msg, cap, "%s:%d:%d: %s%s", name, line, col, path,
                 path[0] ? ": " : "");
    n = k < 0 ? 0 : (size_t)k < cap ? (size_t)k : cap - 1;
    va_start(ap, fmt);
    vsnprintf(p->err->msg + n, cap - n, fmt, ap);
    va_end(ap);
    return -1;
}

/* Describes a JSON value for "got ...". */
static void describe(const json_t *v, char *b, size_t n)
{
    char str[41];
    size_t used = 0;

    switch (json_typeof(v)) {
    case JSON_OBJECT:
        snprintf(b, n, "an object");
        break;
    case JSON_ARRAY:
        snprintf(b, n, "an array of %zu", json_array_size(v));
        break;
    case JSON_STRING:
        put_clean(str, sizeof str, &used, json_string_value(v));
        snprintf(b, n, "\"%s%s\"", str,
                 strlen(json_string_value(v)) >= sizeof str ? "..." : "");
        break;
    case JSON_INTEGER:
        snprintf(b, n, "%" JSON_INTEGER_FORMAT, json_integer_value(v));
        break;
    case JSON_REAL:
        /* keep 4.0 apart from 4: integer keys reject the former */
        snprintf(b, n, "%g", json_real_value(v));
        if (!strpbrk(b, ".en")) {
            used = strlen(b);
            put_clean(b, n, &used, ".0");
        }
        break;
    case JSON_TRUE:
        snprintf(b, n, "true");
        break;
    case JSON_FALSE:
        snprintf(b, n, "false");
        break;
    case JSON_NULL:
        snprintf(b, n, "null");
        break;
    }
}

/* "expected WHAT, got <v>" at the current path. */
static int bad(pctx *p, const json_t *v, const char *what)
{
    char got[64];

    describe(v, got, sizeof got);
    return fail(p, 0, "expected %s, got %s", what, got);
}

static int oom(pctx *p)
{
    return fail(p, 0, "out of memory");
}

/* ---- typed values --------------------------------------------------- */

static void range_text(const struct range *r, char *b, size_t n)
{
    if (!r->lo_open && !r->hi_open)
        snprintf(b, n, "a number %g..%g", r->lo, r->hi);
    else
        snprintf(b, n, "a number %s %g and %s %g", r->lo_open ? ">" : ">=",
                 r->lo, r->hi_open ? "<" : "<=", r->hi);
}

static int in_range(const struct range *r, double x)
{
    if (r->lo_open ? !(x > r->lo) : !(x >= r->lo))
        return 0;
    if (r->hi_open ? !(x < r->hi) : !(x <= r->hi))
        return 0;
    /* a positive number must stay positive as a float */
    return !(r->lo_open && r->lo == 0.0 && x < FLT_MIN);
}

/* The value at the current path as a number within r. */
static int get_num(pctx *p, const json_t *v, const struct range *r, double *out)
{
    char what[96];

    if (!json_is_number(v) || !in_range(r, json_number_value(v))) {
        range_text(r, what, sizeof what);
        return bad(p, v, what);
    }
    *out = json_number_value(v);
    return 0;
}

static int get_int(pctx *p, const json_t *v, long long lo, long long hi,
                   long long *out)
{
    char what[96];

    if (!json_is_integer(v) || json_integer_value(v) < lo ||
        json_integer_value(v) > hi) {
        snprintf(what, sizeof what, "an integer %lld..%lld", lo, hi);
        return bad(p, v, what);
    }
    *out = json_integer_value(v);
    return 0;
}

/* The value at the current path as an array of exactly n numbers in r. */
static int get_nums(pctx *p, const json_t *v, size_t n, const struct range *r,
                    double *out)
{
    char what[48];
    size_t i;

    if (!json_is_array(v) || json_array_size(v) != n) {
        snprintf(what, sizeof what, "an array of %zu numbers", n);
        return bad(p, v, what);
    }
    for (i = 0; i < n; i++) {
        push_index(p, i);
        if (get_num(p, json_array_get(v, i), r, &out[i]) < 0)
            return -1;
        pop(p);
    }
    return 0;
}

/*
 * The opt_* helpers read an optional key of object o: absent leaves *out
 * (the default) alone; present must have the right type and range.
 */
static int opt_num(pctx *p, json_t *o, const char *key, const struct range *r,
                   double *out)
{
    json_t *v = json_object_get(o, key);

    if (!v)
        return 0;
    push_key(p, key);
    if (get_num(p, v, r, out) < 0)
        return -1;
    pop(p);
    return 0;
}

static int opt_int(pctx *p, json_t *o, const char *key, long long lo,
                   long long hi, long long *out)
{
    json_t *v = json_object_get(o, key);

    if (!v)
        return 0;
    push_key(p, key);
    if (get_int(p, v, lo, hi, out) < 0)
        return -1;
    pop(p);
    return 0;
}

static int opt_nums(pctx *p, json_t *o, const char *key, size_t n,
                    const struct range *r, double *out)
{
    json_t *v = json_object_get(o, key);

    if (!v)
        return 0;
    push_key(p, key);
    if (get_nums(p, v, n, r, out) < 0)
        return -1;
    pop(p);
    return 0;
}

static int opt_bool(pctx *p, json_t *o, const char *key, int *out)
{
    json_t *v = json_object_get(o, key);

    if (!v)
        return 0;
    push_key(p, key);
    if (!json_is_boolean(v))
        return bad(p, v, "true or false");
    pop(p);
    *out = json_is_true(v);
    return 0;
}

static int opt_color(pctx *p, json_t *o, const char *key, vec3 *out)
{
    double c[3] = {out->x, out->y, out->z};

    if (opt_nums(p, o, key, 3, &R_COLOR, c) < 0)
        return -1;
    *out = v3((float)c[0], (float)c[1], (float)c[2]);
    return 0;
}

/* "expected WHAT, got nothing" for a required key missing from o. */
static int missing(pctx *p, const char *key, const char *what)
{
    push_key(p, key);
    return fail(p, 0, "expected %s, got nothing (the key is required)", what);
}

/* Rejects any key of o not in the NULL-terminated list (keys starting with
 * '_' are comments). */
static int check_keys(pctx *p, json_t *o, const char *const *keys)
{
    const char *k;
    json_t *v;
    char list[256];
    size_t i, used = 0;

    json_object_foreach(o, k, v) {
        if (k[0] == '_')
            continue;
        for (i = 0; keys[i] && strcmp(keys[i], k) != 0; i++)
            ;
        if (keys[i])
            continue;
        list[0] = '\0';
        for (i = 0; keys[i]; i++) {
            put_clean(list, sizeof list, &used, i ? ", " : "");
            put_clean(list, sizeof list, &used, keys[i]);
        }
        push_key(p, k);
        return fail(p, 1, "expected one of %s, got an unknown key", list);
    }
    return 0;
}

/* The value at the current path must be an object with only these keys. */
static int get_object(pctx *p, json_t *v, const char *const *keys)
{
    if (!json_is_object(v))
        return bad(p, v, "an object");
    return check_keys(p, v, keys);
}

/* ---- transforms ----------------------------------------------------- */

static void mat_mul(double (*a)[3], double (*b)[3], double (*r)[3])
{
    double t[3][3];
    int i, j;

    for (i = 0; i < 3; i++)
        for (j = 0; j < 3; j++)
            t[i][j] = a[i][0] * b[0][j] + a[i][1] * b[1][j] + a[i][2] * b[2][j];
    memcpy(r, t, sizeof t);
}

/* Blender's Euler XYZ: R = Rz(z) Ry(y) Rx(x). */
static void euler_xyz(const double *a, double (*r)[3])
{
    double cx = cos(a[0]), sx = sin(a[0]), cy = cos(a[1]), sy = sin(a[1]);
    double cz = cos(a[2]), sz = sin(a[2]);
    double rx[3][3] = {{1, 0, 0}, {0, cx, -sx}, {0, sx, cx}};
    double ry[3][3] = {{cy, 0, sy}, {0, 1, 0}, {-sy, 0, cy}};
    double rz[3][3] = {{cz, -sz, 0}, {sz, cz, 0}, {0, 0, 1}};

    mat_mul(rz, ry, r);
    mat_mul(r, rx, r);
}

static void col(const double (*m)[3], int j, double *c)
{
    c[0] = m[0][j];
    c[1] = m[1][j];
    c[2] = m[2][j];
}

static void cross(const double *a, const double *b, double *r)
{
    r[0] = a[1] * b[2] - a[2] * b[1];
    r[1] = a[2] * b[0] - a[0] * b[2];
    r[2] = a[0] * b[1] - a[1] * b[0];
}

static double dot(const double *a, const double *b)
{
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
}

/*
 * Completes x from x->m: determinant and inverse transpose (its columns are
 * the cross products of m's columns over det). Fails on a singular m,
 * judged scale-free: the volume spanned by the columns against the
 * product of their lengths.
 */
static int xf_finish(pctx *p, shapes_xf *x)
{
    double c[3][3], cof[3][3];
    int i, k;

    for (i = 0; i < 3; i++)
        col(x->m, i, c[i]);
    cross(c[1], c[2], cof[0]);
    cross(c[2], c[0], cof[1]);
    cross(c[0], c[1], cof[2]);
    x->det = dot(c[0], cof[0]);
    if (!(fabs(x->det) > 1e-6 * sqrt(dot(c[0], c[0]) * dot(c[1], c[1]) *
                                     dot(c[2], c[2]))))
        return fail(p, 0, "expected an invertible transform, got a singular "
                    "one (determinant %g)", x->det);
    for (i = 0; i < 3; i++)
        for (k = 0; k < 3; k++)
            x->nm[k][i] = cof[i][k] / x->det;
    return 0;
}

/* Whether x is a uniform scale times a rotation (or mirror): then a full
 * sphere stays a sphere. */
static int xf_similar(const shapes_xf *x)
{
    double c[3][3], s2;
    int i;

    for (i = 0; i < 3; i++)
        col(x->m, i, c[i]);
    s2 = (dot(c[0], c[0]) + dot(c[1], c[1]) + dot(c[2], c[2])) / 3.0;
    for (i = 0; i < 3; i++) {
        if (fabs(dot(c[i], c[i]) - s2) > 1e-5 * s2 ||
            fabs(dot(c[i], c[(i + 1) % 3])) > 1e-5 * s2)
            return 0;
    }
    return 1;
}

static const char *const xf_keys[] = {"matrix", "translate", "rotate",
                                      "scale", NULL};

/* Reads the optional "transform" of object o into *x (identity if absent). */
static int parse_transform(pctx *p, json_t *o, shapes_xf *x)
{
    json_t *v = json_object_get(o, "transform"), *mv, *sv;
    double a[16], t[3] = {0, 0, 0}, r[3] = {0, 0, 0}, s[3] = {1, 1, 1};
    double rm[3][3];
    int i, j;

    memset(x, 0, sizeof *x);
    x->m[0][0] = x->m[1][1] = x->m[2][2] = 1.0;
    x->nm[0][0] = x->nm[1][1] = x->nm[2][2] = 1.0;
    x->det = 1.0;
    if (!v)
        return 0;
    push_key(p, "transform");
    if (get_object(p, v, xf_keys) < 0)
        return -1;
    if ((mv = json_object_get(v, "matrix")) != NULL) {
        if (json_object_get(v, "translate") || json_object_get(v, "rotate") ||
            json_object_get(v, "scale")) {
            push_key(p, "matrix");
            return fail(p, 1, "expected either matrix or translate/rotate/"
                        "scale, got both");
        }
        push_key(p, "matrix");
        if (get_nums(p, mv, 16, &R_COORD, a) < 0)
            return -1;
        for (i = 12; i < 16; i++) {
            if (a[i] != (i == 15 ? 1.0 : 0.0)) {
                push_index(p, (size_t)i);
                return fail(p, 0, "expected %d (the last row must be "
                            "0 0 0 1), got %g", i == 15, a[i]);
            }
        }
        pop(p);
        for (i = 0; i < 3; i++) {
            for (j = 0; j < 3; j++)
                x->m[i][j] = a[4 * i + j];
            x->t[i] = a[4 * i + 3];
        }
    } else {
        if (opt_nums(p, v, "translate", 3, &R_COORD, t) < 0 ||
            opt_nums(p, v, "rotate", 3, &R_COORD, r) < 0)
            return -1;
        if ((sv = json_object_get(v, "scale")) != NULL) {
            push_key(p, "scale");
            if (json_is_number(sv)) {
                if (get_num(p, sv, &R_COORD, &s[0]) < 0)
                    return -1;
                s[1] = s[2] = s[0];
            } else if (json_is_array(sv)) {
                if (get_nums(p, sv, 3, &R_COORD, s) < 0)
                    return -1;
            } else {
                return bad(p, sv, "a number or an array of 3 numbers");
            }
            pop(p);
        }
        euler_xyz(r, rm);
        for (i = 0; i < 3; i++) {
            for (j = 0; j < 3; j++)
                x->m[i][j] = rm[i][j] * s[j];   /* M = R S */
            x->t[i] = t[i];
        }
    }
    if (xf_finish(p, x) < 0)
        return -1;
    pop(p);
    return 0;
}

/* ---- render, camera, lights, materials ------------------------------ */

static const char *const render_keys[] = {"width", "height", "spp", "depth",
                                          "ambient", "background", "seed",
                                          NULL};

static int parse_render(pctx *p, json_t *v)
{
    rt_desc *d = p->d;
    long long w = 480, h = 270, spp = 1, depth = 4, seed = 0;

    d->ambient = d->background = v3(0, 0, 0);
    if (v) {
        push_key(p, "render");
        if (get_object(p, v, render_keys) < 0 ||
            opt_int(p, v, "width", 1, RT_MAX_RESOLUTION, &w) < 0 ||
            opt_int(p, v, "height", 1, RT_MAX_RESOLUTION, &h) < 0 ||
            opt_int(p, v, "spp", 1, RT_MAX_SPP, &spp) < 0 ||
            opt_int(p, v, "depth", 0, RT_MAX_DEPTH, &depth) < 0 ||
            opt_int(p, v, "seed", 0, UINT32_MAX, &seed) < 0 ||
            opt_color(p, v, "ambient", &d->ambient) < 0 ||
            opt_color(p, v, "background", &d->background) < 0)
            return -1;
        pop(p);
    }
    d->width = (int)w;
    d->height = (int)h;
    d->spp = (int)spp;
    d->depth = (int)depth;
    d->seed = (uint32_t)seed;
    return 0;
}

static const char *const camera_keys[] = {"position", "rotation", "look_at",
                                          "up", "lens", "sensor_width", "fov",
                                          NULL};

/* Camera axes from a view direction and an up hint (look_at). */
static int look_at(pctx *p, const double *pos, const double *at,
                   const double *up, double (*r)[3])
{
    double f[3], rt[3], u[3], lf, lr;
    int i;

    for (i = 0; i < 3; i++)
        f[i] = at[i] - pos[i];
    lf = sqrt(dot(f, f));
    if (!(lf > 0.0)) {
        push_key(p, "look_at");
        return fail(p, 0, "expected a point other than the camera position, "
                    "got the same point");
    }
    cross(f, up, rt);
    lr = sqrt(dot(rt, rt));
    if (!(lr > 1e-6 * lf * sqrt(dot(up, up)))) {
        push_key(p, "up");
        return fail(p, 0, "expected a direction not parallel to the view "
                    "direction, got [%g, %g, %g]", up[0], up[1], up[2]);
    }
    for (i = 0; i < 3; i++) {
        f[i] /= lf;
        rt[i] /= lr;
    }
    cross(rt, f, u);
    for (i = 0; i < 3; i++) {
        r[i][0] = rt[i];
        r[i][1] = u[i];
        r[i][2] = -f[i];
    }
    return 0;
}

static int parse_camera(pctx *p, json_t *v)
{
    rt_camera *c = &p->d->camera;
    double pos[3], rot[3] = {0, 0, 0}, at[3], up[3] = {0, 0, 1}, r[3][3];
    double lens = 50, sensor = 36, fov = 0, t;
    int i, j;

    if (!v)
        return missing(p, "camera", "an object");
    push_key(p, "camera");
    if (get_object(p, v, camera_keys) < 0)
        return -1;
    if (!json_object_get(v, "position"))
        return missing(p, "position", "an array of 3 numbers");
    if (opt_nums(p, v, "position", 3, &R_COORD, pos) < 0 ||
        opt_nums(p, v, "rotation", 3, &R_COORD, rot) < 0 ||
        opt_nums(p, v, "look_at", 3, &R_COORD, at) < 0 ||
        opt_nums(p, v, "up", 3, &R_COORD, up) < 0 ||
        opt_num(p, v, "lens", &R_POS, &lens) < 0 ||
        opt_num(p, v, "sensor_width", &R_POS, &sensor) < 0 ||
        opt_num(p, v, "fov", &R_FOV, &fov) < 0)
        return -1;
    if (json_object_get(v, "rotation") && json_object_get(v, "look_at")) {
        push_key(p, "look_at");
        return fail(p, 1, "expected either rotation or look_at, got both");
    }
    if (!json_object_get(v, "rotation") && !json_object_get(v, "look_at"))
        return fail(p, 0, "expected rotation or look_at, got neither");
    if (json_object_get(v, "up") && !json_object_get(v, "look_at")) {
        push_key(p, "up");
        return fail(p, 1, "expected up only together with look_at, got it "
                    "with rotation");
    }
    if (json_object_get(v, "fov") && (json_object_get(v, "lens") ||
                                      json_object_get(v, "sensor_width"))) {
        push_key(p, "fov");
        return fail(p, 1, "expected either fov or lens/sensor_width, got both");
    }
    if (json_object_get(v, "look_at")) {
        if (look_at(p, pos, at, up, r) < 0)
            return -1;
    } else {
        euler_xyz(rot, r);
    }
    if (json_object_get(v, "fov")) {
        t = tan(0.5 * fov * PI / 180.0);
    } else {
        t = 0.5 * sensor / lens;
        fov = 2.0 * atan(t) * 180.0 / PI;
        if (!(fov >= RT_MIN_FOV && fov <= RT_MAX_FOV)) {
            push_key(p, json_object_get(v, "lens") ? "lens" : "sensor_width");
            return fail(p, 0, "expected lens and sensor_width giving a field "
                        "of view %g..%g degrees, got %g", RT_MIN_FOV,
                        RT_MAX_FOV, fov);
        }
    }
    c->pos = v3((float)pos[0], (float)pos[1], (float)pos[2]);
    for (i = 0; i < 3; i++)
        for (j = 0; j < 3; j++)
            c->rot[i][j] = (float)r[i][j];
    c->tan_half_fov_x = (float)t;
    pop(p);
    return 0;
}

static const char *const light_keys[] = {"type", "position", "color",
                                         "energy", NULL};

static int parse_lights(pctx *p, json_t *v)
{
    rt_desc *d = p->d;
    size_t i, n;

    if (!v)
        return 0;
    push_key(p, "lights");
    if (!json_is_array(v))
        return bad(p, v, "an array");
    n = json_array_size(v);
    if (n > RT_MAX_LIGHTS)
        return fail(p, 0, "expected at most %d lights, got %zu",
                    RT_MAX_LIGHTS, n);
    if (n && !(d->lights = calloc(n, sizeof *d->lights)))
        return oom(p);
    for (i = 0; i < n; i++) {
        json_t *l = json_array_get(v, i), *type;
        rt_light *out = &d->lights[i];
        double pos[3], energy = 10;

        push_index(p, i);
        if (get_object(p, l, light_keys) < 0)
            return -1;
        if ((type = json_object_get(l, "type")) != NULL &&
            (!json_is_string(type) ||
             strcmp(json_string_value(type), "point") != 0)) {
            push_key(p, "type");
            return bad(p, type, "\"point\"");
        }
        if (!json_object_get(l, "position"))
            return missing(p, "position", "an array of 3 numbers");
        out->color = v3(1, 1, 1);
        if (opt_nums(p, l, "position", 3, &R_COORD, pos) < 0 ||
            opt_color(p, l, "color", &out->color) < 0 ||
            opt_num(p, l, "energy", &R_ENERGY, &energy) < 0)
            return -1;
        out->pos = v3((float)pos[0], (float)pos[1], (float)pos[2]);
        out->energy = (float)energy;
        d->nlights++;
        pop(p);
    }
    pop(p);
    return 0;
}

static const char *const material_keys[] = {
    "diffuse_color", "specular_color", "specular_hardness",
    "mirror_reflectivity", "use_fresnel", "ior", "transmission", NULL};

/* Appends m to d->materials; stores its index. */
static int add_material(pctx *p, const rt_material *m, uint32_t *index)
{
    rt_desc *d = p->d;

    if (d->nmaterials >= RT_MAX_MATERIALS)
        return fail(p, 0, "expected at most %d materials in the scene "
                    "(named and inline), got more", RT_MAX_MATERIALS);
    if (d->nmaterials == p->matcap) {
        uint32_t cap = p->matcap ? 2 * p->matcap : 16;
        rt_material *nm = realloc(d->materials, cap * sizeof *nm);
        if (!nm)
            return oom(p);
        d->materials = nm;
        p->matcap = cap;
    }
    d->materials[d->nmaterials] = *m;
    *index = d->nmaterials++;
    return 0;
}

static void material_default(rt_material *m)
{
    m->diffuse = v3(0.78f, 0.78f, 0.78f);
    m->specular = v3(0.2f, 0.2f, 0.2f);
    m->hardness = 1000;
    m->mirror = 0;
    m->use_fresnel = 0;
    m->ior = 1.45f;
    m->transmission = 0;
}

/* The material object at the current path, appended; stores its index. */
static int parse_material(pctx *p, json_t *v, uint32_t *index)
{
    rt_material m;
    double hard = 1000, mirror = 0, ior = 1.45, trans = 0;

    material_default(&m);
    if (get_object(p, v, material_keys) < 0 ||
        opt_color(p, v, "diffuse_color", &m.diffuse) < 0 ||
        opt_color(p, v, "specular_color", &m.specular) < 0 ||
        opt_num(p, v, "specular_hardness", &R_HARD, &hard) < 0 ||
        opt_num(p, v, "mirror_reflectivity", &R_UNIT, &mirror) < 0 ||
        opt_bool(p, v, "use_fresnel", &m.use_fresnel) < 0 ||
        opt_num(p, v, "ior", &R_IOR, &ior) < 0 ||
        opt_num(p, v, "transmission", &R_UNIT, &trans) < 0)
        return -1;
    m.hardness = (float)hard;
    m.mirror = (float)mirror;
    m.ior = (float)ior;
    m.transmission = (float)trans;
    return add_material(p, &m, index);
}

static int parse_materials(pctx *p, json_t *v)
{
    const char *k;
    json_t *m;
    uint32_t idx;

    if (!(p->matmap = json_object()))
        return oom(p);
    if (!v)
        return 0;
    push_key(p, "materials");
    if (!json_is_object(v))
        return bad(p, v, "an object of named materials");
    if (json_object_size(v) > RT_MAX_MATERIALS)
        return fail(p, 0, "expected at most %d materials, got %zu",
                    RT_MAX_MATERIALS, json_object_size(v));
    json_object_foreach(v, k, m) {
        if (k[0] == '_')
            continue;
        push_key(p, k);
        if (parse_material(p, m, &idx) < 0)
            return -1;
        if (json_object_set_new(p->matmap, k, json_integer(idx)) < 0)
            return oom(p);
        pop(p);
    }
    pop(p);
    return 0;
}

/* The "material" of object o: a name, an inline object, or the default. */
static int object_material(pctx *p, json_t *o, uint32_t *index)
{
    json_t *v = json_object_get(o, "material"), *hit;
    rt_material m;

    if (!v) {
        if (p->default_mat < 0) {
            material_default(&m);
            if (add_material(p, &m, index) < 0)
                return -1;
            p->default_mat = *index;
        }
        *index = (uint32_t)p->default_mat;
        return 0;
    }
    push_key(p, "material");
    if (json_is_string(v)) {
        if (!(hit = json_object_get(p->matmap, json_string_value(v))))
            return bad(p, v, "the name of an entry of materials");
        *index = (uint32_t)json_integer_value(hit);
    } else if (json_is_object(v)) {
        if (parse_material(p, v, index) < 0)
            return -1;
    } else {
        return bad(p, v, "a material name or a material object");
    }
    pop(p);
    return 0;
}

/* ---- geometry ------------------------------------------------------- */

/* Counts a mesh of nv vertices and nt triangles against the scene-wide
 * limits, before it is allocated. */
static int reserve(pctx *p, uint64_t nv, uint64_t nt)
{
    if (p->nverts + nv > RT_MAX_VERTICES)
        return fail(p, 0, "expected at most %u vertices in the scene, got "
                    "%llu with this object", RT_MAX_VERTICES,
                    (unsigned long long)(p->nverts + nv));
    if (p->d->ntriangles + nt > RT_MAX_TRIANGLES)
        return fail(p, 0, "expected at most %u triangles in the scene, got "
                    "%llu with this object", RT_MAX_TRIANGLES,
                    (unsigned long long)(p->d->ntriangles + nt));
    p->nverts += nv;
    p->d->ntriangles += nt;
    return 0;
}

/* Moves the object's local mesh into world space. */
static int place(pctx *p, rt_object *obj, const shapes_xf *x)
{
    obj->kind = RT_OBJ_MESH;
    if (shapes_transform(&obj->mesh, x) < 0)
        return fail(p, 0, "expected world-space coordinates within +-%g, "
                    "got one outside after the transform", RT_MAX_COORD);
    return 0;
}

static int tessellate(pctx *p, const shapes_spec *s, const shapes_xf *x,
                      rt_object *obj)
{
    uint64_t nv, nt;

    shapes_count(s, &nv, &nt);
    if (reserve(p, nv, nt) < 0)
        return -1;
    obj->kind = RT_OBJ_MESH;
    if (shapes_build(s, &obj->mesh) < 0)
        return oom(p);
    return place(p, obj, x);
}

static void spec_init(shapes_spec *s, enum shapes_kind kind)
{
    memset(s, 0, sizeof *s);
    s->kind = kind;
    s->radius = 1;
    s->phimax = 360;
    s->segments = 64;
}

/* The keys segments, phimax and (named) caps shared by curved shapes. */
static int curved(pctx *p, json_t *o, const char *caps, shapes_spec *s)
{
    long long seg = 64;
    double phimax = 360;

    if (opt_int(p, o, "segments", 3, RT_MAX_SEGMENTS, &seg) < 0 ||
        opt_num(p, o, "phimax", &R_PHI, &phimax) < 0 ||
        (caps && opt_bool(p, o, caps, &s->caps) < 0))
        return -1;
    s->segments = (int)seg;
    s->phimax = (float)phimax;
    return 0;
}

static int obj_sphere(pctx *p, json_t *o, shapes_xf *x, rt_object *obj)
{
    double c[3] = {0, 0, 0}, r = 1, zmin, zmax, w[3], rad;
    struct range rz;
    shapes_spec s;
    int i;

    spec_init(&s, SHAPES_SPHERE);
    if (opt_nums(p, o, "center", 3, &R_COORD, c) < 0 ||
        opt_num(p, o, "radius", &R_POS, &r) < 0 || curved(p, o, NULL, &s) < 0)
        return -1;
    rz.lo = -r, rz.hi = r, rz.lo_open = rz.hi_open = 0;
    zmin = -r, zmax = r;
    if (opt_num(p, o, "zmin", &rz, &zmin) < 0 ||
        opt_num(p, o, "zmax", &rz, &zmax) < 0)
        return -1;
    if (!(zmax > zmin)) {
        push_key(p, json_object_get(o, "zmax") ? "zmax" : "zmin");
        return fail(p, 0, "expected zmin < zmax, got zmin %g and zmax %g",
                    zmin, zmax);
    }
    /* the centre moves into the translation: M (p + c) + t */
    for (i = 0; i < 3; i++)
        x->t[i] += x->m[i][0] * c[0] + x->m[i][1] * c[1] + x->m[i][2] * c[2];
    if (zmin <= -r && zmax >= r && s.phimax >= 360.0f && xf_similar(x)) {
        for (i = 0; i < 3; i++)
            w[i] = x->t[i];
        rad = r * cbrt(fabs(x->det));
        if (!(fabs(w[0]) <= RT_MAX_COORD && fabs(w[1]) <= RT_MAX_COORD &&
              fabs(w[2]) <= RT_MAX_COORD && rad <= RT_MAX_COORD &&
              (float)rad > 0.0f))
            return fail(p, 0, "expected a world-space sphere within +-%g, "
                        "got centre [%g, %g, %g] radius %g", RT_MAX_COORD,
                        w[0], w[1], w[2], rad);
        obj->kind = RT_OBJ_SPHERE;
        obj->center = v3((float)w[0], (float)w[1], (float)w[2]);
        obj->radius = (float)rad;
        return 0;
    }
    s.radius = (float)r;
    s.zmin = (float)zmin;
    s.zmax = (float)zmax;
    if (zmin <= -r)
        s.zmin = -s.radius;     /* exactly a pole */
    if (zmax >= r)
        s.zmax = s.radius;
    return tessellate(p, &s, x, obj);
}

static int obj_plane(pctx *p, json_t *o, shapes_xf *x, rt_object *obj)
{
    double size[2] = {2, 2};
    shapes_spec s;

    spec_init(&s, SHAPES_PLANE);
    if (opt_nums(p, o, "size", 2, &R_POS, size) < 0)
        return -1;
    s.size[0] = (float)size[0];
    s.size[1] = (float)size[1];
    return tessellate(p, &s, x, obj);
}

static int obj_box(pctx *p, json_t *o, shapes_xf *x, rt_object *obj)
{
    double size[3] = {2, 2, 2};
    shapes_spec s;
    int i;

    spec_init(&s, SHAPES_BOX);
    if (opt_nums(p, o, "size", 3, &R_POS, size) < 0)
        return -1;
    for (i = 0; i < 3; i++)
        s.size[i] = (float)size[i];
    return tessellate(p, &s, x, obj);
}

static int obj_disc(pctx *p, json_t *o, shapes_xf *x, rt_object *obj)
{
    double r = 1, ri = 0;
    struct range rin;
    shapes_spec s;

    spec_init(&s, SHAPES_DISC);
    if (opt_num(p, o, "radius", &R_POS, &r) < 0 || curved(p, o, NULL, &s) < 0)
        return -1;
    rin.lo = 0, rin.hi = r, rin.lo_open = 0, rin.hi_open = 1;
    if (opt_num(p, o, "inner_radius", &rin, &ri) < 0)
        return -1;
    s.radius = (float)r;
    s.inner_radius = (float)ri;
    return tessellate(p, &s, x, obj);
}

static int obj_cylinder(pctx *p, json_t *o, shapes_xf *x, rt_object *obj)
{
    double r = 1, zmin = -1, zmax = 1;
    shapes_spec s;

    spec_init(&s, SHAPES_CYLINDER);
    if (opt_num(p, o, "radius", &R_POS, &r) < 0 ||
        opt_num(p, o, "zmin", &R_COORD, &zmin) < 0 ||
        opt_num(p, o, "zmax", &R_COORD, &zmax) < 0 ||
        curved(p, o, "caps", &s) < 0)
        return -1;
    if (!((float)zmax > (float)zmin)) {
        push_key(p, json_object_get(o, "zmax") ? "zmax" : "zmin");
        return fail(p, 0, "expected zmin < zmax, got zmin %g and zmax %g",
                    zmin, zmax);
    }
    s.radius = (float)r;
    s.zmin = (float)zmin;
    s.zmax = (float)zmax;
    return tessellate(p, &s, x, obj);
}

static int obj_cone(pctx *p, json_t *o, shapes_xf *x, rt_object *obj)
{
    double r = 1, h = 2;
    shapes_spec s;

    spec_init(&s, SHAPES_CONE);
    if (opt_num(p, o, "radius", &R_POS, &r) < 0 ||
        opt_num(p, o, "height", &R_POS, &h) < 0 ||
        curved(p, o, "cap", &s) < 0)
        return -1;
    s.radius = (float)r;
    s.height = (float)h;
    return tessellate(p, &s, x, obj);
}

/*
 * Decodes a TSRMESH1 file (b, size bytes; meshfile.c) into obj's mesh in
 * the local frame. The header is checked, and the scene-wide totals, before
 * anything of the size it announces is allocated.
 */
static int load_tmsh(pctx *p, const char *fname, const unsigned char *b,
                     size_t size, rt_object *obj)
{
    char why[MESHFILE_ERR_MAX];
    meshfile_info info;
    rt_mesh *m = &obj->mesh;

    if (meshfile_check(b, size, &info, why, sizeof why) < 0)
        return fail(p, 0, "%s: %s", fname, why);
    if (reserve(p, info.nverts, info.ntris) < 0)
        return -1;
    obj->kind = RT_OBJ_MESH;
    if (shapes_mesh_alloc(m, info.nverts, info.ntris, info.normals) < 0)
        return oom(p);
    if (meshfile_decode(b, &info, m->pos, m->normals, m->idx, why,
                        sizeof why) < 0)
        return fail(p, 0, "%s: %s", fname, why);
    return 0;
}

/* A mesh file name: relative, no "..", no control characters. */
static int name_ok(const char *s)
{
    size_t n = strlen(s), i;

    if (n == 0 || n > RT_MAX_NAME || s[0] == '/')
        return 0;
    for (i = 0; i < n; i++)
        if ((unsigned char)s[i] < 0x20 || s[i] == 0x7F || s[i] == '\\')
            return 0;
    for (i = 0; i + 1 < n; i++)
        if (s[i] == '.' && s[i + 1] == '.' && (i == 0 || s[i - 1] == '/') &&
            (i + 2 == n || s[i + 2] == '/'))
            return 0;
    return 1;
}

static int mesh_file(pctx *p, json_t *v, rt_object *obj)
{
    const void *data = NULL;
    size_t size = 0;
    rt_error cerr;
    const char *fname;

    push_key(p, "file");
    if (!json_is_string(v) || !name_ok(json_string_value(v)))
        return bad(p, v, "a relative file name of 1..255 characters "
                   "without \"..\"");
    fname = json_string_value(v);
    cerr.msg[0] = '\0';
    if (!p->resolve)
        return fail(p, 0, "cannot load \"%s\": no mesh files can be "
                    "resolved here", fname);
    if (p->resolve(p->resolve_ctx, fname, &data, &size, &cerr) < 0 ||
        (!data && size))
        return fail(p, 0, "cannot load \"%s\": %s", fname,
                    cerr.msg[0] ? cerr.msg : "no reason given");
    if (load_tmsh(p, fname, data ? data : "", size, obj) < 0)
        return -1;
    pop(p);
    return 0;
}

/* An inline flat array under key: length a multiple of 3, stores n/3. */
static int triples(pctx *p, json_t *o, const char *key, json_t **v,
                   size_t *count)
{
    *v = json_object_get(o, key);
    if (!*v)
        return missing(p, key, "a flat array of triples");
    push_key(p, key);
    if (!json_is_array(*v) || json_array_size(*v) % 3 != 0)
        return bad(p, *v, "a flat array of triples (length a multiple of 3)");
    *count = json_array_size(*v) / 3;
    pop(p);
    return 0;
}

static int mesh_inline(pctx *p, json_t *o, rt_object *obj)
{
    json_t *vv, *tv, *nv = json_object_get(o, "normals");
    size_t nverts, ntris, i;
    rt_mesh *m = &obj->mesh;
    double x;
    long long k = 0;

    if (triples(p, o, "vertices", &vv, &nverts) < 0 ||
        triples(p, o, "triangles", &tv, &ntris) < 0)
        return -1;
    if (nverts > RT_MAX_VERTICES || ntris > RT_MAX_TRIANGLES)
        return fail(p, 0, "expected at most %u vertices and %u triangles, "
                    "got %zu and %zu", RT_MAX_VERTICES, RT_MAX_TRIANGLES,
                    nverts, ntris);
    if (nv) {
        push_key(p, "normals");
        if (!json_is_array(nv) || json_array_size(nv) != 3 * nverts) {
            char what[80];
            snprintf(what, sizeof what, "an array of %zu numbers (one normal "
                     "per vertex)", 3 * nverts);
            return bad(p, nv, what);
        }
        pop(p);
    }
    if (reserve(p, nverts, ntris) < 0)
        return -1;
    obj->kind = RT_OBJ_MESH;
    if (shapes_mesh_alloc(m, nverts, ntris, nv != NULL) < 0)
        return oom(p);
    push_key(p, "vertices");
    for (i = 0; i < 3 * nverts; i++) {
        push_index(p, i);
        if (get_num(p, json_array_get(vv, i), &R_COORD, &x) < 0)
            return -1;
        m->pos[i] = (float)x;
        pop(p);
    }
    pop(p);
    push_key(p, "triangles");
    for (i = 0; i < 3 * ntris; i++) {
        push_index(p, i);
        if (get_int(p, json_array_get(tv, i), 0, (long long)nverts - 1, &k) < 0)
            return -1;
        m->idx[i] = (uint32_t)k;
        pop(p);
    }
    pop(p);
    if (nv) {
        push_key(p, "normals");
        for (i = 0; i < 3 * nverts; i++) {
            push_index(p, i);
            if (get_num(p, json_array_get(nv, i), &R_COORD, &x) < 0)
                return -1;
            m->normals[i] = (float)x;
            pop(p);
            if (i % 3 == 2 && !(m->normals[i - 2] * m->normals[i - 2] +
                                m->normals[i - 1] * m->normals[i - 1] +
                                m->normals[i] * m->normals[i] > 0.0f)) {
                push_index(p, i - 2);
                return fail(p, 0, "expected a nonzero normal, got [0, 0, 0]");
            }
        }
        pop(p);
    }
    return 0;
}

static int obj_mesh(pctx *p, json_t *o, shapes_xf *x, rt_object *obj)
{
    json_t *file = json_object_get(o, "file");

    if (file && (json_object_get(o, "vertices") ||
                 json_object_get(o, "triangles") ||
                 json_object_get(o, "normals"))) {
        push_key(p, "file");
        return fail(p, 1, "expected either file or vertices/triangles, got "
                    "both");
    }
    if (file ? mesh_file(p, file, obj) < 0 : mesh_inline(p, o, obj) < 0)
        return -1;
    return place(p, obj, x);
}

#define COMMON "type", "material", "transform"

static const char *const sphere_keys[] = {COMMON, "center", "radius", "zmin",
                                          "zmax", "phimax", "segments", NULL};
static const char *const plane_keys[] = {COMMON, "size", NULL};
static const char *const box_keys[] = {COMMON, "size", NULL};
static const char *const disc_keys[] = {COMMON, "radius", "inner_radius",
                                        "segments", NULL};
static const char *const cylinder_keys[] = {COMMON, "radius", "zmin", "zmax",
                                            "phimax", "caps", "segments",
                                            NULL};
static const char *const cone_keys[] = {COMMON, "radius", "height", "phimax",
                                        "cap", "segments", NULL};
static const char *const mesh_keys[] = {COMMON, "vertices", "triangles",
                                        "normals", "file", NULL};

static const struct objtype {
    const char *name;
    const char *const *keys;
    int (*parse)(pctx *, json_t *, shapes_xf *, rt_object *);
} objtypes[] = {
    {"sphere", sphere_keys, obj_sphere},
    {"plane", plane_keys, obj_plane},
    {"box", box_keys, obj_box},
    {"disc", disc_keys, obj_disc},
    {"cylinder", cylinder_keys, obj_cylinder},
    {"cone", cone_keys, obj_cone},
    {"mesh", mesh_keys, obj_mesh},
};

#define NTYPES (sizeof objtypes / sizeof objtypes[0])

static int parse_object(pctx *p, json_t *o, rt_object *obj)
{
    json_t *type;
    shapes_xf x;
    size_t i;

    if (!json_is_object(o))
        return bad(p, o, "an object");
    if (!(type = json_object_get(o, "type")))
        return missing(p, "type", "an object type");
    for (i = 0; i < NTYPES; i++)
        if (json_is_string(type) &&
            strcmp(json_string_value(type), objtypes[i].name) == 0)
            break;
    if (i == NTYPES) {
        push_key(p, "type");
        return bad(p, type, "one of \"sphere\", \"plane\", \"box\", \"disc\", "
                   "\"cylinder\", \"cone\", \"mesh\"");
    }
    if (check_keys(p, o, objtypes[i].keys) < 0 ||
        object_material(p, o, &obj->material) < 0 ||
        parse_transform(p, o, &x) < 0)
        return -1;
    return objtypes[i].parse(p, o, &x, obj);
}

static int parse_objects(pctx *p, json_t *v)
{
    rt_desc *d = p->d;
    size_t i, n;

    if (!v)
        return 0;
    push_key(p, "objects");
    if (!json_is_array(v))
        return bad(p, v, "an array");
    n = json_array_size(v);
    if (n > RT_MAX_OBJECTS)
        return fail(p, 0, "expected at most %d objects, got %zu",
                    RT_MAX_OBJECTS, n);
    if (n && !(d->objects = calloc(n, sizeof *d->objects)))
        return oom(p);
    d->nobjects = (uint32_t)n;      /* zeroed entries free as no-ops */
    for (i = 0; i < n; i++) {
        push_index(p, i);
        if (parse_object(p, json_array_get(v, i), &d->objects[i]) < 0)
            return -1;
        pop(p);
    }
    pop(p);
    return 0;
}

/* ---- overrides and the entry points --------------------------------- */

static int override(pctx *p, const char *what, int v, int lo, int hi,
                    int *dst)
{
    if (v < lo || v > hi) {
        snprintf(p->err->msg, sizeof p->err->msg, "%s: override %s: expected "
                 "an integer %d..%d, got %d", p->name, what, lo, hi, v);
        return -1;
    }
    *dst = v;
    return 0;
}

static int apply_overrides(pctx *p, const rt_overrides *ov)
{
    rt_desc *d = p->d;

    if (!ov)
        return 0;
    if ((ov->width && override(p, "width", ov->width, 1, RT_MAX_RESOLUTION,
                               &d->width) < 0) ||
        (ov->height && override(p, "height", ov->height, 1,
                                RT_MAX_RESOLUTION, &d->height) < 0) ||
        (ov->spp && override(p, "spp", ov->spp, 1, RT_MAX_SPP, &d->spp) < 0) ||
        (ov->depth != -1 && override(p, "depth", ov->depth, 0, RT_MAX_DEPTH,
                                     &d->depth) < 0))
        return -1;
    return 0;
}

static const char *const top_keys[] = {"tessera", "render", "camera",
                                       "lights", "materials", "objects",
                                       NULL};

int scene_parse(const char *json, size_t len, const char *name,
                rt_resolve_fn resolve, void *resolve_ctx,
                const rt_overrides *ov, rt_desc *d, rt_error *err)
{
    json_t *root = NULL, *ver;
    json_error_t je;
    pctx p;

    memset(d, 0, sizeof *d);
    memset(&p, 0, sizeof p);
    err->msg[0] = '\0';
    p.text = json;
    p.len = len;
    p.name = name ? name : "scene";
    p.resolve = resolve;
    p.resolve_ctx = resolve_ctx;
    p.d = d;
    p.err = err;
    p.default_mat = -1;
    if (len > RT_MAX_SCENE_BYTES) {
        snprintf(err->msg, sizeof err->msg, "%s: expected at most %u bytes "
                 "of scene JSON, got %zu", p.name, RT_MAX_SCENE_BYTES, len);
        goto fail;
    }
    if (jsonloc_skip_space(json, json + len) == json + len) {
        snprintf(err->msg, sizeof err->msg, "%s:1:1: expected a JSON object, "
                 "got an empty file", p.name);
        goto fail;
    }
    if (jsonloc_count_values(json, len, RT_MAX_JSON_VALUES) > RT_MAX_JSON_VALUES) {
        snprintf(err->msg, sizeof err->msg, "%s: more than %u JSON values "
                 "(numbers, strings, arrays, objects); put large meshes in "
                 "binary mesh files (a mesh's \"file\", see scenes/README.md; "
                 "mkmesh writes them)", p.name, RT_MAX_JSON_VALUES);
        goto fail;
    }
    root = json_loadb(json, len, JSON_REJECT_DUPLICATES | JSON_DECODE_ANY, &je);
    if (!root) {
        snprintf(err->msg, sizeof err->msg, "%s:%d:%d: invalid JSON: %s",
                 p.name, je.line, je.column, je.text);
        goto fail;
    }
    if (!json_is_object(root)) {
        bad(&p, root, "a JSON object");
        goto fail;
    }
    if (check_keys(&p, root, top_keys) < 0)
        goto fail;
    if ((ver = json_object_get(root, "tessera")) != NULL &&
        (!json_is_integer(ver) || json_integer_value(ver) != 1)) {
        push_key(&p, "tessera");
        bad(&p, ver, "1 (the only format version)");
        goto fail;
    }
    if (parse_render(&p, json_object_get(root, "render")) < 0 ||
        parse_camera(&p, json_object_get(root, "camera")) < 0 ||
        parse_lights(&p, json_object_get(root, "lights")) < 0 ||
        parse_materials(&p, json_object_get(root, "materials")) < 0 ||
        parse_objects(&p, json_object_get(root, "objects")) < 0 ||
        apply_overrides(&p, ov) < 0)
        goto fail;
    json_decref(p.matmap);
    json_decref(root);
    return 0;
fail:
    json_decref(p.matmap);
    json_decref(root);
    scene_desc_free(d);
    return -1;
}

void scene_desc_free(rt_desc *d)
{
    uint32_t i;

    for (i = 0; i < d->nobjects; i++)
        shapes_mesh_free(&d->objects[i].mesh);
    free(d->objects);
    free(d->lights);
    free(d->materials);
    memset(d, 0, sizeof *d);
}
