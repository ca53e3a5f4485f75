/*
 * jobs.h -- the job table, the scheduler and the threads that do the work.
 *
 * Three kinds of thread meet here:
 *  - the event loop (server.c), which submits, queries and changes jobs and
 *    never blocks on rendering or disk-heavy work;
 *  - one intake thread, which validates an uploaded scene and makes the
 *    job durable in the spool before it may be acknowledged;
 *  - the render workers, which build a job's scene when it comes up, then
 *    take its tiles one at a time (highest priority first, then submission
 *    order), render, encode and append them to the spool.
 * Workers and intake never touch a socket: what the loop must know comes
 * back as events, with a write to the wake-up fd.
 *
 * One mutex guards the table. A job is reference counted so that a stream
 * can keep reading its tiles while the job is expired or cancelled.
 *
 * The layer is four files sharing daemon/jobs_int.h: jobs.c (the table,
 * each job's life, recovery, queries and changes), sched.c (the order of
 * work and the scene memory budget), worker.c (the render workers) and
 * intake.c (the intake thread and the disk budget).
 */
#ifndef TESSERA_JOBS_H
#define TESSERA_JOBS_H

#include <limits.h>
#include <stdint.h>

#include "daemon/spool.h"
#include "proto/proto.h"

typedef struct job job;

/* A submission handed to the intake thread. meta holds what the client
 * asked for (priority, label, scene name, owner, overrides, output, token,
 * scene_size and the attachment manifest); upload_path the file holding
 * the scene followed by the attachments. */
typedef struct jobs_submission {
    uint64_t conn_id;           /* who asked, for the reply event */
    uint32_t tag;
    uint32_t stream_flags;      /* SUBMIT.flags, returned in the event */
    spool_meta meta;
    char upload_path[PATH_MAX];
    /* SUBMIT with FILES: the client's open files, one per attachment,
     * which intake copies into the upload after the scene JSON */
    uint32_t nfiles;
    int files[PROTO_MAX_ATTACHMENTS];
    uint64_t reserved;          /* disk promised to the upload (spool) */
} jobs_submission;

/* Frees s, closes the files it holds (not its upload file) and gives back
 * the disk reserved for its upload. */
void jobs_submission_free(jobs_submission *s);

enum jobs_event_kind {
    JOBS_EV_ACCEPTED,           /* job_id is durable; reply to conn_id */
    JOBS_EV_REJECTED,           /* err says why; reply to conn_id */
    JOBS_EV_CHANGED             /* job_id has new tiles or a new state */
};

typedef struct jobs_event {
    enum jobs_event_kind kind;
    uint64_t conn_id;
    uint32_t tag;
    uint32_t stream_flags;      /* ACCEPTED: the submission's */
    uint64_t job_id;
    int existing;               /* ACCEPTED: the client token matched */
    proto_err err;
    struct jobs_event *next;
} jobs_event;

typedef struct jobs_config {
    int workers;                /* render threads */
    int max_jobs;               /* queued + running */
    int retention_s;
    int fairshare_half_life_s;  /* docs/SCHEDULING.md */
    uint64_t max_job_output;    /* bytes of the worst-case image */
    int max_job_time_s;         /* rendering, 0: no limit */
    uint64_t spool_min_free;    /* bytes the spool's disk keeps free */
    uint64_t scene_memory;      /* bytes of built scenes at once */
} jobs_config;

/* Recovers the spool (every job in it comes back: finished ones stay
 * fetchable, unfinished ones are queued again and render only the tiles
 * they lack), then starts the intake thread and the workers. Events are
 * announced by writing 1 to an eventfd: wake_fd for rendered tiles, which
 * may wait a few milliseconds to go out together, urgent_fd for the rest
 * (accepted, rejected, started, finished). */
int jobs_start(spool *sp, const jobs_config *cfg, int wake_fd, int urgent_fd,
               char *err, size_t errlen);

/* Stops the threads: a tile being rendered is abandoned within an 8x8
 * pixel block (it is rendered again at the next start), nothing new
 * starts. Then frees the table. */
void jobs_stop(void);

/* Settings that a reload may change. */
void jobs_reconfigure(const jobs_config *cfg);

/* Before an upload: the job of owner with client token (0 if none), and
 * whether the owner may queue another job (0) or not (-1, err set). */
uint64_t jobs_find_token(const char *owner, uint64_t token);
int jobs_may_queue(const char *owner, proto_err *err);

/* Whether the spool's disk has room for need more bytes beside what
 * accepted jobs may still write (each its worst-case image, less what its
 * tile log holds), what uploads in progress were promised and the
 * spool_min_free kept: 0, or -1 with err saying how much is missing. */
int jobs_disk_room(uint64_t need, char *err, size_t errlen);

/* Whether owner has a job on the daemon, in any state (the connection
 * reserve is for them): a user, or an origin ("tcp:ADDR") that submitted
 * one. */
int jobs_owner_has_job(const char *owner);

/* Takes ownership of s (freed by the intake thread). */
void jobs_submit(jobs_submission *s);

/* Takes every pending event, oldest first; free each with free(). */
jobs_event *jobs_events_take(void);

/* Fills *out with a snapshot of job id; string views point into the
 * caller-provided holder (valid until its next use). -1 if no such job. */
typedef struct jobs_snapshot {
    proto_job_info info;
    proto_image_info image;
    char label[PROTO_MAX_LABEL + 1];
    char scene_name[PROTO_MAX_NAME + 1];
    char message[PROTO_MAX_MESSAGE];
    char owner[PROTO_MAX_USER + 1];
} jobs_snapshot;

int jobs_snapshot_get(uint64_t id, jobs_snapshot *out);

/* Which jobs jobs_foreach visits. */
typedef struct jobs_select {
    uint32_t mask;              /* state bits (1 << state); 0: all */
    const char *owner;          /* only this owner's; NULL: everyone's */
    uint32_t max;               /* at most this many */
    int newest;                 /* the last max of them (highest ids),
                                 * else the first */
} jobs_select;

/* Calls fn for the jobs sel selects, in id order; returns how many matched
 * in all (also those past max). */
uint32_t jobs_foreach(const jobs_select *sel,
                      void (*fn)(void *ctx, const jobs_snapshot *s), void *ctx);

/* Changes; each returns 0 or -1 with err (NO_SUCH_JOB, JOB_STATE...). */
int jobs_cancel(uint64_t id, const char *why, uint8_t *state, proto_err *err);
int jobs_set_priority(uint64_t id, int32_t prio, uint8_t *state, proto_err *err);

/* Holds job id for streaming (NULL if none). Release with jobs_release. */
job *jobs_acquire(uint64_t id);
void jobs_release(job *j);

/* For a held job: its tile count, its k-th tile in the order they reached
 * the spool, and tile i's chunk read into buf (returns the length, or -1). */
uint32_t jobs_ntiles(job *j);
int jobs_tile_nth(job *j, uint32_t k, uint32_t *tile);  /* spool_tiles_nth */
int64_t jobs_tile_read(job *j, uint32_t i, uint8_t *buf, size_t cap);

/* Fails jobs that have rendered past max_job_time, and removes finished
 * jobs past their retention; returns how many were removed. Call every
 * second or so. */
int jobs_expire(int64_t now_ms);

/* Queue control. Paused: workers take no new tile (those being rendered
 * finish). Draining: no queued job starts; running ones go on to the end. */
void jobs_set_paused(int on);
void jobs_set_draining(int on);

/* Counters for status displays, one consistent snapshot. */
typedef struct jobs_counts {
    uint32_t queued, running, done, failed, cancelled;
    uint32_t blocked;           /* of queued: waiting for disk or memory */
    uint32_t workers, busy;
    uint64_t tiles_rendered;    /* by this process */
    uint64_t rays;              /* traced by this process */
    int paused, draining;
    uint64_t running_job;       /* the running job first in run order, or 0 */
    uint32_t running_permille;  /* its progress, 0..1000 */
} jobs_counts;
void jobs_counts_get(jobs_counts *c);

int64_t jobs_now_ms(void);

#endif
