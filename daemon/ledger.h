/*
 * ledger.h -- the accounting thread (ledger.c): the one owner of the
 * accounting database (acct.h), so that neither the event loop nor the
 * render workers ever wait for SQLite's fsync (~3 ms a row) or its reads.
 *
 * Rows go in through ledger_record(), which only queues: a flood of
 * updates of one job is one write, and the queue is bounded. Usage reports
 * (USAGE, PROTOCOL.md 7.24) go in through ledger_query() and come back as
 * events, each an encoded USAGE_REPLY or an error, announced on an eventfd
 * like jobs_events_take()'s; the event loop sends them. The thread does
 * the work in the order it was asked: a report sees every row recorded
 * before it was asked for.
 *
 * Knows nothing of sockets, connections or the job table: a query names
 * the connection by its id, and the caller decides who may see what.
 *
 * Without accounting (the database cannot be opened: corrupt, unreadable,
 * newer), the daemon runs on: ledger_start logs why, rows are dropped, and
 * queries are refused at once with INTERNAL and that reason.
 */
#ifndef TESSERA_LEDGER_H
#define TESSERA_LEDGER_H

#include <stddef.h>
#include <stdint.h>

#include "daemon/acct.h"
#include "proto/proto.h"

/* Rows waiting to be written, at most: after coalescing, one per job, and
 * at most max_jobs (1000 by default) jobs are queued or running, so this
 * is reached only when the disk stalls for many seconds. About 200 bytes
 * each: 800 KiB, allocated once at the start. Beyond it the oldest update
 * of a running job is dropped (its next record writes the whole row), and
 * a final row only when every waiting row is final; the thread logs both. */
#define LEDGER_MAX_PENDING 4096

/*
 * Opens SPOOL_DIR/accounting.db (acct_open) and starts the thread; events
 * are announced by writing 1 to the eventfd wake_fd. Call once, after the
 * spool exists and before jobs_start (whose recovery may record, and whose
 * ids and fair share start from ledger_max_job_id and ledger_decayed).
 * Returns 0; or -1 with err saying why accounting is unavailable (already
 * logged): the daemon goes on without it.
 */
int ledger_start(const char *spool_dir, int wake_fd, char *err, size_t errlen);

/* Writes every row queued so far, discards the queries not yet answered
 * (their connections are gone), stops the thread, closes the database and
 * frees the events not taken. Call after jobs_stop, whose last records it
 * writes: a clean stop loses no row. Records after it are dropped. */
void ledger_stop(void);

/*
 * Queues a write of *row (copied): the last record of a job wins, as in
 * acct_job_record. A row of the same (job_id, submitted_ms) still waiting
 * is replaced in place, so a flood of updates of one job is one write.
 * Callable from any thread, under any lock: it takes a mutex for a
 * moment, never does I/O or allocates. Dropped without accounting, and
 * when the queue is full (see LEDGER_MAX_PENDING).
 */
void ledger_record(const acct_job *row);

/*
 * The largest job id ever recorded (0 if none, or when unknown: no
 * accounting, or the read failed, which is logged). Synchronous, for the
 * start: it may wait for a write in progress; rows still queued are not
 * counted.
 */
uint64_t ledger_max_job_id(void);

/*
 * Each user's decayed render time (acct_decayed: half-life half_life_s >
 * 0, to now_ms), one fn call per user with render time, in byte order of
 * the names; fn returns 0 to go on and must not call into ledger.
 * Synchronous, for the start (fair share's initial usage): call it once
 * before the workers start; rows still queued are not counted. 0, or -1
 * when there is no accounting or the read failed (logged).
 */
int ledger_decayed(int64_t now_ms, double half_life_s,
                   int (*fn)(void *ctx, const char *owner, double decayed_ms),
                   void *ctx);

/* A usage report to make, as the event loop settled it: whose rows, and
 * who is to get the answer. */
typedef struct ledger_request {
    uint64_t conn_id;           /* the connection to answer, by id */
    uint32_t tag;               /* the USAGE's */
    uint16_t version;           /* the connection's: the reply's layout */
    uint32_t flags;             /* PROTO_USAGE_JOBS: job rows, else totals */
    int64_t since_ms, until_ms; /* the window; 0 leaves a side open */
    uint32_t limit;             /* records, 1 .. PROTO_MAX_USAGE_RECORDS;
                                 * 0: PROTO_MAX_USAGE_RECORDS */
    char user[PROTO_MAX_USER + 1];  /* only this user's; "": every user's */
    double half_life_s;         /* > 0: totals carry decayed usage and
                                 * shares with this half-life; 0: none */
} ledger_request;

/*
 * Queues *q (copied) for the thread. 0; or -1 with err set and nothing
 * queued: BUSY when conn_id has PROTO_MAX_USAGE_QUERIES_PER_CONN queries
 * unanswered (asked, and their events not yet taken) or all connections
 * PROTO_MAX_USAGE_QUERIES; INTERNAL without accounting ("accounting is
 * unavailable: " and why) or out of memory. Event loop thread.
 */
int ledger_query(const ledger_request *q, proto_err *err);

/* The answer to one query: the frame to send, or the error to send in its
 * place (a read that failed, a reply that would not encode). */
typedef struct ledger_event {
    uint64_t conn_id;
    uint32_t tag;
    proto_err err;              /* err.code 0: frame holds the reply */
    size_t len;                 /* bytes of frame: header and payload */
    struct ledger_event *next;
    uint8_t frame[];            /* a whole USAGE_REPLY, tag included */
} ledger_event;

/* Takes every answered query, oldest first; free each with free(). Their
 * connections may have closed meanwhile: look them up by id. */
ledger_event *ledger_events_take(void);

/* What the accounting has done since the start, for logs and status. */
typedef struct ledger_counts {
    int available;              /* the database is open */
    uint32_t pending;           /* rows waiting */
    uint64_t written, failed;   /* rows recorded, and records that failed */
    uint64_t dropped_updates;   /* updates of running jobs dropped */
    uint64_t dropped_finals;    /* final rows dropped: usage lost */
    uint64_t queries;           /* answered */
} ledger_counts;
void ledger_counts_get(ledger_counts *c);

#endif
