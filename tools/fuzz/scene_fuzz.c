/*
 * scene_fuzz.c -- a libFuzzer target for the scene parser (render/scene.c,
 * with jsonloc.c locating errors and shapes.c tessellating): scene_parse,
 * the entry point the one-shot and the daemon's job check reach through
 * rt_scene_load and rt_scene_check, without the Embree build after it.
 *
 * The input is the scene JSON; an input whose first byte is 0xFF instead
 * begins with overrides, as a job's SUBMIT brings them: width, height, spp
 * and depth as big-endian int16 (depth -1 keeps the scene's), and the JSON
 * follows. Every mesh file a scene names resolves to the same small valid
 * TSRMESH1 tetrahedron (the mesh harness fuzzes that format itself).
 * Beyond "no crash, leak or UB" it checks that a refusal says why, naming
 * the scene, and that an accepted scene has the overrides and keeps every
 * promise desc_check.c lists.
 *
 * Corpus: tests/fuzz/scene/ (the scenes of scenes/ and tests/bad-scenes/,
 * one using every shape, two with overrides; inputs that found a bug go
 * to regress/). `make fuzz FUZZ_TARGETS=scene` runs it, with the keys of
 * tools/fuzz/scene.dict; build/tests/fuzz_scene FILE|DIR replays inputs
 * without clang.
 */
#include <stdio.h>
#include <string.h>

#include "render/scene.h"
#include "tools/fuzz/fuzz.h"

/* TSRMESH1: 4 vertices, 4 triangles, no normals (little-endian). */
static const unsigned char tetra[24 + 4 * 12 + 4 * 12] = {
    'T', 'S', 'R', 'M', 'E', 'S', 'H', '1',
    4, 0, 0, 0,  4, 0, 0, 0,  0, 0, 0, 0,  0, 0, 0, 0,
    /* (0,0,0) (1,0,0) (0,1,0) (0,0,1) */
    0, 0, 0, 0,     0, 0, 0, 0,     0, 0, 0, 0,
    0, 0, 0x80, 0x3f, 0, 0, 0, 0,   0, 0, 0, 0,
    0, 0, 0, 0,     0, 0, 0x80, 0x3f, 0, 0, 0, 0,
    0, 0, 0, 0,     0, 0, 0, 0,     0, 0, 0x80, 0x3f,
    0, 0, 0, 0,  2, 0, 0, 0,  1, 0, 0, 0,
    0, 0, 0, 0,  1, 0, 0, 0,  3, 0, 0, 0,
    0, 0, 0, 0,  3, 0, 0, 0,  2, 0, 0, 0,
    1, 0, 0, 0,  2, 0, 0, 0,  3, 0, 0, 0,
};

static int resolve_tetra(void *ctx, const char *name, const void **data,
                         size_t *size, rt_error *err)
{
    *data = tetra;
    *size = sizeof tetra;
    return 0;
}

/* Whether "fuzz.json:LINE:COL: ..." (when msg has that form) names a
 * place inside the text: LINE one of its lines, COL at most one past the
 * end of that line (jansson says column 0 at the start of one). */
static int place_ok(const char *msg, const uint8_t *text, size_t len)
{
    long line, col, l = 1, n = 0;
    size_t i;

    if (sscanf(msg, "fuzz.json:%ld:%ld:", &line, &col) != 2)
        return 1;       /* an error with no place (a limit, an override) */
    for (i = 0; i < len && l < line; i++)
        l += text[i] == '\n';
    if (l != line || line < 1 || col < 0)
        return 0;
    for (; i < len && text[i] != '\n'; i++)
        n++;
    return col <= n + 1;
}

static int i16(const uint8_t *b)
{
    return (int16_t)(b[0] << 8 | b[1]);
}

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size)
{
    rt_overrides ov, *ovp = NULL;
    rt_desc d;
    rt_error err;

    if (size >= 9 && data[0] == 0xFF) {
        ov.width = i16(data + 1);
        ov.height = i16(data + 3);
        ov.spp = i16(data + 5);
        ov.depth = i16(data + 7);
        ovp = &ov;
        data += 9;
        size -= 9;
    }
    if (scene_parse((const char *)data, size, "fuzz.json", resolve_tetra,
                    NULL, ovp, &d, &err) == 0) {
        fuzz_check_desc(&d);
        FUZZ_ASSERT(!ovp || ((!ov.width || d.width == ov.width) &&
                             (!ov.height || d.height == ov.height) &&
                             (!ov.spp || d.spp == ov.spp) &&
                             (ov.depth == -1 || d.depth == ov.depth)));
        scene_desc_free(&d);
    } else {
        FUZZ_ASSERT(strncmp(err.msg, "fuzz.json", 9) == 0);
        FUZZ_ASSERT(err.msg[9] == ':' && err.msg[10] != '\0');
        FUZZ_ASSERT(place_ok(err.msg, data, size));
        FUZZ_ASSERT(d.nobjects == 0 && d.objects == NULL);
    }
    return 0;
}

#ifdef FUZZ_MAIN
int fuzz_seeds(const char *dir)
{
    return 0;       /* the corpus is scene files */
}
#endif
