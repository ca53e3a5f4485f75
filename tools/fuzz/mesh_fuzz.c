/*
 * mesh_fuzz.c -- a libFuzzer target for the binary TSRMESH1 mesh reader
 * (load_tmsh in render/scene.c), reached the way a job reaches it: a scene
 * whose mesh "file" resolves to the input.
 *
 * Each input is read twice, by a scene that places the mesh as it is and
 * by one that moves it with a mirroring, non-uniform transform (inverse
 * transpose of the normals, the winding flip). A refusal must say why and
 * name the file; an accepted mesh must keep desc_check.c's promises
 * (indices < vertex count, finite coordinates, unit normals).
 *
 * Corpus: tests/fuzz/mesh/ (small meshes written by build/mkmesh, and the
 * seeds -s writes: a tetrahedron with and without normals; inputs that
 * found a bug go to regress/). `make fuzz FUZZ_TARGETS=mesh` runs it;
 * build/tests/fuzz_mesh FILE|DIR replays inputs without clang.
 */
#include <string.h>

#include "render/scene.h"
#include "tools/fuzz/fuzz.h"

struct blob {
    const uint8_t *data;
    size_t size;
};

static int resolve_input(void *ctx, const char *name, const void **data,
                         size_t *size, rt_error *err)
{
    const struct blob *b = ctx;

    *data = b->data;
    *size = b->size;
    return 0;
}

static const char *const scenes[] = {
    "{\"camera\": {\"position\": [0, -5, 0], \"rotation\": [1.5708, 0, 0]},"
    " \"objects\": [{\"type\": \"mesh\", \"file\": \"m.tmsh\"}]}",
    "{\"camera\": {\"position\": [0, -5, 0], \"rotation\": [1.5708, 0, 0]},"
    " \"objects\": [{\"type\": \"mesh\", \"file\": \"m.tmsh\", \"transform\":"
    " {\"translate\": [1, 2, 3], \"rotate\": [0.3, -0.2, 1],"
    " \"scale\": [-2, 0.5, 1e3]}}]}",
};

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size)
{
    struct blob b = {data, size};
    size_t i;

    for (i = 0; i < sizeof scenes / sizeof scenes[0]; i++) {
        rt_desc d;
        rt_error err;

        if (scene_parse(scenes[i], strlen(scenes[i]), "fuzz.json",
                        resolve_input, &b, NULL, &d, &err) == 0) {
            FUZZ_ASSERT(d.nobjects == 1 && d.objects[0].kind == RT_OBJ_MESH);
            fuzz_check_desc(&d);
            scene_desc_free(&d);
        } else {
            FUZZ_ASSERT(strncmp(err.msg, "fuzz.json", 9) == 0);
            FUZZ_ASSERT(strstr(err.msg, "m.tmsh") != NULL ||
                        strstr(err.msg, "after the transform") != NULL);
        }
    }
    return 0;
}

#ifdef FUZZ_MAIN

static void put32(uint8_t *p, uint32_t v)
{
    p[0] = (uint8_t)v;
    p[1] = (uint8_t)(v >> 8);
    p[2] = (uint8_t)(v >> 16);
    p[3] = (uint8_t)(v >> 24);
}

static void putf(uint8_t *p, float f)
{
    uint32_t u;

    memcpy(&u, &f, sizeof u);
    put32(p, u);
}

/* A tetrahedron, with vertex normals pointing away from its centre when
 * normals is set. */
static size_t tetra(uint8_t *b, int normals)
{
    static const float v[4][3] = {{0, 0, 0}, {1, 0, 0}, {0, 1, 0}, {0, 0, 1}};
    static const uint32_t t[4][3] = {{0, 2, 1}, {0, 1, 3}, {0, 3, 2},
                                     {1, 2, 3}};
    size_t o = 24;
    int i, k;

    memcpy(b, "TSRMESH1", 8);
    put32(b + 8, 4);
    put32(b + 12, 4);
    put32(b + 16, normals ? 1 : 0);
    put32(b + 20, 0);
    for (i = 0; i < 4; i++)
        for (k = 0; k < 3; k++, o += 4)
            putf(b + o, v[i][k]);
    if (normals)
        for (i = 0; i < 4; i++)
            for (k = 0; k < 3; k++, o += 4)
                putf(b + o, v[i][k] - 0.25f);
    for (i = 0; i < 4; i++)
        for (k = 0; k < 3; k++, o += 4)
            put32(b + o, t[i][k]);
    return o;
}

int fuzz_seeds(const char *dir)
{
    uint8_t b[24 + 2 * 4 * 12 + 4 * 12];
    size_t n;

    n = tetra(b, 0);
    if (fuzz_write(dir, "tetra.tmsh", b, n) < 0)
        return -1;
    n = tetra(b, 1);
    return fuzz_write(dir, "tetra-normals.tmsh", b, n);
}

#endif
