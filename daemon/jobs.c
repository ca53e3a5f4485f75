/*
 * jobs.c -- the job table and every job's life: submitted (intake.c checks
 * and spools it), queued, running (worker.c renders it, in the order
 * sched.c decides), then done, failed or cancelled, and finally expired.
 * Also the events that tell the event loop of changes, recovery of the
 * spool at start, start and stop of the threads, and the queries and
 * changes of jobs.h. Does not know sockets or frames: the event loop
 * learns of changes from jobs_events_take() after the wake-up fd fires.
 */
#include <errno.h>
#include <inttypes.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>
#include <unistd.h>

#include "daemon/daemon.h"
#include "daemon/ident.h"
#include "daemon/jobs_int.h"
#include "daemon/ledger.h"
#include "daemon/log.h"
#include "daemon/quota.h"
#include "exrio/exrio.h"
#include "render/render.h"

struct jobs_shared jobs_shared = {
    .lock = PTHREAD_MUTEX_INITIALIZER,
    .work = PTHREAD_COND_INITIALIZER,
    .intake_cv = PTHREAD_COND_INITIALIZER,
};

double jobs_mono(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)ts.tv_sec + (double)ts.tv_nsec * 1e-9;
}

int64_t jobs_now_ms(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_REALTIME, &ts);
    return (int64_t)ts.tv_sec * 1000 + ts.tv_nsec / 1000000;
}

/* Not ended: queued, running, or blocked waiting for a resource. */
int job_active(const job *j)
{
    return j->m.state == PROTO_JOB_QUEUED || j->m.state == PROTO_JOB_RUNNING ||
           j->m.state == PROTO_JOB_BLOCKED;
}

/* --- events ------------------------------------------------------------ */

static void wake_loop(int urgent)
{
    uint64_t one = 1;
    ssize_t w = write(urgent ? J.urgent_fd : J.wake_fd, &one, sizeof one);
    (void)w;        /* EAGAIN: the counter is already non-zero */
}

/* Queues an event; called with J.lock held. */
void jobs_push_event(jobs_event *e, int urgent)
{
    e->next = NULL;
    if (J.ev_tail)
        J.ev_tail->next = e;
    else
        J.ev_head = e;
    J.ev_tail = e;
    wake_loop(urgent);
}

/* Announces that j changed. A finished job (its END) and a job that
 * starts are urgent; a rendered tile is not, and the loop may let a few
 * gather before it sends them. */
void job_changed(job *j)
{
    int urgent = j->m.state != PROTO_JOB_RUNNING || j->run_tiles == 0;
    if (j->event_pending) {
        if (urgent)
            wake_loop(1);   /* the pending event is taken at once */
        return;
    }
    jobs_event *e = calloc(1, sizeof *e);
    if (!e)
        return;     /* the next change announces it */
    e->kind = JOBS_EV_CHANGED;
    e->job_id = j->m.id;
    j->event_pending = 1;
    jobs_push_event(e, urgent);
}

jobs_event *jobs_events_take(void)
{
    pthread_mutex_lock(&J.lock);
    jobs_event *e = J.ev_head;
    J.ev_head = J.ev_tail = NULL;
    /* a job has at most one CHANGED event pending (job_changed): every
     * flag goes down with the list, in one pass over the table */
    for (job *j = J.head; j; j = j->next)
        j->event_pending = 0;
    pthread_mutex_unlock(&J.lock);
    return e;
}

/* --- the table --------------------------------------------------------- */

job *job_find(uint64_t id)
{
    for (job *j = J.head; j; j = j->next)
        if (j->m.id == id)
            return j;
    return NULL;
}

void job_insert(job *j)
{
    job **p = &J.head;
    while (*p && (*p)->m.id < j->m.id)
        p = &(*p)->next;
    j->next = *p;
    *p = j;
    j->listed = 1;
    j->refs++;
    sched_attach(j);
}

static void job_free(job *j)
{
    spool_tiles_close(j->tiles);
    rt_scene_free(j->scene);
    free(j->inflight);
    pthread_mutex_destroy(&j->meta_lock);
    free(j);
}

/* Drops a reference; called with J.lock held. */
void job_unref(job *j)
{
    if (--j->refs == 0)
        job_free(j);
}

job *job_new(const spool_meta *m, char *err, size_t errlen)
{
    job *j = calloc(1, sizeof *j);
    if (!j) {
        snprintf(err, errlen, "out of memory");
        return NULL;
    }
    j->m = *m;
    j->ntiles = (uint32_t)(exrio_tiles_x(&m->info) * exrio_tiles_y(&m->info));
    pthread_mutex_init(&j->meta_lock, NULL);
    uint64_t rays = 0;
    j->tiles = spool_tiles_open(J.sp, m->id, j->ntiles, &rays, err, errlen);
    if (!j->tiles) {
        job_free(j);
        return NULL;
    }
    j->m.rays = rays;
    /* no descriptor until a worker appends to it (running jobs hold one
     * each), and none again once it has ended */
    spool_tiles_park(j->tiles);
    return j;
}

/* Writes the job's current metadata. Must be called WITHOUT J.lock (it
 * fsyncs); the copy is taken under the lock after the per-job write lock,
 * so the last write always holds the newest state. */
void job_save_meta(job *j)
{
    char err[512];
    spool_meta *copy = malloc(sizeof *copy);
    if (!copy) {
        log_warnx("job %" PRIu64 ": out of memory saving its state", j->m.id);
        return;
    }
    pthread_mutex_lock(&j->meta_lock);
    pthread_mutex_lock(&J.lock);
    *copy = j->m;
    pthread_mutex_unlock(&J.lock);
    if (spool_write_meta(J.sp, copy, err, sizeof err) < 0)
        log_warnx("job %" PRIu64 ": cannot save its state: %s", j->m.id, err);
    pthread_mutex_unlock(&j->meta_lock);
    free(copy);
}

/* Ends a run's clock; called with J.lock held. */
void job_stop_clock(job *j)
{
    if (j->run_start > 0) {
        j->m.elapsed_ms = j->run_elapsed_base +
                          (uint64_t)((jobs_mono() - j->run_start) * 1000.0);
        j->run_start = 0;
    }
}

/* Whether j has rendered for longer than max_job_time, over all its runs.
 * Called with J.lock held. */
static int over_time(const job *j)
{
    if (J.cfg.max_job_time_s <= 0)
        return 0;
    uint64_t ms = j->run_elapsed_base;
    if (j->run_start > 0)
        ms += (uint64_t)((jobs_mono() - j->run_start) * 1000.0);
    return ms > (uint64_t)J.cfg.max_job_time_s * 1000;
}

/* Blocks active job j, which waits for the resource kind (why says which)
 * and takes no more tiles; the tiles being rendered finish, and its scene
 * is freed once they have. The caller saves the metadata after unlocking.
 * Called with J.lock held. */
void job_block(job *j, int kind, const char *why)
{
    job_stop_clock(j);
    j->m.state = PROTO_JOB_BLOCKED;
    j->blocked = kind;
    snprintf(j->m.message, sizeof j->m.message, "%s", why);
    job_changed(j);
}

/* Back in the queue after blocking (its turn comes as any queued job's).
 * Called with J.lock held. */
void job_unblock(job *j)
{
    j->m.state = PROTO_JOB_QUEUED;
    j->blocked = 0;
    j->m.message[0] = '\0';
    job_changed(j);
    pthread_cond_broadcast(&J.work);
}

void job_account(job *j)
{
    acct_job r;
    memset(&r, 0, sizeof r);
    r.job_id = j->m.id;
    r.submitted_ms = j->m.submitted_ms;
    snprintf(r.owner, sizeof r.owner, "%s", j->m.owner);
    r.uid = j->m.owner_uid;
    snprintf(r.auth, sizeof r.auth, "%s", proto_owner_auth_name(j->m.owner_auth));
    r.started_ms = j->m.started_ms;
    if (!job_active(j)) {
        r.ended_ms = j->m.finished_ms > 0 ? j->m.finished_ms : jobs_now_ms();
        snprintf(r.outcome, sizeof r.outcome, "%s", proto_state_name(j->m.state));
    }
    r.render_ms = j->m.render_ms;
    r.rays = j->m.rays;
    r.tiles = spool_tiles_count(j->tiles);
    /* the pixels x samples of the tiles rendered: all of them, or that
     * share of the image */
    uint64_t all = (uint64_t)j->m.info.width * (uint64_t)j->m.info.height * j->m.spp;
    r.pixel_samples = r.tiles >= j->ntiles ? all :
        (uint64_t)((double)all * (double)r.tiles / (double)j->ntiles);
    r.bytes = spool_tiles_bytes(j->tiles);
    r.recorded_ms = jobs_now_ms();
    j->accounted_ms = r.recorded_ms;
    ledger_record(&r);
}

/* Called with J.lock held: moves j to a final state. The caller saves the
 * metadata after unlocking. */
void job_finish(job *j, uint8_t state, const char *msg)
{
    job_stop_clock(j);
    j->m.state = state;
    j->m.finished_ms = jobs_now_ms();
    snprintf(j->m.message, sizeof j->m.message, "%s", msg ? msg : "");
    job_changed(j);
    job_account(j);
}

/* An ended job keeps its tiles and record for the retention time, but no
 * longer needs its upload: the file goes back to the spool for the next
 * upload to overwrite. Called without J.lock, after the final state was
 * saved (a crash in between must not leave a queued job without its
 * scene), and never while a worker maps the file (j->loading). */
void job_drop_upload(const job *j)
{
    char path[PATH_MAX + 64];
    spool_upload_path(J.sp, j->m.id, path, sizeof path);
    spool_upload_drop(J.sp, path);
}

/* --- recovery ---------------------------------------------------------- */

/*
 * A job whose tiles were rendered at another Embree ISA (the spool moved to
 * another CPU, or embree_config changed) and that is not finished starts
 * over: Embree decides rays within rounding of a triangle edge with kernels
 * that round differently on each ISA, so tiles of two ISAs could disagree
 * along edges, and an image never mixes them (docs/RENDERING.md). A
 * finished image stays as it is. Returns 0, or -1 with err set.
 */
static int recover_isa(spool_meta *m, char *err, size_t errlen)
{
    const char *isa = rt_device_isa();
    if (!strcmp(m->isa, isa))
        return 0;
    if (m->state == PROTO_JOB_QUEUED || m->state == PROTO_JOB_RUNNING ||
        m->state == PROTO_JOB_BLOCKED) {
        if (m->isa[0]) {
            if (spool_tiles_discard(J.sp, m->id, err, errlen) < 0)
                return -1;
            log_info("job %" PRIu64 ": its tiles were rendered at %s, this "
                     "daemon runs %s: rendering them all again", m->id, m->isa, isa);
        }
        snprintf(m->isa, sizeof m->isa, "%s", isa);
        return spool_write_meta(J.sp, m, err, errlen);   /* rays: job_new sums the log */
    }
    return 0;
}

/*
 * A finished job whose tile log lost tiles (torn, damaged: the CRCs said
 * so when it was opened; or deleted) never completes a fetch. With its
 * upload still in the spool it renders the missing tiles again; without
 * (an ended job gives it back) it fails, saying why, so that no client
 * waits for tiles that will never come. Returns 1 when it queued the job.
 */
static int recover_lost_tiles(job *j)
{
    char path[PATH_MAX + 64], err[512];
    uint32_t have = spool_tiles_count(j->tiles);

    spool_upload_path(J.sp, j->m.id, path, sizeof path);
    if (access(path, R_OK) == 0) {
        log_warnx("job %" PRIu64 ": done, but %u of its %u tiles are missing "
                  "from the spool; rendering them again", j->m.id,
                  j->ntiles - have, j->ntiles);
        j->m.state = PROTO_JOB_QUEUED;
        j->m.finished_ms = 0;
    } else {
        log_warnx("job %" PRIu64 ": done, but %u of its %u tiles are missing "
                  "from the spool and its scene is no longer kept; failed",
                  j->m.id, j->ntiles - have, j->ntiles);
        j->m.state = PROTO_JOB_FAILED;
        snprintf(j->m.message, sizeof j->m.message, "%u of %u tiles were lost "
                 "from the spool (a damaged tile log); submit the scene again",
                 j->ntiles - have, j->ntiles);
    }
    if (spool_write_meta(J.sp, &j->m, err, sizeof err) < 0)
        log_warnx("job %" PRIu64 ": %s", j->m.id, err);
    return j->m.state == PROTO_JOB_QUEUED;
}

/* A job of a spool older than users: its owner "uid:N" becomes that
 * user, "tcp:ADDR" (an address, no user) the anonymous one. */
static void recover_owner(spool_meta *m)
{
    ident who;
    if (!m->origin[0])
        snprintf(m->origin, sizeof m->origin, "%s", m->owner);
    if (!strncmp(m->owner, "uid:", 4))
        ident_from_uid(strtoll(m->owner + 4, NULL, 10), -1, PROTO_OWNER_UNIX, &who);
    else if (!strncmp(m->owner, "tcp:", 4) || !m->owner[0])
        ident_anonymous(&who);
    else
        return;
    snprintf(m->owner, sizeof m->owner, "%s", who.user);
    m->owner_uid = who.uid;
    m->owner_auth = who.auth;
}

static void recover_one(void *ctx, const spool_meta *sm)
{
    char err[512];
    int *n = ctx;
    spool_meta mm = *sm, *m = &mm;
    recover_owner(m);
    if (recover_isa(m, err, sizeof err) < 0) {
        log_warnx("spool: job %" PRIu64 ": %s; left alone", m->id, err);
        return;
    }
    job *j = job_new(m, err, sizeof err);
    if (!j) {
        log_warnx("spool: job %" PRIu64 ": %s; left alone", m->id, err);
        return;
    }
    if (j->m.state == PROTO_JOB_RUNNING || j->m.state == PROTO_JOB_BLOCKED) {
        j->m.state = PROTO_JOB_QUEUED;      /* runs again, missing tiles only */
        j->m.message[0] = '\0';             /* a blocked one is looked at anew */
    }
    if (j->m.state == PROTO_JOB_DONE && spool_tiles_count(j->tiles) < j->ntiles &&
        recover_lost_tiles(j) && strcmp(j->m.isa, rt_device_isa()) != 0) {
        /* queued again at another ISA: its other tiles go too, the rule
         * for unfinished jobs (recover_isa) */
        mm = j->m;
        job_free(j);
        if (recover_isa(m, err, sizeof err) < 0 || !(j = job_new(m, err, sizeof err))) {
            log_warnx("spool: job %" PRIu64 ": %s; left alone", m->id, err);
            return;
        }
    }
    job_insert(j);
    (*n)++;
    log_info("job %" PRIu64 " recovered: %s, %u of %u tiles in the spool",
             m->id, proto_state_name(j->m.state), spool_tiles_count(j->tiles),
             j->ntiles);
}

/* --- limits on owners -------------------------------------------------- */

int jobs_owner_has_job(const char *owner)
{
    int has = 0;
    pthread_mutex_lock(&J.lock);
    for (job *j = J.head; j && !has; j = j->next)
        has = !strcmp(j->m.owner, owner) || !strcmp(j->m.origin, owner);
    pthread_mutex_unlock(&J.lock);
    return has;
}

int jobs_may_queue(const char *owner, proto_err *err)
{
    uint32_t all = 0, mine = 0;
    pthread_mutex_lock(&J.lock);
    for (job *j = J.head; j; j = j->next)
        if (job_active(j)) {
            all++;
            mine += !strcmp(j->m.owner, owner);
        }
    int max_all = J.cfg.max_jobs;
    pthread_mutex_unlock(&J.lock);
    quota q;
    quota_get(owner, &q);
    int max_mine = q.max_jobs;
    if ((int)all >= max_all) {
        proto_err_set(err, PROTO_E_BUSY, "the queue is full (%d jobs queued or "
                      "running)", max_all);
        return -1;
    }
    if ((int)mine >= max_mine) {
        proto_err_set(err, PROTO_E_LIMIT, "%s already has %u job%s queued or "
                      "running, and %d is the limit (max_jobs_per_user)", owner,
                      mine, mine == 1 ? "" : "s", max_mine);
        return -1;
    }
    return 0;
}

/* --- start and stop ---------------------------------------------------- */

static int seed_one(void *ctx, const char *owner, double decayed_ms)
{
    sched_seed(owner, decayed_ms);
    return 0;
}

int jobs_start(spool *sp, const jobs_config *cfg, int wake_fd, int urgent_fd,
               char *err, size_t errlen)
{
    int n = 0;
    J.sp = sp;
    J.cfg = *cfg;
    sched_configure(cfg->fairshare_half_life_s);
    J.wake_fd = wake_fd;
    J.urgent_fd = urgent_fd;
    J.stopping = 0;
    pthread_mutex_lock(&J.lock);
    int rc = spool_scan(sp, recover_one, &n, err, errlen);
    pthread_mutex_unlock(&J.lock);
    if (rc < 0)
        return -1;
    if (n)
        log_info("spool: %d jobs recovered", n);
    /* an emptied spool gives no id the accounting has seen */
    uint64_t seen = ledger_max_job_id();
    if (seen && spool_next_id_floor(sp, seen + 1, err, errlen) < 0)
        return -1;
    /* fair share starts from the users' usage before this start */
    pthread_mutex_lock(&J.lock);
    ledger_decayed(jobs_now_ms(), cfg->fairshare_half_life_s, seed_one, NULL);
    pthread_mutex_unlock(&J.lock);
    /* killed after its last tile, before it was marked done */
    for (job *j = J.head; j; j = j->next) {
        if (job_active(j) && spool_tiles_count(j->tiles) == j->ntiles) {
            job_finish(j, PROTO_JOB_DONE, NULL);
            job_save_meta(j);
        }
        if (!job_active(j))
            job_drop_upload(j);         /* ended before this start */
    }
    J.workers = calloc((size_t)cfg->workers, sizeof *J.workers);
    if (!J.workers) {
        snprintf(err, errlen, "out of memory");
        return -1;
    }
    for (J.nworkers = 0; J.nworkers < cfg->workers; J.nworkers++)
        if (pthread_create(&J.workers[J.nworkers], NULL, worker_main, NULL) != 0) {
            snprintf(err, errlen, "cannot start worker threads: %s", strerror(errno));
            jobs_stop();
            return -1;
        }
    if (pthread_create(&J.intake_thread, NULL, intake_main, NULL) != 0) {
        snprintf(err, errlen, "cannot start the intake thread");
        jobs_stop();
        return -1;
    }
    return 0;
}

void jobs_stop(void)
{
    pthread_mutex_lock(&J.lock);
    J.stopping = 1;
    for (job *j = J.head; j; j = j->next)
        atomic_store(&j->abort, 1);     /* a long tile must not delay the stop */
    pthread_cond_broadcast(&J.work);
    pthread_cond_broadcast(&J.intake_cv);
    pthread_mutex_unlock(&J.lock);
    for (int i = 0; i < J.nworkers; i++)
        pthread_join(J.workers[i], NULL);
    if (J.intake_thread)
        pthread_join(J.intake_thread, NULL);
    J.intake_thread = 0;
    free(J.workers);
    J.workers = NULL;
    J.nworkers = 0;
    pthread_mutex_lock(&J.lock);
    /* running jobs keep their tiles; their clocks are saved */
    for (job *j = J.head; j; j = j->next)
        job_stop_clock(j);
    pthread_mutex_unlock(&J.lock);
    for (job *j = J.head; j; j = j->next)
        if (j->m.state == PROTO_JOB_RUNNING)
            job_save_meta(j);
    pthread_mutex_lock(&J.lock);
    while (J.head) {
        job *j = J.head;
        J.head = j->next;
        j->listed = 0;
        j->user = NULL;         /* the records go next */
        job_unref(j);
    }
    sched_reset();
    for (int i = 0; i < J.intake_len; i++) {
        jobs_submission *s = J.intake[(J.intake_head + i) % J.intake_cap];
        unlink(s->upload_path);
        jobs_submission_free(s);
    }
    free(J.intake);
    J.intake = NULL;
    J.intake_len = J.intake_cap = J.intake_head = 0;
    while (J.ev_head) {
        jobs_event *e = J.ev_head;
        J.ev_head = e->next;
        free(e);
    }
    J.ev_tail = NULL;
    pthread_mutex_unlock(&J.lock);
}

void jobs_reconfigure(const jobs_config *cfg)
{
    pthread_mutex_lock(&J.lock);
    J.cfg.max_jobs = cfg->max_jobs;
    sched_configure(cfg->fairshare_half_life_s);
    J.cfg.retention_s = cfg->retention_s;
    pthread_mutex_unlock(&J.lock);
}

/* --- queries and changes ----------------------------------------------- */

/* Fills s from j; the queue position from j->qpos when numbered (a LIST),
 * else counted. Called with J.lock held. */
static void snapshot_at(job *j, jobs_snapshot *s, int numbered)
{
    proto_job_info *i = &s->info;
    memset(s, 0, sizeof *s);
    snprintf(s->label, sizeof s->label, "%s", j->m.label);
    snprintf(s->scene_name, sizeof s->scene_name, "%s", j->m.scene_name);
    snprintf(s->message, sizeof s->message, "%s", j->m.message);
    snprintf(s->owner, sizeof s->owner, "%s", j->m.owner);
    i->owner = proto_str_from(s->owner);
    i->owner_uid = j->m.owner_uid;
    i->owner_auth = j->m.owner_auth;
    i->job_id = j->m.id;
    i->priority = j->m.priority;
    i->tiles_done = spool_tiles_count(j->tiles);
    i->tiles_total = j->ntiles;
    i->width = (uint32_t)j->m.info.width;
    i->height = (uint32_t)j->m.info.height;
    i->spp = j->m.spp;
    i->queue_pos = numbered ? j->qpos : sched_queue_pos(j);
    i->rays = j->m.rays;
    i->submitted_ms = j->m.submitted_ms;
    i->started_ms = j->m.started_ms;
    i->finished_ms = j->m.finished_ms;
    i->elapsed_ms = j->run_start > 0 ?
        j->run_elapsed_base + (uint64_t)((jobs_mono() - j->run_start) * 1000.0) :
        j->m.elapsed_ms;
    i->eta_ms = -1;
    if (j->run_start > 0 && j->run_tiles > 0) {
        double per = (jobs_mono() - j->run_start) / j->run_tiles;
        i->eta_ms = (int64_t)(per * (double)(j->ntiles - i->tiles_done) * 1000.0);
    } else if (!job_active(j)) {
        i->eta_ms = 0;
    }
    i->state = j->m.state;
    i->label = proto_str_from(s->label);
    i->scene_name = proto_str_from(s->scene_name);
    i->message = proto_str_from(s->message);

    proto_image_info *ii = &s->image;
    ii->job_id = j->m.id;
    ii->width = (uint32_t)j->m.info.width;
    ii->height = (uint32_t)j->m.info.height;
    ii->tile_w = (uint32_t)j->m.info.tile_w;
    ii->tile_h = (uint32_t)j->m.info.tile_h;
    ii->tiles_x = (uint32_t)exrio_tiles_x(&j->m.info);
    ii->tiles_y = (uint32_t)exrio_tiles_y(&j->m.info);
    ii->spp = j->m.spp;
    ii->depth = j->m.depth;
    ii->pixel_type = (uint8_t)j->m.info.pixel_type;
    ii->compression = (uint8_t)j->m.info.compression;
    ii->channels = PROTO_CHANNELS;
}

static void snapshot(job *j, jobs_snapshot *s)
{
    snapshot_at(j, s, 0);
}

int jobs_snapshot_get(uint64_t id, jobs_snapshot *out)
{
    pthread_mutex_lock(&J.lock);
    job *j = job_find(id);
    if (j)
        snapshot(j, out);
    pthread_mutex_unlock(&J.lock);
    return j ? 0 : -1;
}

static int selected(const job *j, const jobs_select *sel)
{
    return (!sel->mask || (sel->mask & (1u << j->m.state))) &&
           (!sel->owner || !strcmp(j->m.owner, sel->owner));
}

uint32_t jobs_foreach(const jobs_select *sel,
                      void (*fn)(void *ctx, const jobs_snapshot *s), void *ctx)
{
    jobs_snapshot *s = malloc(sizeof *s);
    uint32_t n = 0, total = 0, from = 0;
    if (!s)
        return 0;
    pthread_mutex_lock(&J.lock);
    if (sel->newest) {
        for (job *j = J.head; j; j = j->next)
            total += selected(j, sel);
        from = total > sel->max ? total - sel->max : 0;
    }
    int numbered = sched_number_queue() == 0;
    for (job *j = J.head; j; j = j->next) {
        if (!selected(j, sel))
            continue;
        if (n >= from && n - from < sel->max) {
            snapshot_at(j, s, numbered);
            fn(ctx, s);
        }
        n++;
    }
    pthread_mutex_unlock(&J.lock);
    free(s);
    return n;
}

/* The job id if it is still queued or running, with J.lock held (the
 * caller unlocks); otherwise NULL with J.lock released, *state and err set. */
static job *find_active(uint64_t id, uint8_t *state, proto_err *err)
{
    pthread_mutex_lock(&J.lock);
    job *j = job_find(id);
    if (!j) {
        pthread_mutex_unlock(&J.lock);
        proto_err_set(err, PROTO_E_NO_SUCH_JOB, "no job %" PRIu64, id);
        return NULL;
    }
    *state = j->m.state;
    if (!job_active(j)) {
        pthread_mutex_unlock(&J.lock);
        proto_err_set(err, PROTO_E_JOB_STATE, "job %" PRIu64 " is already %s",
                      id, proto_state_name(*state));
        return NULL;
    }
    return j;
}

/* Ends active job j in state (CANCELLED, or FAILED by a limit) with why:
 * its tiles being rendered stop at once, its metadata is saved. Called
 * with J.lock held; returns with it released. */
static void stop_job(job *j, uint8_t state, const char *why)
{
    job_finish(j, state, why);
    atomic_store(&j->abort, 1);     /* tiles being rendered stop at once */
    rt_scene *drop = NULL;
    if (j->ninflight == 0 && !j->loading)
        drop = sched_take_scene(j);
    int loading = j->loading;       /* then the loader drops the upload */
    j->refs++;
    pthread_mutex_unlock(&J.lock);
    rt_scene_free(drop);
    job_save_meta(j);
    if (!loading)
        job_drop_upload(j);
    pthread_mutex_lock(&J.lock);
    job_unref(j);
    pthread_mutex_unlock(&J.lock);
}

int jobs_cancel(uint64_t id, const char *why, uint8_t *state, proto_err *err)
{
    job *j = find_active(id, state, err);
    if (!j)
        return -1;
    stop_job(j, PROTO_JOB_CANCELLED, why);
    *state = PROTO_JOB_CANCELLED;
    log_info("job %" PRIu64 " cancelled: %s", id, why);
    return 0;
}

/* Fails every job that has rendered past max_job_time (a tile that runs
 * long is not waited for). */
static void fail_overtime(void)
{
    for (;;) {
        pthread_mutex_lock(&J.lock);
        job *j = J.head;
        while (j && !(job_active(j) && j->run_start > 0 && over_time(j)))
            j = j->next;
        if (!j) {
            pthread_mutex_unlock(&J.lock);
            return;
        }
        char msg[160];
        snprintf(msg, sizeof msg, "the render time limit of %d s (max_job_time) "
                 "ran out with %u of %u tiles rendered", J.cfg.max_job_time_s,
                 spool_tiles_count(j->tiles), j->ntiles);
        uint64_t id = j->m.id;
        stop_job(j, PROTO_JOB_FAILED, msg);
        log_warnx("job %" PRIu64 " failed: %s", id, msg);
    }
}

int jobs_set_priority(uint64_t id, int32_t prio, uint8_t *state, proto_err *err)
{
    job *j = find_active(id, state, err);
    if (!j)
        return -1;
    j->m.priority = prio;
    *state = j->m.state;
    j->refs++;
    job_changed(j);
    pthread_cond_broadcast(&J.work);
    pthread_mutex_unlock(&J.lock);
    job_save_meta(j);
    log_info("job %" PRIu64 " priority set to %d", id, prio);
    pthread_mutex_lock(&J.lock);
    job_unref(j);
    pthread_mutex_unlock(&J.lock);
    return 0;
}

job *jobs_acquire(uint64_t id)
{
    pthread_mutex_lock(&J.lock);
    job *j = job_find(id);
    if (j)
        j->refs++;
    pthread_mutex_unlock(&J.lock);
    return j;
}

void jobs_release(job *j)
{
    if (!j)
        return;
    pthread_mutex_lock(&J.lock);
    job_unref(j);
    pthread_mutex_unlock(&J.lock);
}

uint32_t jobs_ntiles(job *j) { return j->ntiles; }
int jobs_tile_nth(job *j, uint32_t k, uint32_t *tile)
{
    return spool_tiles_nth(j->tiles, k, tile);
}

int64_t jobs_tile_read(job *j, uint32_t i, uint8_t *buf, size_t cap)
{
    return spool_tiles_read(j->tiles, i, buf, cap);
}

int jobs_expire(int64_t now_ms)
{
    int n = 0;
    fail_overtime();
    intake_unblock_disk();
    sched_unblock_memory();
    pthread_mutex_lock(&J.lock);
    int64_t keep_ms = (int64_t)J.cfg.retention_s * 1000;
    for (job **p = &J.head; *p;) {
        job *j = *p;
        if (job_active(j) || j->loading || j->ninflight) {
            /* a running job's usage reaches the accounting now and then,
             * so a restart (and fair share after it) loses little */
            if (j->m.state == PROTO_JOB_RUNNING &&
                now_ms - j->accounted_ms >= JOBS_ACCOUNT_S * 1000)
                job_account(j);
            p = &j->next;
            continue;
        }
        if (now_ms - j->m.finished_ms < keep_ms) {
            /* ended: its tile log holds no descriptor while it waits */
            if (j->tiles && !spool_tiles_parked(j->tiles))
                spool_tiles_park(j->tiles);
            p = &j->next;
            continue;
        }
        *p = j->next;
        j->listed = 0;
        uint64_t id = j->m.id;
        if (spool_remove_job(J.sp, id) < 0)
            log_warn("job %" PRIu64 ": removing it from the spool", id);
        else
            log_info("job %" PRIu64 " expired and removed", id);
        job_unref(j);
        n++;
    }
    pthread_mutex_unlock(&J.lock);
    return n;
}

void jobs_counts_get(jobs_counts *c)
{
    memset(c, 0, sizeof *c);
    pthread_mutex_lock(&J.lock);
    for (job *j = J.head; j; j = j->next) {
        switch (j->m.state) {
        case PROTO_JOB_QUEUED: c->queued++; break;
        case PROTO_JOB_BLOCKED: c->queued++; c->blocked++; break;
        case PROTO_JOB_RUNNING: c->running++; break;
        case PROTO_JOB_DONE: c->done++; break;
        case PROTO_JOB_FAILED: c->failed++; break;
        case PROTO_JOB_CANCELLED: c->cancelled++; break;
        }
    }
    c->workers = (uint32_t)J.nworkers;
    c->busy = (uint32_t)J.busy;
    c->tiles_rendered = J.tiles_rendered;
    c->rays = J.rays;
    c->paused = J.paused;
    c->draining = J.draining;
    job *first = NULL;
    for (job *j = J.head; j; j = j->next)
        if (j->m.state == PROTO_JOB_RUNNING &&
            (!first || j->m.priority > first->m.priority))
            first = j;
    if (first) {
        c->running_job = first->m.id;
        c->running_permille = (uint32_t)(1000ull * spool_tiles_count(first->tiles) /
                                         first->ntiles);
    }
    pthread_mutex_unlock(&J.lock);
}

void jobs_set_paused(int on)
{
    pthread_mutex_lock(&J.lock);
    if (J.paused != !!on)
        log_info("queue %s", on ? "paused" : "resumed");
    J.paused = !!on;
    pthread_cond_broadcast(&J.work);
    pthread_mutex_unlock(&J.lock);
}

void jobs_set_draining(int on)
{
    pthread_mutex_lock(&J.lock);
    if (J.draining != !!on)
        log_info("queue %s", on ? "draining: no new job starts" : "no longer draining");
    J.draining = !!on;
    pthread_cond_broadcast(&J.work);
    pthread_mutex_unlock(&J.lock);
}
