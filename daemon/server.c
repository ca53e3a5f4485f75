/*
 * server.c -- the event loop: listeners, connections, frames, requests.
 *
 * One thread owns every socket. Each connection is a small state machine
 * (handshake, ready, uploading) driven by conn_input(), which takes whole
 * frames out of its receive buffer: a header is read whole and its length
 * checked against the type's limit before its payload is buffered. Replies
 * go into a bounded output queue, which stream.c fills with a job's tiles
 * only while it is nearly empty. Submissions are upload.c's; the
 * connection struct they share is conn.h.
 *
 * Work reaches the render threads through jobs.c; their news comes back
 * as events on an eventfd. Nothing here renders, validates scenes or
 * fsyncs on the hot path.
 */
#define _GNU_SOURCE     /* accept4, struct ucred */
#include <arpa/inet.h>
#include <assert.h>
#include <errno.h>
#include <fcntl.h>
#include <inttypes.h>
#include <netdb.h>
#include <netinet/in.h>
#include <netinet/tcp.h>
#include <signal.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/epoll.h>
#include <sys/eventfd.h>
#include <sys/resource.h>
#include <sys/signalfd.h>
#include <sys/socket.h>
#include <sys/stat.h>
#include <sys/un.h>
#include <unistd.h>

#include "daemon/conn.h"
#include "daemon/daemon.h"
#include "daemon/jobs.h"
#include "daemon/listen.h"
#include "daemon/log.h"
#include "daemon/modbus.h"
#include "daemon/notify.h"
#include "daemon/server.h"
#include "proto/proto.h"
#include "render/render.h"

/* Loop tick: timeouts and progress pacing are checked this often. */
#define TICK_MS         100

/* The workers announce every tile they finish. The loop takes those
 * announcements at most this often, so a run of tiles reaches the clients
 * in one pass: one wake-up of this thread and of each client in place of
 * one per tile. With every core rendering, each wake-up is time taken from
 * a worker (16% of a 1080p job on 2 cores before this). Everything else
 * (accepted, started, finished) comes through urgent_fd, at once. */
#define WAKE_COALESCE_MS 5

static struct {
    config cfg;
    server_reload_fn reload;
    int ep, wake_fd, urgent_fd, sig_fd;
    int wake_armed;             /* wake_fd is in the epoll set */
    int64_t wake_rearm_ms;      /* when to put it back */
    int tcp_fd, unix_fd;
    int modbus_fd;              /* passed by systemd, or -1 */
    conn *conns;
    int nconns;
    uint64_t next_conn_id;
    int stopping;
    spool *sp;
} S;

static void conn_close(conn *c, const char *why);

/* --- output ---------------------------------------------------------- */

static void arm_output(conn *c)
{
    int want = proto_buf_size(&c->out) > 0;
    if (want == c->want_out)
        return;
    struct epoll_event ev = {.events = EPOLLIN | (want ? EPOLLOUT : 0),
                             .data.ptr = c};
    if (epoll_ctl(S.ep, EPOLL_CTL_MOD, c->fd, &ev) == 0)
        c->want_out = want;
}

/* Writes what it can. Returns -1 when the connection died. */
static int flush_out(conn *c)
{
    while (proto_buf_size(&c->out) > 0) {
        ssize_t w = send(c->fd, proto_buf_pending(&c->out),
                         proto_buf_size(&c->out), MSG_NOSIGNAL);
        if (w < 0) {
            if (errno == EINTR)
                continue;
            if (errno == EAGAIN || errno == EWOULDBLOCK)
                break;
            return -1;
        }
        proto_buf_consume(&c->out, (size_t)w);
        c->stall_ms = 0;
    }
    if (proto_buf_size(&c->out) > 0 && !c->stall_ms)
        c->stall_ms = jobs_now_ms();
    arm_output(c);
    return 0;
}

/* Queues m. A message that does not fit the output cap means the peer
 * stopped reading long ago: the connection is closed (nothing more would
 * get through). */
int conn_send(conn *c, proto_msg *m)
{
    proto_err err;
    if (proto_encode(&c->out, m, &err) < 0) {
        log_warnx("%s: cannot queue %s (%s); closing", c->peer,
                  proto_type_name(m->type), err.msg);
        c->closing = 1;
        return -1;
    }
    return 0;
}

/* Queues an ERROR frame for e; a fatal one closes the connection once the
 * output is flushed. */
void conn_send_err(conn *c, uint32_t tag, uint64_t job_id, const proto_err *e)
{
    proto_msg m = {.type = PROTO_ERROR, .tag = tag};
    m.u.error.job_id = job_id;
    m.u.error.code = e->code;
    m.u.error.fatal = e->fatal;
    m.u.error.message = proto_str_from(e->msg);
    conn_send(c, &m);
    if (e->fatal)
        c->closing = 1;
}

/* The same with the code's default fatality. */
void conn_send_error(conn *c, uint32_t tag, uint64_t job_id, uint16_t code,
                     const char *msg)
{
    proto_err e;
    proto_err_set(&e, code, "%s", msg);
    conn_send_err(c, tag, job_id, &e);
}

/* An error that ends the connection whatever its code's default. */
void conn_fatal(conn *c, uint32_t tag, uint16_t code, const char *msg)
                {
    proto_err e;
    proto_err_set(&e, code, "%s", msg);
    e.fatal = 1;
    conn_send_err(c, tag, 0, &e);
}

/* --- streams (stream.c) ---------------------------------------------- */

/* Moves every stream of c forward and writes what the socket takes. A
 * connection marked closing only flushes, and is closed once its output
 * (the final ERROR) is out. c may be freed on return. */
static void conn_pump(conn *c, int64_t now)
{
    if (!c->closing)
        for (int k = 0; k < c->nstreams;)
            if (!stream_pump(c, k, now))
                k++;
    if (flush_out(c) < 0) {
        conn_close(c, "write failed");
    } else if (c->closing && proto_buf_size(&c->out) == 0 && !c->drain_ms) {
        /* half-close and keep reading a moment: closing with unread input
         * would reset the connection and could destroy the ERROR in flight */
        shutdown(c->fd, SHUT_WR);
        c->drain_ms = now;
    }
}

/* --- requests (uploads: upload.c) ------------------------------------ */

typedef struct list_ctx {
    proto_job_info *jobs;
    jobs_snapshot *snaps;
    uint32_t n;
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
    l->n++;
}

static void on_list(conn *c, const proto_msg *m)
{
    uint32_t cap = PROTO_MAX_LIST_JOBS;
    list_ctx l = {calloc(cap, sizeof *l.jobs), calloc(cap, sizeof *l.snaps), 0};
    if (!l.jobs || !l.snaps) {
        free(l.jobs);
        free(l.snaps);
        conn_send_error(c, m->tag, 0, PROTO_E_INTERNAL, "out of memory");
        return;
    }
    uint32_t total = jobs_foreach(m->u.list.state_mask, cap, list_one, &l);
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
    return !strcmp(c->owner, s->owner) || !strcmp(c->owner, "uid:0");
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
        upload_submit(c, m, S.cfg.tile);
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
            r.u.status = snap->info;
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
            snprintf(why, sizeof why, "cancelled by %s", c->owner);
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
        r.u.ok.state = state;
        conn_send(c, &r);
        return;
    }
    default:
        conn_send_error(c, m->tag, 0, PROTO_E_SEQUENCE, "that message is not expected "
                   "from a client now");
        return;
    }
}

static void on_hello(conn *c, const proto_msg *m)
{
    const proto_hello *h = &m->u.hello;
    if (h->min_version > PROTO_VERSION || h->max_version < PROTO_VERSION_MIN) {
        char msg[160];
        snprintf(msg, sizeof msg, "this server speaks protocol versions %d to %d; "
                 "the client offered %u to %u", PROTO_VERSION_MIN, PROTO_VERSION,
                 h->min_version, h->max_version);
        conn_send_error(c, m->tag, 0, PROTO_E_VERSION, msg);
        c->closing = 1;
        return;
    }
    if (h->auth_method != PROTO_AUTH_NONE || h->credentials.len != 0) {
        conn_send_error(c, m->tag, 0, PROTO_E_AUTH, h->auth_method != PROTO_AUTH_NONE ?
                   "no authentication method is enabled on this server; use "
                   "method 0 (none)" : "method 0 (none) takes no credentials");
        c->closing = 1;
        return;
    }
    proto_msg r = {.type = PROTO_HELLO_OK, .tag = m->tag};
    c->version = h->max_version < PROTO_VERSION ? h->max_version : PROTO_VERSION;
    r.u.hello_ok.version = c->version;
    char sw[PROTO_MAX_SOFTWARE];
    snprintf(sw, sizeof sw, "tesserad (%s)", rt_version());
    r.u.hello_ok.software = proto_str_from(sw);
    conn_send(c, &r);
    c->state = C_READY;
    log_debug("%s: hello from %.*s", c->peer, (int)h->software.len, h->software.ptr);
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

/* Takes every whole frame out of the receive buffer. */
static void conn_input(conn *c)
{
    size_t pos = 0;
    while (!c->closing && c->rlen - pos >= PROTO_HEADER_SIZE) {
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
                upload_close_files(c->frame_fds, c->nframe_fds);
                c->nframe_fds = 0;
                conn_fatal(c, h.tag, PROTO_E_BAD_REQUEST, "file descriptors "
                           "may come only with a SUBMIT that has FILES");
                break;
            }
        }
        proto_msg m;
        if (proto_decode(&h, c->rbuf + pos + PROTO_HEADER_SIZE, &m, &err) < 0) {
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
        upload_close_files(c->frame_fds, c->nframe_fds);
        c->nframe_fds = 0;
        pos += need;
    }
    if (pos) {
        memmove(c->rbuf, c->rbuf + pos, c->rlen - pos);
        c->rlen -= pos;
    }
}

/* Connections, spool files and passed files all take descriptors, and
 * the usual soft limit is 1024: raise it toward the hard one (a sandbox
 * may refuse; tesserad.service sets LimitNOFILE itself). */
static void raise_fd_limit(void)
{
    struct rlimit rl;
    if (getrlimit(RLIMIT_NOFILE, &rl) < 0)
        return;
    rlim_t want = rl.rlim_max < 65536 ? rl.rlim_max : 65536;
    if (want > rl.rlim_cur) {
        rl.rlim_cur = want;
        (void)setrlimit(RLIMIT_NOFILE, &rl);
    }
}

/* Passed descriptors that connections hold, not yet claimed. */
static uint32_t parked_fds(void)
{
    uint32_t n = 0;
    for (const conn *c = S.conns; c; c = c->next)
        n += c->nfds;
    return n;
}

/*
 * recv into c->rbuf; on the Unix socket also the file descriptors that
 * come along (SCM_RIGHTS), kept with the offset in the input where they
 * came for the frame they belong to. More than a SUBMIT can claim, a
 * second set before the first found its frame, or more than the daemon
 * keeps for all connections together is the peer's fault: they are
 * closed and the connection ends (-2).
 */
static ssize_t conn_recv(conn *c)
{
    if (!c->is_unix)
        return recv(c->fd, c->rbuf + c->rlen, c->rcap - c->rlen, 0);
    union {
        char buf[CMSG_SPACE(sizeof(int) * PROTO_MAX_ATTACHMENTS)];
        struct cmsghdr align;
    } u;
    struct iovec iov = {c->rbuf + c->rlen, c->rcap - c->rlen};
    struct msghdr mh = {.msg_iov = &iov, .msg_iovlen = 1,
                        .msg_control = u.buf, .msg_controllen = sizeof u.buf};
    ssize_t r = recvmsg(c->fd, &mh, MSG_CMSG_CLOEXEC);
    if (r < 0)
        return r;
    const char *why = (mh.msg_flags & MSG_CTRUNC) ?
        "more file descriptors than a SUBMIT has attachments" : NULL;
    int got[PROTO_MAX_ATTACHMENTS];
    uint32_t ngot = 0;
    for (struct cmsghdr *cm = CMSG_FIRSTHDR(&mh); cm; cm = CMSG_NXTHDR(&mh, cm)) {
        if (cm->cmsg_level != SOL_SOCKET || cm->cmsg_type != SCM_RIGHTS)
            continue;
        size_t n = (cm->cmsg_len - CMSG_LEN(0)) / sizeof(int);
        const unsigned char *p = CMSG_DATA(cm);
        for (size_t i = 0; i < n; i++) {
            int fd;
            memcpy(&fd, p + i * sizeof fd, sizeof fd);
            if (ngot < PROTO_MAX_ATTACHMENTS) {
                got[ngot++] = fd;
            } else {
                close(fd);
                why = "more file descriptors than a SUBMIT has attachments";
            }
        }
    }
    if (ngot && !why && c->nfds)
        why = "file descriptors for a second frame before the first came whole";
    uint16_t code = PROTO_E_BAD_REQUEST;
    if (ngot && !why && parked_fds() + ngot > PROTO_MAX_PARKED_FDS) {
        why = "the server holds too many passed files now; try again later";
        code = PROTO_E_BUSY;
    }
    if (why) {
        upload_close_files(got, ngot);
        conn_fatal(c, 0, code, why);
        return -2;
    }
    if (ngot) {
        memcpy(c->fds, got, ngot * sizeof *got);
        c->nfds = ngot;
        c->fds_at = c->rx_total + (uint64_t)r;
    }
    return r;
}

static void conn_readable(conn *c)
{
    if (c->drain_ms) {
        uint8_t junk[4096];
        ssize_t r;
        while ((r = recv(c->fd, junk, sizeof junk, 0)) > 0)
            ;
        if (r == 0 || (errno != EAGAIN && errno != EWOULDBLOCK && errno != EINTR))
            conn_close(c, "closed after a fatal error");
        return;
    }
    for (int rounds = 0; rounds < 16 && !c->closing; rounds++) {
        if (c->rcap - c->rlen < 4096) {
            size_t ncap = c->rcap < 64 * 1024 ? 64 * 1024 : c->rcap;
            if (ncap - c->rlen < 4096)
                ncap = c->rlen + 4096;
            uint8_t *nb = realloc(c->rbuf, ncap);
            if (!nb) {
                conn_close(c, "out of memory");
                return;
            }
            c->rbuf = nb;
            c->rcap = ncap;
        }
        ssize_t r = conn_recv(c);
        if (r == -2)
            break;              /* a fatal error is on its way out */
        if (r == 0) {
            conn_close(c, "closed by the peer");
            return;
        }
        if (r < 0) {
            if (errno == EINTR)
                continue;
            if (errno == EAGAIN || errno == EWOULDBLOCK)
                break;
            conn_close(c, "read failed");
            return;
        }
        c->rlen += (size_t)r;
        c->rx_total += (uint64_t)r;
        conn_input(c);
    }
    conn_pump(c, jobs_now_ms());
}

/* --- connections ------------------------------------------------------ */

static conn *conn_by_id(uint64_t id)
{
    for (conn *c = S.conns; c; c = c->next)
        if (c->id == id)
            return c;
    return NULL;
}

static void conn_close(conn *c, const char *why)
{
    conn **p = &S.conns;
    while (*p && *p != c)
        p = &(*p)->next;
    if (!*p)
        return;
    *p = c->next;
    log_debug("%s: connection closed: %s", c->peer, why);
    epoll_ctl(S.ep, EPOLL_CTL_DEL, c->fd, NULL);
    close(c->fd);
    while (c->nstreams)
        stream_close(c, 0);
    upload_reset(c);
    upload_close_files(c->fds, c->nfds);
    proto_buf_free(&c->out);
    free(c->rbuf);
    free(c);
    S.nconns--;
}

static void accept_on(int lfd, int is_unix)
{
    for (;;) {
        struct sockaddr_storage ss;
        socklen_t sl = sizeof ss;
        int fd = accept4(lfd, (struct sockaddr *)&ss, &sl, SOCK_NONBLOCK | SOCK_CLOEXEC);
        if (fd < 0) {
            if (errno != EAGAIN && errno != EWOULDBLOCK && errno != EINTR)
                log_warn("accept");
            return;
        }
        if (S.stopping || S.nconns >= S.cfg.max_connections) {
            /* a short, best-effort refusal, then close */
            proto_buf b;
            proto_buf_init(&b, 0);
            proto_msg m = {.type = PROTO_ERROR};
            m.u.error.code = S.stopping ? PROTO_E_SHUTDOWN : PROTO_E_BUSY;
            m.u.error.fatal = 1;
            m.u.error.message = proto_str_from(S.stopping ? "the server is stopping" :
                                               "too many connections; try again later");
            proto_err e;
            if (proto_encode(&b, &m, &e) == 0) {
                ssize_t w = send(fd, proto_buf_pending(&b), proto_buf_size(&b),
                                 MSG_NOSIGNAL | MSG_DONTWAIT);
                (void)w;
            }
            proto_buf_free(&b);
            close(fd);
            continue;
        }
        conn *c = calloc(1, sizeof *c);
        if (!c) {
            close(fd);
            continue;
        }
        c->id = ++S.next_conn_id;
        c->fd = fd;
        c->is_unix = is_unix;
        c->upload_fd = -1;
        c->state = C_HANDSHAKE;
        c->created_ms = c->last_rx_ms = jobs_now_ms();
        proto_buf_init(&c->out, PROTO_MAX_OUTPUT_BYTES);
        if (is_unix) {
            struct ucred cr;
            socklen_t cl = sizeof cr;
            if (getsockopt(fd, SOL_SOCKET, SO_PEERCRED, &cr, &cl) == 0) {
                snprintf(c->owner, sizeof c->owner, "uid:%u", (unsigned)cr.uid);
                snprintf(c->peer, sizeof c->peer, "unix(uid %u, pid %d)",
                         (unsigned)cr.uid, (int)cr.pid);
            } else {
                snprintf(c->owner, sizeof c->owner, "unix");
                snprintf(c->peer, sizeof c->peer, "unix");
            }
        } else {
            char host[INET6_ADDRSTRLEN] = "?", port[8] = "?";
            getnameinfo((struct sockaddr *)&ss, sl, host, sizeof host, port,
                        sizeof port, NI_NUMERICHOST | NI_NUMERICSERV);
            snprintf(c->owner, sizeof c->owner, "tcp:%s", host);
            snprintf(c->peer, sizeof c->peer, "%s:%s", host, port);
            int one = 1;
            setsockopt(fd, IPPROTO_TCP, TCP_NODELAY, &one, sizeof one);
        }
        struct epoll_event ev = {.events = EPOLLIN, .data.ptr = c};
        if (epoll_ctl(S.ep, EPOLL_CTL_ADD, fd, &ev) < 0) {
            log_warn("epoll_ctl");
            close(fd);
            proto_buf_free(&c->out);
            free(c);
            continue;
        }
        c->next = S.conns;
        S.conns = c;
        S.nconns++;
        log_debug("%s: connected", c->peer);
    }
}

/* --- events from the workers ------------------------------------------- */

static void on_jobs_events(void)
{
    uint64_t v;
    ssize_t r = read(S.urgent_fd, &v, sizeof v);
    r = read(S.wake_fd, &v, sizeof v);
    (void)r;
    int64_t now = jobs_now_ms();
    jobs_event *e = jobs_events_take();
    while (e) {
        jobs_event *next = e->next;
        if (e->kind == JOBS_EV_CHANGED) {
            for (conn *c = S.conns, *cn; c; c = cn) {
                cn = c->next;
                for (int k = 0; k < c->nstreams; k++)
                    if (c->streams[k].job_id == e->job_id) {
                        conn_pump(c, now);
                        break;
                    }
            }
        } else {
            conn *c = conn_by_id(e->conn_id);
            if (c) {
                c->awaiting--;
                if (e->kind == JOBS_EV_REJECTED) {
                    conn_send_err(c, e->tag, 0, &e->err);
                } else {
                    jobs_snapshot snap;
                    proto_msg m = {.type = PROTO_ACCEPTED, .tag = e->tag};
                    m.u.accepted.job_id = e->job_id;
                    m.u.accepted.flags = e->existing ? PROTO_ACCEPTED_EXISTING : 0;
                    if (jobs_snapshot_get(e->job_id, &snap) == 0)
                        m.u.accepted.queue_pos = snap.info.queue_pos;
                    conn_send(c, &m);
                    if (e->stream_flags & (PROTO_STREAM_TILES | PROTO_STREAM_PROGRESS))
                        stream_open(c, e->tag, e->job_id, e->stream_flags, NULL);
                }
                conn_pump(c, now);
            }
        }
        free(e);
        e = next;
    }
    notify_jobs_changed(now);
}

/* --- timers ------------------------------------------------------------- */

static void on_tick(int64_t now)
{
    for (conn *c = S.conns, *cn; c; c = cn) {
        cn = c->next;
        if (c->drain_ms) {
            if (now - c->drain_ms > 1000)
                conn_close(c, "closed after a fatal error");
            continue;
        }
        if (c->stall_ms && now - c->stall_ms > PROTO_WRITE_STALL_TIMEOUT_S * 1000) {
            conn_close(c, "the peer stopped reading");
            continue;
        }
        if (!c->closing && c->state == C_HANDSHAKE &&
            now - c->created_ms > (int64_t)S.cfg.handshake_timeout * 1000) {
            log_debug("%s: no HELLO in time", c->peer);
            conn_send_error(c, 0, 0, PROTO_E_TIMEOUT, "no HELLO in time");
        } else if (!c->closing && c->nstreams == 0 && !c->awaiting &&
                   now - c->last_rx_ms > (int64_t)S.cfg.idle_timeout * 1000) {
            /* an upload that stalls for as long counts as idle too */
            log_debug("%s: idle for too long", c->peer);
            conn_send_error(c, 0, 0, PROTO_E_TIMEOUT, "idle for too long");
        }
        if (c->nstreams || c->closing)
            conn_pump(c, now);
    }
}

/* --- listeners ------------------------------------------------------- */

static int listen_unix(const char *path, char *err, size_t errlen)
{
    struct sockaddr_un sa = {.sun_family = AF_UNIX};
    if (strlen(path) >= sizeof sa.sun_path) {
        snprintf(err, errlen, "socket %s: path too long", path);
        return -1;
    }
    memcpy(sa.sun_path, path, strlen(path) + 1);
    int fd = socket(AF_UNIX, SOCK_STREAM | SOCK_NONBLOCK | SOCK_CLOEXEC, 0);
    if (fd < 0) {
        snprintf(err, errlen, "socket %s: %s", path, strerror(errno));
        return -1;
    }
    /* a stale socket from a killed daemon: remove it unless someone answers */
    struct stat st;
    if (lstat(path, &st) == 0 && S_ISSOCK(st.st_mode)) {
        int probe = socket(AF_UNIX, SOCK_STREAM | SOCK_CLOEXEC, 0);
        if (probe >= 0 && connect(probe, (struct sockaddr *)&sa, sizeof sa) == 0) {
            close(probe);
            close(fd);
            snprintf(err, errlen, "socket %s: another daemon is listening there", path);
            return -1;
        }
        if (probe >= 0)
            close(probe);
        unlink(path);
    }
    mode_t old = umask(0);     /* any local user may submit */
    int rc = bind(fd, (struct sockaddr *)&sa, sizeof sa);
    umask(old);
    if (rc < 0 || listen(fd, 128) < 0) {
        snprintf(err, errlen, "socket %s: %s", path, strerror(errno));
        close(fd);
        return -1;
    }
    return fd;
}

static int ep_add(int fd, void *tag)
{
    struct epoll_event ev = {.events = EPOLLIN, .data.ptr = tag};
    return epoll_ctl(S.ep, EPOLL_CTL_ADD, fd, &ev);
}

/* epoll tags for the non-connection fds */
static char TAG_TCP, TAG_UNIX, TAG_WAKE, TAG_URGENT, TAG_SIG;

/* Listens to the workers' eventfd, or stops listening until rearm_ms. */
static void wake_arm(int on, int64_t rearm_ms)
{
    struct epoll_event ev = {.events = on ? EPOLLIN : 0, .data.ptr = &TAG_WAKE};
    if (epoll_ctl(S.ep, EPOLL_CTL_MOD, S.wake_fd, &ev) == 0)
        S.wake_armed = on;
    S.wake_rearm_ms = rearm_ms;
}

static jobs_config jobs_cfg_of(const config *c)
{
    jobs_config jc;
    jc.workers = c->threads > 0 ? c->threads : (int)sysconf(_SC_NPROCESSORS_ONLN);
    if (jc.workers < 1)
        jc.workers = 1;
    jc.max_jobs = c->max_jobs;
    jc.max_jobs_per_owner = c->max_jobs_per_owner;
    jc.retention_s = c->retention;
    return jc;
}

static void do_reload(void)
{
    char err[512];
    config n;
    notify_reloading();
    if (!S.reload) {
        log_info("reload: nothing to re-read");
        notify_reloaded(NULL);
        return;
    }
    if (S.reload(&n, err, sizeof err) < 0) {
        log_warnx("reload failed, keeping the running configuration: %s", err);
        notify_reloaded(err);
        return;
    }
    if (strcmp(n.listen, S.cfg.listen) || strcmp(n.socket_path, S.cfg.socket_path) ||
        strcmp(n.spool, S.cfg.spool) || n.threads != S.cfg.threads ||
        strcmp(n.modbus, S.cfg.modbus) || strcmp(n.embree_config, S.cfg.embree_config))
        log_warnx("reload: listen, socket, spool, threads, modbus and "
                  "embree_config change only at a restart; keeping the running ones");
    snprintf(n.embree_config, sizeof n.embree_config, "%s", S.cfg.embree_config);
    snprintf(n.modbus, sizeof n.modbus, "%s", S.cfg.modbus);
    snprintf(n.listen, sizeof n.listen, "%s", S.cfg.listen);
    snprintf(n.socket_path, sizeof n.socket_path, "%s", S.cfg.socket_path);
    snprintf(n.spool, sizeof n.spool, "%s", S.cfg.spool);
    n.threads = S.cfg.threads;
    S.cfg = n;
    log_set_level((enum log_level)n.log_level);
    jobs_config jc = jobs_cfg_of(&n);
    jobs_reconfigure(&jc);
    modbus_reconfigure(&n);
    log_info("configuration reloaded");
    notify_reloaded(NULL);
}

int server_run(const config *cfg, server_reload_fn reload)
{
    char err[1024];
    int status = EX_OK;

    memset(&S, 0, sizeof S);
    S.cfg = *cfg;
    S.reload = reload;
    S.tcp_fd = S.unix_fd = S.wake_fd = S.sig_fd = S.ep = S.modbus_fd = -1;
    notify_init();

    raise_fd_limit();
    if (stream_init() < 0)
        fatalx(EX_OSERR, "out of memory");
    int busy;
    S.sp = spool_open(cfg->spool, &busy, err, sizeof err);
    if (!S.sp)
        fatalx(busy ? EX_TEMPFAIL : EX_CANTCREAT, "spool: %s", err);
    upload_init(S.sp);
    char bound[300] = "";
    const char *unix_shown = cfg->socket_path;
    config mcfg = *cfg;         /* what modbus_start binds */
    notify_fds nf;
    if (notify_listen_fds(&nf, err, sizeof err) < 0)
        fatalx(EX_UNAVAILABLE, "%s", err);
    if (nf.n > 0) {             /* systemd bound them: the config's addresses are unused */
        S.tcp_fd = nf.tcp_fd;
        S.unix_fd = nf.unix_fd;
        S.modbus_fd = nf.modbus_fd;
        snprintf(bound, sizeof bound, "%s", nf.tcp_fd >= 0 ? nf.tcp_addr : "");
        unix_shown = nf.unix_fd >= 0 ? nf.unix_path : "";
        mcfg.modbus[0] = '\0';
    }
    if (!nf.n && cfg->listen[0] &&
        (S.tcp_fd = listen_tcp(cfg->listen, "listen", bound, sizeof bound, err, sizeof err)) < 0)
        fatalx(EX_UNAVAILABLE, "%s", err);
    if (!nf.n && cfg->socket_path[0] &&
        (S.unix_fd = listen_unix(cfg->socket_path, err, sizeof err)) < 0)
        fatalx(EX_UNAVAILABLE, "%s", err);
    if (S.tcp_fd < 0 && S.unix_fd < 0)
        fatalx(EX_USAGE, "nothing to listen on: set listen or socket");

    sigset_t mask;
    sigemptyset(&mask);
    sigaddset(&mask, SIGTERM);
    sigaddset(&mask, SIGINT);
    sigaddset(&mask, SIGHUP);
    sigaddset(&mask, SIGUSR1);
    sigaddset(&mask, SIGUSR2);
    sigprocmask(SIG_BLOCK, &mask, NULL);    /* before any thread starts */
    signal(SIGPIPE, SIG_IGN);
    S.sig_fd = signalfd(-1, &mask, SFD_NONBLOCK | SFD_CLOEXEC);
    S.wake_fd = eventfd(0, EFD_NONBLOCK | EFD_CLOEXEC);
    S.urgent_fd = eventfd(0, EFD_NONBLOCK | EFD_CLOEXEC);
    S.ep = epoll_create1(EPOLL_CLOEXEC);
    if (S.sig_fd < 0 || S.wake_fd < 0 || S.urgent_fd < 0 || S.ep < 0)
        fatalx(EX_OSERR, "cannot set up the event loop: %s", strerror(errno));

    rt_error rerr;
    if (rt_device_init(cfg->embree_config, &rerr) < 0)
        fatalx(EX_USAGE, "embree_config: %s", rerr.msg);

    jobs_config jc = jobs_cfg_of(cfg);
    notify_starting("recovering the spool");
    if (jobs_start(S.sp, &jc, S.wake_fd, S.urgent_fd, err, sizeof err) < 0)
        fatalx(EX_SOFTWARE, "%s", err);
    if (modbus_start(&mcfg, S.modbus_fd, err, sizeof err) < 0)
        fatalx(EX_UNAVAILABLE, "%s", err);

    if ((S.tcp_fd >= 0 && ep_add(S.tcp_fd, &TAG_TCP) < 0) ||
        (S.unix_fd >= 0 && ep_add(S.unix_fd, &TAG_UNIX) < 0) ||
        ep_add(S.wake_fd, &TAG_WAKE) < 0 || ep_add(S.urgent_fd, &TAG_URGENT) < 0 ||
        ep_add(S.sig_fd, &TAG_SIG) < 0)
        fatalx(EX_OSERR, "epoll: %s", strerror(errno));

    log_info("tesserad ready: %s%s%s%s, spool %s, %d workers, embree isa %s",
             bound[0] ? "tcp " : "", bound,
             unix_shown[0] ? (bound[0] ? ", unix " : "unix ") : "",
             unix_shown, cfg->spool, jc.workers, rt_device_isa());
    /* the one line scripts and tests wait for: where to connect */
    fprintf(stdout, "tesserad: listening on %s%s%s\n", bound,
            bound[0] && unix_shown[0] ? " and " : "", unix_shown);
    fflush(stdout);
    notify_ready();

    int64_t last_tick = jobs_now_ms(), last_expire = 0;
    S.wake_armed = 1;
    while (!S.stopping) {
        struct epoll_event evs[64];
        int timeout = TICK_MS;
        if (!S.wake_armed) {
            int64_t left = S.wake_rearm_ms - jobs_now_ms();
            timeout = left <= 0 ? 0 : left < TICK_MS ? (int)left : TICK_MS;
        }
        int n = epoll_wait(S.ep, evs, 64, timeout);
        if (n < 0 && errno != EINTR) {
            log_warn("epoll_wait");
            status = EX_OSERR;
            break;
        }
        for (int i = 0; i < n; i++) {
            void *tag = evs[i].data.ptr;
            if (tag == &TAG_TCP) {
                accept_on(S.tcp_fd, 0);
            } else if (tag == &TAG_UNIX) {
                accept_on(S.unix_fd, 1);
            } else if (tag == &TAG_WAKE) {
                on_jobs_events();
                wake_arm(0, jobs_now_ms() + WAKE_COALESCE_MS);
            } else if (tag == &TAG_URGENT) {
                on_jobs_events();       /* takes the tiles pending too */
            } else if (tag == &TAG_SIG) {
                struct signalfd_siginfo si;
                while (read(S.sig_fd, &si, sizeof si) == (ssize_t)sizeof si) {
                    if (si.ssi_signo == SIGHUP) {
                        do_reload();
                    } else if (si.ssi_signo == SIGUSR1 || si.ssi_signo == SIGUSR2) {
                        /* the queue's hold, as Modbus's pause coil sets it */
                        jobs_set_paused(si.ssi_signo == SIGUSR1);
                    } else {
                        log_info("signal %u: shutting down", si.ssi_signo);
                        S.stopping = 1;
                    }
                }
            } else {
                conn *c = tag;
                /* c may have been closed by an earlier event of this batch */
                int live = 0;
                for (conn *x = S.conns; x; x = x->next)
                    if (x == c) {
                        live = 1;
                        break;
                    }
                if (!live)
                    continue;
                if (evs[i].events & (EPOLLIN | EPOLLHUP | EPOLLERR))
                    conn_readable(c);
                else if (evs[i].events & EPOLLOUT)
                    conn_pump(c, jobs_now_ms());
            }
        }
        int64_t now = jobs_now_ms();
        if (!S.wake_armed && now >= S.wake_rearm_ms)
            wake_arm(1, 0);     /* events since then fire at once */
        if (now - last_tick >= TICK_MS) {
            on_tick(now);
            last_tick = now;
        }
        if (now - last_expire >= 1000) {
            jobs_expire(now);
            last_expire = now;
        }
        notify_tick(now);
    }

    /* stop: tell clients, stop the workers (the tiles they finish are kept) */
    notify_stopping();
    for (conn *c = S.conns, *cn; c; c = cn) {
        cn = c->next;
        conn_send_error(c, 0, 0, PROTO_E_SHUTDOWN, "the server is stopping");
        flush_out(c);
        conn_close(c, "shutdown");
    }
    modbus_stop();
    jobs_stop();
    if (S.unix_fd >= 0) {
        close(S.unix_fd);
        if (!nf.n)              /* a socket unit's file stays for the next start */
            unlink(cfg->socket_path);
    }
    if (S.tcp_fd >= 0)
        close(S.tcp_fd);
    close(S.ep);
    close(S.wake_fd);
    close(S.urgent_fd);
    close(S.sig_fd);
    spool_close(S.sp);
    stream_fini();
    log_info("tesserad stopped");
    return status;
}
