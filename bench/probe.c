/*
 * probe.c -- Embree's bare camera-ray speed on a mkmesh scene: the ceiling
 * Tessera's renderer is measured against.
 *
 *     bench-probe SCENE.json [--width W] [--height H] [--threads N]
 *                 [--reps R] [--tile T]
 *
 * Reads the scene tools/mkmesh writes (a ground plane, one binary mesh with
 * a translate, one sphere; anything else is refused), builds the Embree
 * scene Tessera builds (one geometry per object, robust flag; medium build
 * quality here, where Tessera picks low for a 1-spp frame of a big mesh,
 * and a low-quality run is among the modes below), and traces one camera ray through every pixel centre with the
 * scene's camera (Tessera's spp 1), doing nothing with the hits but counting
 * them. Tiles of T x T pixels go to the threads through an atomic counter,
 * as in Tessera. The same frame is traced
 *
 *   single    rtcIntersect1, one ray at a time (what the target names);
 *   packet8   rtcIntersect8 on 4 x 2 pixel blocks;
 *   packet16  rtcIntersect16 on 4 x 4 pixel blocks;
 *   stream    rtcIntersect1M on one tile row at a time, coherent context;
 *
 * with 1 thread and with N (default: the online CPUs), and `single` once
 * more on a scene built without the robust flag and once on one built with
 * low quality (robust). Each is run R times (default 3) after one warm-up.
 * Prints one JSON object on stdout: the build times, and per run the median
 * and best rays per second and the hit count (equal across modes: a check
 * that every mode traced the same rays).
 *
 * Owns nothing of Tessera's: it reads the scene JSON itself and measures
 * Embree. It borrows two pieces of the renderer: the mesh file reader
 * (render/meshfile.c), and the sphere, Tessera's user geometry
 * (render/sphere.c), as in the renderer; Embree's own sphere points would
 * cost every packet ~30 ns a ray and make the ceiling a floor.
 */
#include <errno.h>
#include <fcntl.h>
#include <math.h>
#include <pmmintrin.h>
#include <pthread.h>
#include <stdarg.h>
#include <stdatomic.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/mman.h>
#include <sys/stat.h>
#include <time.h>
#include <unistd.h>
#include <xmmintrin.h>

#include <embree3/rtcore.h>
#include <jansson.h>

#include "render/meshfile.h"
#include "render/rt.h"

#define PROBE_MAX_THREADS 256
#define PROBE_MAX_REPS 99

enum mode { MODE_SINGLE, MODE_PACKET8, MODE_PACKET16, MODE_STREAM, MODE_COUNT };
static const char *const mode_names[MODE_COUNT] = {
    "single", "packet8", "packet16", "stream",
};

typedef struct camera {
    float pos[3], right[3], up[3], fwd[3];
    float tan_half;     /* tan of half the horizontal field of view */
} camera;

typedef struct job {
    RTCScene scn;
    const camera *cam;
    int width, height, tile, tiles_x, ntiles;
    enum mode mode;
    atomic_int next;
    atomic_ullong hits;
} job;

static double now(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)ts.tv_sec + (double)ts.tv_nsec * 1e-9;
}

static void die(const char *fmt, ...) __attribute__((format(printf, 1, 2), noreturn));

/* Prints "bench-probe: " and the message, and exits 1. */
static void die(const char *fmt, ...)
{
    va_list ap;

    fprintf(stderr, "bench-probe: ");
    va_start(ap, fmt);
    vfprintf(stderr, fmt, ap);
    va_end(ap);
    fputc('\n', stderr);
    exit(1);
}

/* --- scene ----------------------------------------------------------- */

static double num(json_t *o, const char *key, double dflt)
{
    json_t *v = json_object_get(o, key);
    return v ? json_number_value(v) : dflt;
}

static void vec(json_t *o, const char *key, double *out)
{
    json_t *a = json_object_get(o, key);
    if (!json_is_array(a) || json_array_size(a) != 3)
        die("expected %s as an array of 3 numbers", key);
    for (int i = 0; i < 3; i++)
        out[i] = json_number_value(json_array_get(a, (size_t)i));
}

/* Tessera's look_at camera (scene.c): right = f x up, up' = right x f. */
static void camera_setup(json_t *c, camera *cam)
{
    double p[3], at[3], up[3] = {0, 0, 1}, f[3], r[3], u[3], lf = 0, lr = 0;

    vec(c, "position", p);
    if (!json_object_get(c, "look_at"))
        die("%s", "the probe handles look_at cameras only");
    vec(c, "look_at", at);
    if (json_object_get(c, "up"))
        vec(c, "up", up);
    for (int i = 0; i < 3; i++) {
        f[i] = at[i] - p[i];
        lf += f[i] * f[i];
    }
    r[0] = f[1] * up[2] - f[2] * up[1];
    r[1] = f[2] * up[0] - f[0] * up[2];
    r[2] = f[0] * up[1] - f[1] * up[0];
    for (int i = 0; i < 3; i++)
        lr += r[i] * r[i];
    lf = sqrt(lf);
    lr = sqrt(lr);
    for (int i = 0; i < 3; i++) {
        f[i] /= lf;
        r[i] /= lr;
    }
    u[0] = r[1] * f[2] - r[2] * f[1];
    u[1] = r[2] * f[0] - r[0] * f[2];
    u[2] = r[0] * f[1] - r[1] * f[0];
    for (int i = 0; i < 3; i++) {
        cam->pos[i] = (float)p[i];
        cam->right[i] = (float)r[i];
        cam->up[i] = (float)u[i];
        cam->fwd[i] = (float)f[i];
    }
    if (json_object_get(c, "fov"))
        cam->tan_half = (float)tan(0.5 * num(c, "fov", 50) * M_PI / 180.0);
    else
        cam->tan_half = (float)(0.5 * num(c, "sensor_width", 36) /
                                num(c, "lens", 50));
}

/* Reads a TSRMESH1 file into a new triangle geometry, vertices moved by t.
 * Tessera's reader (render/meshfile.c) checks it; the normals are not kept,
 * camera rays need none. */
static RTCGeometry load_mesh(RTCDevice dev, const char *path, const double *t,
                             uint64_t *ntris)
{
    int fd = open(path, O_RDONLY | O_CLOEXEC);
    struct stat st;
    const void *b = "";
    size_t size = 0;
    meshfile_info info;
    char why[MESHFILE_ERR_MAX];

    if (fd < 0 || fstat(fd, &st) != 0)
        die("cannot open %s", path);
    if (st.st_size > 0) {
        size = (size_t)st.st_size;
        b = mmap(NULL, size, PROT_READ, MAP_PRIVATE, fd, 0);
        if (b == MAP_FAILED)
            die("%s: cannot map: %s", path, strerror(errno));
    }
    close(fd);
    if (meshfile_check(b, size, &info, why, sizeof why) < 0)
        die("%s: %s", path, why);
    RTCGeometry g = rtcNewGeometry(dev, RTC_GEOMETRY_TYPE_TRIANGLE);
    float *pos = rtcSetNewGeometryBuffer(g, RTC_BUFFER_TYPE_VERTEX, 0,
                                         RTC_FORMAT_FLOAT3, 12, info.nverts);
    uint32_t *idx = rtcSetNewGeometryBuffer(g, RTC_BUFFER_TYPE_INDEX, 0,
                                            RTC_FORMAT_UINT3, 12, info.ntris);
    if (!pos || !idx)
        die("%s: out of memory", path);
    if (meshfile_decode(b, &info, pos, NULL, idx, why, sizeof why) < 0)
        die("%s: %s", path, why);
    if (size)
        munmap((void *)b, size);
    for (uint32_t i = 0; i < info.nverts; i++)
        for (int k = 0; k < 3; k++)
            pos[3 * i + k] = (float)(pos[3 * i + k] + t[k]);
    *ntris += info.ntris;
    return g;
}

static RTCGeometry make_plane(RTCDevice dev, json_t *o, uint64_t *ntris)
{
    double sz[2] = {2, 2};
    json_t *s = json_object_get(o, "size");
    if (s) {
        sz[0] = json_number_value(json_array_get(s, 0));
        sz[1] = json_number_value(json_array_get(s, 1));
    }
    if (json_object_get(o, "transform"))
        die("%s", "a plane with a transform is not supported");
    RTCGeometry g = rtcNewGeometry(dev, RTC_GEOMETRY_TYPE_TRIANGLE);
    float *p = rtcSetNewGeometryBuffer(g, RTC_BUFFER_TYPE_VERTEX, 0,
                                       RTC_FORMAT_FLOAT3, 12, 4);
    uint32_t *ix = rtcSetNewGeometryBuffer(g, RTC_BUFFER_TYPE_INDEX, 0,
                                           RTC_FORMAT_UINT3, 12, 2);
    float hx = (float)(sz[0] / 2), hy = (float)(sz[1] / 2);
    const float v[12] = {-hx, -hy, 0, hx, -hy, 0, hx, hy, 0, -hx, hy, 0};
    const uint32_t t[6] = {0, 1, 2, 0, 2, 3};
    memcpy(p, v, sizeof v);
    memcpy(ix, t, sizeof t);
    *ntris += 2;
    return g;
}

/* The scene's one sphere, as Tessera builds it; it outlives the scenes,
 * and every build of the scene sets it again. */
static rt_object the_sphere;
static int have_sphere;

static RTCGeometry make_sphere(RTCDevice dev, json_t *o)
{
    double c[3] = {0, 0, 0};
    if (json_object_get(o, "center"))
        vec(o, "center", c);
    if (json_object_get(o, "transform"))
        die("%s", "a sphere with a transform is not supported");
    if (have_sphere++)
        die("%s", "more than one sphere is not supported");
    the_sphere.kind = RT_OBJ_SPHERE;
    the_sphere.center = v3((float)c[0], (float)c[1], (float)c[2]);
    the_sphere.radius = (float)num(o, "radius", 1);
    RTCGeometry g = sphere_geometry(dev, &the_sphere);
    if (!g)
        die("%s", "cannot create the sphere");
    return g;
}

/* Builds the scene's objects into a committed Embree scene. */
static RTCScene build_scene(RTCDevice dev, json_t *doc, const char *dir,
                            int robust, enum RTCBuildQuality quality,
                            uint64_t *ntris, double *build_s)
{
    json_t *objs = json_object_get(doc, "objects");
    RTCScene scn = rtcNewScene(dev);
    size_t i;
    json_t *o;

    if (robust)
        rtcSetSceneFlags(scn, RTC_SCENE_FLAG_ROBUST);
    rtcSetSceneBuildQuality(scn, quality);
    *ntris = 0;
    have_sphere = 0;            /* each build reads the scene afresh */
    double t0 = now();
    json_array_foreach(objs, i, o) {
        const char *type = json_string_value(json_object_get(o, "type"));
        RTCGeometry g;

        if (!type)
            die("%s", "an object without a type");
        if (!strcmp(type, "plane")) {
            g = make_plane(dev, o, ntris);
        } else if (!strcmp(type, "sphere")) {
            g = make_sphere(dev, o);
        } else if (!strcmp(type, "mesh")) {
            const char *file = json_string_value(json_object_get(o, "file"));
            json_t *tf = json_object_get(o, "transform");
            double t[3] = {0, 0, 0};
            char path[4096];

            if (!file)
                die("%s", "the probe handles binary meshes (\"file\") only");
            if (tf)
                vec(tf, "translate", t);
            snprintf(path, sizeof path, "%s/%s", dir, file);
            double tl = now();
            g = load_mesh(dev, path, t, ntris);
            t0 += now() - tl;               /* reading is not building */
        } else {
            die("object type %s is not supported", type);
        }
        rtcCommitGeometry(g);
        rtcAttachGeometryByID(scn, g, (unsigned)i);
        rtcReleaseGeometry(g);
    }
    rtcCommitScene(scn);
    *build_s = now() - t0;
    if (rtcGetDeviceError(dev) != RTC_ERROR_NONE)
        die("%s", "Embree reported an error while building");
    return scn;
}

/* --- tracing --------------------------------------------------------- */

/* The camera ray through the centre of pixel (px, py), as camera.c has it. */
static void ray_dir(const job *j, int px, int py, float *d)
{
    const camera *c = j->cam;
    float fx = (float)px + 0.5f, fy = (float)py + 0.5f;
    float x = (2.0f * fx / (float)j->width - 1.0f) * c->tan_half;
    float y = (1.0f - 2.0f * fy / (float)j->height) * c->tan_half *
              (float)j->height / (float)j->width;
    float l = 0;
    for (int k = 0; k < 3; k++) {
        d[k] = c->right[k] * x + c->up[k] * y + c->fwd[k];
        l += d[k] * d[k];
    }
    l = 1.0f / sqrtf(l);
    for (int k = 0; k < 3; k++)
        d[k] *= l;
}

static void setup1(const job *j, struct RTCRayHit *rh, int px, int py)
{
    float d[3];
    ray_dir(j, px, py, d);
    rh->ray.org_x = j->cam->pos[0];
    rh->ray.org_y = j->cam->pos[1];
    rh->ray.org_z = j->cam->pos[2];
    rh->ray.dir_x = d[0];
    rh->ray.dir_y = d[1];
    rh->ray.dir_z = d[2];
    rh->ray.tnear = 0.0f;
    rh->ray.tfar = INFINITY;
    rh->ray.time = 0.0f;
    rh->ray.mask = 0xffffffffu;
    rh->ray.id = 0;
    rh->ray.flags = 0;
    rh->hit.geomID = RTC_INVALID_GEOMETRY_ID;
    rh->hit.instID[0] = RTC_INVALID_GEOMETRY_ID;
}

/* Packet of BW x BH pixels at (x, y); lanes outside the frame are invalid.
 * A macro over the two packet widths keeps the loops identical. */
#define TRACE_PACKET(N, BW, BH, RAYHIT, FN)                                   \
    do {                                                                      \
        struct RAYHIT rh;                                                     \
        int valid[N];                                                         \
        for (int l = 0; l < N; l++) {                                         \
            int px = x + l % BW, py = y + l / BW;                             \
            float d[3];                                                       \
            valid[l] = (px < x1 && py < y1) ? -1 : 0;                         \
            ray_dir(j, px < x1 ? px : x1 - 1, py < y1 ? py : y1 - 1, d);      \
            rh.ray.org_x[l] = j->cam->pos[0];                                 \
            rh.ray.org_y[l] = j->cam->pos[1];                                 \
            rh.ray.org_z[l] = j->cam->pos[2];                                 \
            rh.ray.dir_x[l] = d[0];                                           \
            rh.ray.dir_y[l] = d[1];                                           \
            rh.ray.dir_z[l] = d[2];                                           \
            rh.ray.tnear[l] = 0.0f;                                           \
            rh.ray.tfar[l] = INFINITY;                                        \
            rh.ray.time[l] = 0.0f;                                            \
            rh.ray.mask[l] = 0xffffffffu;                                     \
            rh.ray.id[l] = 0;                                                 \
            rh.ray.flags[l] = 0;                                              \
            rh.hit.geomID[l] = RTC_INVALID_GEOMETRY_ID;                       \
            rh.hit.instID[0][l] = RTC_INVALID_GEOMETRY_ID;                    \
        }                                                                     \
        FN(valid, j->scn, &ctx, &rh);                                         \
        for (int l = 0; l < N; l++)                                           \
            hits += valid[l] && rh.hit.geomID[l] != RTC_INVALID_GEOMETRY_ID;  \
    } while (0)

static void *worker(void *arg)
{
    job *j = arg;
    struct RTCIntersectContext ctx;
    struct RTCRayHit *row = NULL;
    unsigned long long hits = 0;

    _MM_SET_FLUSH_ZERO_MODE(_MM_FLUSH_ZERO_ON);
    _MM_SET_DENORMALS_ZERO_MODE(_MM_DENORMALS_ZERO_ON);
    rtcInitIntersectContext(&ctx);
    if (j->mode == MODE_STREAM) {
        ctx.flags = RTC_INTERSECT_CONTEXT_FLAG_COHERENT;
        size_t bytes = (sizeof *row * (size_t)j->tile + 63) & ~(size_t)63;
        row = aligned_alloc(64, bytes);
        if (!row)
            die("%s", "out of memory");
    }
    for (;;) {
        int t = atomic_fetch_add(&j->next, 1);
        if (t >= j->ntiles)
            break;
        int x0 = (t % j->tiles_x) * j->tile, y0 = (t / j->tiles_x) * j->tile;
        int x1 = x0 + j->tile < j->width ? x0 + j->tile : j->width;
        int y1 = y0 + j->tile < j->height ? y0 + j->tile : j->height;

        switch (j->mode) {
        case MODE_SINGLE:
            for (int y = y0; y < y1; y++)
                for (int x = x0; x < x1; x++) {
                    struct RTCRayHit rh;
                    setup1(j, &rh, x, y);
                    rtcIntersect1(j->scn, &ctx, &rh);
                    hits += rh.hit.geomID != RTC_INVALID_GEOMETRY_ID;
                }
            break;
        case MODE_PACKET8:
            for (int y = y0; y < y1; y += 2)
                for (int x = x0; x < x1; x += 4)
                    TRACE_PACKET(8, 4, 2, RTCRayHit8, rtcIntersect8);
            break;
        case MODE_PACKET16:
            for (int y = y0; y < y1; y += 4)
                for (int x = x0; x < x1; x += 4)
                    TRACE_PACKET(16, 4, 4, RTCRayHit16, rtcIntersect16);
            break;
        case MODE_STREAM:
            for (int y = y0; y < y1; y++) {
                int n = x1 - x0;
                for (int i = 0; i < n; i++)
                    setup1(j, &row[i], x0 + i, y);
                rtcIntersect1M(j->scn, &ctx, row, (unsigned)n, sizeof *row);
                for (int i = 0; i < n; i++)
                    hits += row[i].hit.geomID != RTC_INVALID_GEOMETRY_ID;
            }
            break;
        default:
            break;
        }
    }
    free(row);
    atomic_fetch_add(&j->hits, hits);
    return NULL;
}

/* One pass over the frame; returns the wall time in seconds. */
static double run_once(job *j, int threads)
{
    pthread_t tid[PROBE_MAX_THREADS];

    atomic_store(&j->next, 0);
    atomic_store(&j->hits, 0);
    double t0 = now();
    for (int i = 0; i < threads; i++)
        if (pthread_create(&tid[i], NULL, worker, j) != 0)
            die("%s", "cannot start a thread");
    for (int i = 0; i < threads; i++)
        pthread_join(tid[i], NULL);
    return now() - t0;
}

static int cmp_double(const void *a, const void *b)
{
    double x = *(const double *)a, y = *(const double *)b;
    return (x > y) - (x < y);
}

/* Runs mode with `threads` threads `reps` times and prints a JSON member. */
static void measure(job *j, enum mode m, int threads, int reps, int robust,
                    const char *quality, int *first)
{
    double t[PROBE_MAX_REPS];

    j->mode = m;
    run_once(j, threads);                   /* warm caches and pages */
    for (int r = 0; r < reps; r++)
        t[r] = run_once(j, threads);
    qsort(t, (size_t)reps, sizeof t[0], cmp_double);
    double rays = (double)j->width * (double)j->height;
    printf("%s\n    {\"mode\": \"%s\", \"threads\": %d, \"robust\": %s, "
           "\"quality\": \"%s\", \"median_mrays\": %.3f, \"best_mrays\": %.3f, "
           "\"median_s\": %.6f, \"hits\": %llu}",
           *first ? "" : ",", mode_names[m], threads,
           robust ? "true" : "false", quality,
           rays / t[reps / 2] * 1e-6, rays / t[0] * 1e-6, t[reps / 2],
           (unsigned long long)atomic_load(&j->hits));
    *first = 0;
}

static int arg_int(const char *opt, const char *v, int lo, int hi)
{
    char *end;
    long x;

    if (!v)
        die("%s needs a value", opt);
    errno = 0;
    x = strtol(v, &end, 10);
    if (errno || *end || end == v || x < lo || x > hi)
        die("%s: value out of range", opt);
    return (int)x;
}

int main(int argc, char **argv)
{
    const char *path = NULL;
    int width = 0, height = 0, reps = 3, tile = 64;
    int threads = (int)sysconf(_SC_NPROCESSORS_ONLN);

    for (int i = 1; i < argc; i++) {
        const char *a = argv[i], *v = i + 1 < argc ? argv[i + 1] : NULL;
        if (!strcmp(a, "--width")) width = arg_int(a, v, 1, 16384), i++;
        else if (!strcmp(a, "--height")) height = arg_int(a, v, 1, 16384), i++;
        else if (!strcmp(a, "--threads")) threads = arg_int(a, v, 1, PROBE_MAX_THREADS), i++;
        else if (!strcmp(a, "--reps")) reps = arg_int(a, v, 1, PROBE_MAX_REPS), i++;
        else if (!strcmp(a, "--tile")) tile = arg_int(a, v, 4, 1024), i++;
        else if (a[0] == '-') die("unknown option %s (see the comment in bench/probe.c)", a);
        else if (!path) path = a;
        else die("more than one scene given: %s", a);
    }
    if (!path)
        die("%s", "usage: bench-probe SCENE.json [--width W] [--height H] "
            "[--threads N] [--reps R] [--tile T]");
    if (threads < 1)
        threads = 1;

    json_error_t jerr;
    json_t *doc = json_load_file(path, 0, &jerr);
    if (!doc)
        die("cannot parse %s", path);
    json_t *render = json_object_get(doc, "render");
    if (!width)
        width = (int)json_integer_value(json_object_get(render, "width"));
    if (!height)
        height = (int)json_integer_value(json_object_get(render, "height"));
    if (width < 1 || height < 1)
        die("%s: no render.width/height; give --width and --height", path);

    char dir[4096];
    snprintf(dir, sizeof dir, "%s", path);
    char *slash = strrchr(dir, '/');
    if (slash)
        *slash = '\0';
    else
        snprintf(dir, sizeof dir, ".");

    camera cam;
    camera_setup(json_object_get(doc, "camera"), &cam);
    RTCDevice dev = rtcNewDevice(NULL);
    if (!dev)
        die("%s", "cannot create the Embree device");

    uint64_t ntris;
    double build_s, build_plain_s, build_low_s;
    RTCScene robust = build_scene(dev, doc, dir, 1, RTC_BUILD_QUALITY_MEDIUM,
                                  &ntris, &build_s);
    RTCScene plain = build_scene(dev, doc, dir, 0, RTC_BUILD_QUALITY_MEDIUM,
                                 &ntris, &build_plain_s);
    RTCScene low = build_scene(dev, doc, dir, 1, RTC_BUILD_QUALITY_LOW,
                               &ntris, &build_low_s);

    job j = {.cam = &cam, .width = width, .height = height, .tile = tile};
    j.tiles_x = (width + tile - 1) / tile;
    j.ntiles = j.tiles_x * ((height + tile - 1) / tile);

    printf("{\"scene\": \"%s\", \"width\": %d, \"height\": %d, "
           "\"triangles\": %llu, \"threads\": %d, \"reps\": %d, "
           "\"embree\": \"%s\", \"build_s\": %.6f, \"build_plain_s\": %.6f, "
           "\"build_low_s\": %.6f, \"runs\": [",
           path, width, height, (unsigned long long)ntris, threads, reps,
           RTC_VERSION_STRING, build_s, build_plain_s, build_low_s);
    int first = 1;
    j.scn = robust;
    for (int m = 0; m < MODE_COUNT; m++) {
        measure(&j, (enum mode)m, 1, reps, 1, "medium", &first);
        if (threads > 1)
            measure(&j, (enum mode)m, threads, reps, 1, "medium", &first);
    }
    j.scn = plain;
    measure(&j, MODE_SINGLE, 1, reps, 0, "medium", &first);
    if (threads > 1)
        measure(&j, MODE_SINGLE, threads, reps, 0, "medium", &first);
    j.scn = low;
    measure(&j, MODE_SINGLE, threads, reps, 1, "low", &first);
    printf("\n]}\n");

    rtcReleaseScene(low);
    rtcReleaseScene(robust);
    rtcReleaseScene(plain);
    rtcReleaseDevice(dev);
    json_decref(doc);
    return 0;
}
