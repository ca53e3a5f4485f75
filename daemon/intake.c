/*
 * intake.c -- the intake thread (jobs_int.h): a submission's scene is
 * checked (and built, when it will run at once), its attachments copied in
 * from the client's files, its limits checked, and the job made durable in
 * the spool before it is acknowledged. Also the spool's disk budget: what
 * accepted jobs may still write, and the jobs blocked on a full disk.
 */
#define _GNU_SOURCE     /* copy_file_range */
#include <errno.h>
#include <fcntl.h>
#include <inttypes.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/mman.h>
#include <unistd.h>

#include "daemon/jobs_int.h"
#include "daemon/log.h"
#include "daemon/quota.h"
#include "exrio/exrio.h"
#include "render/render.h"

void jobs_submission_free(jobs_submission *s)
{
    if (!s)
        return;
    if (s->reserved)
        spool_release_upload(J.sp, s->reserved);
    for (uint32_t i = 0; i < s->nfiles; i++)
        close(s->files[i]);
    free(s);
}

/* Writes all n bytes of buf to fd at off, through short writes (a disk
 * filling up writes part, then fails with the real errno). 0, or -1. */
static int pwrite_all(int fd, const uint8_t *buf, size_t n, uint64_t off)
{
    while (n > 0) {
        ssize_t w = pwrite(fd, buf, n, (off_t)off);
        if (w < 0 && errno == EINTR)
            continue;
        if (w < 0)
            return -1;
        if (w == 0) {
            errno = ENOSPC;
            return -1;
        }
        buf += w;
        n -= (size_t)w;
        off += (uint64_t)w;
    }
    return 0;
}

/* Whether errno from a copy says the spool's side failed, not the file. */
static int spool_side(int e)
{
    return e == ENOSPC || e == EDQUOT || e == EFBIG || e == EROFS || e == EIO;
}

/* Copies n bytes of in, from its start, to out at off: in the kernel where
 * it can (copy_file_range; a reflink on file systems that share blocks),
 * else through a buffer. 0, or -1 with err, and *spool_failed set when the
 * spool's side failed (a full disk), clear when the client's file did. */
static int copy_in(int in, int out, uint64_t off, uint64_t n, const char *name,
                   int *spool_failed, char *err, size_t errlen)
{
    loff_t ioff = 0, ooff = (loff_t)off;
    uint64_t done = 0;
    uint8_t *buf = NULL;
    size_t cap = 256 * 1024;
    ssize_t k;

    *spool_failed = 0;
    while (done < n) {
        if (!buf) {
            k = copy_file_range(in, &ioff, out, &ooff, (size_t)(n - done), 0);
            /* not here (another file system, an old kernel, a seccomp
             * filter that answers EPERM): through a buffer instead */
            if (k < 0 && done == 0 && (errno == EXDEV || errno == EINVAL ||
                                       errno == EOPNOTSUPP || errno == ENOSYS ||
                                       errno == EPERM)) {
                if (!(buf = malloc(cap))) {
                    snprintf(err, errlen, "%s: out of memory", name);
                    return -1;
                }
                continue;
            }
        } else {
            k = pread(in, buf, n - done < cap ? (size_t)(n - done) : cap,
                      (off_t)done);
            if (k > 0 && pwrite_all(out, buf, (size_t)k, off + done) < 0) {
                *spool_failed = 1;
                snprintf(err, errlen, "%s: the spool cannot take it: %s", name,
                         strerror(errno));
                break;
            }
        }
        if (k < 0 && errno == EINTR)
            continue;
        if (k < 0) {
            /* copy_file_range's errno may be either side's */
            *spool_failed = !buf && spool_side(errno);
            snprintf(err, errlen, *spool_failed ? "%s: the spool cannot take it: %s"
                     : "%s: cannot copy the file: %s", name, strerror(errno));
            break;
        }
        if (k == 0) {
            snprintf(err, errlen, "%s: the file shrank while it was copied "
                     "(%" PRIu64 " of %" PRIu64 " bytes)", name, done, n);
            break;
        }
        done += (uint64_t)k;
    }
    free(buf);
    return done == n ? 0 : -1;
}

/* A SUBMIT with FILES: the attachments go into the upload file after the
 * scene JSON, from the client's files. 0, or -1 with *code and err:
 * BAD_REQUEST when a file changed under us or cannot be read, INTERNAL when
 * the spool failed (a full disk: the server's failure, not the client's). */
static int copy_files(jobs_submission *s, uint16_t *code, char *err, size_t errlen)
{
    const spool_meta *m = &s->meta;
    int64_t t0 = jobs_now_ms();
    *code = PROTO_E_INTERNAL;
    int out = open(s->upload_path, O_WRONLY | O_CLOEXEC);
    if (out < 0) {
        log_warn("upload: %s", s->upload_path);
        snprintf(err, errlen, "the spool cannot take the upload");
        return -1;
    }
    uint64_t off = m->scene_size;
    int rc = 0, spool_failed = 0;
    for (uint32_t i = 0; i < s->nfiles && rc == 0; i++) {
        rc = copy_in(s->files[i], out, off, m->attach_size[i], m->attach_name[i],
                     &spool_failed, err, errlen);
        off += m->attach_size[i];
    }
    if (rc < 0 && spool_failed)
        log_warnx("upload %s: %s", s->upload_path, err);
    if (rc < 0 && !spool_failed)
        *code = PROTO_E_BAD_REQUEST;
    if (close(out) < 0 && rc == 0) {
        log_warn("upload: %s", s->upload_path);
        snprintf(err, errlen, "the spool cannot take the upload");
        rc = -1;
    }
    for (uint32_t i = 0; i < s->nfiles; i++)
        close(s->files[i]);
    s->nfiles = 0;
    if (rc == 0)
        log_debug("%s: %" PRIu64 " bytes of attachments copied from the client's "
                  "files in %" PRId64 " ms", m->owner, off - m->scene_size,
                  jobs_now_ms() - t0);
    return rc;
}

static void reject(jobs_submission *s, uint16_t code, const char *msg)
{
    jobs_event *e = calloc(1, sizeof *e);
    spool_upload_drop(J.sp, s->upload_path);
    if (!e)
        return;
    e->kind = JOBS_EV_REJECTED;
    e->conn_id = s->conn_id;
    e->tag = s->tag;
    proto_err_set(&e->err, code, "%s", msg);
    pthread_mutex_lock(&J.lock);
    jobs_push_event(e, 1);
    pthread_mutex_unlock(&J.lock);
}

static void accept_event(jobs_submission *s, uint64_t id, int existing)
{
    jobs_event *e = calloc(1, sizeof *e);
    if (!e)
        return;
    e->kind = JOBS_EV_ACCEPTED;
    e->conn_id = s->conn_id;
    e->tag = s->tag;
    e->stream_flags = s->stream_flags;
    e->job_id = id;
    e->existing = existing;
    pthread_mutex_lock(&J.lock);
    jobs_push_event(e, 1);
    pthread_mutex_unlock(&J.lock);
}

/* Whether the job of m is within the per-job work limits (config
 * max_job_samples and max_job_output): 0, or -1 with err saying which and
 * by how much. */
static int work_check(const spool_meta *m, char *err, size_t errlen)
{
    quota q;
    quota_get(m->owner, &q);
    int64_t max_samples = q.max_job_samples;
    pthread_mutex_lock(&J.lock);
    uint64_t max_out = J.cfg.max_job_output;
    uint64_t max_mem = J.cfg.scene_memory;
    pthread_mutex_unlock(&J.lock);
    if (m->scene_memory > max_mem) {
        snprintf(err, errlen, "its scene needs ~%" PRIu64 " MiB to render "
                 "(%" PRIu64 " triangles and objects), more than this server's "
                 "scene memory of %" PRIu64 " MiB (scene_memory): split it, or "
                 "use fewer triangles", m->scene_memory >> 20,
                 (m->scene_memory - (1u << 20)) / 150, max_mem >> 20);
        return -1;
    }
    uint64_t samples = (uint64_t)m->info.width * (uint64_t)m->info.height * m->spp;
    int fl = m->info.pixel_type == EXRIO_FLOAT;
    uint64_t out = (uint64_t)m->info.width * (uint64_t)m->info.height * 4 * (fl ? 4 : 2);
    if (samples > (uint64_t)max_samples) {
        snprintf(err, errlen, "%dx%d at %u spp is %" PRIu64 " samples; this "
                 "server takes at most %" PRId64 " per job of %s (max_job_samples): "
                 "lower the resolution or the samples", m->info.width,
                 m->info.height, m->spp, samples, max_samples, m->owner);
        return -1;
    }
    if (out > max_out) {
        snprintf(err, errlen, "a %dx%d %s image is %" PRIu64 " MiB uncompressed; "
                 "this server takes at most %" PRIu64 " MiB per job "
                 "(max_job_output): %s", m->info.width, m->info.height,
                 fl ? "float" : "half", (out + (1u << 20) - 1) >> 20, max_out >> 20,
                 fl ? "use half floats, or a smaller image" : "use a smaller image");
        return -1;
    }
    return 0;
}

/* Bytes of the spool that j holds: its tile log, and its upload while it
 * may still render. With J.lock. */
static uint64_t spool_held(const job *j)
{
    uint64_t n = spool_tiles_bytes(j->tiles);
    if (job_active(j)) {
        n += j->m.scene_size;
        for (uint32_t i = 0; i < j->m.nattach; i++)
            n += j->m.attach_size[i];
    }
    return n;
}

/* Whether m's owner may spool this job (its upload, on disk already, and
 * its image at worst) within max_spool_per_user: 0, or -1 with err naming
 * the quota, its value and the use. */
static int user_spool_check(const spool_meta *m, uint64_t image, char *err,
                            size_t errlen)
{
    quota q;
    quota_get(m->owner, &q);
    if (!q.max_spool)
        return 0;
    uint64_t upload = m->scene_size, held = 0;
    for (uint32_t i = 0; i < m->nattach; i++)
        upload += m->attach_size[i];
    pthread_mutex_lock(&J.lock);
    for (job *j = J.head; j; j = j->next)
        if (!strcmp(j->m.owner, m->owner))
            held += spool_held(j);
    pthread_mutex_unlock(&J.lock);
    if (held + upload + image <= q.max_spool)
        return 0;
    snprintf(err, errlen, "%s's jobs hold %" PRIu64 " MiB of the spool and this "
             "one needs up to %" PRIu64 " MiB more; the limit is %" PRIu64 " MiB "
             "(max_spool_per_user): fetch finished jobs and let them expire, or "
             "cancel some", m->owner, held >> 20, (upload + image + (1u << 20) - 1) >> 20,
             q.max_spool >> 20);
    return -1;
}

static void intake_one(jobs_submission *s)
{
    char err[1024];
    spool_meta *m = &s->meta;

    /* limits and resubmissions first: no work for a refused job */
    uint64_t same = jobs_find_token(m->owner, m->client_token);
    if (same) {
        spool_upload_drop(J.sp, s->upload_path);
        accept_event(s, same, 1);
        return;
    }
    proto_err perr;
    if (jobs_may_queue(m->owner, &perr) < 0) {
        reject(s, perr.code, perr.msg);
        return;
    }

    uint16_t code;
    if (s->nfiles && copy_files(s, &code, err, sizeof err) < 0) {
        reject(s, code, err);
        return;
    }

    /* the scene must parse and validate, attachments included */
    size_t size;
    uint8_t *base = worker_map_upload(s->upload_path, &size, err, sizeof err);
    if (!base) {
        reject(s, PROTO_E_INTERNAL, err);
        return;
    }
    /* A job that a worker will take at once is built in full, Embree BVH
     * included, and starts rendering the moment it is acknowledged. One
     * that will wait is only checked: its BVH is built when its turn
     * comes, not twice, and takes no memory while it waits. */
    pthread_mutex_lock(&J.lock);
    int runs_now = !J.draining &&
                   sched_ahead(m->owner, m->priority, UINT64_MAX) < (uint32_t)J.nworkers &&
                   /* and its scene surely fits the budget: a mesh file's
                    * bytes grow ~13x when built (rt_scene_memory) */
                   sched_mem_used(NULL) + 16 * (uint64_t)size + (1u << 20) <=
                       J.cfg.scene_memory;
    pthread_mutex_unlock(&J.lock);
    upload_map u = {m, base, size};
    rt_overrides ov = worker_overrides(m);
    rt_scene *built = NULL;
    rt_error rerr;
    const char *json = (const char *)base;
    int rc = runs_now
        ? rt_scene_load(json, m->scene_size, m->scene_name, worker_resolve, &u,
                        &ov, &built, NULL, &rerr)
        : rt_scene_check(json, m->scene_size, m->scene_name, worker_resolve, &u,
                         &ov, &built, &rerr);
    munmap(base, size);
    if (rc < 0) {
        reject(s, PROTO_E_BAD_SCENE, rerr.msg);
        return;
    }
    m->info.width = rt_scene_width(built);
    m->info.height = rt_scene_height(built);
    m->spp = (uint32_t)rt_scene_spp(built);
    m->depth = (uint32_t)rt_scene_depth(built);
    if (exrio_info_check(&m->info, err, sizeof err) < 0) {
        rt_scene_free(built);
        reject(s, PROTO_E_BAD_REQUEST, err);
        return;
    }
    m->scene_memory = rt_scene_memory(built);
    if (work_check(m, err, sizeof err) < 0) {
        rt_scene_free(built);
        reject(s, PROTO_E_LIMIT, err);
        return;
    }
    /* the upload is on disk now: its promise becomes the image's */
    spool_release_upload(J.sp, s->reserved);
    s->reserved = 0;
    uint32_t ntiles = (uint32_t)(exrio_tiles_x(&m->info) * exrio_tiles_y(&m->info));
    uint64_t image = spool_tiles_worst(ntiles, exrio_worst_bytes(&m->info));
    if (user_spool_check(m, image, err, sizeof err) < 0) {
        rt_scene_free(built);
        reject(s, PROTO_E_LIMIT, err);
        return;
    }
    if (jobs_disk_room(image, err, sizeof err) < 0) {
        rt_scene_free(built);
        reject(s, PROTO_E_BUSY, err);
        return;
    }
    m->id = spool_next_id(J.sp, err, sizeof err);
    if (!m->id) {
        rt_scene_free(built);
        reject(s, PROTO_E_INTERNAL, err);
        return;
    }
    m->state = PROTO_JOB_QUEUED;
    m->submitted_ms = jobs_now_ms();
    snprintf(m->isa, sizeof m->isa, "%s", rt_device_isa());
    if (spool_commit_job(J.sp, m, s->upload_path, err, sizeof err) < 0) {
        log_warnx("job %" PRIu64 ": cannot spool it: %s", m->id, err);
        rt_scene_free(built);
        reject(s, PROTO_E_INTERNAL, err);
        return;
    }
    job *j = job_new(m, err, sizeof err);
    if (!j) {
        /* durable but not loadable now: taken back out of the spool, so
         * that the INTERNAL the client gets stays true after a restart */
        log_warnx("job %" PRIu64 ": %s; removed from the spool again", m->id, err);
        if (spool_remove_job(J.sp, m->id) < 0)
            log_warn("job %" PRIu64 ": cannot remove its folder", m->id);
        rt_scene_free(built);
        reject(s, PROTO_E_INTERNAL, err);
        return;
    }
    pthread_mutex_lock(&J.lock);
    job_insert(j);
    /* keep the built scene only for a job that a worker takes now; the
     * others build theirs when their turn comes (memory for queued jobs) */
    if (runs_now && sched_ahead(j->m.owner, j->m.priority, j->m.id) < (uint32_t)J.nworkers &&
        !J.draining && sched_mem_used(NULL) + sched_scene_mem(j) <= J.cfg.scene_memory &&
        sched_give_scene(j, built) == 0)
        built = NULL;
    pthread_cond_broadcast(&J.work);
    pthread_mutex_unlock(&J.lock);
    rt_scene_free(built);
    log_action("submit", m->owner, m->id, "job %" PRIu64 " accepted: %s from %s, "
               "%dx%d, %u spp, priority %d%s%s", m->id,
               m->scene_name[0] ? m->scene_name : "(unnamed scene)", m->owner,
               m->info.width, m->info.height, m->spp, m->priority,
               m->label[0] ? ", label " : "", m->label);
    accept_event(s, m->id, 0);
}

void *intake_main(void *arg)
{
    pthread_mutex_lock(&J.lock);
    for (;;) {
        while (!J.stopping && J.intake_len == 0)
            pthread_cond_wait(&J.intake_cv, &J.lock);
        if (J.stopping)
            break;
        jobs_submission *s = J.intake[J.intake_head];
        J.intake_head = (J.intake_head + 1) % J.intake_cap;
        J.intake_len--;
        pthread_mutex_unlock(&J.lock);
        intake_one(s);
        jobs_submission_free(s);
        pthread_mutex_lock(&J.lock);
    }
    pthread_mutex_unlock(&J.lock);
    return NULL;
}

void jobs_submit(jobs_submission *s)
{
    pthread_mutex_lock(&J.lock);
    if (J.intake_len == J.intake_cap) {
        int ncap = J.intake_cap ? 2 * J.intake_cap : 16;
        jobs_submission **n = malloc(sizeof *n * (size_t)ncap);
        if (!n) {
            pthread_mutex_unlock(&J.lock);
            reject(s, PROTO_E_INTERNAL, "out of memory");
            jobs_submission_free(s);
            return;
        }
        for (int i = 0; i < J.intake_len; i++)
            n[i] = J.intake[(J.intake_head + i) % J.intake_cap];
        free(J.intake);
        J.intake = n;
        J.intake_head = 0;
        J.intake_cap = ncap;
    }
    J.intake[(J.intake_head + J.intake_len) % J.intake_cap] = s;
    J.intake_len++;
    pthread_cond_signal(&J.intake_cv);
    pthread_mutex_unlock(&J.lock);
}

uint64_t jobs_find_token(const char *owner, uint64_t token)
{
    uint64_t id = 0;
    if (!token)
        return 0;
    pthread_mutex_lock(&J.lock);
    for (job *j = J.head; j; j = j->next)
        if (j->m.client_token == token && !strcmp(j->m.owner, owner))
            id = j->m.id;
    pthread_mutex_unlock(&J.lock);
    return id;
}

/* The bytes job j may still add to its tile log. Called with J.lock. */
static uint64_t disk_left(job *j)
{
    uint64_t worst = spool_tiles_worst(j->ntiles, exrio_worst_bytes(&j->m.info));
    uint64_t have = spool_tiles_bytes(j->tiles);
    return worst > have ? worst - have : 0;
}

/* Bytes promised to the active jobs but one (NULL: all). With J.lock. */
static uint64_t disk_promised(const job *but)
{
    uint64_t n = 0;
    for (job *j = J.head; j; j = j->next)
        if (job_active(j) && j != but)
            n += disk_left(j);
    return n;
}

static int room_for(uint64_t need, uint64_t promised, char *err, size_t errlen)
{
    uint64_t free_b = spool_free_bytes(J.sp);
    if (free_b == UINT64_MAX)
        return 0;
    promised += spool_upload_reserved(J.sp) + J.cfg.spool_min_free;
    if (free_b >= promised && free_b - promised >= need)
        return 0;
    if (err)
        snprintf(err, errlen, "the spool has no room for it now: %" PRIu64 " MiB "
                 "free, %" PRIu64 " MiB of it promised to accepted jobs and "
                 "uploads (or kept free), %" PRIu64 " MiB needed; try again "
                 "when jobs have finished or expired", free_b >> 20,
                 promised >> 20, (need + (1u << 20) - 1) >> 20);
    return -1;
}

int jobs_disk_room(uint64_t need, char *err, size_t errlen)
{
    pthread_mutex_lock(&J.lock);
    uint64_t promised = disk_promised(NULL);
    pthread_mutex_unlock(&J.lock);
    return room_for(need, promised, err, errlen);
}

/* Disk-blocked jobs go on when the disk has room for what each may still
 * write (and what the others were promised). */
void intake_unblock_disk(void)
{
    pthread_mutex_lock(&J.lock);
    for (job *j = J.head; j; j = j->next)
        if (j->m.state == PROTO_JOB_BLOCKED && j->blocked == BLOCK_DISK &&
            room_for(disk_left(j), disk_promised(j), NULL, 0) == 0) {
            log_info("job %" PRIu64 ": the spool has room again; it goes on",
                     j->m.id);
            job_unblock(j);
        }
    pthread_mutex_unlock(&J.lock);
}
