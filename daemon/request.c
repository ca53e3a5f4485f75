/*
 * request.c -- what a connection's frames mean: the frames are cut out of
 * its receive buffer (a header is read whole and its length checked
 * against the type's limit before its payload is buffered), decoded, and
 * handled by the connection's state: HELLO in HANDSHAKE (who the client
 * is: auth.c); PING, STATUS,
 * LIST, CANCEL and SET_PRIORITY here; SUBMIT and its DATA in upload.c;
 * ATTACH in stream.c. Replies go into the connection's output (conn.c).
 * Event loop thread only (server.c calls in; nothing here calls up).
 */
#include <assert.h>
#include <inttypes.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "daemon/auth.h"
#include "daemon/conn.h"
#include "daemon/log.h"
#include "daemon/request.h"
#include "daemon/stream.h"
#include "daemon/upload.h"
#include "proto/proto.h"
#include "render/render.h"

static struct {
    int tile;                   /* SUBMIT's default tile side */
    int max_per_owner;          /* connections of one user */
} R = {.tile = (int)PROTO_DEFAULT_TILE, .max_per_owner = PROTO_MAX_CONNECTIONS_PER_OWNER};

void request_configure(int tile, int max_connections_per_owner)
{
    R.tile = tile;
    R.max_per_owner = max_connections_per_owner;
}

typedef struct list_ctx {
    proto_job_info *jobs;
    jobs_snapshot *snaps;
    uint32_t n;
    const conn *c;              /* whose version the states are shown in */
} list_ctx;

static void list_one(void *ctx, const jobs_snapshot *s)
{
    list_ctx *l = ctx;
    l->snaps[l->n] = *s;
    l->jobs[l->n] = s->info;
    /* views must point into our copy, not the caller's scratch */
    l->jobs[l->n].label = proto_str_from(l->snaps[l->n].label);
    l->jobs[l->n].scene_name = proto_str_from(l->snaps[l->n].scene_name);
    l->jobs[l->n].message = proto_str_from(l->snaps[l->n].message);
    l->jobs[l->n].state = conn_state_shown(l->c, s->info.state);
    l->n++;
}

static void on_list(conn *c, const proto_msg *m)
{
    uint32_t cap = PROTO_MAX_LIST_JOBS;
    list_ctx l = {calloc(cap, sizeof *l.jobs), calloc(cap, sizeof *l.snaps), 0, c};
    if (!l.jobs || !l.snaps) {
        free(l.jobs);
        free(l.snaps);
        conn_send_error(c, m->tag, 0, PROTO_E_INTERNAL, "out of memory");
        return;
    }
    uint32_t mask = m->u.list.state_mask;
    if (c->version < 3 && (mask & (1u << PROTO_JOB_QUEUED)))
        mask |= 1u << PROTO_JOB_BLOCKED;    /* what it sees as queued */
    uint32_t total = jobs_foreach(mask, cap, list_one, &l);
    proto_msg r = {.type = PROTO_LIST_REPLY, .tag = m->tag};
    r.u.list_reply.total = total;
    r.u.list_reply.count = l.n;
    r.u.list_reply.jobs = l.jobs;
    conn_send(c, &r);
    free(l.jobs);
    free(l.snaps);
}

static int owner_may_change(const conn *c, const jobs_snapshot *s)
{
    return c->who.admin || !strcmp(c->who.user, s->owner);
}

static void on_request(conn *c, const proto_msg *m)
{
    proto_msg r;
    proto_err err;
    jobs_snapshot *snap = NULL;
    uint8_t state;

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
    case PROTO_ATTACH:
        if (stream_open(c, m->tag, m->u.attach.job_id, m->u.attach.flags,
                        &m->u.attach.have) == 0)
            log_debug("%s: attached to job %" PRIu64, c->peer, m->u.attach.job_id);
        return;
    case PROTO_STATUS:
        snap = malloc(sizeof *snap);
        if (!snap || jobs_snapshot_get(m->u.job.job_id, snap) < 0) {
            char msg[64];
            snprintf(msg, sizeof msg, "no job %" PRIu64, m->u.job.job_id);
            conn_send_error(c, m->tag, m->u.job.job_id, PROTO_E_NO_SUCH_JOB, msg);
        } else {
            memset(&r, 0, sizeof r);
            r.type = PROTO_STATUS_REPLY;
            r.tag = m->tag;
            r.u.status.job = snap->info;
            r.u.status.job.state = conn_state_shown(c, snap->info.state);
            conn_send(c, &r);
        }
        free(snap);
        return;
    case PROTO_LIST:
        on_list(c, m);
        return;
    case PROTO_CANCEL:
    case PROTO_SET_PRIORITY: {
        uint64_t id = m->type == PROTO_CANCEL ? m->u.job.job_id
                                              : m->u.set_priority.job_id;
        snap = malloc(sizeof *snap);
        int rc;
        if (!snap || jobs_snapshot_get(id, snap) < 0) {
            rc = -1;
            proto_err_set(&err, PROTO_E_NO_SUCH_JOB, "no job %" PRIu64, id);
        } else if (!owner_may_change(c, snap)) {
            rc = -1;
            proto_err_set(&err, PROTO_E_PERMISSION, "job %" PRIu64 " belongs to %s",
                          id, snap->owner);
        } else if (m->type == PROTO_CANCEL) {
            char why[96];
            snprintf(why, sizeof why, "cancelled by %s", c->who.user);
            rc = jobs_cancel(id, why, &state, &err);
        } else {
            rc = jobs_set_priority(id, m->u.set_priority.priority, &state, &err);
        }
        free(snap);
        if (rc < 0) {
            conn_send_err(c, m->tag, id, &err);
            return;
        }
        memset(&r, 0, sizeof r);
        r.type = PROTO_OK;
        r.tag = m->tag;
        r.u.ok.job_id = id;
        r.u.ok.state = conn_state_shown(c, state);
        conn_send(c, &r);
        return;
    }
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
         * not its address's (connections per owner, PROTOCOL.md 10);
         * anonymous ones stay their address's, the only thing that tells
         * them apart */
        int mine = conn_count_owner(who.user);
        if (mine >= R.max_per_owner) {
            char msg[160];
            snprintf(msg, sizeof msg, "too many connections of %s (%d); close some "
                     "or try again later", who.user, mine);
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
                 c->who.user, ident_auth_name(c->who.auth),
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

