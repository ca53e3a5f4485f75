/*
 * tmsh2pov.c -- converts a Tessera binary mesh (TSRMESH1, scenes/README.md)
 * into a POV-Ray include file that declares it as a mesh2.
 *
 *     tmsh2pov IN.tmsh OUT.inc [NAME]
 *
 * OUT.inc holds `#declare NAME = mesh2 { vertex_vectors { ... }
 * normal_vectors { ... } face_indices { ... } }` (NAME defaults to
 * Tessera_Mesh). Positions and normals are printed with 9 significant
 * digits, which round-trips every float exactly, so POV-Ray traces the very
 * triangles Tessera does. Without normals in the file, normal_vectors is
 * left out and POV-Ray shades with face normals, as Tessera does.
 *
 * Used by bench/run.sh only; it checks the header and the length, not every
 * index (Tessera's loader is the validating one).
 */
#include <errno.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

static uint32_t get_u32(const unsigned char *p)
{
    return (uint32_t)p[0] | (uint32_t)p[1] << 8 | (uint32_t)p[2] << 16 |
           (uint32_t)p[3] << 24;
}

static float get_f32(const unsigned char *p)
{
    uint32_t v = get_u32(p);
    float f;

    memcpy(&f, &v, sizeof f);
    return f;
}

/* Reads the whole file; returns a malloc'd buffer or NULL (message printed). */
static unsigned char *slurp(const char *path, size_t *len)
{
    FILE *f = fopen(path, "rb");
    unsigned char *buf = NULL;
    long n;

    if (!f) {
        fprintf(stderr, "tmsh2pov: %s: %s\n", path, strerror(errno));
        return NULL;
    }
    if (fseek(f, 0, SEEK_END) != 0 || (n = ftell(f)) < 0 ||
        fseek(f, 0, SEEK_SET) != 0) {
        fprintf(stderr, "tmsh2pov: %s: cannot seek\n", path);
        goto fail;
    }
    buf = malloc((size_t)n + 1);
    if (!buf) {
        fprintf(stderr, "tmsh2pov: %s: out of memory\n", path);
        goto fail;
    }
    if (fread(buf, 1, (size_t)n, f) != (size_t)n) {
        fprintf(stderr, "tmsh2pov: %s: short read\n", path);
        goto fail;
    }
    fclose(f);
    *len = (size_t)n;
    return buf;
fail:
    free(buf);
    fclose(f);
    return NULL;
}

static void put_vectors(FILE *out, const char *what, const unsigned char *p,
                        uint32_t n)
{
    fprintf(out, "  %s {\n    %u", what, n);
    for (uint32_t i = 0; i < n; i++, p += 12)
        fprintf(out, ",\n    <%.9g, %.9g, %.9g>", get_f32(p), get_f32(p + 4),
                get_f32(p + 8));
    fprintf(out, "\n  }\n");
}

int main(int argc, char **argv)
{
    const char *name = argc > 3 ? argv[3] : "Tessera_Mesh";
    unsigned char *buf;
    size_t len;
    FILE *out;
    int rc = 1;

    if (argc < 3 || argc > 4) {
        fprintf(stderr, "usage: tmsh2pov IN.tmsh OUT.inc [NAME]\n");
        return 2;
    }
    if (!(buf = slurp(argv[1], &len)))
        return 1;
    if (len < 24 || memcmp(buf, "TSRMESH1", 8) != 0) {
        fprintf(stderr, "tmsh2pov: %s: not a TSRMESH1 mesh\n", argv[1]);
        goto done;
    }
    uint32_t nv = get_u32(buf + 8), nt = get_u32(buf + 12);
    uint32_t flags = get_u32(buf + 16);
    uint64_t want = 24 + 12ull * nv * (flags & 1 ? 2 : 1) + 12ull * nt;
    if (flags > 1 || len != want) {
        fprintf(stderr, "tmsh2pov: %s: expected %llu bytes with flags 0 or 1, "
                "got %zu bytes, flags %u\n", argv[1], (unsigned long long)want,
                len, flags);
        goto done;
    }
    if (!(out = fopen(argv[2], "w"))) {
        fprintf(stderr, "tmsh2pov: %s: %s\n", argv[2], strerror(errno));
        goto done;
    }
    const unsigned char *pos = buf + 24;
    const unsigned char *nrm = pos + 12ull * nv;
    const unsigned char *idx = flags & 1 ? nrm + 12ull * nv : nrm;

    fprintf(out, "// written by tmsh2pov from %s: %u vertices, %u triangles\n"
            "#declare %s = mesh2 {\n", argv[1], nv, nt, name);
    put_vectors(out, "vertex_vectors", pos, nv);
    if (flags & 1)
        put_vectors(out, "normal_vectors", nrm, nv);
    fprintf(out, "  face_indices {\n    %u", nt);
    for (uint32_t i = 0; i < nt; i++, idx += 12)
        fprintf(out, ",\n    <%u, %u, %u>", get_u32(idx), get_u32(idx + 4),
                get_u32(idx + 8));
    fprintf(out, "\n  }\n}\n");
    int bad = ferror(out);
    if (fclose(out) != 0 || bad) {
        fprintf(stderr, "tmsh2pov: %s: write failed\n", argv[2]);
        remove(argv[2]);
        goto done;
    }
    rc = 0;
done:
    free(buf);
    return rc;
}
