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
 * Used by bench/run.sh only. The file is read and checked by Tessera's own
 * reader (render/meshfile.c), so it converts exactly the meshes Tessera
 * renders and refuses the others with the renderer's message.
 */
#include <errno.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "render/meshfile.h"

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

static void put_vectors(FILE *out, const char *what, const float *p,
                        uint32_t n)
{
    fprintf(out, "  %s {\n    %u", what, n);
    for (uint32_t i = 0; i < n; i++, p += 3)
        fprintf(out, ",\n    <%.9g, %.9g, %.9g>", p[0], p[1], p[2]);
    fprintf(out, "\n  }\n");
}

int main(int argc, char **argv)
{
    const char *name = argc > 3 ? argv[3] : "Tessera_Mesh";
    unsigned char *buf;
    size_t len;
    char why[MESHFILE_ERR_MAX];
    meshfile_info info;
    float *pos = NULL, *nrm = NULL;
    uint32_t *idx = NULL;
    FILE *out;
    int rc = 1;

    if (argc < 3 || argc > 4) {
        fprintf(stderr, "usage: tmsh2pov IN.tmsh OUT.inc [NAME]\n");
        return 2;
    }
    if (!(buf = slurp(argv[1], &len)))
        return 1;
    if (meshfile_check(buf, len, &info, why, sizeof why) < 0) {
        fprintf(stderr, "tmsh2pov: %s: %s\n", argv[1], why);
        goto done;
    }
    uint32_t nv = info.nverts, nt = info.ntris;
    pos = malloc(12 * (size_t)nv + 1);
    nrm = info.normals ? malloc(12 * (size_t)nv + 1) : NULL;
    idx = malloc(12 * (size_t)nt + 1);
    if (!pos || !idx || (info.normals && !nrm)) {
        fprintf(stderr, "tmsh2pov: %s: out of memory\n", argv[1]);
        goto done;
    }
    if (meshfile_decode(buf, &info, pos, nrm, idx, why, sizeof why) < 0) {
        fprintf(stderr, "tmsh2pov: %s: %s\n", argv[1], why);
        goto done;
    }
    if (!(out = fopen(argv[2], "w"))) {
        fprintf(stderr, "tmsh2pov: %s: %s\n", argv[2], strerror(errno));
        goto done;
    }
    fprintf(out, "// written by tmsh2pov from %s: %u vertices, %u triangles\n"
            "#declare %s = mesh2 {\n", argv[1], nv, nt, name);
    put_vectors(out, "vertex_vectors", pos, nv);
    if (info.normals)
        put_vectors(out, "normal_vectors", nrm, nv);
    fprintf(out, "  face_indices {\n    %u", nt);
    for (uint32_t i = 0; i < nt; i++)
        fprintf(out, ",\n    <%u, %u, %u>", idx[3 * (size_t)i],
                idx[3 * (size_t)i + 1], idx[3 * (size_t)i + 2]);
    fprintf(out, "\n  }\n}\n");
    int bad = ferror(out);
    if (fclose(out) != 0 || bad) {
        fprintf(stderr, "tmsh2pov: %s: write failed\n", argv[2]);
        remove(argv[2]);
        goto done;
    }
    rc = 0;
done:
    free(pos);
    free(nrm);
    free(idx);
    free(buf);
    return rc;
}
