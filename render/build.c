/*
 * build.c -- turns a scene description into an Embree scene.
 *
 * Owns the process-wide Embree device (created once: by rt_device_init with
 * the user's configuration, or on first use with Embree's defaults), the
 * name of the ISA level its kernels run at, and the life cycle of struct
 * rt_scene: rt_scene_load parses (scene.c), then
 * attaches one Embree geometry per object, with geomID equal to the object's
 * index, and commits the BVH. Meshes share their vertex and index arrays with
 * Embree (no copy); analytic spheres are user geometry (sphere.c).
 *
 * It does not shade (trace.c) and does not read files (the caller's resolve
 * callback does).
 */
#include <pthread.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "limits.h"
#include "rt.h"

/* The last Embree error of the process. Embree reports through a callback
 * without a per-call context; builds are rare, so one slot with a lock is
 * enough to turn a failure into a message. */
static pthread_mutex_t embree_err_lock = PTHREAD_MUTEX_INITIALIZER;
static char embree_err[256];

static void embree_error(void *user, enum RTCError code, const char *str)
{
    pthread_mutex_lock(&embree_err_lock);
    snprintf(embree_err, sizeof embree_err, "embree error %d: %s",
             (int)code, str ? str : "(no message)");
    pthread_mutex_unlock(&embree_err_lock);
}

static RTCDevice device;
static pthread_mutex_t device_lock = PTHREAD_MUTEX_INITIALIZER;
static char device_cfg[RT_MAX_EMBREE_CONFIG + 1];
static const char *device_isa = "none";

/*
 * Embree's ISA levels, narrowest first, with the CPU features each needs.
 * Debian's libembree3 carries kernels for every one of them (its verbose
 * start-up lists SSE2 SSE4.2 AVX AVX2 AVX512 as "compile time enabled"),
 * and Embree runs the widest level the CPU has, or the one `isa=` names,
 * capped by `max_isa=`. The same rule here names the level for users
 * (tesserad --version, --stats-json) and refuses a level the CPU lacks
 * before Embree would (it would only say "CPU does not support selected
 * ISA").
 */
enum { ISA_SSE2, ISA_SSE42, ISA_AVX, ISA_AVX2, ISA_AVX512, ISA_N };
static const char *const isa_names[ISA_N] = {"sse2", "sse4.2", "avx", "avx2", "avx512"};

static int cpu_isa(void)
{
    __builtin_cpu_init();
    if (__builtin_cpu_supports("avx512f") && __builtin_cpu_supports("avx512dq") &&
        __builtin_cpu_supports("avx512cd") && __builtin_cpu_supports("avx512bw") &&
        __builtin_cpu_supports("avx512vl") && __builtin_cpu_supports("avx2") &&
        __builtin_cpu_supports("fma") && __builtin_cpu_supports("bmi2"))
        return ISA_AVX512;
    if (__builtin_cpu_supports("avx2") && __builtin_cpu_supports("fma") &&
        __builtin_cpu_supports("bmi") && __builtin_cpu_supports("bmi2"))
        return ISA_AVX2;
    if (__builtin_cpu_supports("avx"))
        return ISA_AVX;
    if (__builtin_cpu_supports("sse4.2") && __builtin_cpu_supports("popcnt"))
        return ISA_SSE42;
    return ISA_SSE2;
}

/* Embree's spellings of an ISA level (its string_to_cpufeatures), or -1. */
static int isa_parse(const char *s, size_t n)
{
    static const struct { const char *name; int isa; } names[] = {
        {"sse2", ISA_SSE2}, {"sse4.2", ISA_SSE42}, {"sse42", ISA_SSE42},
        {"avx", ISA_AVX}, {"avx2", ISA_AVX2}, {"avx512", ISA_AVX512},
    };
    for (size_t i = 0; i < sizeof names / sizeof names[0]; i++)
        if (strlen(names[i].name) == n && !strncmp(names[i].name, s, n))
            return names[i].isa;
    return -1;
}

/*
 * Checks an Embree device configuration ("isa=avx2,threads=2": settings
 * separated by commas or blanks) and works out the ISA level it selects.
 * Embree itself ignores what it does not know and takes a misspelt ISA for
 * SSE2, so a typo would silently change the kernels: here an unknown key or
 * ISA name is an error. Returns the level, or -1 with err filled.
 */
static int config_isa(const char *cfg, rt_error *err)
{
    static const char *const known[] = {
        "threads", "user_threads", "set_affinity", "start_threads", "isa",
        "max_isa", "hugepages", "enable_selockmemoryprivilege", "verbose",
        "frequency_level", "tessellation_cache_size",
    };
    int have = cpu_isa(), want = have, cap = ISA_N - 1;
    const char *p = cfg;

    if (strlen(cfg) > RT_MAX_EMBREE_CONFIG) {
        snprintf(err->msg, sizeof err->msg, "longer than %d bytes",
                 RT_MAX_EMBREE_CONFIG);
        return -1;
    }
    while (*p) {
        size_t n = strcspn(p, ", \t");
        if (n == 0) {
            p++;
            continue;
        }
        const char *eq = memchr(p, '=', n);
        size_t kn = eq ? (size_t)(eq - p) : n, i;
        for (i = 0; i < sizeof known / sizeof known[0]; i++)
            if (strlen(known[i]) == kn && !strncmp(known[i], p, kn))
                break;
        if (i == sizeof known / sizeof known[0] || !eq || eq + 1 == p + n) {
            snprintf(err->msg, sizeof err->msg, "expected KEY=VALUE "
                     "with KEY one of threads, user_threads, set_affinity, "
                     "start_threads, isa, max_isa, hugepages, verbose, "
                     "frequency_level, tessellation_cache_size; got '%.*s'",
                     (int)n, p);
            return -1;
        }
        if (!strcmp(known[i], "isa") || !strcmp(known[i], "max_isa")) {
            int v = isa_parse(eq + 1, (size_t)(p + n - eq - 1));
            if (v < 0) {
                snprintf(err->msg, sizeof err->msg, "%s: expected "
                         "sse2, sse4.2, avx, avx2 or avx512, got '%.*s'", known[i],
                         (int)(p + n - eq - 1), eq + 1);
                return -1;
            }
            if (known[i][0] == 'i')
                want = v;
            else
                cap = v;
        }
        p += n;
    }
    if (want > cap)
        want = cap;
    if (want > have) {
        snprintf(err->msg, sizeof err->msg, "isa=%s: this CPU runs "
                 "at most %s", isa_names[want], isa_names[have]);
        return -1;
    }
    return want;
}

static int device_open(const char *cfg, rt_error *err)
{
    int isa = config_isa(cfg, err);
    if (isa < 0)
        return -1;
    device = rtcNewDevice(cfg);
    if (!device) {
        snprintf(err->msg, sizeof err->msg, "cannot create the Embree device "
                 "with '%s' (embree error %d)", cfg, (int)rtcGetDeviceError(NULL));
        return -1;
    }
    rtcSetDeviceErrorFunction(device, embree_error, NULL);
    snprintf(device_cfg, sizeof device_cfg, "%s", cfg);
    device_isa = isa_names[isa];
    return 0;
}

int rt_device_init(const char *cfg, rt_error *err)
{
    int rc = 0;

    err->msg[0] = '\0';
    if (!cfg)
        cfg = "";
    pthread_mutex_lock(&device_lock);
    if (!device)
        rc = device_open(cfg, err);
    else if (strcmp(cfg, device_cfg) != 0) {
        snprintf(err->msg, sizeof err->msg, "the Embree device already runs with "
                 "'%s'; a new configuration takes a restart", device_cfg);
        rc = -1;
    }
    pthread_mutex_unlock(&device_lock);
    return rc;
}

/* The device, made with Embree's defaults if rt_device_init was not called
 * first; NULL with err filled when it cannot be made. It never changes once
 * made, so the caller may keep using it without the lock. */
static RTCDevice device_get(rt_error *err)
{
    pthread_mutex_lock(&device_lock);
    if (!device)
        (void)device_open("", err);
    RTCDevice d = device;
    pthread_mutex_unlock(&device_lock);
    return d;
}

int rt_device_check(const char *cfg, rt_error *err)
{
    err->msg[0] = '\0';
    return config_isa(cfg ? cfg : "", err) < 0 ? -1 : 0;
}

const char *rt_device_isa(void)
{
    pthread_mutex_lock(&device_lock);
    const char *isa = device_isa;
    pthread_mutex_unlock(&device_lock);
    return isa;
}

static double now(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)ts.tv_sec + (double)ts.tv_nsec * 1e-9;
}

static int fail_embree(rt_error *err, const char *what)
{
    pthread_mutex_lock(&embree_err_lock);
    snprintf(err->msg, sizeof err->msg, "%s: %s", what,
             embree_err[0] ? embree_err : "embree reported no reason");
    pthread_mutex_unlock(&embree_err_lock);
    return -1;
}

/*
 * Embree's BVH quality for d. A big mesh seen by few camera rays (a 1-spp
 * preview of a million triangles) spends more time in a careful build than
 * the better tree saves its rays: the fast Morton build wins there. The
 * choice depends only on the scene and its overrides, so the one-shot and
 * the daemon build the same tree for the same job.
 */
static enum RTCBuildQuality build_quality(const rt_desc *d)
{
    uint64_t camera_rays = (uint64_t)d->width * (uint64_t)d->height * (uint64_t)d->spp;
    if (d->ntriangles > 200000 && camera_rays < 4 * d->ntriangles)
        return RTC_BUILD_QUALITY_LOW;
    return RTC_BUILD_QUALITY_MEDIUM;
}

/* Attaches object i of d to scn. Returns 0, or -1 with err filled. */
static int attach_object(RTCScene scn, const rt_desc *d, uint32_t i,
                         rt_error *err)
{
    const rt_object *o = &d->objects[i];
    RTCGeometry g;

    if (o->kind == RT_OBJ_SPHERE) {
        g = sphere_geometry(device, o);
        if (!g)
            return fail_embree(err, "creating a sphere");
    } else {
        if (o->mesh.ntris == 0)
            return 0;       /* nothing to hit; the ID stays unused */
        g = rtcNewGeometry(device, RTC_GEOMETRY_TYPE_TRIANGLE);
        if (!g)
            return fail_embree(err, "creating a mesh");
        rtcSetSharedGeometryBuffer(g, RTC_BUFFER_TYPE_VERTEX, 0,
                                   RTC_FORMAT_FLOAT3, o->mesh.pos, 0,
                                   3 * sizeof(float), o->mesh.nverts);
        rtcSetSharedGeometryBuffer(g, RTC_BUFFER_TYPE_INDEX, 0,
                                   RTC_FORMAT_UINT3, o->mesh.idx, 0,
                                   3 * sizeof(uint32_t), o->mesh.ntris);
    }
    rtcCommitGeometry(g);
    rtcAttachGeometryByID(scn, g, i);
    rtcReleaseGeometry(g);      /* the scene holds its own reference */
    if (rtcGetDeviceError(device) != RTC_ERROR_NONE)
        return fail_embree(err, "attaching geometry");
    return 0;
}

static int load(const char *json, size_t len, const char *name,
                rt_resolve_fn resolve, void *resolve_ctx,
                const rt_overrides *ov, int build, rt_scene **out,
                rt_load_times *times, rt_error *err)
{
    rt_scene *s = NULL;
    double t0 = now(), t1;

    *out = NULL;
    err->msg[0] = '\0';
    if (!device_get(err))
        return -1;
    s = calloc(1, sizeof *s);
    if (!s) {
        snprintf(err->msg, sizeof err->msg, "out of memory");
        return -1;
    }
    if (scene_parse(json, len, name, resolve, resolve_ctx, ov, &s->d, err) < 0)
        goto fail;
    t1 = now();
    if (!build) {
        *out = s;
        return 0;
    }

    s->scn = rtcNewScene(device);
    if (!s->scn) {
        fail_embree(err, "creating the scene");
        goto fail;
    }
    /* Robust mode: rays passing exactly through shared edges and vertices
     * never slip between two triangles (no pinholes in closed meshes). */
    rtcSetSceneFlags(s->scn, RTC_SCENE_FLAG_ROBUST);
    rtcSetSceneBuildQuality(s->scn, build_quality(&s->d));
    for (uint32_t i = 0; i < s->d.nobjects; i++)
        if (attach_object(s->scn, &s->d, i, err) < 0)
            goto fail;
    rtcCommitScene(s->scn);
    if (rtcGetDeviceError(device) != RTC_ERROR_NONE) {
        fail_embree(err, "building the BVH");
        goto fail;
    }
    if (times) {
        times->parse = t1 - t0;
        times->build = now() - t1;
    }
    *out = s;
    return 0;
fail:
    rt_scene_free(s);
    return -1;
}

int rt_scene_load(const char *json, size_t len, const char *name,
                  rt_resolve_fn resolve, void *resolve_ctx,
                  const rt_overrides *ov, rt_scene **out,
                  rt_load_times *times, rt_error *err)
{
    return load(json, len, name, resolve, resolve_ctx, ov, 1, out, times, err);
}

int rt_scene_check(const char *json, size_t len, const char *name,
                   rt_resolve_fn resolve, void *resolve_ctx,
                   const rt_overrides *ov, rt_scene **out, rt_error *err)
{
    return load(json, len, name, resolve, resolve_ctx, ov, 0, out, NULL, err);
}

void rt_scene_free(rt_scene *s)
{
    if (!s)
        return;
    if (s->scn)
        rtcReleaseScene(s->scn);
    scene_desc_free(&s->d);
    free(s);
}

int rt_scene_width(const rt_scene *s) { return s->d.width; }
int rt_scene_height(const rt_scene *s) { return s->d.height; }
int rt_scene_spp(const rt_scene *s) { return s->d.spp; }
int rt_scene_depth(const rt_scene *s) { return s->d.depth; }
uint64_t rt_scene_triangles(const rt_scene *s) { return s->d.ntriangles; }

/* Measured as the peak RSS of `tesserad render` (one thread, 64x48) less
 * that of scenes/tiny.json: 141 MB for 1M mesh triangles, 573 MB for 4M,
 * so ~145 bytes a triangle with its BVH, vertices and mapped file; objects
 * other than meshes cost a BVH node and their parameters. Rounded up. */
#define MEM_PER_TRIANGLE    150u
#define MEM_PER_OBJECT      256u
#define MEM_BASE            (1u << 20)

uint64_t rt_scene_memory(const rt_scene *s)
{
    return MEM_BASE + MEM_PER_TRIANGLE * s->d.ntriangles +
           (uint64_t)MEM_PER_OBJECT * s->d.nobjects;
}

const char *rt_version(void)
{
    return "tessera 0.1.0 (embree " RTC_VERSION_STRING ")";
}
