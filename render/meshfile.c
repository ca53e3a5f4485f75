/*
 * meshfile.c -- reads and writes the binary mesh file, TSRMESH1.
 *
 * It owns the layout (scenes/README.md, "Meshes", is its specification)
 * and the checks a file from an untrusted peer must pass before anything
 * of the size it announces is allocated: the header against limits.h and
 * the exact length first (meshfile_check), then every number and index
 * (meshfile_decode). Messages read "expected ..., got ..." without a file
 * name; the caller puts the name and its own context in front.
 *
 * It does not open or map files (the scene parser gets bytes from its
 * resolve callback, the tools read their own), allocate meshes, or know
 * scenes: the scene-wide vertex and triangle totals are scene.c's.
 */
#include <errno.h>
#include <math.h>
#include <stdarg.h>
#include <string.h>

#include "limits.h"
#include "meshfile.h"

static int meshfile_fail(char *err, size_t errlen, const char *fmt, ...)
    __attribute__((format(printf, 3, 4)));

static int meshfile_fail(char *err, size_t errlen, const char *fmt, ...)
{
    va_list ap;

    va_start(ap, fmt);
    vsnprintf(err, errlen, fmt, ap);
    va_end(ap);
    return -1;
}

static uint32_t rd_u32(const unsigned char *b)
{
    return (uint32_t)b[0] | (uint32_t)b[1] << 8 | (uint32_t)b[2] << 16 |
           (uint32_t)b[3] << 24;
}

static float rd_f32(const unsigned char *b)
{
    uint32_t u = rd_u32(b);
    float f;

    memcpy(&f, &u, sizeof f);
    return f;
}

/* Little-endian float32 arrays into floats; counts non-finite ones. */
static size_t rd_floats(const unsigned char *b, size_t n, float *out)
{
    size_t i, bad_count = 0;

    for (i = 0; i < n; i++) {
        out[i] = rd_f32(b + 4 * i);
        bad_count += !isfinite(out[i]);
    }
    return bad_count;
}

uint64_t meshfile_size(uint32_t nverts, uint32_t ntris, int normals)
{
    return MESHFILE_HEADER_BYTES + 12ull * nverts * (normals ? 2 : 1) +
           12ull * ntris;
}

int meshfile_check(const void *data, size_t size, meshfile_info *info,
                   char *err, size_t errlen)
{
    const unsigned char *b = data;
    uint32_t nv, nt, flags;
    uint64_t want;

    if (size > RT_MAX_MESH_BYTES)
        return meshfile_fail(err, errlen, "expected at most %llu bytes, got "
                             "%zu", (unsigned long long)RT_MAX_MESH_BYTES,
                             size);
    if (size < MESHFILE_HEADER_BYTES ||
        memcmp(b, MESHFILE_MAGIC, MESHFILE_MAGIC_BYTES) != 0)
        return meshfile_fail(err, errlen, "expected a " MESHFILE_MAGIC
                             " mesh, got %s", size < MESHFILE_HEADER_BYTES
                             ? "a file shorter than its header"
                             : "another magic");
    nv = rd_u32(b + 8);
    nt = rd_u32(b + 12);
    flags = rd_u32(b + 16);
    if (flags & ~MESHFILE_NORMALS)
        return meshfile_fail(err, errlen, "expected flags 0 or 1, got %u",
                             flags);
    if (rd_u32(b + 20) != 0)
        return meshfile_fail(err, errlen, "expected reserved field 0, got %u",
                             rd_u32(b + 20));
    if (nv > RT_MAX_VERTICES)
        return meshfile_fail(err, errlen, "expected at most %u vertices, got "
                             "%u", RT_MAX_VERTICES, nv);
    if (nt > RT_MAX_TRIANGLES)
        return meshfile_fail(err, errlen, "expected at most %u triangles, got "
                             "%u", RT_MAX_TRIANGLES, nt);
    want = meshfile_size(nv, nt, flags & MESHFILE_NORMALS);
    if (size != want)
        return meshfile_fail(err, errlen, "expected %llu bytes for %u "
                             "vertices and %u triangles, got %zu",
                             (unsigned long long)want, nv, nt, size);
    info->nverts = nv;
    info->ntris = nt;
    info->normals = (flags & MESHFILE_NORMALS) != 0;
    return 0;
}

/* Normals at q (nv of them): all finite first, then all nonzero, so that
 * a file with both faults is reported the same way whatever the order. */
static int rd_normals(const unsigned char *q, uint32_t nv, float *out,
                      char *err, size_t errlen)
{
    uint32_t i;
    size_t bad_count = 0;
    int k;

    for (i = 0; i < nv; i++)
        for (k = 0; k < 3; k++) {
            float f = rd_f32(q + 12 * (size_t)i + 4 * (size_t)k);
            if (out)
                out[3 * (size_t)i + (size_t)k] = f;
            bad_count += !isfinite(f);
        }
    if (bad_count)
        return meshfile_fail(err, errlen, "expected finite normals, got NaN "
                             "or infinity");
    for (i = 0; i < nv; i++) {
        const unsigned char *v = q + 12 * (size_t)i;
        float x = rd_f32(v), y = rd_f32(v + 4), z = rd_f32(v + 8);

        if (!(x * x + y * y + z * z > 0.0f))
            return meshfile_fail(err, errlen, "expected nonzero normals, got "
                                 "a zero one at vertex %u", i);
    }
    return 0;
}

int meshfile_decode(const void *data, const meshfile_info *info, float *pos,
                    float *nrm, uint32_t *idx, char *err, size_t errlen)
{
    const unsigned char *q = (const unsigned char *)data +
                             MESHFILE_HEADER_BYTES;
    uint32_t nv = info->nverts, nt = info->ntris, i;

    if (rd_floats(q, 3 * (size_t)nv, pos))
        return meshfile_fail(err, errlen, "expected finite positions, got "
                             "NaN or infinity");
    q += 12 * (size_t)nv;
    if (info->normals) {
        if (rd_normals(q, nv, nrm, err, errlen) < 0)
            return -1;
        q += 12 * (size_t)nv;
    }
    for (i = 0; i < 3 * nt; i++) {
        idx[i] = rd_u32(q + 4 * (size_t)i);
        if (idx[i] >= nv)
            return meshfile_fail(err, errlen, "expected vertex indices < %u, "
                                 "got %u in triangle %u", nv, idx[i], i / 3);
    }
    return 0;
}

/* --- writing --------------------------------------------------------- */

/* Whether the reader would take this mesh: the checks of meshfile_check
 * and meshfile_decode on the arrays, before a byte is written. */
static int mesh_ok(const meshfile_info *info, const float *pos,
                   const float *nrm, const uint32_t *idx)
{
    size_t i, nv = info->nverts, nt = info->ntris;

    if (info->nverts > RT_MAX_VERTICES || info->ntris > RT_MAX_TRIANGLES ||
        meshfile_size(info->nverts, info->ntris, info->normals) >
            RT_MAX_MESH_BYTES ||
        (nv && !pos) || (nt && !idx) || (info->normals && nv && !nrm))
        return 0;
    for (i = 0; i < 3 * nv; i++)
        if (!isfinite(pos[i]))
            return 0;
    for (i = 0; info->normals && i < nv; i++) {
        const float *n = nrm + 3 * i;
        if (!isfinite(n[0]) || !isfinite(n[1]) || !isfinite(n[2]) ||
            !(n[0] * n[0] + n[1] * n[1] + n[2] * n[2] > 0.0f))
            return 0;
    }
    for (i = 0; i < 3 * nt; i++)
        if (idx[i] >= info->nverts)
            return 0;
    return 1;
}

/* A staging buffer, so that the bytes are little-endian on any host. */
typedef struct wbuf {
    FILE *f;
    unsigned char b[8192];
    size_t len;
    int failed;
} wbuf;

static void wb_flush(wbuf *w)
{
    if (w->len > 0 && !w->failed && fwrite(w->b, 1, w->len, w->f) != w->len)
        w->failed = 1;
    w->len = 0;
}

static void wb_u32(wbuf *w, uint32_t v)
{
    if (w->len + 4 > sizeof w->b)
        wb_flush(w);
    w->b[w->len++] = (unsigned char)(v & 0xff);
    w->b[w->len++] = (unsigned char)((v >> 8) & 0xff);
    w->b[w->len++] = (unsigned char)((v >> 16) & 0xff);
    w->b[w->len++] = (unsigned char)((v >> 24) & 0xff);
}

static void wb_f32s(wbuf *w, const float *x, size_t n)
{
    size_t i;
    uint32_t v;

    for (i = 0; i < n; i++) {
        memcpy(&v, &x[i], sizeof v);
        wb_u32(w, v);
    }
}

int meshfile_write(FILE *f, const meshfile_info *info, const float *pos,
                   const float *nrm, const uint32_t *idx)
{
    wbuf w;
    size_t i;

    if (!mesh_ok(info, pos, nrm, idx)) {
        errno = EINVAL;
        return -1;
    }
    w.f = f;
    w.len = 0;
    w.failed = 0;
    memcpy(w.b, MESHFILE_MAGIC, MESHFILE_MAGIC_BYTES);
    w.len = MESHFILE_MAGIC_BYTES;
    wb_u32(&w, info->nverts);
    wb_u32(&w, info->ntris);
    wb_u32(&w, info->normals ? MESHFILE_NORMALS : 0u);
    wb_u32(&w, 0u);                                 /* reserved */
    wb_f32s(&w, pos, 3 * (size_t)info->nverts);
    if (info->normals)
        wb_f32s(&w, nrm, 3 * (size_t)info->nverts);
    for (i = 0; i < 3 * (size_t)info->ntris; i++)
        wb_u32(&w, idx[i]);
    wb_flush(&w);
    return w.failed ? -1 : 0;
}
