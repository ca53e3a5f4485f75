/*
 * render.h -- the public interface of Tessera's ray tracer.
 *
 * A scene is loaded from JSON (see scenes/README.md), built into an Embree
 * BVH, and then rendered one tile at a time into a float RGBA buffer. A built
 * scene is immutable: any number of threads may call rt_render_tile() on it
 * at once. Output depends only on the scene and the pixel coordinates, never
 * on the thread, tile size or tile order, so images are bit-identical however
 * they are scheduled.
 *
 * The renderer knows nothing of files beyond what the caller hands it, and
 * nothing of sockets.
 */
#ifndef RT_RENDER_H
#define RT_RENDER_H

#include <stdatomic.h>
#include <stddef.h>
#include <stdint.h>

/* An error: the first one found is kept, already formatted for a user, e.g.
 * "fig1.json:12:9: objects[3].radius: expected a number > 0, got -1". */
typedef struct rt_error {
    char msg[512];
} rt_error;

/*
 * Resolves a binary attachment named by the scene ("file" of a mesh).
 * On success stores a pointer and size that stay valid until the load call
 * returns, and returns 0. On failure fills err and returns -1.
 */
typedef int (*rt_resolve_fn)(void *ctx, const char *name,
                             const void **data, size_t *size, rt_error *err);

/* Values that replace the scene's own; 0 keeps the scene's value. */
typedef struct rt_overrides {
    int width, height;
    int spp;
    int depth;       /* -1 also keeps the scene's; 0 is a valid depth */
} rt_overrides;

/* Ray counts by type; each thread keeps its own and the caller sums them. */
typedef struct rt_stats {
    uint64_t camera, shadow, reflection, refraction;
} rt_stats;

/* Time spent loading, in seconds (filled by rt_scene_load). */
typedef struct rt_load_times {
    double parse;   /* JSON, validation, tessellation */
    double build;   /* Embree BVH */
} rt_load_times;

typedef struct rt_scene rt_scene;

/*
 * Parses, validates and builds a scene from JSON text `json` of `len` bytes.
 * `name` is used in error messages (usually the file name). Attachments are
 * looked up through `resolve` (may be NULL: then a scene naming one fails).
 * `ov` may be NULL. On success *out owns the scene (free with
 * rt_scene_free) and 0 is returned; on failure err says what and where.
 * `times` may be NULL.
 */
int rt_scene_load(const char *json, size_t len, const char *name,
                  rt_resolve_fn resolve, void *resolve_ctx,
                  const rt_overrides *ov, rt_scene **out,
                  rt_load_times *times, rt_error *err);

/*
 * rt_scene_load without the Embree BVH: parses and validates the scene,
 * attachments included, with the same errors. The scene it gives answers
 * rt_scene_width() and the other queries below but must not be rendered;
 * free it with rt_scene_free. For checking a job that will wait in a queue.
 */
int rt_scene_check(const char *json, size_t len, const char *name,
                   rt_resolve_fn resolve, void *resolve_ctx,
                   const rt_overrides *ov, rt_scene **out, rt_error *err);

/* Frees a scene; NULL is a no-op. No thread may be rendering it. */
void rt_scene_free(rt_scene *s);

/* The frame the scene renders (after overrides). */
int rt_scene_width(const rt_scene *s);
int rt_scene_height(const rt_scene *s);
int rt_scene_spp(const rt_scene *s);
int rt_scene_depth(const rt_scene *s);
uint64_t rt_scene_triangles(const rt_scene *s);

/* The memory s takes once built (Embree's BVH, the geometry, the mapped
 * meshes), estimated from its contents: the same for a checked scene as
 * for a loaded one, so that it can be known before the build. */
uint64_t rt_scene_memory(const rt_scene *s);

/*
 * Renders the pixels [x0, x0+w) x [y0, y0+h) of the frame (y grows down,
 * row 0 at the top) into `rgba`, w*h*4 floats, row-major, linear RGB and
 * alpha. The rectangle must lie inside the frame. Adds the rays traced to
 * *stats (may be NULL). Thread-safe; sets flush-to-zero in the calling
 * thread. When `cancel` is not NULL it is read before every 8x8 pixel
 * block: once it is non-zero the call stops and returns -1 (rgba is then
 * incomplete); otherwise it returns 0. Pixels are rendered in 8x8 blocks
 * on a grid fixed to the frame: a tile whose edges are not on that grid
 * costs the blocks it cuts twice (once for each tile), but its pixels are
 * the same.
 */
int rt_render_tile(const rt_scene *s, int x0, int y0, int w, int h,
                   float *rgba, rt_stats *stats, const atomic_int *cancel);

/* Traces a single ray from `org` along unit `dir` with `depth` bounces left
 * and stores linear RGB in rgb[3]. For tests and tools. */
void rt_trace(const rt_scene *s, const float org[3], const float dir[3],
              int depth, float rgb[3], rt_stats *stats);

/*
 * Creates the process's Embree device from `config`, the string Embree's
 * rtcNewDevice takes ("isa=avx2", "isa=sse4.2,threads=2"; NULL or "" for
 * Embree's defaults). Call it before the first load: a load without it
 * makes the device with the defaults. Unknown keys and ISA names, and an
 * ISA this CPU cannot run, are errors (Embree would silently run SSE2 on a
 * misspelt one). Calling it again with the same config does nothing; with
 * another one it fails, since the device cannot change under built scenes.
 * Returns 0, or -1 with err filled.
 */
int rt_device_init(const char *config, rt_error *err);

/* Checks a device configuration as rt_device_init would, without making
 * the device. Returns 0, or -1 with err filled. */
int rt_device_check(const char *config, rt_error *err);

/* The ISA level the device's kernels run at: "sse2", "sse4.2", "avx",
 * "avx2" or "avx512"; "none" before the device is made. */
const char *rt_device_isa(void);

/* The library's version string, e.g. "tessera 0.1.0 (embree 3.13.5)". */
const char *rt_version(void);

#endif
