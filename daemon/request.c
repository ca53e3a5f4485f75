/*
 * request.c -- what a connection's frames mean: the frames are cut out of
 * its receive buffer (a header is read whole and its length checked
 * against the type's limit before its payload is buffered), decoded, and
 * handled by the connection's state: HELLO in HANDSHAKE (who the client
 * is: auth.c); PING, STATUS, LIST, CANCEL, SET_PRIORITY and ADMIN here;
 * SUBMIT and its DATA in upload.c; ATTACH in stream.c; USAGE in usage.c.
 * Replies go into the connection's output (conn.c).
 * Event loop thread only (server.c calls in; nothing here calls up).
 */
#include <assert.h>
#include <inttypes.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "daemon/access.h"
#include "daemon/auth.h"
#include "daemon/conn.h"
#include "daemon/log.h"
#include "daemon/quota.h"
#include "daemon/request.h"
#include "daemon/stream.h"
#include "daemon/upload.h"
#include "daemon/usage.h"
#include "proto/proto.h"
#include "render/render.h"

static struct {
    int tile;                   /* SUBMIT's default tile side */
    int64_t started_ms;         /* the daemon's start, for ADMIN's uptime */
} R = {.tile = (int)PROTO_DEFAULT_TILE};

void request_configure(int tile)
{
    R.tile = tile;
    if (!R.started_ms)
        R.started_ms = jobs_now_ms();
}

/* A job record as c may see it (view: access_view's answer, not NONE):
 * the state and priority in c's version's terms, what it may not see
 * withheld. The views stay those of s. */
static proto_job_info shown(const conn *c, const jobs_snapshot *s,
                            enum access_view view)
{
    proto_job_info i = s->info;
    i.state = conn_state_shown(c, s->info.state);
    if (c->version < 4 && i.priority > PROTO_MAX_PRIORITY)
        i.priority = PROTO_MAX_PRIORITY;    /* an admin's, PROTOCOL.md 7.19 */
    if (view != ACCESS_FULL)
        access_hide(&i);
    return i;
}

static uint32_t host_flags(void)
{
    jobs_counts k;
    jobs_counts_get(&k);
    return (k.paused ? PROTO_HOST_PAUSED : 0) | (k.draining ? PROTO_HOST_DRAINING : 0);
}

typedef struct list_ctx {
    proto_job_info *jobs;
    jobs_snapshot *snaps;
    uint32_t n;
    const conn *c;              /* whose version and user the records are for */
} list_ctx;

static void list_one(void *ctx, const jobs_snapshot *s)
{
    list_ctx *l = ctx;
    jobs_snapshot *mine = &l->snaps[l->n];
    *mine = *s;
    /* views must point into our copy, not the caller's scratch */
    mine->info.label = proto_str_from(mine->label);
    mine->info.scene_name = proto_str_from(mine->scene_name);
    mine->info.message = proto_str_from(mine->message);
    mine->info.owner = proto_str_from(mine->owner);
    l->jobs[l->n] = shown(l->c, mine, access_view(&l->c->who, mine->owner));
    l->n++;
}

static void on_list(conn *c, const proto_msg *m)
{
    const proto_list *q = &m->u.list;
    uint32_t cap = q->limit ? q->limit : PROTO_MAX_LIST_JOBS;
    list_ctx l = {calloc(cap, sizeof *l.jobs), calloc(cap, sizeof *l.snaps), 0, c};
    if (!l.jobs || !l.snaps) {
        free(l.jobs);
        free(l.snaps);
        conn_send_error(c, m->tag, 0, PROTO_E_INTERNAL, "out of memory");
        return;
    }
    char user[PROTO_MAX_USER + 1];
    snprintf(user, sizeof user, "%.*s", (int)q->user.len, q->user.ptr);
    jobs_select sel = {.mask = q->state_mask, .max = cap, .newest = q->limit != 0};
    if (c->version < 3 && (sel.mask & (1u << PROTO_JOB_QUEUED)))
        sel.mask |= 1u << PROTO_JOB_BLOCKED;    /* what it sees as queued */
    if (q->flags & PROTO_LIST_MINE)
        sel.owner = c->who.user;
    if (user[0] && (!sel.owner || !strcmp(sel.owner, user)))
        sel.owner = user;
    else if (user[0])
        sel.mask = 0x80000000u;         /* mine and another's: none */
    /* private: others' jobs are not there (PROTOCOL.md 9.2) */
    if (access_view(&c->who, "") == ACCESS_NONE) {
        if (sel.owner && strcmp(sel.owner, c->who.user))
            sel.mask = 0x80000000u;
        sel.owner = c->who.user;
    }
    uint32_t total = jobs_foreach(&sel, list_one, &l);
    if (sel.newest)     /* newest first (7.21) */
        for (uint32_t i = 0; i < l.n / 2; i++) {
            proto_job_info t = l.jobs[i];
            l.jobs[i] = l.jobs[l.n - 1 - i];
            l.jobs[l.n - 1 - i] = t;
        }
    proto_msg r = {.type = PROTO_LIST_REPLY, .tag = m->tag};
    r.u.list_reply.total = total;
    r.u.list_reply.count = l.n;
    r.u.list_reply.host_flags = host_flags();
    r.u.list_reply.jobs = l.jobs;
    conn_send(c, &r);
    free(l.jobs);
    free(l.snaps);
}

/* The job id as c may see it: 0 with *snap and *view filled, or -1 after
 * answering NO_SUCH_JOB (no such job, or one c may not know of). */
static int find_job(conn *c, const proto_msg *m, uint64_t id, jobs_snapshot *snap,
                    enum access_view *view)
{
    if (jobs_snapshot_get(id, snap) == 0 &&
        (*view = access_view(&c->who, snap->owner)) != ACCESS_NONE)
        return 0;
    char msg[64];
    snprintf(msg, sizeof msg, "no job %" PRIu64, id);
    conn_send_error(c, m->tag, id, PROTO_E_NO_SUCH_JOB, msg);
    return -1;
}

static void on_status(conn *c, const proto_msg *m, jobs_snapshot *snap)
{
    enum access_view view;
    if (find_job(c, m, m->u.job.job_id, snap, &view) < 0)
        return;
    proto_msg r = {.type = PROTO_STATUS_REPLY, .tag = m->tag};
    r.u.status.job = shown(c, snap, view);
    r.u.status.host_flags = host_flags();
    conn_send(c, &r);
}

static void on_attach(conn *c, const proto_msg *m, jobs_snapshot *snap)
{
    const proto_attach *a = &m->u.attach;
    enum access_view view;
    if (find_job(c, m, a->job_id, snap, &view) < 0)
        return;
    if (view != ACCESS_FULL) {
        char msg[160];
        snprintf(msg, sizeof msg, "job %" PRIu64 " belongs to %s; only its owner "
                 "and admins may fetch its image", a->job_id, snap->owner);
        conn_send_error(c, m->tag, a->job_id, PROTO_E_PERMISSION, msg);
        return;
    }
    if (stream_open(c, m->tag, a->job_id, a->flags, &a->have) == 0)
        log_debug("%s: attached to job %" PRIu64, c->peer, a->job_id);
}

/* CANCEL and SET_PRIORITY. */
static void on_change(conn *c, const proto_msg *m, jobs_snapshot *snap)
{
    int cancel = m->type == PROTO_CANCEL;
    uint64_t id = cancel ? m->u.job.job_id : m->u.set_priority.job_id;
    int32_t prio = cancel ? 0 : m->u.set_priority.priority;
    enum access_view view;
    proto_err err;
    uint8_t state;
    int rc;

    if (find_job(c, m, id, snap, &view) < 0)
        return;
    if (!access_may_change(&c->who, snap->owner)) {
        rc = -1;
        proto_err_set(&err, PROTO_E_PERMISSION, "job %" PRIu64 " belongs to %s; "
                      "only its owner and admins may %s it", id, snap->owner,
                      cancel ? "cancel" : "re-prioritise");
    } else if (cancel) {
        char why[96];
        snprintf(why, sizeof why, "cancelled by %s", c->who.user);
        rc = jobs_cancel(id, why, &state, &err);
        if (rc == 0)
            log_action("cancel", c->who.user, id, "job %" PRIu64 " (%s's) "
                       "cancelled by %s", id, snap->owner, c->who.user);
    } else if ((rc = access_priority(&c->who, prio, &err)) == 0) {
        rc = jobs_set_priority(id, prio, &state, &err);
        if (rc == 0)
            log_action("priority", c->who.user, id, "job %" PRIu64 " (%s's) "
                       "priority %d -> %d by %s", id, snap->owner,
                       (int)snap->info.priority, (int)prio, c->who.user);
    }
    if (rc < 0) {
        conn_send_err(c, m->tag, id, &err);
        return;
    }
    proto_msg r = {.type = PROTO_OK, .tag = m->tag};
    r.u.ok.job_id = id;
    r.u.ok.state = conn_state_shown(c, state);
    conn_send(c, &r);
}

static void on_admin(conn *c, const proto_msg *m)
{
    static const char *ops[] = {NULL, "info", "pause", "resume", "drain", "undrain"};
    uint8_t op = m->u.admin.op;
    if (!c->who.admin) {
        char msg[200];
        snprintf(msg, sizeof msg, "ADMIN %s is for admins (root, the admin group, "
                 "an admin token); %s is not one", ops[op], c->who.user);
        conn_send_error(c, m->tag, 0, PROTO_E_PERMISSION, msg);
        return;
    }
    if (op == PROTO_ADMIN_PAUSE || op == PROTO_ADMIN_RESUME)
        jobs_set_paused(op == PROTO_ADMIN_PAUSE);
    else if (op == PROTO_ADMIN_DRAIN || op == PROTO_ADMIN_UNDRAIN)
        jobs_set_draining(op == PROTO_ADMIN_DRAIN);
    if (op != PROTO_ADMIN_INFO)
        log_action(ops[op], c->who.user, 0, "%s by %s", ops[op], c->who.user);
    jobs_counts k;
    jobs_counts_get(&k);
    proto_msg r = {.type = PROTO_ADMIN_REPLY, .tag = m->tag};
    proto_admin_reply *a = &r.u.admin_reply;
    a->host_flags = (k.paused ? PROTO_HOST_PAUSED : 0) |
                    (k.draining ? PROTO_HOST_DRAINING : 0);
    a->workers = k.workers;
    a->busy = k.busy;
    a->queued = k.queued - k.blocked;
    a->running = k.running;
    a->blocked = k.blocked;
    a->done = k.done;
    a->failed = k.failed;
    a->cancelled = k.cancelled;
    a->connections = (uint32_t)conn_count();
    a->users = conn_count_users();
    a->uptime_ms = (uint64_t)(jobs_now_ms() - R.started_ms);
    a->tiles_rendered = k.tiles_rendered;
    a->rays = k.rays;
    char sw[PROTO_MAX_SOFTWARE];
    snprintf(sw, sizeof sw, "tesserad (%s)", rt_version());
    a->software = proto_str_from(sw);
    conn_send(c, &r);
}

static void on_request(conn *c, const proto_msg *m)
{
    proto_msg r;
    jobs_snapshot *snap = NULL;

    switch (m->type) {
    case PROTO_PING:
        memset(&r, 0, sizeof r);
        r.type = PROTO_PONG;
        r.tag = m->tag;
        r.u.ping = m->u.ping;
        conn_send(c, &r);
        return;
    case PROTO_SUBMIT:
        upload_submit(c, m, R.tile);
        return;
    case PROTO_LIST:
        on_list(c, m);
        return;
    case PROTO_ADMIN:
        on_admin(c, m);
        return;
    case PROTO_USAGE:
        usage_request(c, m);
        return;
    case PROTO_ATTACH:
    case PROTO_STATUS:
    case PROTO_CANCEL:
    case PROTO_SET_PRIORITY:
        if (!(snap = malloc(sizeof *snap))) {
            conn_send_error(c, m->tag, 0, PROTO_E_INTERNAL, "out of memory");
            return;
        }
        if (m->type == PROTO_ATTACH)
            on_attach(c, m, snap);
        else if (m->type == PROTO_STATUS)
            on_status(c, m, snap);
        else
            on_change(c, m, snap);
        free(snap);
        return;
    default:
        conn_send_error(c, m->tag, 0, PROTO_E_SEQUENCE, "that message is not expected "
                   "from a client now");
        return;
    }
}

/* HELLO, checked in the order of PROTOCOL.md 5.2 (the codec checked the
 * payload): a version in common, who the client is (auth.c), the user's
 * connections. Every refusal is fatal. */
static void on_hello(conn *c, const proto_msg *m)
{
    const proto_hello *h = &m->u.hello;
    proto_err err;
    if (h->min_version > PROTO_VERSION || h->max_version < PROTO_VERSION_MIN) {
        char msg[160];
        snprintf(msg, sizeof msg, "this server speaks protocol versions %d to %d; "
                 "the client offered %u to %u", PROTO_VERSION_MIN, PROTO_VERSION,
                 h->min_version, h->max_version);
        conn_fatal(c, m->tag, PROTO_E_VERSION, msg);
        return;
    }
    uint16_t version = h->max_version < PROTO_VERSION ? h->max_version : PROTO_VERSION;
    enum auth_transport t = c->is_unix ? AUTH_UNIX : conn_is_tls(c) ? AUTH_TLS : AUTH_TCP;
    ident who = c->who;
    if (auth_hello(h, version, t, &who, &err) < 0) {
        /* the message names no credential: it may go to the log */
        log_info("%s: authentication refused: %s", c->peer, err.msg);
        err.fatal = 1;
        conn_send_err(c, m->tag, 0, &err);
        return;
    }
    if (!c->is_unix && who.auth != PROTO_OWNER_NONE) {
        /* from now on an authenticated connection counts as its user's,
         * not its address's (connections per user, PROTOCOL.md 10);
         * anonymous ones stay their address's, the only thing that tells
         * them apart. On the Unix socket the user was the key at accept. */
        quota q;
        quota_get(who.user, &q);
        int mine = conn_count_owner(who.user);
        if (mine >= q.max_connections) {
            char msg[200];
            snprintf(msg, sizeof msg, "%s already has %d connections open, and %d "
                     "is the limit (max_connections_per_user); close some or try "
                     "again later", who.user, mine, q.max_connections);
            conn_fatal(c, m->tag, PROTO_E_BUSY, msg);
            return;
        }
        snprintf(c->owner, sizeof c->owner, "%s", who.user);
    }
    c->who = who;
    proto_msg r = {.type = PROTO_HELLO_OK, .tag = m->tag};
    c->version = version;
    r.u.hello_ok.version = c->version;
    char sw[PROTO_MAX_SOFTWARE];
    snprintf(sw, sizeof sw, "tesserad (%s)", rt_version());
    r.u.hello_ok.software = proto_str_from(sw);
    r.u.hello_ok.user = proto_str_from(c->who.user);
    r.u.hello_ok.uid = c->who.uid;
    r.u.hello_ok.auth = c->who.auth;
    r.u.hello_ok.flags = c->who.admin ? PROTO_HELLO_ADMIN : 0;
    conn_send(c, &r);
    c->state = C_READY;
    if (c->is_unix)
        log_debug("%s: hello from %.*s", c->peer, (int)h->software.len, h->software.ptr);
    else
        log_debug("%s: %shello as %s (%s%s), %.*s", c->peer, t == AUTH_TLS ? "TLS, " : "",
                 c->who.user, proto_owner_auth_name(c->who.auth),
                 c->who.admin ? ", admin" : "", (int)h->software.len, h->software.ptr);
}

/* Handles one decoded frame according to the connection's state. */
static void on_frame(conn *c, const proto_msg *m)
{
    switch (c->state) {
    case C_HANDSHAKE:
        assert(m->type == PROTO_HELLO);     /* conn_input refused the rest */
        on_hello(c, m);
        return;
    case C_UPLOAD:
        if ((m->type == PROTO_DATA || m->type == PROTO_SUBMIT_END) &&
            m->tag != c->upload_tag) {
            char msg[128];
            snprintf(msg, sizeof msg, "%s carries tag %u, not the SUBMIT's %u; "
                     "the upload is dropped", proto_type_name(m->type), m->tag,
                     c->upload_tag);
            upload_reset(c);
            conn_fatal(c, m->tag, PROTO_E_SEQUENCE, msg);
        } else if (m->type == PROTO_DATA)
            upload_data(c, m);
        else if (m->type == PROTO_SUBMIT_END)
            upload_end(c, m);
        else {
            upload_reset(c);
            conn_fatal(c, m->tag, PROTO_E_SEQUENCE, "only DATA and "
                       "SUBMIT_END may follow SUBMIT; the upload is dropped");
        }
        return;
    case C_READY:
        if (m->type == PROTO_HELLO || m->type == PROTO_DATA ||
            m->type == PROTO_SUBMIT_END) {
            conn_send_error(c, m->tag, 0, PROTO_E_SEQUENCE, m->type == PROTO_HELLO ?
                       "HELLO was already received" : "no upload in progress");
            return;
        }
        on_request(c, m);
        return;
    }
}

void request_input(conn *c)
{
    size_t pos = 0;
    /* no more requests while the replies to earlier ones are not read */
    while (!c->closing && conn_reading(c) && c->rlen - pos >= PROTO_HEADER_SIZE) {
        proto_header h;
        proto_err err;
        if (proto_header_parse(c->rbuf + pos, &h, &err) < 0) {
            err.fatal = 1;      /* no way to find the next frame */
            conn_send_err(c, 0, 0, &err);
            break;
        }
        if (!proto_type_from_client(h.type)) {
            conn_send_error(c, h.tag, 0, PROTO_E_SEQUENCE, "that message type only "
                       "travels from server to client");
            c->closing = 1;
            break;
        }
        /* judged on the header, before a byte of its payload is buffered:
         * a peer that has not said HELLO gets no room for a bigger frame */
        if (c->state == C_HANDSHAKE && h.type != PROTO_HELLO) {
            conn_send_error(c, h.tag, 0, PROTO_E_SEQUENCE, "the first message must "
                       "be HELLO");
            c->closing = 1;
            break;
        }
        size_t need = PROTO_HEADER_SIZE + h.len;
        if (c->rlen - pos < need) {
            if (need > c->rcap) {
                /* the length was checked against the type's limit above */
                memmove(c->rbuf, c->rbuf + pos, c->rlen - pos);
                c->rlen -= pos;
                pos = 0;
                uint8_t *nb = realloc(c->rbuf, need);
                if (!nb) {
                    conn_send_error(c, h.tag, 0, PROTO_E_INTERNAL, "out of memory");
                    c->closing = 1;
                    break;
                }
                c->rbuf = nb;
                c->rcap = need;
            }
            break;
        }
        /* descriptors that came with this frame's bytes are this frame's */
        uint64_t start = c->rx_total - c->rlen + pos;
        if (c->nfds && c->fds_at > start && c->fds_at <= start + need) {
            memcpy(c->frame_fds, c->fds, c->nfds * sizeof *c->fds);
            c->nframe_fds = c->nfds;
            c->nfds = 0;
            if (h.type != PROTO_SUBMIT) {
                conn_close_fds(c->frame_fds, c->nframe_fds);
                c->nframe_fds = 0;
                conn_fatal(c, h.tag, PROTO_E_BAD_REQUEST, "file descriptors "
                           "may come only with a SUBMIT that has FILES");
                break;
            }
        }
        proto_msg m;
        if (proto_decode(&h, c->rbuf + pos + PROTO_HEADER_SIZE, c->version,
                         &m, &err) < 0) {
            /* before HELLO_OK and inside an upload every error ends the
             * connection (PROTOCOL.md 5.1) */
            if (c->state != C_READY)
                err.fatal = 1;
            if (c->state == C_UPLOAD)
                upload_reset(c);
            conn_send_err(c, h.tag, 0, &err);
        } else {
            c->last_rx_ms = jobs_now_ms();
            on_frame(c, &m);
        }
        /* what the frame's handler did not take */
        conn_close_fds(c->frame_fds, c->nframe_fds);
        c->nframe_fds = 0;
        pos += need;
    }
    if (pos) {
        memmove(c->rbuf, c->rbuf + pos, c->rlen - pos);
        c->rlen -= pos;
    }
}

