/*
 * jobs.c -- the job table, its scheduler, the render workers and intake.
 *
 * Owns every job's life: submitted (intake validates and spools it),
 * queued, running (a worker built its scene; workers take its tiles),
 * then done, failed or cancelled, and finally expired. Scheduling is by
 * tile: whenever a worker is free it takes the next tile of the runnable
 * job with the highest priority, then the lowest id (submission order), so
 * a priority change takes effect at the next tile.
 *
 * Does not know sockets or frames: the event loop learns of changes from
 * jobs_events_take() after the wake-up fd fires.
 */
#define _GNU_SOURCE     /* sync_file_range */
#include <errno.h>
#include <fcntl.h>
#include <inttypes.h>
#include <stdatomic.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/mman.h>
#include <sys/stat.h>
#include <time.h>
#include <unistd.h>

#include "daemon/daemon.h"
#include "daemon/ident.h"
#include "daemon/jobs.h"
#include "daemon/log.h"
#include "exrio/exrio.h"
#include "render/render.h"

enum { BLOCK_DISK = 1, BLOCK_MEMORY = 2 };

struct job {
    spool_meta m;
    uint32_t ntiles;
    spool_tiles *tiles;
    rt_scene *scene;            /* while running */
    int loading;                /* a worker is building the scene */
    uint32_t cursor;            /* no untaken tile below this index */
    uint8_t *inflight;          /* tiles being rendered; only while the
                                 * job has a scene (a queued job of 4M
                                 * tiles costs no 4 MiB) */
    uint32_t ninflight;
    int refs;                   /* the table holds one while listed */
    int listed;
    int event_pending;          /* a CHANGED event is queued */
    double run_start;           /* monotonic seconds this run began, or 0 */
    uint64_t run_elapsed_base;  /* m.elapsed_ms when this run began */
    uint32_t run_tiles;         /* tiles rendered in this run */
    uint32_t qpos;              /* scratch for jobs_foreach: queue position */
    int blocked;                /* BLOCKED: BLOCK_DISK or BLOCK_MEMORY */
    atomic_int abort;           /* cancelled or stopping: drop tiles now */
    pthread_mutex_t meta_lock;  /* orders meta.json writes */
    struct job *next;           /* table, in id order */
};

static struct {
    pthread_mutex_t lock;
    pthread_cond_t work;        /* workers wait here */
    pthread_cond_t intake_cv;
    spool *sp;
    jobs_config cfg;
    int wake_fd;            /* tile progress: the loop reads it now and then */
    int urgent_fd;          /* anything else: read at once */
    int stopping;
    job *head;
    jobs_submission **intake;   /* FIFO ring of pending submissions */
    int intake_head, intake_len, intake_cap;
    jobs_event *ev_head, *ev_tail;
    pthread_t *workers;
    int nworkers, busy;
    pthread_t intake_thread;
    uint64_t tiles_rendered, rays;
    int paused, draining;
} J = {
    .lock = PTHREAD_MUTEX_INITIALIZER,
    .work = PTHREAD_COND_INITIALIZER,
    .intake_cv = PTHREAD_COND_INITIALIZER,
};

static double mono(void)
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
static int active(const job *j)
{
    return j->m.state == PROTO_JOB_QUEUED || j->m.state == PROTO_JOB_RUNNING ||
           j->m.state == PROTO_JOB_BLOCKED;
}

/* --- events --------------------------------------------------------- */

static void wake_loop(int urgent)
{
    uint64_t one = 1;
    ssize_t w = write(urgent ? J.urgent_fd : J.wake_fd, &one, sizeof one);
    (void)w;        /* EAGAIN: the counter is already non-zero */
}

/* Queues an event; called with J.lock held. */
static void push_event(jobs_event *e, int urgent)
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
static void push_changed(job *j)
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
    push_event(e, urgent);
}

jobs_event *jobs_events_take(void)
{
    pthread_mutex_lock(&J.lock);
    jobs_event *e = J.ev_head;
    J.ev_head = J.ev_tail = NULL;
    /* a job has at most one CHANGED event pending (push_changed): every
     * flag goes down with the list, in one pass over the table */
    for (job *j = J.head; j; j = j->next)
        j->event_pending = 0;
    pthread_mutex_unlock(&J.lock);
    return e;
}

/* --- the table ---------------------------------------------------- */

static job *find(uint64_t id)
{
    for (job *j = J.head; j; j = j->next)
        if (j->m.id == id)
            return j;
    return NULL;
}

static void insert(job *j)
{
    job **p = &J.head;
    while (*p && (*p)->m.id < j->m.id)
        p = &(*p)->next;
    j->next = *p;
    *p = j;
    j->listed = 1;
    j->refs++;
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
static void unref(job *j)
{
    if (--j->refs == 0)
        job_free(j);
}

static job *job_new(const spool_meta *m, char *err, size_t errlen)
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
static void save_meta(job *j)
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
static void stop_clock(job *j)
{
    if (j->run_start > 0) {
        j->m.elapsed_ms = j->run_elapsed_base +
                          (uint64_t)((mono() - j->run_start) * 1000.0);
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
        ms += (uint64_t)((mono() - j->run_start) * 1000.0);
    return ms > (uint64_t)J.cfg.max_job_time_s * 1000;
}

/* Blocks active job j, which waits for the resource kind (why says which)
 * and takes no more tiles; the tiles being rendered finish, and its scene
 * is freed once they have. The caller saves the metadata after unlocking.
 * Called with J.lock held. */
static void block(job *j, int kind, const char *why)
{
    stop_clock(j);
    j->m.state = PROTO_JOB_BLOCKED;
    j->blocked = kind;
    snprintf(j->m.message, sizeof j->m.message, "%s", why);
    push_changed(j);
}

/* Back in the queue after blocking (its turn comes as any queued job's).
 * Called with J.lock held. */
static void unblock(job *j)
{
    j->m.state = PROTO_JOB_QUEUED;
    j->blocked = 0;
    j->m.message[0] = '\0';
    push_changed(j);
    pthread_cond_broadcast(&J.work);
}

/* Called with J.lock held: moves j to a final state. The caller saves the
 * metadata after unlocking. */
static void finish(job *j, uint8_t state, const char *msg)
{
    stop_clock(j);
    j->m.state = state;
    j->m.finished_ms = jobs_now_ms();
    snprintf(j->m.message, sizeof j->m.message, "%s", msg ? msg : "");
    push_changed(j);
}

/* An ended job keeps its tiles and record for the retention time, but no
 * longer needs its upload: the file goes back to the spool for the next
 * upload to overwrite. Called without J.lock, after the final state was
 * saved (a crash in between must not leave a queued job without its
 * scene), and never while a worker maps the file (j->loading). */
static void drop_upload(const job *j)
{
    char path[PATH_MAX + 64];
    spool_upload_path(J.sp, j->m.id, path, sizeof path);
    spool_upload_drop(J.sp, path);
}

/* --- recovery ------------------------------------------------------- */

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
    insert(j);
    (*n)++;
    log_info("job %" PRIu64 " recovered: %s, %u of %u tiles in the spool",
             m->id, proto_state_name(j->m.state), spool_tiles_count(j->tiles),
             j->ntiles);
}

/* --- the scheduler -------------------------------------------------- */

enum work_kind { WORK_NONE, WORK_LOAD, WORK_TILE };

/* --- scene memory ---------------------------------------------------- */

/* What j's built scene takes, estimated at intake (a job from an older
 * spool has no estimate: a small one is assumed). */
static uint64_t scene_mem(const job *j)
{
    return j->m.scene_memory ? j->m.scene_memory : (1u << 20);
}

/* Built scenes in memory (or being built), and of those, the ones that
 * may be dropped now (nothing renders them: preempted, or paused). Called
 * with J.lock held. */
static uint64_t mem_used(uint64_t *idle)
{
    uint64_t n = 0, i = 0;
    for (job *j = J.head; j; j = j->next)
        if (j->scene || j->loading) {
            n += scene_mem(j);
            if (j->scene && !j->loading && j->ninflight == 0)
                i += scene_mem(j);
        }
    if (idle)
        *idle = i;
    return n;
}

/* Gives j its built scene, and the in-flight map that rendering needs:
 * 0, or -1 (nothing changed) when out of memory. Called with J.lock. */
static int give_scene(job *j, rt_scene *s)
{
    if (!j->inflight && !(j->inflight = calloc(j->ntiles, 1)))
        return -1;
    j->scene = s;
    return 0;
}

/* Takes j's scene (and its in-flight map) away once nothing renders it:
 * the scene to free after unlocking, or NULL. Called with J.lock. */
static rt_scene *take_scene(job *j)
{
    rt_scene *s = j->scene;
    j->scene = NULL;
    free(j->inflight);
    j->inflight = NULL;
    return s;
}

/* Before j's scene is built: makes room for it within the scene memory
 * budget by dropping the scenes that nothing renders now (jobs preempted
 * by a higher priority, lowest in run order first; they are queued again
 * and build theirs anew when their turn comes), into drop[] (at most
 * ndrop, freed by the caller after unlocking). Returns 0 when j fits, or
 * -1 when it cannot fit beside the scenes being rendered. With J.lock. */
static int make_room(job *j, rt_scene **drop, int ndrop, int *ndropped)
{
    *ndropped = 0;
    uint64_t used = mem_used(NULL), need = scene_mem(j);
    while (used + need > J.cfg.scene_memory && *ndropped < ndrop) {
        job *victim = NULL;
        for (job *q = J.head; q; q = q->next)
            if (q != j && q->scene && !q->loading && q->ninflight == 0 &&
                (!victim || q->m.priority < victim->m.priority ||
                 (q->m.priority == victim->m.priority && q->m.id > victim->m.id)))
                victim = q;
        if (!victim)
            break;
        log_info("job %" PRIu64 ": its scene (~%" PRIu64 " MiB) is dropped to "
                 "make room for job %" PRIu64 "'s; it is built again when its "
                 "turn comes", victim->m.id, scene_mem(victim) >> 20, j->m.id);
        used -= scene_mem(victim);
        drop[(*ndropped)++] = take_scene(victim);
        stop_clock(victim);
        if (victim->m.state == PROTO_JOB_RUNNING)
            victim->m.state = PROTO_JOB_QUEUED;
        push_changed(victim);
    }
    return used + need > J.cfg.scene_memory ? -1 : 0;
}

/* Best runnable job and what to do on it; called with J.lock held. */
static enum work_kind pick(job **out, uint32_t *tile)
{
    job *best = NULL;
    enum work_kind kind = WORK_NONE;
    uint32_t best_tile = 0;

    if (J.paused) {
        *out = NULL;
        *tile = 0;
        return WORK_NONE;
    }
    for (job *j = J.head; j; j = j->next) {
        if (!active(j) || j->m.state == PROTO_JOB_BLOCKED)
            continue;
        if (J.draining && j->m.state == PROTO_JOB_QUEUED && !j->scene)
            continue;   /* draining: nothing new starts */
        if (best && (j->m.priority < best->m.priority ||
                     (j->m.priority == best->m.priority && j->m.id > best->m.id)))
            continue;
        if (!j->scene) {
            if (j->loading)
                continue;
            best = j;
            kind = WORK_LOAD;
            continue;
        }
        while (j->cursor < j->ntiles &&
               (j->inflight[j->cursor] || spool_tiles_has(j->tiles, j->cursor)))
            j->cursor++;
        if (j->cursor >= j->ntiles)
            continue;       /* the rest is in flight */
        best = j;
        kind = WORK_TILE;
        best_tile = j->cursor;
    }
    *out = best;
    *tile = best_tile;
    return kind;
}

/* Starts j's run clock once it has a scene and a worker; a queued job
 * becomes running. Called with J.lock held; returns 1 when the metadata
 * changed and must be saved (after unlocking). */
static int begin_run(job *j)
{
    int changed = 0;
    if (j->run_start == 0) {
        j->cursor = 0;
        j->run_start = mono();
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
        push_changed(j);
    }
    return changed;
}

/* Attachment lookup inside a mapped upload. */
typedef struct upload_map {
    const spool_meta *m;
    const uint8_t *base;
    size_t size;
} upload_map;

static int resolve_upload(void *ctx, const char *name, const void **data,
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
static uint8_t *map_upload(const char *path, size_t *size, char *err,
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

static rt_overrides meta_overrides(const spool_meta *m)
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
    uint8_t *base = map_upload(path, &size, err->msg, sizeof err->msg);
    if (!base)
        return NULL;
    upload_map u = {&j->m, base, size};
    rt_overrides ov = meta_overrides(&j->m);
    if (j->m.scene_size > size)
        snprintf(err->msg, sizeof err->msg, "upload shorter than its scene");
    else
        rt_scene_load((const char *)base, j->m.scene_size, j->m.scene_name,
                      resolve_upload, &u, &ov, &s, NULL, err);
    munmap(base, size);
    return s;
}

static void *worker_main(void *arg)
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
        enum work_kind kind;
        while (!J.stopping && (kind = pick(&j, &t)) == WORK_NONE)
            pthread_cond_wait(&J.work, &J.lock);
        if (J.stopping)
            break;
        j->refs++;
        J.busy++;
        if (kind == WORK_LOAD) {
            rt_scene *dropped[8];
            int nd;
            if (make_room(j, dropped, 8, &nd) < 0) {
                char why[200];
                snprintf(why, sizeof why, "waits for scene memory: its scene "
                         "needs ~%" PRIu64 " MiB, the scenes being rendered use "
                         "~%" PRIu64 " of the %" PRIu64 " MiB budget "
                         "(scene_memory)", scene_mem(j) >> 20,
                         mem_used(NULL) >> 20, J.cfg.scene_memory >> 20);
                log_info("job %" PRIu64 " blocked: %s", j->m.id, why);
                block(j, BLOCK_MEMORY, why);
            }
            if (nd || j->m.state == PROTO_JOB_BLOCKED) {
                int blocked = j->m.state == PROTO_JOB_BLOCKED;
                J.busy--;
                pthread_mutex_unlock(&J.lock);
                for (int k = 0; k < nd; k++)
                    rt_scene_free(dropped[k]);
                if (blocked)
                    save_meta(j);
                pthread_mutex_lock(&J.lock);
                unref(j);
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
                if (active(j)) {
                    log_warnx("job %" PRIu64 " failed: %s", j->m.id, rerr.msg);
                    finish(j, PROTO_JOB_FAILED, rerr.msg);
                }
            } else if (!active(j)) {
                rt_scene_free(s);   /* cancelled while loading */
            } else if (give_scene(j, s) < 0) {
                rt_scene_free(s);
                log_warnx("job %" PRIu64 " failed: out of memory", j->m.id);
                finish(j, PROTO_JOB_FAILED, "the server ran out of memory");
                save = 1;
            } else {
                save = begin_run(j);
                push_changed(j);
                pthread_cond_broadcast(&J.work);
                uint64_t used = mem_used(NULL);
                log_info("job %" PRIu64 ": scene built (~%" PRIu64 " MiB; "
                         "scenes in memory ~%" PRIu64 " of %" PRIu64 " MiB)",
                         j->m.id, scene_mem(j) >> 20, used >> 20,
                         J.cfg.scene_memory >> 20);
            }
            /* ended now or while loading: a cancel left the upload to us */
            int ended = !active(j);
            J.busy--;
            if (save || ended) {
                pthread_mutex_unlock(&J.lock);
                save_meta(j);
                if (ended)
                    drop_upload(j);
                pthread_mutex_lock(&J.lock);
            }
            unref(j);
            continue;
        }

        /* WORK_TILE: the scene stays while ninflight > 0; a job whose
         * scene intake built starts with its first tile */
        int started = begin_run(j);
        j->inflight[t] = 1;
        j->ninflight++;
        rt_scene *scene = j->scene;
        exrio_info info = j->m.info;
        pthread_mutex_unlock(&J.lock);
        if (started)
            save_meta(j);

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
        keep = active(j) && !aborted;
        pthread_mutex_unlock(&J.lock);
        if (rc == 0 && keep)
            rc = spool_tiles_append(j->tiles, t, rays, chunk, (uint32_t)clen,
                                    err, sizeof err);

        pthread_mutex_lock(&J.lock);
        j->inflight[t] = 0;
        j->ninflight--;
        J.busy--;
        int save = 0, done = 0;
        if (rc == SPOOL_FULL && active(j)) {
            /* not the job's fault: it waits for room, this tile again */
            if (j->m.state != PROTO_JOB_BLOCKED) {
                log_warnx("job %" PRIu64 " blocked: tile (%d,%d): %s", j->m.id,
                          tx, ty, err);
                block(j, BLOCK_DISK, "the spool's disk is full (No space left "
                      "on device); the job goes on when there is room again");
                save = 1;
            }
        } else if (rc < 0 && active(j)) {
            log_warnx("job %" PRIu64 " failed: tile (%d,%d): %s", j->m.id, tx, ty, err);
            finish(j, PROTO_JOB_FAILED, err);
            save = 1;
        } else if (rc == 0 && keep) {
            log_debug("job %" PRIu64 ": tile %u rendered (%zu bytes)", j->m.id, t, clen);
            j->m.rays += rays;
            j->run_tiles++;
            J.tiles_rendered++;
            J.rays += rays;
            if (active(j) && spool_tiles_count(j->tiles) == j->ntiles) {
                finish(j, PROTO_JOB_DONE, NULL);
                save = done = 1;
            }
            push_changed(j);
        }
        rt_scene *drop = NULL;
        if ((!active(j) || j->m.state == PROTO_JOB_BLOCKED) && j->ninflight == 0 &&
            j->scene)
            drop = take_scene(j);   /* ended, or waits: its memory goes */
        int park = save && !active(j) && j->ninflight == 0;
        if (save || drop) {
            pthread_mutex_unlock(&J.lock);
            if (done) {
                spool_tiles_sync(j->tiles);
                log_info("job %" PRIu64 " done: %.3f s rendering, %" PRIu64
                         " rays", j->m.id, (double)j->m.elapsed_ms / 1000.0,
                         j->m.rays);
            }
            if (save)
                save_meta(j);
            if (save && !active(j))
                drop_upload(j);     /* it ended here: done or failed */
            if (park)
                spool_tiles_park(j->tiles);
            rt_scene_free(drop);
            pthread_mutex_lock(&J.lock);
        }
        unref(j);
    }
    pthread_mutex_unlock(&J.lock);
    exrio_encoder_free(enc);
    free(buf);
    return NULL;
}

/* --- intake --------------------------------------------------------- */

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
    push_event(e, 1);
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
    push_event(e, 1);
    pthread_mutex_unlock(&J.lock);
}

/* Active jobs that go before a job of this priority and id; J.lock held.
 * A new job has the highest id so far: pass UINT64_MAX. */
static uint32_t jobs_ahead(int32_t priority, uint64_t id)
{
    uint32_t ahead = 0;
    for (job *q = J.head; q; q = q->next)
        if (active(q) && q->m.id != id &&
            (q->m.priority > priority ||
             (q->m.priority == priority && q->m.id < id)))
            ahead++;
    return ahead;
}

/* Whether the job of m is within the per-job work limits (config
 * max_job_samples and max_job_output): 0, or -1 with err saying which and
 * by how much. */
static int work_check(const spool_meta *m, char *err, size_t errlen)
{
    pthread_mutex_lock(&J.lock);
    int64_t max_samples = J.cfg.max_job_samples;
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
                 "server takes at most %" PRId64 " per job (max_job_samples): "
                 "lower the resolution or the samples", m->info.width,
                 m->info.height, m->spp, samples, max_samples);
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
    uint8_t *base = map_upload(s->upload_path, &size, err, sizeof err);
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
                   jobs_ahead(m->priority, UINT64_MAX) < (uint32_t)J.nworkers &&
                   /* and its scene surely fits the budget: a mesh file's
                    * bytes grow ~13x when built (rt_scene_memory) */
                   mem_used(NULL) + 16 * (uint64_t)size + (1u << 20) <=
                       J.cfg.scene_memory;
    pthread_mutex_unlock(&J.lock);
    upload_map u = {m, base, size};
    rt_overrides ov = meta_overrides(m);
    rt_scene *built = NULL;
    rt_error rerr;
    const char *json = (const char *)base;
    int rc = runs_now
        ? rt_scene_load(json, m->scene_size, m->scene_name, resolve_upload, &u,
                        &ov, &built, NULL, &rerr)
        : rt_scene_check(json, m->scene_size, m->scene_name, resolve_upload, &u,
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
    if (jobs_disk_room(spool_tiles_worst(ntiles, exrio_worst_bytes(&m->info)),
                       err, sizeof err) < 0) {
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
    insert(j);
    /* keep the built scene only for a job that a worker takes now; the
     * others build theirs when their turn comes (memory for queued jobs) */
    if (runs_now && jobs_ahead(j->m.priority, j->m.id) < (uint32_t)J.nworkers &&
        !J.draining && mem_used(NULL) + scene_mem(j) <= J.cfg.scene_memory &&
        give_scene(j, built) == 0)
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

static void *intake_main(void *arg)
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
        if (active(j) && j != but)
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

/* Memory-blocked jobs go on, in run order, while they fit beside the
 * scenes being rendered (idle ones can be dropped for them). */
static void unblock_memory(void)
{
    pthread_mutex_lock(&J.lock);
    uint64_t idle, busy = mem_used(&idle);
    busy -= idle;
    for (;;) {
        job *best = NULL;
        for (job *j = J.head; j; j = j->next)
            if (j->m.state == PROTO_JOB_BLOCKED && j->blocked == BLOCK_MEMORY &&
                (!best || j->m.priority > best->m.priority ||
                 (j->m.priority == best->m.priority && j->m.id < best->m.id)))
                best = j;
        if (!best || busy + scene_mem(best) > J.cfg.scene_memory)
            break;
        busy += scene_mem(best);
        log_info("job %" PRIu64 ": scene memory is free again; it goes on",
                 best->m.id);
        unblock(best);
    }
    pthread_mutex_unlock(&J.lock);
}

/* Disk-blocked jobs go on when the disk has room for what each may still
 * write (and what the others were promised). */
static void unblock_disk(void)
{
    pthread_mutex_lock(&J.lock);
    for (job *j = J.head; j; j = j->next)
        if (j->m.state == PROTO_JOB_BLOCKED && j->blocked == BLOCK_DISK &&
            room_for(disk_left(j), disk_promised(j), NULL, 0) == 0) {
            log_info("job %" PRIu64 ": the spool has room again; it goes on",
                     j->m.id);
            unblock(j);
        }
    pthread_mutex_unlock(&J.lock);
}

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
        if (active(j)) {
            all++;
            mine += !strcmp(j->m.owner, owner);
        }
    int max_all = J.cfg.max_jobs, max_mine = J.cfg.max_jobs_per_owner;
    pthread_mutex_unlock(&J.lock);
    if ((int)all >= max_all) {
        proto_err_set(err, PROTO_E_BUSY, "the queue is full (%d jobs queued or "
                      "running)", max_all);
        return -1;
    }
    if ((int)mine >= max_mine) {
        proto_err_set(err, PROTO_E_LIMIT, "%s already has %u job%s queued or "
                      "running, and %d is the limit (max_jobs_per_owner)", owner,
                      mine, mine == 1 ? "" : "s", max_mine);
        return -1;
    }
    return 0;
}

/* --- start and stop -------------------------------------------------- */

int jobs_start(spool *sp, const jobs_config *cfg, int wake_fd, int urgent_fd,
               char *err, size_t errlen)
{
    int n = 0;
    J.sp = sp;
    J.cfg = *cfg;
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
    /* killed after its last tile, before it was marked done */
    for (job *j = J.head; j; j = j->next) {
        if (active(j) && spool_tiles_count(j->tiles) == j->ntiles) {
            finish(j, PROTO_JOB_DONE, NULL);
            save_meta(j);
        }
        if (!active(j))
            drop_upload(j);         /* ended before this start */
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
        stop_clock(j);
    pthread_mutex_unlock(&J.lock);
    for (job *j = J.head; j; j = j->next)
        if (j->m.state == PROTO_JOB_RUNNING)
            save_meta(j);
    pthread_mutex_lock(&J.lock);
    while (J.head) {
        job *j = J.head;
        J.head = j->next;
        j->listed = 0;
        unref(j);
    }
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
    J.cfg.max_jobs_per_owner = cfg->max_jobs_per_owner;
    J.cfg.retention_s = cfg->retention_s;
    pthread_mutex_unlock(&J.lock);
}

/* --- queries and changes ------------------------------------------- */

/* Position in the run order among queued jobs (1 = next); 0 if not queued.
 * Called with J.lock held. */
static uint32_t queue_pos(const job *q)
{
    if (q->m.state != PROTO_JOB_QUEUED)
        return 0;
    uint32_t pos = 1;
    for (job *j = J.head; j; j = j->next)
        if (j != q && j->m.state == PROTO_JOB_QUEUED &&
            (j->m.priority > q->m.priority ||
             (j->m.priority == q->m.priority && j->m.id < q->m.id)))
            pos++;
    return pos;
}

/* Run order among queued jobs, for the sort in number_queue. */
static int queue_cmp(const void *a, const void *b)
{
    const job *x = *(job *const *)a, *y = *(job *const *)b;
    if (x->m.priority != y->m.priority)
        return x->m.priority > y->m.priority ? -1 : 1;
    return x->m.id < y->m.id ? -1 : x->m.id > y->m.id;
}

/* Sets every job's qpos to its queue_pos in one sort, not one scan of the
 * table per job: a LIST of 1000 queued jobs is not a million comparisons.
 * Returns -1 (qpos unset) when out of memory. Called with J.lock held. */
static int number_queue(void)
{
    size_t n = 0, k = 0;
    for (job *j = J.head; j; j = j->next)
        n += j->m.state == PROTO_JOB_QUEUED;
    job **q = malloc((n ? n : 1) * sizeof *q);
    if (!q)
        return -1;
    for (job *j = J.head; j; j = j->next) {
        j->qpos = 0;
        if (j->m.state == PROTO_JOB_QUEUED)
            q[k++] = j;
    }
    qsort(q, n, sizeof *q, queue_cmp);
    for (k = 0; k < n; k++)
        q[k]->qpos = (uint32_t)k + 1;
    free(q);
    return 0;
}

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
    i->queue_pos = numbered ? j->qpos : queue_pos(j);
    i->rays = j->m.rays;
    i->submitted_ms = j->m.submitted_ms;
    i->started_ms = j->m.started_ms;
    i->finished_ms = j->m.finished_ms;
    i->elapsed_ms = j->run_start > 0 ?
        j->run_elapsed_base + (uint64_t)((mono() - j->run_start) * 1000.0) :
        j->m.elapsed_ms;
    i->eta_ms = -1;
    if (j->run_start > 0 && j->run_tiles > 0) {
        double per = (mono() - j->run_start) / j->run_tiles;
        i->eta_ms = (int64_t)(per * (double)(j->ntiles - i->tiles_done) * 1000.0);
    } else if (!active(j)) {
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
    job *j = find(id);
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
    int numbered = number_queue() == 0;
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
    job *j = find(id);
    if (!j) {
        pthread_mutex_unlock(&J.lock);
        proto_err_set(err, PROTO_E_NO_SUCH_JOB, "no job %" PRIu64, id);
        return NULL;
    }
    *state = j->m.state;
    if (!active(j)) {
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
    finish(j, state, why);
    atomic_store(&j->abort, 1);     /* tiles being rendered stop at once */
    rt_scene *drop = NULL;
    if (j->ninflight == 0 && !j->loading)
        drop = take_scene(j);
    int loading = j->loading;       /* then the loader drops the upload */
    j->refs++;
    pthread_mutex_unlock(&J.lock);
    rt_scene_free(drop);
    save_meta(j);
    if (!loading)
        drop_upload(j);
    pthread_mutex_lock(&J.lock);
    unref(j);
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
        while (j && !(active(j) && j->run_start > 0 && over_time(j)))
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
    push_changed(j);
    pthread_cond_broadcast(&J.work);
    pthread_mutex_unlock(&J.lock);
    save_meta(j);
    log_info("job %" PRIu64 " priority set to %d", id, prio);
    pthread_mutex_lock(&J.lock);
    unref(j);
    pthread_mutex_unlock(&J.lock);
    return 0;
}

job *jobs_acquire(uint64_t id)
{
    pthread_mutex_lock(&J.lock);
    job *j = find(id);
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
    unref(j);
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
    unblock_disk();
    unblock_memory();
    pthread_mutex_lock(&J.lock);
    int64_t keep_ms = (int64_t)J.cfg.retention_s * 1000;
    for (job **p = &J.head; *p;) {
        job *j = *p;
        if (active(j) || j->loading || j->ninflight) {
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
        unref(j);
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
