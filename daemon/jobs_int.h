/*
 * jobs_int.h -- what the files of the jobs layer share; internal to them.
 *
 * The jobs layer (its public face is jobs.h) is four files that depend on
 * one another through this header only:
 *   jobs.c    the table of jobs, their life (state changes, metadata
 *             writes), events for the loop, recovery, start and stop,
 *             queries and changes;
 *   sched.c   the order of work: which tile a free worker takes, the queue
 *             positions, and the scene memory budget;
 *   worker.c  the render workers: building a job's scene, rendering,
 *             encoding and spooling its tiles;
 *   intake.c  the intake thread (checking and spooling submissions) and
 *             the spool's disk budget.
 * One mutex (J.lock) guards everything in struct jobs_shared and in every
 * job; "with J.lock" below says a function must be called holding it.
 */
#ifndef TESSERA_JOBS_INT_H
#define TESSERA_JOBS_INT_H

#include <pthread.h>
#include <stdatomic.h>
#include <stdint.h>

#include "daemon/jobs.h"
#include "daemon/spool.h"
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
    int64_t accounted_ms;       /* when its accounting row was last queued */
    struct sched_user *user;    /* its owner's fair-share record (sched.c);
                                 * set when it enters the table */
    struct job *next;           /* table, in id order */
};

struct jobs_shared {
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
};
extern struct jobs_shared jobs_shared;
#define J jobs_shared

/* --- jobs.c ------------------------------------------------------------ */

double jobs_mono(void);                 /* monotonic seconds */
/* Not ended: queued, running, or blocked waiting for a resource. */
int job_active(const job *j);
/* Queues an event for the loop and wakes it (urgent: at once). With
 * J.lock. */
void jobs_push_event(jobs_event *e, int urgent);
/* Announces that j changed (a CHANGED event, at most one pending). With
 * J.lock. */
void job_changed(job *j);
job *job_find(uint64_t id);             /* with J.lock */
void job_insert(job *j);                /* into the table; with J.lock */
void job_unref(job *j);                 /* with J.lock */
/* A job for metadata m, its tile log opened (and parked); NULL with err. */
job *job_new(const spool_meta *m, char *err, size_t errlen);
/* Writes j's metadata; WITHOUT J.lock (it fsyncs). */
void job_save_meta(job *j);
void job_stop_clock(job *j);            /* ends a run's clock; with J.lock */
/* Blocks active j on resource kind (BLOCK_*), why says which; back in the
 * queue with job_unblock. With J.lock; the caller saves the metadata. */
void job_block(job *j, int kind, const char *why);
void job_unblock(job *j);
/* Moves j to a final state; with J.lock; the caller saves the metadata. */
void job_finish(job *j, uint8_t state, const char *msg);
/* An ended job's upload goes back to the spool; without J.lock, after the
 * final state was saved. */
void job_drop_upload(const job *j);
/* Queues j's accounting row as it is now (ledger.c writes it): at its
 * start, every JOBS_ACCOUNT_S while it runs, at its end. With J.lock. */
void job_account(job *j);
#define JOBS_ACCOUNT_S 30

/* --- sched.c ----------------------------------------------------------- */

enum work_kind { WORK_NONE, WORK_LOAD, WORK_TILE };

/* What j's built scene takes (estimated at intake). */
uint64_t sched_scene_mem(const job *j);
/* Built scenes in memory (or being built), and of those the idle ones
 * (*idle, may be NULL). With J.lock. */
uint64_t sched_mem_used(uint64_t *idle);
/* Gives j its scene and in-flight map: 0, or -1 when out of memory. With
 * J.lock. */
int sched_give_scene(job *j, rt_scene *s);
/* Takes j's scene away (to free after unlocking). With J.lock. */
rt_scene *sched_take_scene(job *j);
/* Before j's scene is built: drops idle scenes for it into drop[]; 0 when
 * j fits, -1 when not. With J.lock. */
int sched_make_room(job *j, rt_scene **drop, int ndrop, int *ndropped);
/* The work a free worker takes next: a job whose scene to build, or a
 * tile, or none. With J.lock. */
enum work_kind sched_pick(job **out, uint32_t *tile);
/* Memory-blocked jobs go on while they fit. Takes J.lock. */
void sched_unblock_memory(void);
/* Queue positions: one job's (1 = next; 0 if not queued), or every job's
 * qpos in one sort (-1 when out of memory). With J.lock. */
uint32_t sched_queue_pos(const job *q);
int sched_number_queue(void);
/* Active jobs that go before a job of owner with this priority and id (a
 * new one: UINT64_MAX). With J.lock. */
uint32_t sched_ahead(const char *owner, int32_t priority, uint64_t id);
/* Fair share (all with J.lock): the half-life of usage; a job's owner
 * record (when it enters the table); a user's usage from before the start
 * (the accounting database); a tile begun, and ended after ms of work
 * (rendered: charged to its owner); the records freed (jobs_stop). */
void sched_configure(int half_life_s);
void sched_attach(job *j);
void sched_seed(const char *user, double usage_ms);
void sched_tile_begin(job *j);
void sched_tile_end(job *j, double ms, int rendered);
void sched_reset(void);

/* --- worker.c ---------------------------------------------------------- */

/* Attachment lookup inside a mapped upload. */
typedef struct upload_map {
    const spool_meta *m;
    const uint8_t *base;
    size_t size;
} upload_map;

/* rt_resolve_fn over an upload_map: an attachment by name. */
int worker_resolve(void *ctx, const char *name, const void **data,
                   size_t *size, rt_error *err);
/* Maps an upload file read-only; the base, or NULL with err. */
uint8_t *worker_map_upload(const char *path, size_t *size, char *err,
                           size_t errlen);
/* The submission's overrides of the scene's settings. */
rt_overrides worker_overrides(const spool_meta *m);
void *worker_main(void *arg);           /* a render worker thread */

/* --- intake.c ---------------------------------------------------------- */

void *intake_main(void *arg);           /* the intake thread */
/* Disk-blocked jobs go on when there is room. Takes J.lock. */
void intake_unblock_disk(void);

#endif
