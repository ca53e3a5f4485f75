/*
 * acct.c -- the accounting database (acct.h): its file, schema, migrations
 * and the few statements the daemon runs on it.
 *
 * Every statement is prepared once in acct_open and kept; values reach
 * SQLite only as bound parameters (an owner name is whatever a user or a
 * directory service says). A statement is reset as soon as its rows are
 * read: a statement left stepping holds a read snapshot, and the WAL cannot
 * be checkpointed past it, so it would grow without bound.
 */
#include <errno.h>
#include <fcntl.h>
#include <inttypes.h>
#include <limits.h>
#include <math.h>
#include <sqlite3.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>
#include <unistd.h>

#include "daemon/acct.h"

#define ACCT_FILE "accounting.db"

/* The WAL is cut back to this size when it is reset after a checkpoint:
 * without a limit it keeps the largest size it ever reached (a long read
 * by an admin's shell holds checkpoints back and lets it grow). 4 MiB is
 * the default automatic checkpoint's 1000 pages of 4 KiB. */
#define ACCT_WAL_LIMIT_BYTES (4 * 1024 * 1024)

/*
 * migrations[v] takes a database of schema version v to v + 1; a new file
 * is version 0. Append to the list, never edit what is there: databases in
 * the field have run the steps before their version. The columns are
 * described for admins in docs/ACCOUNTING.md.
 */
static const char *const migrations[] = {
    /* 0 -> 1: one row per job. at_ms is the row's time for windows and
     * for fair share (acct.h), computed by SQLite, never stored. */
    "CREATE TABLE job ("
    " job_id INTEGER NOT NULL,"
    " submitted_ms INTEGER NOT NULL,"
    " owner TEXT NOT NULL,"
    " uid INTEGER NOT NULL,"
    " auth TEXT NOT NULL,"
    " started_ms INTEGER NOT NULL,"
    " ended_ms INTEGER NOT NULL,"
    " outcome TEXT NOT NULL,"
    " render_ms INTEGER NOT NULL,"
    " rays INTEGER NOT NULL,"
    " tiles INTEGER NOT NULL,"
    " pixel_samples INTEGER NOT NULL,"
    " bytes INTEGER NOT NULL,"
    " recorded_ms INTEGER NOT NULL,"
    " at_ms INTEGER GENERATED ALWAYS AS"
    "  (CASE WHEN ended_ms <> 0 THEN ended_ms ELSE recorded_ms END) VIRTUAL,"
    " PRIMARY KEY (job_id, submitted_ms)"
    ") WITHOUT ROWID;"
    "CREATE INDEX job_owner_at ON job (owner, at_ms);"
    "CREATE INDEX job_at ON job (at_ms);",
};

_Static_assert(sizeof migrations / sizeof migrations[0] == ACCT_SCHEMA_VERSION,
               "ACCT_SCHEMA_VERSION is the number of migrations");

/* The columns of a job row, in acct_job's order (read_job). */
#define JOB_COLS "job_id, submitted_ms, owner, uid, auth, started_ms, ended_ms," \
                 " outcome, render_ms, rays, tiles, pixel_samples, bytes, recorded_ms"

/* ?1 since, ?2 until (both always bound), ?3 the user where there is one */
#define WINDOW "at_ms >= ?1 AND at_ms < ?2"

#define TOTALS_SQL(where) \
    "SELECT owner, max(uid), count(*), sum(outcome = 'done')," \
    " sum(outcome = 'failed'), sum(outcome = 'cancelled'), sum(render_ms)," \
    " sum(rays), sum(tiles), sum(pixel_samples), sum(bytes)," \
    " min(submitted_ms), max(at_ms)" \
    " FROM job WHERE " WINDOW where " GROUP BY owner ORDER BY owner"

/* job_at and job_owner_at end with the key (job_id, submitted_ms), so this
 * order is the index's, read backwards: no sort, LIMIT stops the scan. */
#define JOBS_SQL(where) \
    "SELECT " JOB_COLS " FROM job WHERE " WINDOW where \
    " ORDER BY at_ms DESC, job_id DESC, submitted_ms DESC LIMIT ?4"

enum {
    ST_RECORD, ST_TOTALS_ALL, ST_TOTALS_USER, ST_JOBS_ALL, ST_JOBS_USER,
    ST_DECAYED, ST_MAX_ID, ST_COUNT
};

static const char *const stmt_sql[ST_COUNT] = {
    [ST_RECORD] =
        "INSERT INTO job (" JOB_COLS ")"
        " VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?10, ?11, ?12, ?13, ?14)"
        " ON CONFLICT (job_id, submitted_ms) DO UPDATE SET"
        " owner = excluded.owner, uid = excluded.uid, auth = excluded.auth,"
        " started_ms = excluded.started_ms, ended_ms = excluded.ended_ms,"
        " outcome = excluded.outcome, render_ms = excluded.render_ms,"
        " rays = excluded.rays, tiles = excluded.tiles,"
        " pixel_samples = excluded.pixel_samples, bytes = excluded.bytes,"
        " recorded_ms = excluded.recorded_ms",
    [ST_TOTALS_ALL] = TOTALS_SQL(""),
    [ST_TOTALS_USER] = TOTALS_SQL(" AND owner = ?3"),
    [ST_JOBS_ALL] = JOBS_SQL(""),
    [ST_JOBS_USER] = JOBS_SQL(" AND owner = ?3"),
    /* job_owner_at gives the owner order; rows without render time add
     * nothing */
    [ST_DECAYED] =
        "SELECT owner, render_ms, at_ms FROM job WHERE render_ms > 0 ORDER BY owner",
    [ST_MAX_ID] = "SELECT max(job_id) FROM job",
};

struct acct_db {
    sqlite3 *db;
    char path[PATH_MAX];
    sqlite3_stmt *st[ST_COUNT];
};

/* "PATH: what: SQLite's message" into err; returns -1. */
static int db_fail(const acct_db *a, const char *what, char *err, size_t errlen)
{
    snprintf(err, errlen, "%s: %s: %s", a->path, what, sqlite3_errmsg(a->db));
    return -1;
}

/* Ends a run of st that stopped with step result rc (SQLITE_DONE, or
 * SQLITE_ROW when the caller stopped early): the statement is reset and
 * its bindings cleared. 0, or -1 with err filled when rc is an error. */
static int stmt_end(acct_db *a, sqlite3_stmt *st, int rc, const char *what,
                    char *err, size_t errlen)
{
    int r = 0;
    if (rc != SQLITE_DONE && rc != SQLITE_ROW)
        r = db_fail(a, what, err, errlen);     /* before reset: its message */
    sqlite3_reset(st);
    sqlite3_clear_bindings(st);
    return r;
}

/* Runs sql (no rows wanted) on a's database. */
static int exec(acct_db *a, const char *sql, const char *what, char *err, size_t errlen)
{
    if (sqlite3_exec(a->db, sql, NULL, NULL, NULL) != SQLITE_OK)
        return db_fail(a, what, err, errlen);
    return 0;
}

/* The first column of the one row sql gives, as an integer (and as text
 * into text[textlen] if text is not NULL); what names it in errors. */
static int query_one(acct_db *a, const char *sql, const char *what, int64_t *val,
                     char *text, size_t textlen, char *err, size_t errlen)
{
    sqlite3_stmt *st;
    if (sqlite3_prepare_v2(a->db, sql, -1, &st, NULL) != SQLITE_OK)
        return db_fail(a, what, err, errlen);
    int rc = sqlite3_step(st);
    if (rc == SQLITE_ROW) {
        *val = sqlite3_column_int64(st, 0);
        if (text) {
            const unsigned char *s = sqlite3_column_text(st, 0);
            snprintf(text, textlen, "%s", s ? (const char *)s : "");
        }
        rc = SQLITE_OK;
    } else if (rc == SQLITE_DONE) {
        snprintf(err, errlen, "%s: %s: no row", a->path, what);
        sqlite3_finalize(st);
        return -1;
    }
    int r = rc == SQLITE_OK ? 0 : db_fail(a, what, err, errlen);
    sqlite3_finalize(st);
    return r;
}

/*
 * Brings the schema to ACCT_SCHEMA_VERSION, in one write transaction (so
 * a crash mid-way leaves the old version whole). Version 0 is a new file
 * only if it holds no table: anything else with version 0 is some other
 * program's database, left alone.
 */
static int migrate(acct_db *a, char *err, size_t errlen)
{
    int64_t version, tables;
    char sql[64], what[64];

    if (exec(a, "BEGIN IMMEDIATE", "starting the schema check", err, errlen) < 0)
        return -1;
    if (query_one(a, "PRAGMA user_version", "reading the schema version", &version,
                  NULL, 0, err, errlen) < 0 ||
        query_one(a, "SELECT count(*) FROM sqlite_master", "reading the schema",
                  &tables, NULL, 0, err, errlen) < 0)
        goto fail;
    if (version > ACCT_SCHEMA_VERSION) {
        snprintf(err, errlen, "%s: schema version %" PRId64 " is newer than this "
                 "tesserad knows (%d): it was written by a newer tesserad; run that "
                 "one, or move the file away to start accounting afresh",
                 a->path, version, ACCT_SCHEMA_VERSION);
        goto fail;
    }
    if (version < 0 || (version == 0 && tables > 0)) {
        snprintf(err, errlen, "%s: not a Tessera accounting database (it holds "
                 "%" PRId64 " tables and schema version %" PRId64 ")",
                 a->path, tables, version);
        goto fail;
    }
    for (int64_t v = version; v < ACCT_SCHEMA_VERSION; v++) {
        snprintf(what, sizeof what, "migrating schema %" PRId64 " to %" PRId64,
                 v, v + 1);
        if (exec(a, migrations[v], what, err, errlen) < 0)
            goto fail;
        snprintf(sql, sizeof sql, "PRAGMA user_version = %" PRId64, v + 1);
        if (exec(a, sql, what, err, errlen) < 0)
            goto fail;
    }
    if (exec(a, "COMMIT", "committing the schema", err, errlen) < 0)
        goto fail;
    return 0;
fail:
    if (!sqlite3_get_autocommit(a->db))
        sqlite3_exec(a->db, "ROLLBACK", NULL, NULL, NULL);
    return -1;
}

/*
 * Makes sure path is a regular file we can read and write, creating it
 * with mode 0600 (SQLite would make it 0644 less the umask; its -wal and
 * -shm files take the main file's mode). O_NOFOLLOW: a link planted in
 * the spool must not make a root daemon write elsewhere; O_NONBLOCK: a
 * FIFO must not hang the open. The descriptor is closed before SQLite
 * opens the file: closing one later would drop SQLite's POSIX locks.
 */
static int create_file(const char *path, char *err, size_t errlen)
{
    struct stat st;
    int fd = open(path, O_RDWR | O_CREAT | O_NOFOLLOW | O_NONBLOCK | O_CLOEXEC, 0600);
    if (fd < 0) {
        snprintf(err, errlen, "%s: %s", path, strerror(errno));
        return -1;
    }
    int r = 0;
    if (fstat(fd, &st) < 0) {
        snprintf(err, errlen, "%s: %s", path, strerror(errno));
        r = -1;
    } else if (!S_ISREG(st.st_mode)) {
        snprintf(err, errlen, "%s: not a regular file", path);
        r = -1;
    }
    close(fd);
    return r;
}

acct_db *acct_open(const char *dir, char *err, size_t errlen)
{
    acct_db *a = calloc(1, sizeof *a);
    char mode[16], sql[64];
    int64_t ignored;

    if (!a) {
        snprintf(err, errlen, "out of memory");
        return NULL;
    }
    int n = snprintf(a->path, sizeof a->path, "%s/" ACCT_FILE, dir);
    if (n < 0 || (size_t)n >= sizeof a->path) {
        snprintf(err, errlen, "%s: path too long", dir);
        free(a);
        return NULL;
    }
    if (create_file(a->path, err, errlen) < 0) {
        free(a);
        return NULL;
    }
    /* NOMUTEX: the caller serialises (acct.h) */
    int rc = sqlite3_open_v2(a->path, &a->db,
                             SQLITE_OPEN_READWRITE | SQLITE_OPEN_NOMUTEX |
                             SQLITE_OPEN_NOFOLLOW | SQLITE_OPEN_EXRESCODE, NULL);
    if (rc != SQLITE_OK) {
        if (a->db)
            db_fail(a, "opening", err, errlen);
        else
            snprintf(err, errlen, "%s: opening: %s", a->path, sqlite3_errstr(rc));
        goto fail;
    }
    sqlite3_busy_timeout(a->db, ACCT_BUSY_TIMEOUT_MS);
    /* the first read of the file: a file that is not a database says so
     * here ("file is not a database") */
    if (query_one(a, "PRAGMA journal_mode = WAL", "opening", &ignored, mode,
                  sizeof mode, err, errlen) < 0)
        goto fail;
    if (strcmp(mode, "wal") != 0) {
        snprintf(err, errlen, "%s: cannot use a write-ahead log (journal mode "
                 "stays %s)", a->path, mode);
        goto fail;
    }
    /* synchronous is per connection: FULL fsyncs the WAL at every commit,
     * so a committed row survives a power loss, not only a crash */
    snprintf(sql, sizeof sql, "PRAGMA journal_size_limit = %d", ACCT_WAL_LIMIT_BYTES);
    if (exec(a, "PRAGMA synchronous = FULL", "setting synchronous", err, errlen) < 0 ||
        query_one(a, sql, "setting journal_size_limit", &ignored, NULL, 0,
                  err, errlen) < 0 ||
        migrate(a, err, errlen) < 0)
        goto fail;
    for (int i = 0; i < ST_COUNT; i++)
        if (sqlite3_prepare_v3(a->db, stmt_sql[i], -1, SQLITE_PREPARE_PERSISTENT,
                               &a->st[i], NULL) != SQLITE_OK) {
            db_fail(a, "preparing a statement", err, errlen);
            goto fail;
        }
    return a;
fail:
    acct_close(a);
    return NULL;
}

void acct_close(acct_db *a)
{
    if (!a)
        return;
    for (int i = 0; i < ST_COUNT; i++)
        sqlite3_finalize(a->st[i]);     /* NULL is a no-op */
    sqlite3_close(a->db);               /* NULL is a no-op */
    free(a);
}

/* s is a NUL-terminated string of 1 to cap - 1 bytes in its buffer. */
static int str_ok(const char *s, size_t cap)
{
    size_t n = strnlen(s, cap);
    return n > 0 && n < cap;
}

/* What is wrong with j, or NULL. */
static const char *job_problem(const acct_job *j)
{
    static const char *const outcomes[] = {"", "done", "failed", "cancelled"};
    const uint64_t counters[] = {j->job_id, j->render_ms, j->rays, j->tiles,
                                 j->pixel_samples, j->bytes};
    int known = 0;

    if (j->job_id == 0)
        return "job id 0";
    for (size_t i = 0; i < sizeof counters / sizeof counters[0]; i++)
        if (counters[i] > INT64_MAX)
            return "a counter is above INT64_MAX";
    if (!str_ok(j->owner, sizeof j->owner))
        return "owner empty or not terminated";
    if (!str_ok(j->auth, sizeof j->auth))
        return "auth empty or not terminated";
    if (strnlen(j->outcome, sizeof j->outcome) < sizeof j->outcome)
        for (size_t i = 0; i < sizeof outcomes / sizeof outcomes[0]; i++)
            known |= !strcmp(j->outcome, outcomes[i]);
    if (!known)
        return "outcome not \"\", \"done\", \"failed\" or \"cancelled\"";
    if ((j->outcome[0] != '\0') != (j->ended_ms != 0))
        return "outcome and ended_ms not set together";
    if (j->recorded_ms <= 0)
        return "recorded_ms not set";
    return NULL;
}

int acct_job_record(acct_db *a, const acct_job *j, char *err, size_t errlen)
{
    sqlite3_stmt *st = a->st[ST_RECORD];
    char what[64];
    const char *bad = job_problem(j);

    snprintf(what, sizeof what, "recording job %" PRIu64, j->job_id);
    if (bad) {
        snprintf(err, errlen, "%s: %s: %s", a->path, what, bad);
        return -1;
    }
    /* the strings live until the step below: SQLITE_STATIC */
    if (sqlite3_bind_int64(st, 1, (int64_t)j->job_id) ||
        sqlite3_bind_int64(st, 2, j->submitted_ms) ||
        sqlite3_bind_text(st, 3, j->owner, -1, SQLITE_STATIC) ||
        sqlite3_bind_int64(st, 4, j->uid) ||
        sqlite3_bind_text(st, 5, j->auth, -1, SQLITE_STATIC) ||
        sqlite3_bind_int64(st, 6, j->started_ms) ||
        sqlite3_bind_int64(st, 7, j->ended_ms) ||
        sqlite3_bind_text(st, 8, j->outcome, -1, SQLITE_STATIC) ||
        sqlite3_bind_int64(st, 9, (int64_t)j->render_ms) ||
        sqlite3_bind_int64(st, 10, (int64_t)j->rays) ||
        sqlite3_bind_int64(st, 11, (int64_t)j->tiles) ||
        sqlite3_bind_int64(st, 12, (int64_t)j->pixel_samples) ||
        sqlite3_bind_int64(st, 13, (int64_t)j->bytes) ||
        sqlite3_bind_int64(st, 14, j->recorded_ms))
        return stmt_end(a, st, SQLITE_ERROR, what, err, errlen);
    /* autocommit: on an error (SQLITE_FULL, SQLITE_IOERR, SQLITE_BUSY)
     * SQLite has rolled the statement's transaction back */
    return stmt_end(a, st, sqlite3_step(st), what, err, errlen);
}

/* Column i as unsigned (a negative value, possible only by hand, as 0). */
static uint64_t col_u64(sqlite3_stmt *st, int i)
{
    int64_t v = sqlite3_column_int64(st, i);
    return v > 0 ? (uint64_t)v : 0;
}

static uint32_t col_u32(sqlite3_stmt *st, int i)
{
    uint64_t v = col_u64(st, i);
    return v > UINT32_MAX ? UINT32_MAX : (uint32_t)v;
}

/* Column i into buf[cap], cut to fit (a longer text is possible only by
 * hand). */
static void col_str(sqlite3_stmt *st, int i, char *buf, size_t cap)
{
    const unsigned char *s = sqlite3_column_text(st, i);
    size_t n = s ? (size_t)sqlite3_column_bytes(st, i) : 0;
    if (n >= cap)
        n = cap - 1;
    if (n)
        memcpy(buf, s, n);
    buf[n] = '\0';
}

/* Binds a query's window (?1, ?2) and, when there is one, its user (?3). */
static int bind_window(sqlite3_stmt *st, const char *user, int64_t since_ms,
                       int64_t until_ms)
{
    int rc = sqlite3_bind_int64(st, 1, since_ms ? since_ms : INT64_MIN);
    if (rc == SQLITE_OK)
        rc = sqlite3_bind_int64(st, 2, until_ms ? until_ms : INT64_MAX);
    if (rc == SQLITE_OK && user)
        rc = sqlite3_bind_text(st, 3, user, -1, SQLITE_STATIC);
    return rc;
}

int acct_totals(acct_db *a, const char *user, int64_t since_ms, int64_t until_ms,
                int (*fn)(void *ctx, const acct_user_total *t), void *ctx,
                char *err, size_t errlen)
{
    sqlite3_stmt *st = a->st[user ? ST_TOTALS_USER : ST_TOTALS_ALL];
    int rc = bind_window(st, user, since_ms, until_ms);
    if (rc != SQLITE_OK)
        return stmt_end(a, st, rc, "totals", err, errlen);
    while ((rc = sqlite3_step(st)) == SQLITE_ROW) {
        acct_user_total t;
        col_str(st, 0, t.owner, sizeof t.owner);
        t.uid = sqlite3_column_int64(st, 1);
        t.jobs = col_u32(st, 2);
        t.done = col_u32(st, 3);
        t.failed = col_u32(st, 4);
        t.cancelled = col_u32(st, 5);
        t.render_ms = col_u64(st, 6);
        t.rays = col_u64(st, 7);
        t.tiles = col_u64(st, 8);
        t.pixel_samples = col_u64(st, 9);
        t.bytes = col_u64(st, 10);
        t.first_ms = sqlite3_column_int64(st, 11);
        t.last_ms = sqlite3_column_int64(st, 12);
        if (fn(ctx, &t))
            break;
    }
    return stmt_end(a, st, rc, "totals", err, errlen);
}

/* The row st is on, in JOB_COLS order. */
static void read_job(sqlite3_stmt *st, acct_job *j)
{
    j->job_id = col_u64(st, 0);
    j->submitted_ms = sqlite3_column_int64(st, 1);
    col_str(st, 2, j->owner, sizeof j->owner);
    j->uid = sqlite3_column_int64(st, 3);
    col_str(st, 4, j->auth, sizeof j->auth);
    j->started_ms = sqlite3_column_int64(st, 5);
    j->ended_ms = sqlite3_column_int64(st, 6);
    col_str(st, 7, j->outcome, sizeof j->outcome);
    j->render_ms = col_u64(st, 8);
    j->rays = col_u64(st, 9);
    j->tiles = col_u64(st, 10);
    j->pixel_samples = col_u64(st, 11);
    j->bytes = col_u64(st, 12);
    j->recorded_ms = sqlite3_column_int64(st, 13);
}

int acct_jobs(acct_db *a, const char *user, int64_t since_ms, int64_t until_ms,
              uint32_t limit, int (*fn)(void *ctx, const acct_job *j),
              void *ctx, char *err, size_t errlen)
{
    sqlite3_stmt *st = a->st[user ? ST_JOBS_USER : ST_JOBS_ALL];
    int rc = bind_window(st, user, since_ms, until_ms);
    if (rc == SQLITE_OK)         /* LIMIT -1: no limit */
        rc = sqlite3_bind_int64(st, 4, limit ? (int64_t)limit : -1);
    if (rc != SQLITE_OK)
        return stmt_end(a, st, rc, "jobs", err, errlen);
    while ((rc = sqlite3_step(st)) == SQLITE_ROW) {
        acct_job j;
        read_job(st, &j);
        if (fn(ctx, &j))
            break;
    }
    return stmt_end(a, st, rc, "jobs", err, errlen);
}

int acct_decayed(acct_db *a, int64_t now_ms, double half_life_s,
                 int (*fn)(void *ctx, const char *owner, double decayed_ms),
                 void *ctx, char *err, size_t errlen)
{
    sqlite3_stmt *st = a->st[ST_DECAYED];
    char owner[ACCT_MAX_OWNER + 1], next[ACCT_MAX_OWNER + 1];
    double sum = 0;
    int rc, have = 0;           /* have: owner and sum hold a user's rows */

    if (!(half_life_s > 0) || isinf(half_life_s)) {
        snprintf(err, errlen, "%s: decayed usage: half-life %g s is not a "
                 "positive number", a->path, half_life_s);
        return -1;
    }
    /* rows come in owner order: one sum at a time */
    while ((rc = sqlite3_step(st)) == SQLITE_ROW) {
        col_str(st, 0, next, sizeof next);
        if (have && strcmp(next, owner) != 0) {
            have = 0;
            if (fn(ctx, owner, sum))
                break;
        }
        if (!have) {
            memcpy(owner, next, sizeof owner);
            sum = 0;
            have = 1;
        }
        /* in double: a hand-made time must not overflow the subtraction */
        double age_s = ((double)now_ms - (double)sqlite3_column_int64(st, 2)) / 1000.0;
        sum += (double)col_u64(st, 1) * exp2(-(age_s > 0 ? age_s : 0) / half_life_s);
    }
    if (rc == SQLITE_DONE && have)
        fn(ctx, owner, sum);
    return stmt_end(a, st, rc, "decayed usage", err, errlen);
}

int acct_max_job_id(acct_db *a, uint64_t *max, char *err, size_t errlen)
{
    sqlite3_stmt *st = a->st[ST_MAX_ID];
    int rc = sqlite3_step(st);
    if (rc == SQLITE_ROW) {
        *max = col_u64(st, 0);      /* max() of no rows is NULL: 0 */
        rc = SQLITE_DONE;
    }
    return stmt_end(a, st, rc, "largest job id", err, errlen);
}
