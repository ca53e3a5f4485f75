/*
 * worker.c -- the render workers (jobs_int.h): each takes the next piece of
 * work from the scheduler (sched.c) -- a job's scene to build, or one of
 * its tiles -- renders the tile, encodes it as an EXR chunk and appends it
 * to the job's tile log in the spool, and announces the change to the
 * event loop. Workers never touch a socket.
 */
#define _GNU_SOURCE     /* sync_file_range */
#include <errno.h>
#include <fcntl.h>
#include <inttypes.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/mman.h>
#include <sys/stat.h>
#include <unistd.h>

#include "daemon/jobs_int.h"
#include "daemon/log.h"
#include "exrio/exrio.h"
#include "render/render.h"

/* Starts j's run clock once it has a scene and a worker; a queued job
 * becomes running. Called with J.lock held; returns 1 when the metadata
 * changed and must be saved (after unlocking). */
static int worker_begin_run(job *j)
{
    int changed = 0;
    if (j->run_start == 0) {
        j->cursor = 0;
        j->run_start = jobs_mono();
        j->run_elapsed_base = j->m.elapsed_ms;
        j->run_tiles = 0;
    }
    if (j->m.state == PROTO_JOB_QUEUED) {
        j->m.state = PROTO_JOB_RUNNING;
        if (!j->m.started_ms)
            j->m.started_ms = jobs_now_ms();
        changed = 1;
        log_info("job %" PRIu64 " started: %s, %dx%d, %u spp, %u of %u tiles "
                 "to render", j->m.id, j->m.scene_name, j->m.info.width,
                 j->m.info.height, j->m.spp,
                 j->ntiles - spool_tiles_count(j->tiles), j->ntiles);
        job_changed(j);
        job_account(j);
    }
    return changed;
}

int worker_resolve(void *ctx, const char *name, const void **data,
                          size_t *size, rt_error *err)
{
    upload_map *u = ctx;
    uint64_t off = u->m->scene_size;
    for (uint32_t i = 0; i < u->m->nattach; i++) {
        if (!strcmp(u->m->attach_name[i], name)) {
            if (off + u->m->attach_size[i] > u->size)
                break;
            *data = u->base + off;
            *size = (size_t)u->m->attach_size[i];
            return 0;
        }
        off += u->m->attach_size[i];
    }
    snprintf(err->msg, sizeof err->msg, "%s: no attachment of that name was "
             "uploaded with the job", name);
    return -1;
}

/* Maps an upload file; returns the base or NULL with err. */
uint8_t *worker_map_upload(const char *path, size_t *size, char *err,
                           size_t errlen)
{
    int fd = open(path, O_RDONLY | O_CLOEXEC);
    struct stat st;
    if (fd < 0 || fstat(fd, &st) < 0) {
        snprintf(err, errlen, "%s: %s", path, strerror(errno));
        if (fd >= 0)
            close(fd);
        return NULL;
    }
    *size = (size_t)st.st_size;
    if (*size == 0) {
        close(fd);
        snprintf(err, errlen, "%s: empty upload", path);
        return NULL;
    }
    /* A fresh upload is fsynced once its scene is built, before ACCEPTED:
     * starting its write-back here lets the disk work during the build
     * (a 24 MB mesh: that fsync drops from ~9 ms to under 1 ms). A hint;
     * an upload already on disk has nothing to write. */
    sync_file_range(fd, 0, 0, SYNC_FILE_RANGE_WRITE);
    void *p = mmap(NULL, *size, PROT_READ, MAP_PRIVATE, fd, 0);
    close(fd);
    if (p == MAP_FAILED) {
        snprintf(err, errlen, "%s: %s", path, strerror(errno));
        return NULL;
    }
    return p;
}

rt_overrides worker_overrides(const spool_meta *m)
{
    rt_overrides ov = {m->ov_width, m->ov_height, m->ov_spp, m->ov_depth};
    return ov;
}

/* Builds j's scene (worker thread, without the lock). */
static rt_scene *load_scene(job *j, rt_error *err)
{
    char path[PATH_MAX + 64];
    size_t size;
    rt_scene *s = NULL;
    spool_upload_path(J.sp, j->m.id, path, sizeof path);
    uint8_t *base = worker_map_upload(path, &size, err->msg, sizeof err->msg);
    if (!base)
        return NULL;
    upload_map u = {&j->m, base, size};
    rt_overrides ov = worker_overrides(&j->m);
    if (j->m.scene_size > size)
        snprintf(err->msg, sizeof err->msg, "upload shorter than its scene");
    else
        rt_scene_load((const char *)base, j->m.scene_size, j->m.scene_name,
                      worker_resolve, &u, &ov, &s, NULL, err);
    munmap(base, size);
    return s;
}

void *worker_main(void *arg)
{
    char err[512];
    exrio_encoder *enc = NULL;
    exrio_info enc_info = {0};
    float *buf = NULL;
    size_t bufcap = 0;

    pthread_mutex_lock(&J.lock);
    for (;;) {
        job *j;
        uint32_t t;
        enum work_kind kind = WORK_NONE;
        while (!J.stopping && (kind = sched_pick(&j, &t)) == WORK_NONE)
            pthread_cond_wait(&J.work, &J.lock);
        if (J.stopping)
            break;
        j->refs++;
        J.busy++;
        if (kind == WORK_LOAD) {
            rt_scene *dropped[8];
            int nd;
            if (sched_make_room(j, dropped, 8, &nd) < 0) {
                char why[200];
                snprintf(why, sizeof why, "waits for scene memory: its scene "
                         "needs ~%" PRIu64 " MiB, the scenes being rendered use "
                         "~%" PRIu64 " of the %" PRIu64 " MiB budget "
                         "(scene_memory)", sched_scene_mem(j) >> 20,
                         sched_mem_used(NULL) >> 20, J.cfg.scene_memory >> 20);
                log_info("job %" PRIu64 " blocked: %s", j->m.id, why);
                job_block(j, BLOCK_MEMORY, why);
            }
            if (nd || j->m.state == PROTO_JOB_BLOCKED) {
                int blocked = j->m.state == PROTO_JOB_BLOCKED;
                J.busy--;
                pthread_mutex_unlock(&J.lock);
                for (int k = 0; k < nd; k++)
                    rt_scene_free(dropped[k]);
                if (blocked)
                    job_save_meta(j);
                pthread_mutex_lock(&J.lock);
                job_unref(j);
                continue;   /* pick again: the lock was let go */
            }
            j->loading = 1;
            pthread_mutex_unlock(&J.lock);
            rt_error rerr;
            rt_scene *s = load_scene(j, &rerr);
            pthread_mutex_lock(&J.lock);
            j->loading = 0;
            int save = 0;
            if (!s) {
                if (job_active(j)) {
                    log_warnx("job %" PRIu64 " failed: %s", j->m.id, rerr.msg);
                    job_finish(j, PROTO_JOB_FAILED, rerr.msg);
                }
            } else if (!job_active(j)) {
                rt_scene_free(s);   /* cancelled while loading */
            } else if (sched_give_scene(j, s) < 0) {
                rt_scene_free(s);
                log_warnx("job %" PRIu64 " failed: out of memory", j->m.id);
                job_finish(j, PROTO_JOB_FAILED, "the server ran out of memory");
                save = 1;
            } else {
                save = worker_begin_run(j);
                job_changed(j);
                pthread_cond_broadcast(&J.work);
                uint64_t used = sched_mem_used(NULL);
                log_info("job %" PRIu64 ": scene built (~%" PRIu64 " MiB; "
                         "scenes in memory ~%" PRIu64 " of %" PRIu64 " MiB)",
                         j->m.id, sched_scene_mem(j) >> 20, used >> 20,
                         J.cfg.scene_memory >> 20);
            }
            /* ended now or while loading: a cancel left the upload to us */
            int ended = !job_active(j);
            J.busy--;
            if (save || ended) {
                pthread_mutex_unlock(&J.lock);
                job_save_meta(j);
                if (ended)
                    job_drop_upload(j);
                pthread_mutex_lock(&J.lock);
            }
            job_unref(j);
            continue;
        }

        /* WORK_TILE: the scene stays while ninflight > 0; a job whose
         * scene intake built starts with its first tile */
        int started = worker_begin_run(j);
        j->inflight[t] = 1;
        j->ninflight++;
        sched_tile_begin(j);
        rt_scene *scene = j->scene;
        exrio_info info = j->m.info;
        pthread_mutex_unlock(&J.lock);
        double t0 = jobs_mono();
        if (started)
            job_save_meta(j);

        int x0, y0, w, h, rc = 0;
        int tx = (int)t % exrio_tiles_x(&info), ty = (int)t / exrio_tiles_x(&info);
        exrio_tile_rect(&info, tx, ty, &x0, &y0, &w, &h);
        size_t need = (size_t)w * (size_t)h * 4;
        if (need > bufcap) {
            float *nb = realloc(buf, need * sizeof(float));
            if (!nb) {
                snprintf(err, sizeof err, "out of memory for a tile");
                rc = -1;
            } else {
                buf = nb;
                bufcap = need;
            }
        }
        if (rc == 0 && (!enc || memcmp(&enc_info, &info, sizeof info) != 0)) {
            exrio_encoder_free(enc);
            enc = exrio_encoder_new(&info, err, sizeof err);
            enc_info = info;
            if (!enc)
                rc = -1;
        }
        rt_stats st = {0};
        const uint8_t *chunk = NULL;
        size_t clen = 0;
        int aborted = 0;
        if (rc == 0) {
            aborted = rt_render_tile(scene, x0, y0, w, h, buf, &st, &j->abort) < 0;
            if (!aborted)
                rc = exrio_encode_tile(enc, tx, ty, buf, &chunk, &clen, err,
                                       sizeof err);
        }
        uint64_t rays = st.camera + st.shadow + st.reflection + st.refraction;
        /* a cancelled job's tile is dropped; a finished one is kept */
        int keep;
        pthread_mutex_lock(&J.lock);
        keep = job_active(j) && !aborted;
        pthread_mutex_unlock(&J.lock);
        if (rc == 0 && keep)
            rc = spool_tiles_append(j->tiles, t, rays, chunk, (uint32_t)clen,
                                    err, sizeof err);

        double tile_ms = (jobs_mono() - t0) * 1000.0;
        pthread_mutex_lock(&J.lock);
        j->inflight[t] = 0;
        j->ninflight--;
        sched_tile_end(j, tile_ms, rc == 0 && keep);
        if (rc == 0 && keep)
            j->m.render_ms += (uint64_t)(tile_ms + 0.5);
        J.busy--;
        int save = 0, done = 0;
        if (rc == SPOOL_FULL && job_active(j)) {
            /* not the job's fault: it waits for room, this tile again */
            if (j->m.state != PROTO_JOB_BLOCKED) {
                log_warnx("job %" PRIu64 " blocked: tile (%d,%d): %s", j->m.id,
                          tx, ty, err);
                job_block(j, BLOCK_DISK, "the spool's disk is full (No space left "
                      "on device); the job goes on when there is room again");
                save = 1;
            }
        } else if (rc < 0 && job_active(j)) {
            log_warnx("job %" PRIu64 " failed: tile (%d,%d): %s", j->m.id, tx, ty, err);
            job_finish(j, PROTO_JOB_FAILED, err);
            save = 1;
        } else if (rc == 0 && keep) {
            log_debug("job %" PRIu64 ": tile %u rendered (%zu bytes)", j->m.id, t, clen);
            j->m.rays += rays;
            j->run_tiles++;
            J.tiles_rendered++;
            J.rays += rays;
            if (job_active(j) && spool_tiles_count(j->tiles) == j->ntiles) {
                job_finish(j, PROTO_JOB_DONE, NULL);
                save = done = 1;
            }
            job_changed(j);
        }
        rt_scene *drop = NULL;
        if ((!job_active(j) || j->m.state == PROTO_JOB_BLOCKED) && j->ninflight == 0 &&
            j->scene)
            drop = sched_take_scene(j);   /* ended, or waits: its memory goes */
        int park = save && !job_active(j) && j->ninflight == 0;
        if (save || drop) {
            pthread_mutex_unlock(&J.lock);
            if (done) {
                spool_tiles_sync(j->tiles);
                log_info("job %" PRIu64 " done: %.3f s rendering, %" PRIu64
                         " rays", j->m.id, (double)j->m.elapsed_ms / 1000.0,
                         j->m.rays);
            }
            if (save)
                job_save_meta(j);
            if (save && !job_active(j))
                job_drop_upload(j);     /* it ended here: done or failed */
            if (park)
                spool_tiles_park(j->tiles);
            rt_scene_free(drop);
            pthread_mutex_lock(&J.lock);
        }
        job_unref(j);
    }
    pthread_mutex_unlock(&J.lock);
    exrio_encoder_free(enc);
    free(buf);
    return NULL;
}
