/*
 * ledger.c -- the accounting thread (ledger.h): the queue of rows to
 * write, the queue of usage reports to make, and the one thread that does
 * both on the accounting database.
 *
 * Owns the acct_db handle from ledger_start to ledger_stop. Rows wait in a
 * pool allocated once (LEDGER_MAX_PENDING nodes), found by their key in a
 * hash table (a new record of a waiting row replaces it where it stands)
 * and kept in arrival order in a list. Queries wait in a list of their
 * own; both carry a sequence number, and the thread always takes the older
 * of the two heads, so a report sees what was recorded before it was asked.
 * The reply is built and encoded on the thread; the event loop only
 * copies its bytes into the connection's output.
 *
 * Two locks: L.lock guards the queues and counters and is held only for
 * moments (ledger_record's promise); L.db_lock is held while the database
 * is used, by the thread or by the synchronous start-up reads. Nothing is
 * logged while L.lock is held.
 */
#include <errno.h>
#include <inttypes.h>
#include <math.h>
#include <pthread.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>
#include <unistd.h>

#include "daemon/acct.h"
#include "daemon/ledger.h"
#include "daemon/log.h"
#include "proto/proto.h"

/* Buckets of the pending rows' hash table: a power of two, twice the pool,
 * so chains stay a node or two long. */
#define LEDGER_HASH (2 * LEDGER_MAX_PENDING)

/* Seconds between two log lines about failing records: a full disk fails
 * every record, and one line says so well enough. */
#define FAIL_LOG_S 60

typedef struct node {
    acct_job row;
    uint64_t seq;               /* when it joined the queue */
    struct node *prev, *next;   /* arrival order; the free list uses next */
    struct node *hnext;         /* hash chain */
} node;

typedef struct query {
    ledger_request q;
    uint64_t seq;
    struct query *next;
} query;

static struct {
    pthread_mutex_t lock;
    pthread_cond_t cv;
    pthread_mutex_t db_lock;
    pthread_t thread;
    int running;                /* the thread was started */
    int stopping;
    acct_db *db;                /* the thread's, under db_lock */
    char why[PROTO_MAX_MESSAGE];    /* why accounting is unavailable */
    int wake_fd;
    uint64_t seq;
    /* rows */
    node *pool, *free_list;
    node *head, *tail;          /* waiting, oldest first */
    node *buckets[LEDGER_HASH];
    uint32_t pending;
    /* queries: waiting, being answered, answered and not taken */
    query *q_head, *q_tail;
    query *current;
    ledger_event *ev_head, *ev_tail;
    ledger_counts n;
    uint64_t logged_updates, logged_finals;     /* drops already logged */
} L = {
    .lock = PTHREAD_MUTEX_INITIALIZER,
    .cv = PTHREAD_COND_INITIALIZER,
    .db_lock = PTHREAD_MUTEX_INITIALIZER,
    .wake_fd = -1,
    .why = "the daemon did not start it",
};

static int64_t now_ms(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_REALTIME, &ts);
    return (int64_t)ts.tv_sec * 1000 + ts.tv_nsec / 1000000;
}

/* --- the rows waiting ------------------------------------------------ */

static node **bucket(uint64_t job_id, int64_t submitted_ms)
{
    uint64_t h = job_id * 0x9e3779b97f4a7c15ull ^ (uint64_t)submitted_ms;
    h ^= h >> 29;
    return &L.buckets[h & (LEDGER_HASH - 1)];
}

static node *find(const acct_job *row)
{
    for (node *n = *bucket(row->job_id, row->submitted_ms); n; n = n->hnext)
        if (n->row.job_id == row->job_id && n->row.submitted_ms == row->submitted_ms)
            return n;
    return NULL;
}

/* Takes n out of the queue and the hash table, onto the free list. */
static void unlink_node(node *n)
{
    node **p = bucket(n->row.job_id, n->row.submitted_ms);
    while (*p != n)
        p = &(*p)->hnext;
    *p = n->hnext;
    if (n->prev)
        n->prev->next = n->next;
    else
        L.head = n->next;
    if (n->next)
        n->next->prev = n->prev;
    else
        L.tail = n->prev;
    n->next = L.free_list;
    L.free_list = n;
    L.pending--;
}

static int is_final(const acct_job *row)
{
    return row->ended_ms != 0;
}

/* A free node, making room when the pool is used up: the oldest update of
 * a running job goes first; a final row only when row is final too and
 * every waiting row is. NULL: row itself is to be dropped. */
static node *take_node(const acct_job *row)
{
    node *n;

    if (!L.free_list) {
        for (n = L.head; n && is_final(&n->row); n = n->next)
            ;
        if (n) {
            L.n.dropped_updates++;
        } else if (is_final(row)) {
            n = L.head;
            L.n.dropped_finals++;
        } else {
            L.n.dropped_updates++;      /* the newcomer is the update */
            return NULL;
        }
        unlink_node(n);
    }
    n = L.free_list;
    L.free_list = n->next;
    return n;
}

void ledger_record(const acct_job *row)
{
    pthread_mutex_lock(&L.lock);
    if (!L.running || L.stopping) {
        pthread_mutex_unlock(&L.lock);
        return;     /* no accounting, or after the stop */
    }
    node *n = find(row);
    if (n) {
        n->row = *row;                  /* where it stands: one write */
    } else if ((n = take_node(row))) {
        n->row = *row;
        n->seq = ++L.seq;
        n->prev = L.tail;
        n->next = NULL;
        if (L.tail)
            L.tail->next = n;
        else
            L.head = n;
        L.tail = n;
        node **b = bucket(row->job_id, row->submitted_ms);
        n->hnext = *b;
        *b = n;
        L.pending++;
    }
    pthread_cond_signal(&L.cv);
    pthread_mutex_unlock(&L.lock);
}

/* --- queries ---------------------------------------------------------- */

static unsigned in_flight(uint64_t conn_id, unsigned *all)
{
    unsigned mine = 0;
    *all = 0;
    for (query *q = L.q_head; q; q = q->next, ++*all)
        mine += q->q.conn_id == conn_id;
    if (L.current) {
        ++*all;
        mine += L.current->q.conn_id == conn_id;
    }
    for (ledger_event *e = L.ev_head; e; e = e->next, ++*all)
        mine += e->conn_id == conn_id;
    return mine;
}

int ledger_query(const ledger_request *q, proto_err *err)
{
    unsigned all, mine;
    query *nq;

    pthread_mutex_lock(&L.lock);
    if (!L.running || L.stopping) {
        proto_err_set(err, PROTO_E_INTERNAL, "accounting is unavailable: %s",
                      L.running ? "the server is stopping" : L.why);
        pthread_mutex_unlock(&L.lock);
        return -1;
    }
    mine = in_flight(q->conn_id, &all);
    if (mine >= PROTO_MAX_USAGE_QUERIES_PER_CONN || all >= PROTO_MAX_USAGE_QUERIES) {
        if (mine >= PROTO_MAX_USAGE_QUERIES_PER_CONN)
            proto_err_set(err, PROTO_E_BUSY, "USAGE: %u requests of this "
                          "connection are waiting for the accounting; read their "
                          "replies first", mine);
        else
            proto_err_set(err, PROTO_E_BUSY, "USAGE: %u usage reports are being "
                          "made; try again shortly", all);
        pthread_mutex_unlock(&L.lock);
        return -1;
    }
    if (!(nq = malloc(sizeof *nq))) {
        pthread_mutex_unlock(&L.lock);
        proto_err_set(err, PROTO_E_INTERNAL, "USAGE: out of memory");
        return -1;
    }
    nq->q = *q;
    nq->q.user[sizeof nq->q.user - 1] = '\0';
    nq->seq = ++L.seq;
    nq->next = NULL;
    if (L.q_tail)
        L.q_tail->next = nq;
    else
        L.q_head = nq;
    L.q_tail = nq;
    pthread_cond_signal(&L.cv);
    pthread_mutex_unlock(&L.lock);
    return 0;
}

ledger_event *ledger_events_take(void)
{
    pthread_mutex_lock(&L.lock);
    ledger_event *e = L.ev_head;
    L.ev_head = L.ev_tail = NULL;
    pthread_mutex_unlock(&L.lock);
    return e;
}

/* A name as the database holds it, made fit for a reply: a hand-edited row
 * may hold anything, and one bad name must not fail the whole report. */
static void clean_name(char *s)
{
    if (s[0] && !proto_label_problem(s))
        return;
    for (char *p = s; *p; p++)
        if ((unsigned char)*p < 0x20 || (unsigned char)*p >= 0x7f)
            *p = '?';
    if (!s[0])
        strcpy(s, "?");
}

static int64_t clamp_time(int64_t t)
{
    return t > 0 ? t : 0;
}

static int64_t clamp_uid(int64_t uid)
{
    return uid >= -1 && uid <= (int64_t)UINT32_MAX ? uid : -1;
}

static uint8_t auth_of(const char *s)
{
    static const char *const names[] = {"none", "unix", "munge", "token"};
    for (uint8_t i = 0; i < sizeof names / sizeof names[0]; i++)
        if (!strcmp(s, names[i]))
            return i;
    return PROTO_OWNER_NONE;
}

static uint8_t outcome_of(const acct_job *j)
{
    if (!j->ended_ms)
        return 0;
    if (!strcmp(j->outcome, "done"))
        return PROTO_JOB_DONE;
    if (!strcmp(j->outcome, "failed"))
        return PROTO_JOB_FAILED;
    if (!strcmp(j->outcome, "cancelled"))
        return PROTO_JOB_CANCELLED;
    return 0;
}

/* What a report collects: cap records at most, and whether there were
 * more. The names live beside the records, which point at them. */
typedef struct report {
    uint32_t cap, n;
    int more;
    proto_usage_user *users;
    proto_usage_job *jobs;
    char (*names)[PROTO_MAX_USER + 1];
    double *decayed;            /* users[i]'s, unrounded */
    double decayed_all;
} report;

static int add_user(void *ctx, const acct_user_total *t)
{
    report *r = ctx;
    if (r->n == r->cap) {
        r->more = 1;
        return 1;
    }
    proto_usage_user *u = &r->users[r->n];
    char *name = r->names[r->n++];
    snprintf(name, PROTO_MAX_USER + 1, "%s", t->owner);
    clean_name(name);
    memset(u, 0, sizeof *u);
    u->user = proto_str_from(name);
    u->uid = clamp_uid(t->uid);
    u->jobs = t->jobs;
    u->done = t->done;
    u->failed = t->failed;
    u->cancelled = t->cancelled;
    if ((uint64_t)u->done + u->failed + u->cancelled > u->jobs)
        u->done = u->failed = u->cancelled = 0;     /* not from acct's SQL */
    u->render_ms = t->render_ms;
    u->rays = t->rays;
    u->tiles = t->tiles;
    u->pixel_samples = t->pixel_samples;
    u->bytes = t->bytes;
    u->first_ms = clamp_time(t->first_ms);
    u->last_ms = clamp_time(t->last_ms);
    return 0;
}

static int add_job(void *ctx, const acct_job *j)
{
    report *r = ctx;
    if (r->n == r->cap) {
        r->more = 1;
        return 1;
    }
    proto_usage_job *o = &r->jobs[r->n];
    char *name = r->names[r->n++];
    snprintf(name, PROTO_MAX_USER + 1, "%s", j->owner);
    clean_name(name);
    memset(o, 0, sizeof *o);
    o->job_id = j->job_id ? j->job_id : 1;      /* 0 only by hand */
    o->submitted_ms = clamp_time(j->submitted_ms);
    o->started_ms = clamp_time(j->started_ms);
    o->ended_ms = clamp_time(j->ended_ms);
    o->outcome = outcome_of(j);
    o->render_ms = j->render_ms;
    o->rays = j->rays;
    o->tiles = j->tiles;
    o->pixel_samples = j->pixel_samples;
    o->bytes = j->bytes;
    o->owner_uid = clamp_uid(j->uid);
    o->owner_auth = auth_of(j->auth);
    o->owner = proto_str_from(name);
    return 0;
}

static int by_name(const void *key, const void *elem)
{
    const proto_usage_user *u = elem;
    return strcmp(key, u->user.ptr);      /* the names are terminated */
}

/* Fair share's figure for the users of the report, over all users. */
static int add_decayed(void *ctx, const char *owner, double decayed_ms)
{
    report *r = ctx;
    char name[PROTO_MAX_USER + 1];
    snprintf(name, sizeof name, "%s", owner);
    clean_name(name);
    r->decayed_all += decayed_ms;
    proto_usage_user *u = bsearch(name, r->users, r->n, sizeof *r->users, by_name);
    if (u) {
        r->decayed[u - r->users] = decayed_ms;
        u->decayed_ms = decayed_ms < 1.8e19 ? (uint64_t)(decayed_ms + 0.5) : UINT64_MAX;
    }
    return 0;
}

/* An event holding the encoded m, or the error e. */
static ledger_event *event_new(const ledger_request *q, const proto_msg *m,
                               const char *fail)
{
    proto_buf b;
    proto_err err;
    ledger_event *e = NULL;

    memset(&err, 0, sizeof err);
    proto_buf_init(&b, 0);
    if (fail) {
        proto_err_set(&err, PROTO_E_INTERNAL, "USAGE: %s", fail);
    } else if (proto_encode(&b, m, &err) < 0) {
        /* a bug here, not the client's: say so as INTERNAL */
        log_warnx("accounting: a usage report does not encode: %s", err.msg);
        proto_err_set(&err, PROTO_E_INTERNAL, "USAGE: the report does not "
                      "encode (%.900s)", err.msg);
    }
    size_t len = err.code ? 0 : proto_buf_size(&b);
    if ((e = malloc(sizeof *e + len))) {
        e->conn_id = q->conn_id;
        e->tag = q->tag;
        e->err = err;
        e->err.fatal = 0;
        e->len = len;
        e->next = NULL;
        if (len)
            memcpy(e->frame, proto_buf_pending(&b), len);
    }
    proto_buf_free(&b);
    return e;
}

/* Makes the report q asks for, with the database (db_lock held). NULL
 * when even the error cannot be allocated. */
static ledger_event *answer(const ledger_request *q)
{
    report r;
    char err[PROTO_MAX_MESSAGE] = "";
    const char *user = q->user[0] ? q->user : NULL;
    int jobs = (q->flags & PROTO_USAGE_JOBS) != 0, rc;
    int64_t now = now_ms();
    ledger_event *e;

    memset(&r, 0, sizeof r);
    r.cap = q->limit && q->limit < PROTO_MAX_USAGE_RECORDS ? q->limit
                                                           : PROTO_MAX_USAGE_RECORDS;
    r.names = calloc(r.cap, sizeof *r.names);
    if (jobs)
        r.jobs = calloc(r.cap, sizeof *r.jobs);
    else if ((r.users = calloc(r.cap, sizeof *r.users)))
        r.decayed = calloc(r.cap, sizeof *r.decayed);
    if (!r.names || (!r.jobs && !r.decayed)) {
        e = event_new(q, NULL, "out of memory");
        goto done;
    }
    if (jobs)
        rc = acct_jobs(L.db, user, q->since_ms, q->until_ms, r.cap + 1, add_job, &r,
                       err, sizeof err);
    else
        rc = acct_totals(L.db, user, q->since_ms, q->until_ms, add_user, &r, err,
                         sizeof err);
    int decay = !jobs && q->half_life_s > 0 && !isinf(q->half_life_s);
    if (rc == 0 && decay)
        rc = acct_decayed(L.db, now, q->half_life_s, add_decayed, &r, err, sizeof err);
    if (rc < 0) {
        log_warnx("accounting: a usage report failed: %s", err);
        e = event_new(q, NULL, err);
        goto done;
    }
    for (uint32_t i = 0; decay && i < r.n; i++) {
        double share = r.decayed_all > 0 ? r.decayed[i] / r.decayed_all : 0;
        r.users[i].share_ppm = share >= 1 ? 1000000 : (uint32_t)(share * 1e6 + 0.5);
    }

    proto_msg m;
    memset(&m, 0, sizeof m);
    m.type = PROTO_USAGE_REPLY;
    m.tag = q->tag;
    m.version = q->version;
    m.u.usage_reply.flags = (jobs ? PROTO_USAGE_JOBS : 0) | (r.more ? PROTO_USAGE_MORE : 0);
    m.u.usage_reply.now_ms = now;
    /* the wire's whole seconds: under half a second says 1, more than
     * a u32 holds (136 years) says the most it holds */
    if (decay)
        m.u.usage_reply.half_life_s = q->half_life_s >= UINT32_MAX ? UINT32_MAX :
            q->half_life_s < 1 ? 1 : (uint32_t)(q->half_life_s + 0.5);
    m.u.usage_reply.count = r.n;
    m.u.usage_reply.users = r.users;
    m.u.usage_reply.jobs = r.jobs;
    e = event_new(q, &m, NULL);
done:
    free(r.names);
    free(r.decayed);
    free(r.users);
    free(r.jobs);
    return e;
}

/* --- the thread ------------------------------------------------------- */

/* Logs drops counted since the last call (L.lock not held). */
static void log_drops(uint64_t updates, uint64_t finals)
{
    if (updates)
        log_warnx("accounting: %d rows are waiting to be written: %" PRIu64
                  " updates of running jobs dropped (each job's next record "
                  "writes its whole row)", LEDGER_MAX_PENDING, updates);
    if (finals)
        log_warnx("accounting: %d rows are waiting to be written: %" PRIu64
                  " final rows of ended jobs dropped; their usage is lost",
                  LEDGER_MAX_PENDING, finals);
}

static void *ledger_main(void *arg)
{
    int64_t last_fail_log = 0;
    uint64_t quiet_fails = 0;

    (void)arg;
    pthread_mutex_lock(&L.lock);
    for (;;) {
        while (!L.stopping && !L.head && !L.q_head)
            pthread_cond_wait(&L.cv, &L.lock);
        if (L.stopping) {
            /* nobody waits for the reports any more: their connections
             * were closed; the rows are still written */
            while (L.q_head) {
                query *q = L.q_head;
                L.q_head = q->next;
                free(q);
            }
            L.q_tail = NULL;
            if (!L.head)
                break;
        }
        uint64_t du = L.n.dropped_updates - L.logged_updates;
        uint64_t df = L.n.dropped_finals - L.logged_finals;
        L.logged_updates = L.n.dropped_updates;
        L.logged_finals = L.n.dropped_finals;
        if (du || df) {
            pthread_mutex_unlock(&L.lock);
            log_drops(du, df);
            pthread_mutex_lock(&L.lock);
            continue;
        }
        if (L.q_head && (!L.head || L.q_head->seq < L.head->seq)) {
            query *q = L.q_head;
            L.q_head = q->next;
            if (!L.q_head)
                L.q_tail = NULL;
            L.current = q;
            pthread_mutex_unlock(&L.lock);

            pthread_mutex_lock(&L.db_lock);
            ledger_event *e = answer(&q->q);
            pthread_mutex_unlock(&L.db_lock);

            pthread_mutex_lock(&L.lock);
            L.current = NULL;
            free(q);
            L.n.queries++;
            if (e) {
                if (L.ev_tail)
                    L.ev_tail->next = e;
                else
                    L.ev_head = e;
                L.ev_tail = e;
                uint64_t one = 1;
                ssize_t w = write(L.wake_fd, &one, sizeof one);
                (void)w;        /* EAGAIN: the counter is already set */
            }
            continue;
        }
        acct_job row = L.head->row;
        unlink_node(L.head);
        pthread_mutex_unlock(&L.lock);

        char err[PROTO_MAX_MESSAGE];
        pthread_mutex_lock(&L.db_lock);
        int rc = acct_job_record(L.db, &row, err, sizeof err);
        pthread_mutex_unlock(&L.db_lock);
        if (rc < 0) {
            /* the job's next record writes the whole row again (acct.h) */
            int64_t t = now_ms();
            if (t - last_fail_log >= FAIL_LOG_S * 1000) {
                log_warnx("accounting: %s%s", err, quiet_fails ?
                          " (and earlier failures not logged)" : "");
                last_fail_log = t;
                quiet_fails = 0;
            } else {
                quiet_fails++;
            }
        } else if (quiet_fails || last_fail_log) {
            log_info("accounting: recording works again");
            last_fail_log = 0;
            quiet_fails = 0;
        }
        pthread_mutex_lock(&L.lock);
        if (rc < 0)
            L.n.failed++;
        else
            L.n.written++;
    }
    pthread_mutex_unlock(&L.lock);
    return NULL;
}

/* --- start, stop, reads ----------------------------------------------- */

int ledger_start(const char *spool_dir, int wake_fd, char *err, size_t errlen)
{
    char why[PROTO_MAX_MESSAGE];
    acct_db *db = acct_open(spool_dir, why, sizeof why);
    node *pool = NULL;
    int rc;

    if (db && !(pool = calloc(LEDGER_MAX_PENDING, sizeof *pool))) {
        snprintf(why, sizeof why, "out of memory for the accounting queue");
        acct_close(db);
        db = NULL;
    }
    pthread_mutex_lock(&L.lock);
    L.wake_fd = wake_fd;
    L.stopping = 0;
    L.db = db;
    L.pool = pool;
    L.free_list = NULL;
    for (int i = LEDGER_MAX_PENDING - 1; pool && i >= 0; i--) {
        pool[i].next = L.free_list;
        L.free_list = &pool[i];
    }
    if (db && (rc = pthread_create(&L.thread, NULL, ledger_main, NULL)) != 0) {
        snprintf(why, sizeof why, "cannot start the accounting thread: %s",
                 strerror(rc));
        acct_close(db);
        free(pool);
        L.db = NULL;
        L.pool = L.free_list = NULL;
        db = NULL;
    }
    L.running = db != NULL;
    L.n.available = L.running;
    if (!db)
        snprintf(L.why, sizeof L.why, "%s", why);
    pthread_mutex_unlock(&L.lock);
    if (!db) {
        log_warnx("accounting is unavailable, running without it: %s", why);
        snprintf(err, errlen, "%s", why);
        return -1;
    }
    log_info("accounting: %s/accounting.db", spool_dir);
    return 0;
}

void ledger_stop(void)
{
    pthread_mutex_lock(&L.lock);
    int running = L.running;
    L.stopping = 1;
    pthread_cond_signal(&L.cv);
    pthread_mutex_unlock(&L.lock);
    if (running)
        pthread_join(L.thread, NULL);

    pthread_mutex_lock(&L.lock);
    uint64_t du = L.n.dropped_updates - L.logged_updates;
    uint64_t df = L.n.dropped_finals - L.logged_finals;
    ledger_event *e = L.ev_head;
    L.ev_head = L.ev_tail = NULL;
    L.running = 0;
    L.n.available = 0;
    L.n.pending = 0;
    L.head = L.tail = L.free_list = NULL;
    memset(L.buckets, 0, sizeof L.buckets);
    free(L.pool);
    L.pool = NULL;
    snprintf(L.why, sizeof L.why, "the server is stopping");
    pthread_mutex_unlock(&L.lock);
    log_drops(du, df);
    while (e) {
        ledger_event *next = e->next;
        free(e);
        e = next;
    }
    pthread_mutex_lock(&L.db_lock);
    acct_close(L.db);
    L.db = NULL;
    pthread_mutex_unlock(&L.db_lock);
}

uint64_t ledger_max_job_id(void)
{
    char err[PROTO_MAX_MESSAGE];
    uint64_t max = 0;

    pthread_mutex_lock(&L.db_lock);
    if (L.db && acct_max_job_id(L.db, &max, err, sizeof err) < 0) {
        log_warnx("accounting: %s", err);
        max = 0;
    }
    pthread_mutex_unlock(&L.db_lock);
    return max;
}

int ledger_decayed(int64_t now, double half_life_s,
                   int (*fn)(void *ctx, const char *owner, double decayed_ms),
                   void *ctx)
{
    char err[PROTO_MAX_MESSAGE];
    int rc = -1;

    pthread_mutex_lock(&L.db_lock);
    if (L.db && (rc = acct_decayed(L.db, now, half_life_s, fn, ctx, err,
                                   sizeof err)) < 0)
        log_warnx("accounting: %s", err);
    pthread_mutex_unlock(&L.db_lock);
    return rc;
}

void ledger_counts_get(ledger_counts *c)
{
    pthread_mutex_lock(&L.lock);
    *c = L.n;
    c->pending = L.pending;
    pthread_mutex_unlock(&L.lock);
}
