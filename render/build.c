/*
 * build.c -- turns a scene description into an Embree scene.
 *
 * Owns the process-wide Embree device (created once, on first use) and the
 * life cycle of struct rt_scene: rt_scene_load parses (scene.c), then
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

#include "rt.h"

static RTCDevice device;
static pthread_once_t device_once = PTHREAD_ONCE_INIT;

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

static void device_init(void)
{
    device = rtcNewDevice(NULL);
    if (device)
        rtcSetDeviceErrorFunction(device, embree_error, NULL);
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
    pthread_once(&device_once, device_init);
    if (!device) {
        snprintf(err->msg, sizeof err->msg,
                 "cannot create the Embree device (unsupported CPU?)");
        return -1;
    }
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

const char *rt_version(void)
{
    return "tessera 0.1.0 (embree " RTC_VERSION_STRING ")";
}
