/*
 * acct.h -- job accounting: what every job used, kept in an SQLite database
 * in the spool (DIR/accounting.db), for usage reports and for fair share.
 *
 * Owns that file, its schema and the schema's versions (docs/ACCOUNTING.md
 * describes them for admins). Knows nothing of sockets, the job table or
 * the protocol: the caller says what a job used, and asks for totals.
 *
 * One row per job, keyed by (job id, submission time): job ids may start
 * again at 1 if a spool is emptied, and a row outlives its job's folder
 * (retention expiry removes the job, not its accounting).
 *
 * Threads: an acct_db handle is used by one thread at a time (the caller
 * serialises; it need not be the same thread every time). A callback of a
 * query must not call into acct.
 *
 * Errors: every function that can fail fills err with the file's path,
 * what was being done and SQLite's message. None of them is fatal to the
 * daemon: if acct_open fails (a corrupt, unreadable or newer file), log
 * err and run without accounting; if a record fails (disk full, I/O
 * error), log err and go on -- the job's next record, or its last, writes
 * the whole row again.
 *
 * Cost: acct_job_record commits with an fsync of the write-ahead log
 * (synchronous=FULL): 3.7 ms a record on this project's build VM with
 * another test run busy, more on a loaded disk; and it may wait up to
 * ACCT_BUSY_TIMEOUT_MS for another writer. Call it where a few
 * milliseconds of blocking are acceptable (not once per tile). Queries
 * stream rows through callbacks; the module's memory is SQLite's page
 * cache (2 MiB by default) and its prepared statements, whatever the table
 * holds.
 */
#ifndef TESSERA_ACCT_H
#define TESSERA_ACCT_H

#include <stddef.h>
#include <stdint.h>

/* The schema this build writes (PRAGMA user_version). acct_open migrates
 * an older file to it and refuses a newer one. */
#define ACCT_SCHEMA_VERSION 1

/* A user name: Debian's useradd allows 32 characters, directory services
 * longer ones; 64 leaves room for both. */
#define ACCT_MAX_OWNER 64

/* How long a write waits for another connection's write lock (an admin's
 * sqlite3 shell writing, a checkpoint) before it fails with "database is
 * locked". Readers never block the daemon's writes in WAL mode; 2 s covers
 * a short write by hand and still bounds the stall of the daemon's thread. */
#define ACCT_BUSY_TIMEOUT_MS 2000

/* (Not `acct`: glibc's <unistd.h> declares acct(2), process accounting.) */
typedef struct acct_db acct_db;

/*
 * Opens DIR/accounting.db, creating it (mode 0600) if it does not exist:
 * WAL journal, synchronous=FULL (a recorded row survives a crash or a power
 * loss), a busy timeout of ACCT_BUSY_TIMEOUT_MS, and the schema checked and
 * migrated to ACCT_SCHEMA_VERSION in one transaction. Refuses a symbolic
 * link, a file that is not an SQLite database, a database that is not
 * Tessera's, and one of a newer schema. Returns NULL with err filled on
 * failure: the caller logs it and goes on without accounting.
 */
acct_db *acct_open(const char *dir, char *err, size_t errlen);

/* Closes the database (checkpointing its WAL into it). acct_close(NULL)
 * does nothing. */
void acct_close(acct_db *a);

/* A job's usage, as recorded. Strings are NUL-terminated. */
typedef struct acct_job {
    uint64_t job_id;                /* 1 or more */
    int64_t submitted_ms;           /* Unix ms; with job_id, the row's key */
    char owner[ACCT_MAX_OWNER + 1]; /* user name, not empty */
    int64_t uid;                    /* -1: unknown */
    char auth[8];                   /* how the owner was identified:
                                     * "unix", "munge", "token", "none" */
    int64_t started_ms, ended_ms;   /* Unix ms; 0: not yet */
    char outcome[12];               /* "" while it runs (ended_ms 0);
                                     * "done", "failed" or "cancelled" once
                                     * it has ended (ended_ms set) */
    uint64_t render_ms;             /* worker time spent rendering, summed
                                     * over its tiles */
    uint64_t rays, tiles;           /* rays traced, tiles rendered */
    uint64_t pixel_samples;         /* pixels rendered x samples each */
    uint64_t bytes;                 /* encoded image bytes spooled */
    int64_t recorded_ms;            /* Unix ms of this record (the caller's
                                     * clock, jobs_now_ms()); > 0 */
} acct_job;

/*
 * Inserts the row of (j->job_id, j->submitted_ms), or replaces every other
 * field of it: the last record of a job wins. Call it when a job starts,
 * every so often while it runs (its render time then counts in fair share
 * at once, and survives a crash), and when it ends (outcome and ended_ms
 * set). One statement, one transaction: the row is on disk when it
 * returns 0. Returns -1 with err filled on a bad field or a database error
 * (disk full, I/O error, locked beyond the timeout); nothing is written.
 * The counters are at most INT64_MAX (SQLite's integers are signed).
 */
int acct_job_record(acct_db *a, const acct_job *j, char *err, size_t errlen);

/*
 * A row's time, for every window and for fair share: its ended_ms, or its
 * recorded_ms while it runs. A window [since_ms, until_ms) takes the rows
 * whose time t has since_ms <= t < until_ms; 0 leaves that side unbounded.
 * user NULL means every user; otherwise the name is matched exactly.
 *
 * The callbacks return 0 to go on, anything else to stop (the query then
 * returns 0 too). Each query returns 0, or -1 with err filled.
 */

/* One user's jobs in a window, summed. */
typedef struct acct_user_total {
    char owner[ACCT_MAX_OWNER + 1];
    int64_t uid;                    /* the largest seen; -1: never known */
    uint32_t jobs;                  /* rows in the window, running ones too */
    uint32_t done, failed, cancelled;
    uint64_t render_ms, rays, tiles, pixel_samples, bytes;
    int64_t first_ms;               /* earliest submitted_ms of those jobs */
    int64_t last_ms;                /* latest row time of those jobs */
} acct_user_total;

/* Per-user totals of the rows in the window, one callback per user, in
 * byte order of the names. */
int acct_totals(acct_db *a, const char *user, int64_t since_ms, int64_t until_ms,
                int (*fn)(void *ctx, const acct_user_total *t), void *ctx,
                char *err, size_t errlen);

/* The rows in the window themselves (like sacct), newest first by row time
 * (then by job id, highest first), at most limit of them (0: all). */
int acct_jobs(acct_db *a, const char *user, int64_t since_ms, int64_t until_ms,
              uint32_t limit, int (*fn)(void *ctx, const acct_job *j),
              void *ctx, char *err, size_t errlen);

/*
 * Fair share: each user's render time decayed with a half-life of
 * half_life_s seconds (> 0) to now_ms,
 *     decayed = sum over the user's rows of render_ms * 2^(-(now - t) / H)
 * with t the row's time (a row whose t is after now counts whole). One
 * callback per user with render time, in byte order of the names. Reads
 * every row with render time: call it when shares are due (every few
 * seconds at most), not for every scheduling decision.
 */
int acct_decayed(acct_db *a, int64_t now_ms, double half_life_s,
                 int (*fn)(void *ctx, const char *owner, double decayed_ms),
                 void *ctx, char *err, size_t errlen);

/* The largest job id ever recorded into *max (0 if none), so that a new or
 * emptied spool does not give out an id accounting already holds. 0, or -1
 * with err filled (then *max is untouched: do not guess). */
int acct_max_job_id(acct_db *a, uint64_t *max, char *err, size_t errlen);

#endif
