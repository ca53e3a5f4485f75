/*
 * test_ledger.c -- the accounting thread (daemon/ledger.c) writes what it
 * is given without making anyone wait: a flood of updates of one job is
 * one write; a full queue drops the oldest update of a running job first
 * and a final row only when nothing else is left to drop; a stop writes
 * everything queued; a report sees the rows recorded before it, comes
 * back as an event holding an encoded USAGE_REPLY that decodes to the
 * totals, job rows, window, limit and decayed usage worked out by hand;
 * a connection with 4 reports unanswered is told BUSY; and without a
 * usable database every report is refused saying why.
 *
 * The thread is held where a test needs it by taking the database's write
 * lock from another connection (sqlite3 here): its record then waits in
 * SQLite's busy handler (2 s at most) until the lock is let go.
 */
#include <math.h>
#include <poll.h>
#include <sqlite3.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/eventfd.h>
#include <sys/stat.h>
#include <time.h>
#include <unistd.h>

#include "daemon/acct.h"
#include "daemon/ledger.h"
#include "proto/proto.h"
#include "tests/test.h"

static char root[256];
static int wake_fd = -1;

static void test_dir(const char *name, char *dir, size_t len)
{
    snprintf(dir, len, "%s/%s", root, name);
    CHECK(mkdir(dir, 0700) == 0);
}

static void sleep_ms(int ms)
{
    struct timespec ts = {ms / 1000, (long)(ms % 1000) * 1000000L};
    nanosleep(&ts, NULL);
}

/* A row of owner's job id: ended (outcome set) or running at t_ms. */
static acct_job row(uint64_t id, const char *owner, const char *outcome,
                    int64_t t_ms, uint64_t render_ms)
{
    acct_job j;
    memset(&j, 0, sizeof j);
    j.job_id = id;
    j.submitted_ms = 1000000 + (int64_t)id;
    snprintf(j.owner, sizeof j.owner, "%s", owner);
    j.uid = !strcmp(owner, "alice") ? 1001 : -1;
    snprintf(j.auth, sizeof j.auth, "%s", !strcmp(owner, "alice") ? "unix" : "token");
    j.started_ms = j.submitted_ms + 10;
    j.ended_ms = outcome[0] ? t_ms : 0;
    snprintf(j.outcome, sizeof j.outcome, "%s", outcome);
    j.render_ms = render_ms;
    j.rays = render_ms * 1000;
    j.tiles = render_ms / 100;
    j.pixel_samples = render_ms * 10;
    j.bytes = render_ms * 2;
    j.recorded_ms = t_ms;
    return j;
}

/* Another connection holding the database's write lock, or NULL. */
static sqlite3 *hold_lock(const char *dir)
{
    char path[512];
    sqlite3 *db = NULL;
    snprintf(path, sizeof path, "%s/accounting.db", dir);
    if (sqlite3_open(path, &db) != SQLITE_OK ||
        sqlite3_exec(db, "BEGIN IMMEDIATE", NULL, NULL, NULL) != SQLITE_OK) {
        fprintf(stderr, "cannot hold %s: %s\n", path, db ? sqlite3_errmsg(db) : "?");
        sqlite3_close(db);
        return NULL;
    }
    return db;
}

static void release_lock(sqlite3 *db)
{
    sqlite3_exec(db, "ROLLBACK", NULL, NULL, NULL);
    sqlite3_close(db);
}

/* Until the thread has taken every waiting row (and so is writing one,
 * held by the lock): 1, or 0 after 5 s. */
static int thread_took_all(void)
{
    for (int i = 0; i < 500; i++) {
        ledger_counts n;
        ledger_counts_get(&n);
        if (n.pending == 0)
            return 1;
        sleep_ms(10);
    }
    return 0;
}

/* The rows in dir's database, newest first, into out[max]; how many. */
static acct_job *rows_got;
static int rows_n, rows_max;
static int collect(void *ctx, const acct_job *j)
{
    (void)ctx;
    if (rows_n < rows_max)
        rows_got[rows_n] = *j;
    rows_n++;
    return 0;
}

static int read_rows(const char *dir, acct_job *out, int max)
{
    char err[512];
    acct_db *a = acct_open(dir, err, sizeof err);
    if (!a) {
        fprintf(stderr, "%s\n", err);
        return -1;
    }
    rows_got = out;
    rows_n = 0;
    rows_max = max;
    if (acct_jobs(a, NULL, 0, 0, 0, collect, NULL, err, sizeof err) < 0)
        rows_n = -1;
    acct_close(a);
    return rows_n;
}

static const acct_job *row_of(const acct_job *rows, int n, uint64_t id)
{
    for (int i = 0; i < n; i++)
        if (rows[i].job_id == id)
            return &rows[i];
    return NULL;
}

/* The next event, waiting up to 5 s for the eventfd; NULL if none came. */
static ledger_event *pending_events;
static ledger_event *next_event(void)
{
    for (int i = 0; i < 50 && !pending_events; i++) {
        struct pollfd p = {wake_fd, POLLIN, 0};
        if (poll(&p, 1, 100) == 1) {
            uint64_t v;
            ssize_t r = read(wake_fd, &v, sizeof v);
            (void)r;
        }
        pending_events = ledger_events_take();
    }
    ledger_event *e = pending_events;
    if (e)
        pending_events = e->next;
    return e;
}

/* Decodes e's frame into *m (views into e). */
static int decode_event(const ledger_event *e, proto_msg *m)
{
    proto_err err;
    size_t used;
    if (e->err.code) {
        fprintf(stderr, "event error: %s\n", e->err.msg);
        return -1;
    }
    if (proto_frame_decode(e->frame, e->len, 4, m, &used, &err) != 1 || used != e->len) {
        fprintf(stderr, "event frame: %s\n", err.msg);
        return -1;
    }
    return m->type == PROTO_USAGE_REPLY ? 0 : -1;
}

static ledger_request request(uint32_t tag, uint32_t flags, const char *user)
{
    ledger_request q;
    memset(&q, 0, sizeof q);
    q.conn_id = 7;
    q.tag = tag;
    q.version = 4;
    q.flags = flags;
    snprintf(q.user, sizeof q.user, "%s", user);
    return q;
}

/* --- tests ------------------------------------------------------------ */

/* 1000 updates of one job while the thread is held are one write. */
TEST(updates_coalesce)
{
    char dir[300], err[512];
    ledger_counts n0, n;
    acct_job rows[8];

    test_dir("coalesce", dir, sizeof dir);
    CHECK(ledger_start(dir, wake_fd, err, sizeof err) == 0);
    ledger_counts_get(&n0);
    sqlite3 *lock = hold_lock(dir);
    CHECK(lock != NULL);
    acct_job first = row(1, "alice", "done", 5000, 100);
    ledger_record(&first);
    CHECK(thread_took_all());
    for (int i = 1; i <= 1000; i++) {
        acct_job r = row(2, "alice", i == 1000 ? "done" : "", 5000 + i, (uint64_t)i);
        ledger_record(&r);
    }
    ledger_counts_get(&n);
    CHECK(n.pending == 1);
    release_lock(lock);
    ledger_stop();
    ledger_counts_get(&n);
    CHECK(n.written - n0.written == 2);     /* job 1, and job 2 once */
    CHECK(n.failed == n0.failed);
    CHECK(read_rows(dir, rows, 8) == 2);
    const acct_job *j2 = row_of(rows, 2, 2);
    CHECK(j2 && j2->render_ms == 1000 && !strcmp(j2->outcome, "done"));
    CHECK(j2 && j2->ended_ms == 6000);
}

/*
 * With the thread held on row 0, fill the queue: LEDGER_MAX_PENDING - 1
 * final rows (ids 1 ..), then one update of a running job U (id 9001).
 * Then: a final row F (9002) takes U's place (the update is dropped); an
 * update U2 (9003) finds only final rows and is itself dropped; a final
 * row F2 (9004) drops the oldest final row (id 1). The stop writes the
 * rest: row 0, ids 2 .. LEDGER_MAX_PENDING - 1, F and F2.
 */
TEST(full_queue_drops_updates_first)
{
    char dir[300], err[512];
    ledger_counts n0, n;
    static acct_job rows[LEDGER_MAX_PENDING + 16];
    const int finals = LEDGER_MAX_PENDING - 1;

    test_dir("full", dir, sizeof dir);
    CHECK(ledger_start(dir, wake_fd, err, sizeof err) == 0);
    ledger_counts_get(&n0);
    sqlite3 *lock = hold_lock(dir);
    CHECK(lock != NULL);
    acct_job r0 = row(100000, "bob", "failed", 4000, 1);
    ledger_record(&r0);
    CHECK(thread_took_all());
    for (int i = 1; i <= finals; i++) {
        acct_job r = row((uint64_t)i, "alice", "done", 5000 + i, 100);
        ledger_record(&r);
    }
    acct_job u = row(9001, "bob", "", 9000, 5);
    ledger_record(&u);
    ledger_counts_get(&n);
    CHECK(n.pending == LEDGER_MAX_PENDING);
    CHECK(n.dropped_updates == n0.dropped_updates);
    acct_job f = row(9002, "bob", "cancelled", 9100, 7);
    ledger_record(&f);
    ledger_counts_get(&n);
    CHECK(n.dropped_updates - n0.dropped_updates == 1);
    CHECK(n.dropped_finals == n0.dropped_finals);
    acct_job u2 = row(9003, "bob", "", 9200, 9);
    ledger_record(&u2);
    ledger_counts_get(&n);
    CHECK(n.dropped_updates - n0.dropped_updates == 2);
    CHECK(n.dropped_finals == n0.dropped_finals);
    acct_job f2 = row(9004, "bob", "done", 9300, 11);
    ledger_record(&f2);
    ledger_counts_get(&n);
    CHECK(n.dropped_finals - n0.dropped_finals == 1);
    CHECK(n.pending == LEDGER_MAX_PENDING);
    /* an update of a row already waiting still lands in place */
    acct_job f2b = row(9004, "bob", "done", 9300, 12);
    ledger_record(&f2b);
    ledger_counts_get(&n);
    CHECK(n.dropped_finals - n0.dropped_finals == 1);
    CHECK(n.dropped_updates - n0.dropped_updates == 2);
    release_lock(lock);
    ledger_stop();
    ledger_counts_get(&n);
    CHECK(n.pending == 0);
    CHECK(n.failed == n0.failed);
    int got = read_rows(dir, rows, LEDGER_MAX_PENDING + 16);
    CHECK(got == 1 + (finals - 1) + 2);
    CHECK(row_of(rows, got, 100000) != NULL);
    CHECK(row_of(rows, got, 1) == NULL);
    CHECK(row_of(rows, got, 2) != NULL);
    CHECK(row_of(rows, got, (uint64_t)finals) != NULL);
    CHECK(row_of(rows, got, 9001) == NULL);
    CHECK(row_of(rows, got, 9002) != NULL);
    CHECK(row_of(rows, got, 9003) == NULL);
    const acct_job *last = row_of(rows, got, 9004);
    CHECK(last && last->render_ms == 12);
}

/*
 * Reports. Rows (times in ms; render_ms r gives rays 1000r, tiles r/100,
 * pixel samples 10r, bytes 2r):
 *   1 alice done      at 10000, r 1000
 *   2 alice failed    at 20000, r  500
 *   3 alice running,  at 30000, r  200
 *   4 bob   cancelled at 25000, r  300
 * All users: alice 3 jobs (1 done, 1 failed), r 1700, rays 1700000,
 * tiles 10 + 5 + 2 = 17, first 1000001 (job 1's submission), last 30000;
 * bob 1 job (cancelled), r 300, tiles 3, uid -1, last 25000.
 */
TEST(reports)
{
    char dir[300], err[512];
    proto_err perr;
    proto_msg m;
    proto_usage_user u;
    proto_usage_job j;
    size_t cur;

    test_dir("reports", dir, sizeof dir);
    CHECK(ledger_start(dir, wake_fd, err, sizeof err) == 0);
    acct_job rs[] = {
        row(1, "alice", "done", 10000, 1000), row(2, "alice", "failed", 20000, 500),
        row(3, "alice", "", 30000, 200), row(4, "bob", "cancelled", 25000, 300),
    };
    for (size_t i = 0; i < sizeof rs / sizeof rs[0]; i++)
        ledger_record(&rs[i]);

    /* every user's totals, asked right after the records: they count */
    ledger_request q = request(11, 0, "");
    CHECK(ledger_query(&q, &perr) == 0);
    ledger_event *e = next_event();
    CHECK(e && e->conn_id == 7 && e->tag == 11);
    CHECK(e && decode_event(e, &m) == 0);
    if (e && !e->err.code) {
        const proto_usage_reply *r = &m.u.usage_reply;
        CHECK(m.tag == 11 && r->flags == 0 && r->count == 2 && r->half_life_s == 0);
        cur = 0;
        CHECK(proto_usage_next_user(r, &cur, &u) == 1);
        CHECK(u.user.len == 5 && !memcmp(u.user.ptr, "alice", 5) && u.uid == 1001);
        CHECK(u.jobs == 3 && u.done == 1 && u.failed == 1 && u.cancelled == 0);
        CHECK(u.render_ms == 1700 && u.rays == 1700000 && u.tiles == 17);
        CHECK(u.pixel_samples == 17000 && u.bytes == 3400);
        CHECK(u.first_ms == 1000001 && u.last_ms == 30000);
        CHECK(u.decayed_ms == 0 && u.share_ppm == 0);
        CHECK(proto_usage_next_user(r, &cur, &u) == 1);
        CHECK(u.user.len == 3 && !memcmp(u.user.ptr, "bob", 3) && u.uid == -1);
        CHECK(u.jobs == 1 && u.cancelled == 1 && u.render_ms == 300 && u.last_ms == 25000);
        CHECK(proto_usage_next_user(r, &cur, &u) == 0);
    }
    free(e);

    /* alice's jobs, newest first, one at a time: job 3, and MORE */
    q = request(12, PROTO_USAGE_JOBS, "alice");
    q.limit = 1;
    CHECK(ledger_query(&q, &perr) == 0);
    e = next_event();
    CHECK(e && decode_event(e, &m) == 0);
    if (e && !e->err.code) {
        const proto_usage_reply *r = &m.u.usage_reply;
        CHECK(r->flags == (PROTO_USAGE_JOBS | PROTO_USAGE_MORE) && r->count == 1);
        cur = 0;
        CHECK(proto_usage_next_job(r, &cur, &j) == 1);
        CHECK(j.job_id == 3 && j.outcome == 0 && j.ended_ms == 0);
        CHECK(j.owner_uid == 1001 && j.owner_auth == PROTO_OWNER_UNIX);
        CHECK(j.render_ms == 200 && j.submitted_ms == 1000003);
    }
    free(e);

    /* the window [15000, 26000): job 2 (alice, failed) and job 4 (bob) */
    q = request(13, PROTO_USAGE_JOBS, "");
    q.since_ms = 15000;
    q.until_ms = 26000;
    CHECK(ledger_query(&q, &perr) == 0);
    e = next_event();
    CHECK(e && decode_event(e, &m) == 0);
    if (e && !e->err.code) {
        const proto_usage_reply *r = &m.u.usage_reply;
        CHECK(r->flags == PROTO_USAGE_JOBS && r->count == 2);
        cur = 0;
        CHECK(proto_usage_next_job(r, &cur, &j) == 1);
        CHECK(j.job_id == 4 && j.outcome == PROTO_JOB_CANCELLED);
        CHECK(j.owner_auth == PROTO_OWNER_TOKEN && j.owner_uid == -1);
        CHECK(proto_usage_next_job(r, &cur, &j) == 1);
        CHECK(j.job_id == 2 && j.outcome == PROTO_JOB_FAILED && j.ended_ms == 20000);
    }
    free(e);

    /* decayed usage, half-life 10 s, now ~ the present: rows tens of years
     * old decay to 0, so both users show 0 and a share of 0 */
    q = request(14, 0, "bob");
    q.half_life_s = 10;
    CHECK(ledger_query(&q, &perr) == 0);
    e = next_event();
    CHECK(e && decode_event(e, &m) == 0);
    if (e && !e->err.code) {
        CHECK(m.u.usage_reply.half_life_s == 10 && m.u.usage_reply.count == 1);
        cur = 0;
        CHECK(proto_usage_next_user(&m.u.usage_reply, &cur, &u) == 1);
        CHECK(u.decayed_ms == 0 && u.share_ppm == 0);
    }
    free(e);

    /* a half-life of 4e9 s (127 years): bob's 300 ms ended at 25 s of
     * 1970 count 300 * 2^(-(now - 25 s) / 4e9 s), about 221 in 2026; his
     * share is 300 of 2000 within the 20 s the rows' ages differ by */
    q.half_life_s = 4e9;
    CHECK(ledger_query(&q, &perr) == 0);
    e = next_event();
    CHECK(e && decode_event(e, &m) == 0);
    if (e && !e->err.code) {
        double age_s = ((double)m.u.usage_reply.now_ms - 25000) / 1000;
        CHECK(m.u.usage_reply.half_life_s == 4000000000u);
        cur = 0;
        CHECK(proto_usage_next_user(&m.u.usage_reply, &cur, &u) == 1);
        CHECK_NEAR((double)u.decayed_ms, 300 * exp2(-age_s / 4e9), 0.51);
        CHECK_NEAR((double)u.share_ppm, 150000, 2);
    }
    free(e);

    /* four reports unanswered (their events not taken): the fifth is BUSY;
     * another connection may still ask */
    q = request(20, 0, "");
    for (int i = 0; i < PROTO_MAX_USAGE_QUERIES_PER_CONN; i++)
        CHECK(ledger_query(&q, &perr) == 0);
    CHECK(ledger_query(&q, &perr) == -1);
    CHECK(perr.code == PROTO_E_BUSY && !perr.fatal);
    CHECK_STR_CONTAINS(perr.msg, "4 requests of this connection");
    ledger_request other = q;
    other.conn_id = 8;
    CHECK(ledger_query(&other, &perr) == 0);
    for (int i = 0; i < PROTO_MAX_USAGE_QUERIES_PER_CONN + 1; i++)
        free(next_event());
    CHECK(ledger_query(&q, &perr) == 0);    /* taken: room again */
    free(next_event());

    /* the synchronous start-up reads */
    CHECK(ledger_max_job_id() == 4);
    ledger_stop();
    CHECK(ledger_max_job_id() == 0);
    CHECK(ledger_query(&q, &perr) == -1 && perr.code == PROTO_E_INTERNAL);
}

static int sum_decayed(void *ctx, const char *owner, double d)
{
    (void)owner;
    *(double *)ctx += d;
    return 0;
}

TEST(decayed_at_start)
{
    char dir[300], err[512];
    double sum = 0;

    test_dir("decayed", dir, sizeof dir);
    CHECK(ledger_start(dir, wake_fd, err, sizeof err) == 0);
    /* 1000 ms of rendering ended an hour before "now": with a half-life
     * of an hour it counts 500 */
    acct_job r = row(5, "carol", "done", 3600000, 1000);
    ledger_record(&r);
    ledger_stop();              /* written */
    CHECK(ledger_start(dir, wake_fd, err, sizeof err) == 0);
    CHECK(ledger_decayed(7200000, 3600, sum_decayed, &sum) == 0);
    CHECK_NEAR(sum, 500, 1e-6);
    CHECK(ledger_max_job_id() == 5);
    ledger_stop();
}

/* A file that is not a database: the daemon runs on, reports say why. */
TEST(unavailable)
{
    char dir[300], path[400], err[512];
    proto_err perr;

    test_dir("corrupt", dir, sizeof dir);
    snprintf(path, sizeof path, "%s/accounting.db", dir);
    FILE *f = fopen(path, "w");
    CHECK(f != NULL);
    if (f) {
        for (int i = 0; i < 200; i++)
            fputs("this is not an SQLite database. ", f);
        fclose(f);
    }
    err[0] = '\0';
    CHECK(ledger_start(dir, wake_fd, err, sizeof err) == -1);
    CHECK_STR_CONTAINS(err, "file is not a database");
    acct_job r = row(1, "alice", "done", 1000, 1);
    ledger_record(&r);          /* dropped, no crash */
    ledger_request q = request(1, 0, "alice");
    CHECK(ledger_query(&q, &perr) == -1);
    CHECK(perr.code == PROTO_E_INTERNAL);
    CHECK_STR_CONTAINS(perr.msg, "accounting is unavailable: ");
    CHECK_STR_CONTAINS(perr.msg, "file is not a database");
    CHECK(ledger_max_job_id() == 0);
    CHECK(ledger_decayed(1, 10, sum_decayed, &(double){0}) == -1);
    ledger_counts n;
    ledger_counts_get(&n);
    CHECK(!n.available);
    ledger_stop();
}

int main(void)
{
    char cmd[400];
    /* tmpfs when there is one: thousands of fsyncs cost nothing there */
    const char *base = access("/dev/shm", W_OK) == 0 ? "/dev/shm" :
                       getenv("TMPDIR") ? getenv("TMPDIR") : "/tmp";

    snprintf(root, sizeof root, "%s/tessera-ledger-test.XXXXXX", base);
    if (!mkdtemp(root) || (wake_fd = eventfd(0, EFD_NONBLOCK | EFD_CLOEXEC)) < 0) {
        perror(root);
        return 1;
    }
    RUN(updates_coalesce);
    RUN(full_queue_drops_updates_first);
    RUN(reports);
    RUN(decayed_at_start);
    RUN(unavailable);
    close(wake_fd);
    snprintf(cmd, sizeof cmd, "rm -rf '%s'", root);
    if (system(cmd) != 0)
        fprintf(stderr, "could not remove %s\n", root);
    return test_summary("test_ledger");
}
