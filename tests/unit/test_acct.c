/*
 * test_acct.c -- accounting keeps what it was told and adds it up right:
 * a job's row is inserted then updated in place; totals per user and the
 * rows themselves honour the [since, until) window, the user and the
 * limit; fair share decays render time by its half-life; rows survive a
 * reopen and a process killed without closing; an owner name full of SQL
 * and format metacharacters comes back verbatim; a newer schema, another
 * program's database, a garbage file and a symbolic link are refused with
 * a message naming the file; a full disk or a held lock fails one record
 * and the next one works; the largest job id is remembered.
 *
 * Expected values are worked out by hand in the comments beside them.
 */
#include <errno.h>
#include <fcntl.h>
#include <signal.h>
#include <sqlite3.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/resource.h>
#include <sys/stat.h>
#include <sys/wait.h>
#include <unistd.h>

#include "daemon/acct.h"
#include "tests/test.h"

static char root[256];

/* A fresh folder root/name for one test's database; its path in dir. */
static void test_dir(const char *name, char *dir, size_t len)
{
    snprintf(dir, len, "%s/%s", root, name);
    CHECK(mkdir(dir, 0700) == 0);
}

static void db_path(const char *dir, char *path, size_t len)
{
    snprintf(path, len, "%s/accounting.db", dir);
}

/* A job row: ended with outcome at t_ms (recorded then too), or running
 * (outcome "") last recorded at t_ms. Started 10 ms after submission. */
static acct_job job(uint64_t id, const char *owner, int64_t submitted_ms,
                    const char *outcome, int64_t t_ms, uint64_t render_ms,
                    uint64_t rays, uint64_t tiles, uint64_t pixel_samples,
                    uint64_t bytes)
{
    acct_job j;
    memset(&j, 0, sizeof j);
    j.job_id = id;
    j.submitted_ms = submitted_ms;
    snprintf(j.owner, sizeof j.owner, "%s", owner);
    j.uid = 1000;
    snprintf(j.auth, sizeof j.auth, "unix");
    j.started_ms = submitted_ms + 10;
    j.ended_ms = outcome[0] ? t_ms : 0;
    snprintf(j.outcome, sizeof j.outcome, "%s", outcome);
    j.render_ms = render_ms;
    j.rays = rays;
    j.tiles = tiles;
    j.pixel_samples = pixel_samples;
    j.bytes = bytes;
    j.recorded_ms = t_ms;
    return j;
}

/* --- collecting what the queries give ------------------------------- */

#define MAXROWS 64

static struct {
    int n, stop_after;              /* stop_after 0: never stop */
    acct_user_total t[MAXROWS];
    acct_job j[MAXROWS];
    char owner[MAXROWS][ACCT_MAX_OWNER + 1];
    double decayed[MAXROWS];
} got;

static void got_reset(int stop_after)
{
    memset(&got, 0, sizeof got);
    got.stop_after = stop_after;
}

static int more(void)
{
    got.n++;
    return got.stop_after && got.n >= got.stop_after;
}

static int on_total(void *ctx, const acct_user_total *t)
{
    if (got.n < MAXROWS)
        got.t[got.n] = *t;
    return more();
}

static int on_job(void *ctx, const acct_job *j)
{
    if (got.n < MAXROWS)
        got.j[got.n] = *j;
    return more();
}

static int on_decayed(void *ctx, const char *owner, double decayed_ms)
{
    if (got.n < MAXROWS) {
        snprintf(got.owner[got.n], sizeof got.owner[0], "%s", owner);
        got.decayed[got.n] = decayed_ms;
    }
    return more();
}

/* Rows in the database, or -1. */
static int count_rows(acct_db *a)
{
    char err[512];
    got_reset(0);
    if (acct_jobs(a, NULL, 0, 0, 0, on_job, NULL, err, sizeof err) < 0) {
        fprintf(stderr, "%s\n", err);
        return -1;
    }
    return got.n;
}

static int same_job(const acct_job *x, const acct_job *y)
{
    return x->job_id == y->job_id && x->submitted_ms == y->submitted_ms &&
           !strcmp(x->owner, y->owner) && x->uid == y->uid &&
           !strcmp(x->auth, y->auth) && x->started_ms == y->started_ms &&
           x->ended_ms == y->ended_ms && !strcmp(x->outcome, y->outcome) &&
           x->render_ms == y->render_ms && x->rays == y->rays &&
           x->tiles == y->tiles && x->pixel_samples == y->pixel_samples &&
           x->bytes == y->bytes && x->recorded_ms == y->recorded_ms;
}

/* Runs sql on the database file directly (what an admin's shell does). */
static int raw_exec(const char *path, const char *sql)
{
    sqlite3 *db;
    int rc = sqlite3_open_v2(path, &db, SQLITE_OPEN_READWRITE | SQLITE_OPEN_CREATE, NULL);
    if (rc == SQLITE_OK)
        rc = sqlite3_exec(db, sql, NULL, NULL, NULL);
    sqlite3_close(db);
    return rc == SQLITE_OK ? 0 : -1;
}

/* --- the tests ------------------------------------------------------ */

#define T0 1765000000000LL          /* an arbitrary Unix time, in ms */

TEST(insert_then_update)
{
    char dir[300], err[512];
    test_dir("record", dir, sizeof dir);
    acct_db *a = acct_open(dir, err, sizeof err);
    CHECK(a);
    if (!a) {
        fprintf(stderr, "%s\n", err);
        return;
    }
    /* started, nothing rendered yet */
    acct_job j = job(7, "alice", T0, "", T0 + 20, 0, 0, 0, 0, 0);
    j.uid = 1234;
    snprintf(j.auth, sizeof j.auth, "munge");
    CHECK(acct_job_record(a, &j, err, sizeof err) == 0);
    got_reset(0);
    CHECK(acct_jobs(a, NULL, 0, 0, 0, on_job, NULL, err, sizeof err) == 0);
    CHECK(got.n == 1 && same_job(&got.j[0], &j));

    /* halfway, then ended: the same row, every field replaced */
    j.render_ms = 400;
    j.rays = 1000;
    j.recorded_ms = T0 + 500;
    CHECK(acct_job_record(a, &j, err, sizeof err) == 0);
    j.ended_ms = j.recorded_ms = T0 + 900;
    snprintf(j.outcome, sizeof j.outcome, "done");
    j.render_ms = 800;
    j.rays = 2000;
    j.tiles = 16;
    j.pixel_samples = 64 * 64 * 4;
    j.bytes = 12345;
    CHECK(acct_job_record(a, &j, err, sizeof err) == 0);
    got_reset(0);
    CHECK(acct_jobs(a, NULL, 0, 0, 0, on_job, NULL, err, sizeof err) == 0);
    CHECK(got.n == 1 && same_job(&got.j[0], &j));
    CHECK(got.j[0].pixel_samples == 16384 && !strcmp(got.j[0].auth, "munge"));

    /* the same id submitted at another time (a spool emptied) is another
     * job */
    acct_job k = job(7, "bob", T0 + 86400000, "", T0 + 86400100, 5, 0, 0, 0, 0);
    CHECK(acct_job_record(a, &k, err, sizeof err) == 0);
    CHECK(count_rows(a) == 2);

    /* bad records are refused, each with its reason, and write nothing */
    static const struct { const char *what, *expect; } bad[] = {
        {"id", "job id 0"}, {"outcome", "outcome not"},
        {"ended without outcome", "together"}, {"outcome without end", "together"},
        {"counter", "INT64_MAX"}, {"owner", "owner empty"},
        {"recorded", "recorded_ms"},
    };
    for (size_t i = 0; i < sizeof bad / sizeof bad[0]; i++) {
        acct_job b = job(99, "carol", T0, "done", T0 + 5, 1, 1, 1, 1, 1);
        switch (i) {
        case 0: b.job_id = 0; break;
        case 1: snprintf(b.outcome, sizeof b.outcome, "ok"); break;
        case 2: b.outcome[0] = '\0'; break;
        case 3: b.ended_ms = 0; break;
        case 4: b.rays = (uint64_t)INT64_MAX + 1; break;
        case 5: b.owner[0] = '\0'; break;
        case 6: b.recorded_ms = 0; break;
        }
        err[0] = '\0';
        CHECK(acct_job_record(a, &b, err, sizeof err) == -1);
        CHECK_STR_CONTAINS(err, bad[i].expect);
        CHECK_STR_CONTAINS(err, dir);
    }
    CHECK(count_rows(a) == 2);
    acct_close(a);
    acct_close(NULL);               /* harmless */
}

/*
 * Five rows (t = the row's time: its end, or its last record while it
 * runs):
 *   job owner  submitted outcome    t     render rays tiles px*spp bytes
 *   10  alice  T0+0      done       +1000 1000   100  4     400    1000
 *   11  alice  T0+100    failed     +3000 500    50   2     200    300
 *   12  alice  T0+200    (running)  +5000 250    25   1     100    50
 *   13  bob    T0+50     cancelled  +2000 2000   7    3     30     20
 *   14  bob    T0+300    done       +6000 10     1    1     1      1
 * alice's uid is 1000 everywhere; bob's is -1 on job 13, 1001 on job 14.
 */
static acct_db *five_rows(const char *name)
{
    char dir[300], err[512];
    test_dir(name, dir, sizeof dir);
    acct_db *a = acct_open(dir, err, sizeof err);
    CHECK(a);
    if (!a) {
        fprintf(stderr, "%s\n", err);
        return NULL;
    }
    acct_job rows[] = {
        job(10, "alice", T0 + 0, "done", T0 + 1000, 1000, 100, 4, 400, 1000),
        job(11, "alice", T0 + 100, "failed", T0 + 3000, 500, 50, 2, 200, 300),
        job(12, "alice", T0 + 200, "", T0 + 5000, 250, 25, 1, 100, 50),
        job(13, "bob", T0 + 50, "cancelled", T0 + 2000, 2000, 7, 3, 30, 20),
        job(14, "bob", T0 + 300, "done", T0 + 6000, 10, 1, 1, 1, 1),
    };
    rows[3].uid = -1;
    rows[4].uid = 1001;
    for (size_t i = 0; i < sizeof rows / sizeof rows[0]; i++)
        CHECK(acct_job_record(a, &rows[i], err, sizeof err) == 0);
    return a;
}

TEST(totals_per_user_and_window)
{
    char err[512];
    acct_db *a = five_rows("totals");
    if (!a)
        return;

    /* everything: alice = jobs 10+11+12, bob = 13+14, in name order */
    got_reset(0);
    CHECK(acct_totals(a, NULL, 0, 0, on_total, NULL, err, sizeof err) == 0);
    CHECK(got.n == 2);
    const acct_user_total *al = &got.t[0], *bo = &got.t[1];
    CHECK(!strcmp(al->owner, "alice") && !strcmp(bo->owner, "bob"));
    CHECK(al->jobs == 3 && al->done == 1 && al->failed == 1 && al->cancelled == 0);
    CHECK(al->render_ms == 1750);              /* 1000 + 500 + 250 */
    CHECK(al->rays == 175);                    /* 100 + 50 + 25 */
    CHECK(al->tiles == 7);                     /* 4 + 2 + 1 */
    CHECK(al->pixel_samples == 700);           /* 400 + 200 + 100 */
    CHECK(al->bytes == 1350);                  /* 1000 + 300 + 50 */
    CHECK(al->first_ms == T0 && al->last_ms == T0 + 5000);
    CHECK(al->uid == 1000);
    CHECK(bo->jobs == 2 && bo->done == 1 && bo->failed == 0 && bo->cancelled == 1);
    CHECK(bo->render_ms == 2010);              /* 2000 + 10 */
    CHECK(bo->rays == 8 && bo->tiles == 4 && bo->pixel_samples == 31 && bo->bytes == 21);
    CHECK(bo->first_ms == T0 + 50 && bo->last_ms == T0 + 6000);
    CHECK(bo->uid == 1001);                    /* max(-1, 1001) */

    /* [T0+1000, T0+3000): t = 1000 (job 10) and 2000 (job 13); 3000 is
     * the open end, so job 11 is out */
    got_reset(0);
    CHECK(acct_totals(a, NULL, T0 + 1000, T0 + 3000, on_total, NULL,
                      err, sizeof err) == 0);
    CHECK(got.n == 2);
    CHECK(got.t[0].jobs == 1 && got.t[0].render_ms == 1000 && got.t[0].done == 1);
    CHECK(got.t[1].jobs == 1 && got.t[1].render_ms == 2000 && got.t[1].cancelled == 1);

    /* since T0+3000, no end: jobs 11 and 12 (alice), 14 (bob) */
    got_reset(0);
    CHECK(acct_totals(a, NULL, T0 + 3000, 0, on_total, NULL, err, sizeof err) == 0);
    CHECK(got.n == 2);
    CHECK(got.t[0].jobs == 2 && got.t[0].render_ms == 750);    /* 500 + 250 */
    CHECK(got.t[0].failed == 1 && got.t[0].done == 0);         /* 12 runs */
    CHECK(got.t[1].jobs == 1 && got.t[1].render_ms == 10);

    /* until T0+1001: job 10 alone, so bob has no line */
    got_reset(0);
    CHECK(acct_totals(a, NULL, 0, T0 + 1001, on_total, NULL, err, sizeof err) == 0);
    CHECK(got.n == 1 && !strcmp(got.t[0].owner, "alice") && got.t[0].render_ms == 1000);

    /* one user */
    got_reset(0);
    CHECK(acct_totals(a, "bob", 0, 0, on_total, NULL, err, sizeof err) == 0);
    CHECK(got.n == 1 && !strcmp(got.t[0].owner, "bob") && got.t[0].render_ms == 2010);
    got_reset(0);
    CHECK(acct_totals(a, "nobody", 0, 0, on_total, NULL, err, sizeof err) == 0);
    CHECK(got.n == 0);

    /* a callback that stops: one line, and still success */
    got_reset(1);
    CHECK(acct_totals(a, NULL, 0, 0, on_total, NULL, err, sizeof err) == 0);
    CHECK(got.n == 1);
    acct_close(a);
}

TEST(jobs_newest_first)
{
    char err[512];
    acct_db *a = five_rows("jobs");
    if (!a)
        return;

    /* by t, newest first: 14 (+6000), 12 (+5000), 11 (+3000), 13 (+2000),
     * 10 (+1000) */
    static const uint64_t all[] = {14, 12, 11, 13, 10};
    got_reset(0);
    CHECK(acct_jobs(a, NULL, 0, 0, 0, on_job, NULL, err, sizeof err) == 0);
    CHECK(got.n == 5);
    for (int i = 0; i < 5 && i < got.n; i++)
        CHECK(got.j[i].job_id == all[i]);
    CHECK(!strcmp(got.j[1].outcome, "") && got.j[1].ended_ms == 0);  /* 12 runs */
    CHECK(got.j[1].recorded_ms == T0 + 5000);

    /* limit 2: the two newest */
    got_reset(0);
    CHECK(acct_jobs(a, NULL, 0, 0, 2, on_job, NULL, err, sizeof err) == 0);
    CHECK(got.n == 2 && got.j[0].job_id == 14 && got.j[1].job_id == 12);

    /* alice's, limit 2: 12 then 11 */
    got_reset(0);
    CHECK(acct_jobs(a, "alice", 0, 0, 2, on_job, NULL, err, sizeof err) == 0);
    CHECK(got.n == 2 && got.j[0].job_id == 12 && got.j[1].job_id == 11);

    /* [T0+1000, T0+3000): 13 (+2000) then 10 (+1000) */
    got_reset(0);
    CHECK(acct_jobs(a, NULL, T0 + 1000, T0 + 3000, 0, on_job, NULL,
                    err, sizeof err) == 0);
    CHECK(got.n == 2 && got.j[0].job_id == 13 && got.j[1].job_id == 10);

    /* two jobs ending in the same millisecond: the higher id first */
    acct_job x = job(20, "carol", T0, "done", T0 + 9000, 1, 1, 1, 1, 1);
    acct_job y = job(21, "carol", T0, "done", T0 + 9000, 1, 1, 1, 1, 1);
    CHECK(acct_job_record(a, &y, err, sizeof err) == 0);
    CHECK(acct_job_record(a, &x, err, sizeof err) == 0);
    got_reset(0);
    CHECK(acct_jobs(a, "carol", 0, 0, 0, on_job, NULL, err, sizeof err) == 0);
    CHECK(got.n == 2 && got.j[0].job_id == 21 && got.j[1].job_id == 20);
    acct_close(a);
}

TEST(decayed_usage)
{
    char dir[300], err[512];
    const int64_t now = T0 + 100LL * 86400000;     /* 100 days later */
    const double H = 3600;                          /* half-life: one hour */
    const int64_t h_ms = 3600000;

    test_dir("decay", dir, sizeof dir);
    acct_db *a = acct_open(dir, err, sizeof err);
    CHECK(a);
    if (!a)
        return;
    acct_job rows[] = {
        /* alice: 1000 ms ended one half-life ago: 1000 / 2 = 500 */
        job(1, "alice", T0, "done", now - h_ms, 1000, 0, 0, 0, 0),
        /* bob: 1000 ms ended two half-lives ago: 1000 / 4 = 250 */
        job(2, "bob", T0, "failed", now - 2 * h_ms, 1000, 0, 0, 0, 0),
        /* carol: 4000 ms of a running job last recorded one half-life ago
         * (4000 / 2 = 2000), and 100 ms ended just now (100): 2100 */
        job(3, "carol", T0, "", now - h_ms, 4000, 0, 0, 0, 0),
        job(4, "carol", T0, "cancelled", now, 100, 0, 0, 0, 0),
        /* dave: a row whose time is after now counts whole: 300 */
        job(5, "dave", T0, "done", now + 5000, 300, 0, 0, 0, 0),
        /* erin rendered nothing: no callback */
        job(6, "erin", T0, "failed", now, 0, 0, 0, 0, 0),
    };
    for (size_t i = 0; i < sizeof rows / sizeof rows[0]; i++)
        CHECK(acct_job_record(a, &rows[i], err, sizeof err) == 0);

    got_reset(0);
    CHECK(acct_decayed(a, now, H, on_decayed, NULL, err, sizeof err) == 0);
    CHECK(got.n == 4);
    CHECK(!strcmp(got.owner[0], "alice") && !strcmp(got.owner[1], "bob"));
    CHECK(!strcmp(got.owner[2], "carol") && !strcmp(got.owner[3], "dave"));
    CHECK_NEAR(got.decayed[0], 500.0, 1e-9);
    CHECK_NEAR(got.decayed[1], 250.0, 1e-9);
    CHECK_NEAR(got.decayed[2], 2100.0, 1e-9);
    CHECK_NEAR(got.decayed[3], 300.0, 1e-9);

    /* carol's running job recorded again now, same render time: it counts
     * whole, 4000 + 100 = 4100 */
    rows[2].recorded_ms = now;
    CHECK(acct_job_record(a, &rows[2], err, sizeof err) == 0);
    got_reset(0);
    CHECK(acct_decayed(a, now, H, on_decayed, NULL, err, sizeof err) == 0);
    CHECK(got.n == 4);
    CHECK_NEAR(got.decayed[2], 4100.0, 1e-9);

    /* with a half-life of two hours, alice's one-hour-old 1000 ms counts
     * 1000 * 2^-0.5 = 707.1067811865...; a callback that stops after her */
    got_reset(1);
    CHECK(acct_decayed(a, now, 2 * H, on_decayed, NULL, err, sizeof err) == 0);
    CHECK(got.n == 1);
    CHECK_NEAR(got.decayed[0], 707.10678118654752, 1e-6);

    /* a half-life that is no number of seconds */
    const double bad[] = {0, -1, 1.0 / 0.0, 0.0 / 0.0};
    for (size_t i = 0; i < sizeof bad / sizeof bad[0]; i++) {
        err[0] = '\0';
        CHECK(acct_decayed(a, now, bad[i], on_decayed, NULL, err, sizeof err) == -1);
        CHECK_STR_CONTAINS(err, "half-life");
    }
    acct_close(a);
}

TEST(rows_survive_reopen)
{
    char dir[300], path[400], err[512];
    struct stat st;
    test_dir("reopen", dir, sizeof dir);
    acct_db *a = acct_open(dir, err, sizeof err);
    CHECK(a);
    if (!a)
        return;
    acct_job j = job(3, "alice", T0, "done", T0 + 100, 42, 43, 44, 45, 46);
    CHECK(acct_job_record(a, &j, err, sizeof err) == 0);
    acct_close(a);

    /* only its owner may read it: users see their own usage through the
     * daemon, not each other's in the file */
    db_path(dir, path, sizeof path);
    CHECK(stat(path, &st) == 0 && (st.st_mode & 0777) == 0600);

    a = acct_open(dir, err, sizeof err);
    CHECK(a);
    if (!a)
        return;
    got_reset(0);
    CHECK(acct_jobs(a, NULL, 0, 0, 0, on_job, NULL, err, sizeof err) == 0);
    CHECK(got.n == 1 && same_job(&got.j[0], &j));
    acct_close(a);
}

/* Bytes read from fd until want have come or the writer is gone. */
static int read_acks(int fd, int want)
{
    char buf[64];
    int n = 0;
    while (want < 0 || n < want) {
        size_t room = want < 0 || want - n > (int)sizeof buf ? sizeof buf
                                                             : (size_t)(want - n);
        ssize_t r = read(fd, buf, room);
        if (r <= 0)
            break;
        n += (int)r;
    }
    return n;
}

/*
 * A child records rows, writing a byte down a pipe as each is acknowledged,
 * and is killed with SIGKILL without closing the database (no checkpoint:
 * the rows are only in the WAL): once it has recorded all of them and
 * waits, or in the middle of recording. The parent then finds every
 * acknowledged row (and at most the one that was being acknowledged).
 */
TEST(committed_rows_survive_a_kill)
{
    enum { N = 40, MIDWAY = 10, MANY = 100000 };
    for (int variant = 0; variant < 2; variant++) {
        char dir[300], path[400], err[512];
        struct stat st;
        int fds[2];
        test_dir(variant ? "midway" : "waiting", dir, sizeof dir);
        CHECK(pipe(fds) == 0);
        fflush(NULL);
        pid_t pid = fork();
        CHECK(pid >= 0);
        if (pid < 0)
            return;
        if (pid == 0) {
            close(fds[0]);
            acct_db *c = acct_open(dir, err, sizeof err);
            if (!c)
                _exit(2);
            for (uint64_t id = 1; id <= (variant ? MANY : N); id++) {
                acct_job j = job(id, "alice", T0, id % 2 ? "done" : "",
                                 T0 + (int64_t)id, id, 0, 0, 0, 0);
                if (acct_job_record(c, &j, err, sizeof err) < 0 ||
                    write(fds[1], "+", 1) != 1)
                    _exit(3);
            }
            for (;;)
                pause();
        }
        close(fds[1]);
        int acks = read_acks(fds[0], variant ? MIDWAY : N);
        kill(pid, SIGKILL);
        acks += read_acks(fds[0], -1);  /* what it said before it died */
        close(fds[0]);
        int status;
        CHECK(waitpid(pid, &status, 0) == pid);
        CHECK(WIFSIGNALED(status) && WTERMSIG(status) == SIGKILL);
        CHECK(acks >= (variant ? MIDWAY : N));
        /* the rows are in the log, not yet in the database file */
        snprintf(path, sizeof path, "%s/accounting.db-wal", dir);
        CHECK(stat(path, &st) == 0 && st.st_size > 0);

        acct_db *a = acct_open(dir, err, sizeof err);
        CHECK(a);
        if (!a)
            return;
        int rows = count_rows(a);
        uint64_t max = 0;
        CHECK(acct_max_job_id(a, &max, err, sizeof err) == 0);
        /* ids 1, 2, ...: the rows present are exactly 1..rows */
        CHECK(rows >= acks && rows <= acks + 1 && max == (uint64_t)rows);
        if (variant == 0) {
            /* render_ms = id: 1 + 2 + ... + 40 = 40 * 41 / 2 */
            got_reset(0);
            CHECK(acct_totals(a, "alice", 0, 0, on_total, NULL, err, sizeof err) == 0);
            CHECK(got.n == 1 && got.t[0].render_ms == 820);
            CHECK(got.t[0].done == 20);         /* the odd ids */
        }
        acct_close(a);
    }
}

TEST(owner_names_are_data)
{
    char dir[300], err[512];
    static const char *const names[] = {
        "o'brien\"; DROP TABLE job; --",
        "%s%n%x\\' OR '1'='1",
        "a_b%",
        "ünïcödé\ttab",
        /* 64 bytes, the most there is */
        "abcdefghijklmnopqrstuvwxyzABCDEFGHIJKLMNOPQRSTUVWXYZ0123456789-_",
    };
    enum { NN = sizeof names / sizeof names[0] };
    CHECK(strlen(names[NN - 1]) == ACCT_MAX_OWNER);

    test_dir("names", dir, sizeof dir);
    acct_db *a = acct_open(dir, err, sizeof err);
    CHECK(a);
    if (!a)
        return;
    for (int i = 0; i < NN; i++) {
        acct_job j = job((uint64_t)i + 1, names[i], T0, "done", T0 + i, 10, 0, 0, 0, 0);
        CHECK(acct_job_record(a, &j, err, sizeof err) == 0);
    }
    CHECK(count_rows(a) == NN);         /* the table is still there */
    for (int i = 0; i < NN; i++) {
        got_reset(0);
        CHECK(acct_jobs(a, names[i], 0, 0, 0, on_job, NULL, err, sizeof err) == 0);
        CHECK(got.n == 1 && !strcmp(got.j[0].owner, names[i]));
        got_reset(0);
        CHECK(acct_totals(a, names[i], 0, 0, on_total, NULL, err, sizeof err) == 0);
        CHECK(got.n == 1 && !strcmp(got.t[0].owner, names[i]));
    }
    /* matched exactly, not as a pattern */
    got_reset(0);
    CHECK(acct_totals(a, "a_bc", 0, 0, on_total, NULL, err, sizeof err) == 0);
    CHECK(got.n == 0);
    got_reset(0);
    CHECK(acct_jobs(a, "%", 0, 0, 0, on_job, NULL, err, sizeof err) == 0);
    CHECK(got.n == 0);
    acct_close(a);
}

TEST(newer_or_foreign_schema_refused)
{
    char dir[300], path[400], err[512], sql[64];
    test_dir("newer", dir, sizeof dir);
    db_path(dir, path, sizeof path);
    acct_db *a = acct_open(dir, err, sizeof err);
    CHECK(a);
    acct_close(a);

    snprintf(sql, sizeof sql, "PRAGMA user_version = %d", ACCT_SCHEMA_VERSION + 1);
    CHECK(raw_exec(path, sql) == 0);
    err[0] = '\0';
    CHECK(acct_open(dir, err, sizeof err) == NULL);
    CHECK_STR_CONTAINS(err, path);
    snprintf(sql, sizeof sql, "schema version %d is newer", ACCT_SCHEMA_VERSION + 1);
    CHECK_STR_CONTAINS(err, sql);

    /* and it was left as it was: back to our version, it opens again */
    snprintf(sql, sizeof sql, "PRAGMA user_version = %d", ACCT_SCHEMA_VERSION);
    CHECK(raw_exec(path, sql) == 0);
    a = acct_open(dir, err, sizeof err);
    CHECK(a);
    acct_close(a);

    /* another program's database (tables, no version) is not taken over */
    test_dir("foreign", dir, sizeof dir);
    db_path(dir, path, sizeof path);
    CHECK(raw_exec(path, "CREATE TABLE t (x)") == 0);
    err[0] = '\0';
    CHECK(acct_open(dir, err, sizeof err) == NULL);
    CHECK_STR_CONTAINS(err, path);
    CHECK_STR_CONTAINS(err, "not a Tessera accounting database");
}

/* Writes n bytes of a repeating pattern at offset off of path. */
static void scribble(const char *path, off_t off, size_t n, int create)
{
    unsigned char buf[4096];
    for (size_t i = 0; i < sizeof buf; i++)
        buf[i] = (unsigned char)(i * 131 + 7);
    int fd = open(path, O_WRONLY | (create ? O_CREAT | O_TRUNC : 0), 0600);
    CHECK(fd >= 0);
    for (size_t done = 0; fd >= 0 && done < n;) {
        size_t k = n - done < sizeof buf ? n - done : sizeof buf;
        CHECK(pwrite(fd, buf, k, off + (off_t)done) == (ssize_t)k);
        done += k;
    }
    if (fd >= 0)
        close(fd);
}

TEST(garbage_and_links_refused)
{
    char dir[300], path[400], err[512];

    /* bytes that are no database */
    test_dir("garbage", dir, sizeof dir);
    db_path(dir, path, sizeof path);
    scribble(path, 0, 8192, 1);
    err[0] = '\0';
    CHECK(acct_open(dir, err, sizeof err) == NULL);
    CHECK_STR_CONTAINS(err, path);
    CHECK_STR_CONTAINS(err, "file is not a database");

    /* a database whose table pages were overwritten: if it opens at all,
     * reading it fails, and says where */
    test_dir("malformed", dir, sizeof dir);
    db_path(dir, path, sizeof path);
    acct_db *a = acct_open(dir, err, sizeof err);
    CHECK(a);
    if (!a)
        return;
    for (uint64_t id = 1; id <= 200; id++) {
        acct_job j = job(id, "alice", T0, "done", T0 + (int64_t)id, 1, 2, 3, 4, 5);
        CHECK(acct_job_record(a, &j, err, sizeof err) == 0);
    }
    acct_close(a);                      /* checkpointed into the file */
    scribble(path, 4096, 3 * 4096, 0);  /* pages 2 to 4 */
    err[0] = '\0';
    a = acct_open(dir, err, sizeof err);
    if (a) {
        CHECK(acct_jobs(a, NULL, 0, 0, 0, on_job, NULL, err, sizeof err) == -1);
        acct_close(a);
    }
    CHECK_STR_CONTAINS(err, path);
    CHECK_STR_CONTAINS(err, "malformed");

    /* a symbolic link in its place is not followed */
    test_dir("link", dir, sizeof dir);
    db_path(dir, path, sizeof path);
    char target[400];
    snprintf(target, sizeof target, "%s/elsewhere", dir);
    CHECK(symlink(target, path) == 0);
    err[0] = '\0';
    CHECK(acct_open(dir, err, sizeof err) == NULL);
    CHECK_STR_CONTAINS(err, path);
    CHECK(access(target, F_OK) != 0);   /* nothing created through it */

    /* a folder that is not there */
    snprintf(dir, sizeof dir, "%s/no/such/folder", root);
    err[0] = '\0';
    CHECK(acct_open(dir, err, sizeof err) == NULL);
    CHECK_STR_CONTAINS(err, "no/such/folder/accounting.db");
}

/*
 * A write that cannot reach the disk fails that record with a message and
 * leaves the handle usable. RLIMIT_FSIZE stands in for a full disk: every
 * write past the first byte of a file fails (EFBIG, SQLite's "disk I/O
 * error"; ENOSPC would be "database or disk is full": the same path).
 */
TEST(failed_write_then_next_one_works)
{
    char dir[300], err[512];
    struct rlimit old, tiny;
    test_dir("full", dir, sizeof dir);
    acct_db *a = acct_open(dir, err, sizeof err);
    CHECK(a);
    if (!a)
        return;
    acct_job j1 = job(1, "alice", T0, "done", T0 + 1, 1, 0, 0, 0, 0);
    acct_job j2 = job(2, "alice", T0, "done", T0 + 2, 2, 0, 0, 0, 0);
    CHECK(acct_job_record(a, &j1, err, sizeof err) == 0);

    void (*was)(int) = signal(SIGXFSZ, SIG_IGN);
    CHECK(getrlimit(RLIMIT_FSIZE, &old) == 0);
    tiny = old;
    tiny.rlim_cur = 1;
    CHECK(setrlimit(RLIMIT_FSIZE, &tiny) == 0);
    err[0] = '\0';
    int rc = acct_job_record(a, &j2, err, sizeof err);
    CHECK(setrlimit(RLIMIT_FSIZE, &old) == 0);
    signal(SIGXFSZ, was);
    CHECK(rc == -1);
    CHECK_STR_CONTAINS(err, dir);
    CHECK_STR_CONTAINS(err, "recording job 2");
    CHECK(count_rows(a) == 1);          /* job 2 is not there */

    CHECK(acct_job_record(a, &j2, err, sizeof err) == 0);
    CHECK(count_rows(a) == 2);
    acct_close(a);
}

/* Another connection holding the write lock (an admin writing by hand):
 * the record waits ACCT_BUSY_TIMEOUT_MS, fails, and the next one works. */
TEST(locked_beyond_the_timeout)
{
    char dir[300], path[400], err[512];
    sqlite3 *other;
    test_dir("locked", dir, sizeof dir);
    db_path(dir, path, sizeof path);
    acct_db *a = acct_open(dir, err, sizeof err);
    CHECK(a);
    if (!a)
        return;
    CHECK(sqlite3_open(path, &other) == SQLITE_OK);
    CHECK(sqlite3_exec(other, "BEGIN IMMEDIATE", NULL, NULL, NULL) == SQLITE_OK);
    acct_job j = job(1, "alice", T0, "done", T0 + 1, 1, 0, 0, 0, 0);
    err[0] = '\0';
    CHECK(acct_job_record(a, &j, err, sizeof err) == -1);
    CHECK_STR_CONTAINS(err, "database is locked");
    CHECK(sqlite3_exec(other, "ROLLBACK", NULL, NULL, NULL) == SQLITE_OK);
    sqlite3_close(other);
    CHECK(acct_job_record(a, &j, err, sizeof err) == 0);
    acct_close(a);
}

TEST(max_job_id)
{
    char dir[300], err[512];
    uint64_t max = 99;
    test_dir("maxid", dir, sizeof dir);
    acct_db *a = acct_open(dir, err, sizeof err);
    CHECK(a);
    if (!a)
        return;
    CHECK(acct_max_job_id(a, &max, err, sizeof err) == 0 && max == 0);
    acct_job j = job(5, "alice", T0, "", T0 + 1, 0, 0, 0, 0, 0);
    CHECK(acct_job_record(a, &j, err, sizeof err) == 0);
    j = job(3, "bob", T0 + 7, "done", T0 + 9, 0, 0, 0, 0, 0);
    CHECK(acct_job_record(a, &j, err, sizeof err) == 0);
    CHECK(acct_max_job_id(a, &max, err, sizeof err) == 0 && max == 5);
    acct_close(a);
    /* still known after a restart, whatever became of the jobs */
    a = acct_open(dir, err, sizeof err);
    CHECK(a);
    if (!a)
        return;
    max = 0;
    CHECK(acct_max_job_id(a, &max, err, sizeof err) == 0 && max == 5);
    acct_close(a);
}

int main(void)
{
    const char *tmp = getenv("TMPDIR");
    snprintf(root, sizeof root, "%s/tessera-acct-test.XXXXXX",
             tmp && *tmp ? tmp : "/tmp");
    if (!mkdtemp(root))
        return 2;
    RUN(insert_then_update);
    RUN(totals_per_user_and_window);
    RUN(jobs_newest_first);
    RUN(decayed_usage);
    RUN(rows_survive_reopen);
    RUN(committed_rows_survive_a_kill);
    RUN(owner_names_are_data);
    RUN(newer_or_foreign_schema_refused);
    RUN(garbage_and_links_refused);
    RUN(failed_write_then_next_one_works);
    RUN(locked_beyond_the_timeout);
    RUN(max_job_id);
    char cmd[300];
    snprintf(cmd, sizeof cmd, "rm -rf '%s'", root);
    if (system(cmd) != 0)
        fprintf(stderr, "could not remove %s\n", root);
    return test_summary("test_acct");
}
