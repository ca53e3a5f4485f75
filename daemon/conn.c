/*
 * conn.c -- client connections: the table of them, their identity (owner
 * and peer name), receiving bytes and passed descriptors, and the bounded
 * output queue with its epoll arming, and TLS on TCP connections when it
 * is configured (the session itself is tls.c's). What a connection's
 * frames mean is request.c's; when to read and close is the event loop's
 * (server.c).
 */
#define _GNU_SOURCE     /* struct ucred */
#include <arpa/inet.h>
#include <errno.h>
#include <netdb.h>
#include <netinet/in.h>
#include <netinet/tcp.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/epoll.h>
#include <sys/socket.h>
#include <unistd.h>

#include "daemon/conn.h"
#include "daemon/log.h"
#include "daemon/tls.h"

static struct {
    int ep;
    conn *list;
    int n;
    uint64_t next_id;
    size_t out_total;           /* pending output of every connection */
    size_t budget;              /* streams wait above it */
} C = {.ep = -1, .budget = (size_t)PROTO_OUTPUT_BUDGET_MIB << 20};

/* --- the table -------------------------------------------------------- */

void conn_setup(int ep)
{
    C.ep = ep;
}

void conn_configure(int output_budget_mib)
{
    C.budget = (size_t)output_budget_mib << 20;
}

void conn_identify(int fd, int is_unix, const void *addr, unsigned addrlen,
                   char owner[CONN_OWNER_MAX], char peer[80], ident *who)
{
    memset(who, 0, sizeof *who);
    if (is_unix) {
        struct ucred cr;
        socklen_t cl = sizeof cr;
        if (getsockopt(fd, SOL_SOCKET, SO_PEERCRED, &cr, &cl) == 0) {
            ident_from_uid(cr.uid, cr.gid, PROTO_OWNER_UNIX, who);
            snprintf(owner, CONN_OWNER_MAX, "%s", who->user);
            snprintf(peer, 80, "unix(%s, pid %d)", who->user, (int)cr.pid);
        } else {
            /* not expected on Linux; such a peer is nobody's */
            ident_anonymous(who);
            snprintf(owner, CONN_OWNER_MAX, "unix");
            snprintf(peer, 80, "unix");
        }
    } else {
        char host[INET6_ADDRSTRLEN] = "?", port[8] = "?";
        getnameinfo(addr, (socklen_t)addrlen, host, sizeof host, port, sizeof port,
                    NI_NUMERICHOST | NI_NUMERICSERV);
        snprintf(owner, CONN_OWNER_MAX, "tcp:%s", host);
        snprintf(peer, 80, "%s:%s", host, port);
    }
}

conn *conn_new(int fd, int is_unix, const char *owner, const char *peer,
               const ident *who)
{
    conn *c = calloc(1, sizeof *c);
    if (!c)
        return NULL;
    c->id = ++C.next_id;
    c->fd = fd;
    c->is_unix = is_unix;
    c->upload_fd = -1;
    c->state = C_HANDSHAKE;
    c->created_ms = c->last_rx_ms = jobs_now_ms();
    snprintf(c->owner, sizeof c->owner, "%s", owner);
    snprintf(c->peer, sizeof c->peer, "%s", peer);
    c->who = *who;
    proto_buf_init(&c->out, PROTO_MAX_OUTPUT_BYTES);
    if (!is_unix) {
        int one = 1;
        setsockopt(fd, IPPROTO_TCP, TCP_NODELAY, &one, sizeof one);
        if (tls_on())
            c->tls_state = CONN_TLS_SNIFF;
    }
    c->armed = EPOLLIN;
    struct epoll_event ev = {.events = EPOLLIN, .data.ptr = c};
    if (epoll_ctl(C.ep, EPOLL_CTL_ADD, fd, &ev) < 0) {
        log_warn("epoll_ctl");
        free(c);
        return NULL;
    }
    c->next = C.list;
    C.list = c;
    C.n++;
    return c;
}

void conn_free(conn *c)
{
    conn **p = &C.list;
    while (*p && *p != c)
        p = &(*p)->next;
    if (!*p)
        return;
    *p = c->next;
    C.n--;
    C.out_total -= proto_buf_size(&c->out);
    epoll_ctl(C.ep, EPOLL_CTL_DEL, c->fd, NULL);
    tls_session_free(c->tls);
    close(c->fd);
    conn_close_fds(c->fds, c->nfds);
    proto_buf_free(&c->out);
    free(c->rbuf);
    free(c);
}

conn *conn_first(void)
{
    return C.list;
}

conn *conn_by_id(uint64_t id)
{
    for (conn *c = C.list; c; c = c->next)
        if (c->id == id)
            return c;
    return NULL;
}

int conn_is_live(const conn *x)
{
    for (const conn *c = C.list; c; c = c->next)
        if (c == x)
            return 1;
    return 0;
}

int conn_count(void)
{
    return C.n;
}

int conn_count_owner(const char *owner)
{
    int n = 0;
    for (const conn *c = C.list; c; c = c->next)
        n += !strcmp(c->owner, owner);
    return n;
}

uint32_t conn_count_users(void)
{
    uint32_t n = 0;
    for (const conn *c = C.list; c; c = c->next) {
        if (!c->who.user[0])
            continue;
        const conn *d = C.list;
        while (d != c && strcmp(d->who.user, c->who.user))
            d = d->next;
        n += d == c;        /* the first connection of its user */
    }
    return n;
}

uint32_t conn_parked_fds(void)
{
    uint32_t n = 0;
    for (const conn *c = C.list; c; c = c->next)
        n += c->nfds;
    return n;
}

void conn_close_fds(const int *fds, uint32_t n)
{
    for (uint32_t i = 0; i < n; i++)
        close(fds[i]);
}

uint8_t conn_state_shown(const conn *c, uint8_t state)
{
    return state == PROTO_JOB_BLOCKED && c->version < 3 ? PROTO_JOB_QUEUED : state;
}

/* --- input ------------------------------------------------------------ */

/* Advances c's TLS handshake: 0 once it is done, else -1 with errno
 * EAGAIN (c->tls_wr_want says for what) or EPROTO (c->fail says why). */
static int handshake_step(conn *c)
{
    enum tls_rc rc = tls_handshake(c->tls);
    c->tls_wr_want = 0;
    switch (rc) {
    case TLS_DONE:
        c->tls_state = CONN_TLS_OPEN;
        log_debug("%s: %s", c->peer, tls_version(c->tls));
        return 0;
    case TLS_WANT_READ:         /* EPOLLIN is armed through the handshake */
        errno = EAGAIN;
        return -1;
    case TLS_WANT_WRITE:
        c->tls_wr_want = EPOLLOUT;
        errno = EAGAIN;
        return -1;
    default:
        snprintf(c->fail, sizeof c->fail, "%s", rc == TLS_EOF ?
                 "closed during the TLS handshake" : tls_why(c->tls));
        errno = EPROTO;
        return -1;
    }
}

/*
 * The first bytes on a TLS port. A TLS record's first byte is enough, and
 * is only peeked at, for OpenSSL to read; bytes that may be the TSRP magic
 * are taken (a peeked byte would wake epoll again and again while the
 * rest does not come). Plain TSRP is answered in plain TSRP, so that a
 * client without TLS learns why (exit 77), and anything else is closed.
 * Returns 1 when the TLS handshake may start, else as conn_recv.
 */
static ssize_t sniff(conn *c)
{
    uint8_t b;
    ssize_t r;
    if (c->nsniffed == 0) {
        if ((r = recv(c->fd, &b, 1, MSG_PEEK)) <= 0)
            return r;
        if (tls_sniff(&b, 1) == TLS_SNIFF_TLS) {
            if (!(c->tls = tls_session_new(c->fd))) {
                snprintf(c->fail, sizeof c->fail, "out of memory for TLS");
                errno = EPROTO;
                return -1;
            }
            c->tls_state = CONN_TLS_HANDSHAKE;
            return 1;
        }
    }
    r = recv(c->fd, c->sniffed + c->nsniffed, sizeof c->sniffed - c->nsniffed, 0);
    if (r <= 0)
        return r;
    c->nsniffed += (uint8_t)r;
    switch (tls_sniff(c->sniffed, c->nsniffed)) {
    case TLS_SNIFF_MORE:
        errno = EAGAIN;
        return -1;
    case TLS_SNIFF_TSRP:
        c->tls_state = CONN_PLAIN;
        conn_fatal(c, 0, PROTO_E_AUTH, "this port speaks TLS: connect with tessera "
                   "--tls (and --ca FILE with the CA of the server's certificate, "
                   "or --ca sha256:FINGERPRINT); see tessera(1)");
        log_info("%s: plain TSRP on the TLS port: refused", c->peer);
        return -2;
    default:
        snprintf(c->fail, sizeof c->fail, "neither TLS nor TSRP on the TLS port");
        errno = EPROTO;
        return -1;
    }
}

/* SSL_read into c->rbuf, as conn_recv. */
static ssize_t recv_tls(conn *c)
{
    size_t got = 0;
    c->tls_rd_want = 0;
    switch (tls_read(c->tls, c->rbuf + c->rlen, c->rcap - c->rlen, &got)) {
    case TLS_DONE:
        return (ssize_t)got;
    case TLS_WANT_READ:
        errno = EAGAIN;
        return -1;
    case TLS_WANT_WRITE:
        c->tls_rd_want = EPOLLOUT;
        errno = EAGAIN;
        return -1;
    case TLS_EOF:
        return 0;
    default:
        snprintf(c->fail, sizeof c->fail, "%s", tls_why(c->tls));
        errno = EPROTO;
        return -1;
    }
}

int conn_rx_pending(const conn *c)
{
    return c->tls_state == CONN_TLS_OPEN && tls_pending(c->tls);
}

int conn_is_tls(const conn *c)
{
    return c->tls_state == CONN_TLS_OPEN;
}

int conn_tls_handshaking(const conn *c)
{
    return c->tls_state == CONN_TLS_SNIFF || c->tls_state == CONN_TLS_HANDSHAKE;
}

void conn_half_close(conn *c)
{
    if (c->tls_state == CONN_TLS_OPEN)
        tls_close_notify(c->tls);
    shutdown(c->fd, SHUT_WR);
}

/*
 * recv into c->rbuf (through TLS once its handshake is done, which the
 * first bytes start); on the Unix socket also the file descriptors that
 * come along (SCM_RIGHTS), kept with the offset in the input where they
 * came for the frame they belong to. More than a SUBMIT can claim, a
 * second set before the first found its frame, or more than the daemon
 * keeps for all connections together is the peer's fault: they are
 * closed and the connection ends (-2).
 */
ssize_t conn_recv(conn *c)
{
    if (c->tls_state == CONN_TLS_SNIFF) {
        ssize_t r = sniff(c);
        if (r != 1)
            return r;           /* closed, waiting, refused or failed */
    }
    if (c->tls_state == CONN_TLS_HANDSHAKE && handshake_step(c) < 0)
        return -1;
    if (c->tls_state == CONN_TLS_OPEN)
        return recv_tls(c);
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
    if (ngot && !why && conn_parked_fds() + ngot > PROTO_MAX_PARKED_FDS) {
        why = "the server holds too many passed files now; try again later";
        code = PROTO_E_BUSY;
    }
    if (why) {
        conn_close_fds(got, ngot);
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

/* --- output ----------------------------------------------------------- */

/* Output past which a connection's requests are not read (conn_reading). */
int conn_reading(const conn *c)
{
    return proto_buf_size(&c->out) < PROTO_OUTPUT_SOFT_BYTES;
}

int conn_stream_room(const conn *c)
{
    return proto_buf_size(&c->out) < PROTO_STREAM_LOW_WATER &&
           C.out_total < C.budget;
}

/* The epoll events c needs now: input while its output is below the soft
 * limit (or while it drains after a fatal error), output while any is
 * pending. */
static void arm(conn *c)
{
    int handshaking = conn_tls_handshaking(c);
    int want = (c->drain_ms || conn_reading(c) || handshaking ? EPOLLIN : 0) |
               (proto_buf_size(&c->out) > 0 && !handshaking ? EPOLLOUT : 0) |
               (int)(c->tls_rd_want | c->tls_wr_want);
    if (want == c->armed)
        return;
    struct epoll_event ev = {.events = (uint32_t)want, .data.ptr = c};
    if (epoll_ctl(C.ep, EPOLL_CTL_MOD, c->fd, &ev) == 0)
        c->armed = want;
}

/* Big buffers of an idle connection go back to the allocator (and, being
 * above the mmap threshold server.c sets, to the system). */
#define IDLE_BUF_KEEP   (64u * 1024u)

/* Writes c's output through TLS; 1 when the connection is dead. */
static int send_tls(conn *c)
{
    c->tls_wr_want = 0;
    while (proto_buf_size(&c->out) > 0) {
        size_t put = 0;
        enum tls_rc rc = tls_write(c->tls, proto_buf_pending(&c->out),
                                   proto_buf_size(&c->out), &put);
        if (rc == TLS_DONE) {
            proto_buf_consume(&c->out, put);
            c->stall_written += put;
            continue;
        }
        if (rc == TLS_WANT_READ)
            c->tls_wr_want = EPOLLIN;
        if (rc == TLS_WANT_READ || rc == TLS_WANT_WRITE)
            return 0;
        snprintf(c->fail, sizeof c->fail, "%s", rc == TLS_EOF ?
                 "the peer closed" : tls_why(c->tls));
        return 1;
    }
    return 0;
}

int conn_flush(conn *c)
{
    size_t before = proto_buf_size(&c->out);
    int dead = 0;
    if (c->tls_state == CONN_TLS_HANDSHAKE && c->tls_wr_want &&
        handshake_step(c) < 0 && errno != EAGAIN)
        return -1;
    if (conn_tls_handshaking(c)) {
        arm(c);                 /* nothing is written before the handshake */
        return 0;
    }
    if (c->tls_state == CONN_TLS_OPEN)
        dead = send_tls(c);
    while (c->tls_state != CONN_TLS_OPEN && proto_buf_size(&c->out) > 0) {
        ssize_t w = send(c->fd, proto_buf_pending(&c->out),
                         proto_buf_size(&c->out), MSG_NOSIGNAL);
        if (w < 0) {
            if (errno == EINTR)
                continue;
            if (errno != EAGAIN && errno != EWOULDBLOCK)
                dead = 1;
            break;
        }
        proto_buf_consume(&c->out, (size_t)w);
        c->stall_written += (uint64_t)w;
    }
    size_t left = proto_buf_size(&c->out);
    C.out_total -= before - left;
    if (dead)
        return -1;
    /* the stall clock: restarted by real progress, not by a trickle */
    if (left == 0) {
        c->stall_ms = 0;
        /* a stream's buffer stays (it is refilled at once, and bounded by
         * the low-water mark); a big reply's goes */
        if (c->out.cap > IDLE_BUF_KEEP && c->nstreams == 0)
            proto_buf_free(&c->out);
    } else if (!c->stall_ms || c->stall_written >= PROTO_STALL_PROGRESS_BYTES) {
        c->stall_ms = jobs_now_ms();
        c->stall_written = 0;
    }
    arm(c);
    return 0;
}

void conn_trim_input(conn *c)
{
    /* most connections are idle most of the time: 64 KiB each adds up;
     * an upload's (1 MiB DATA frames) stays until it ends, or every frame
     * would map and fault in a buffer of its own */
    if (c->rlen == 0 && c->rcap > 0 && c->state != C_UPLOAD) {
        free(c->rbuf);
        c->rbuf = NULL;
        c->rcap = 0;
    }
}

int conn_send(conn *c, proto_msg *m)
{
    proto_err err;
    size_t before = proto_buf_size(&c->out);
    m->version = c->version;    /* 0 before HELLO_OK: the latest */
    int rc = proto_encode(&c->out, m, &err);
    C.out_total += proto_buf_size(&c->out) - before;
    c->tx_queued += proto_buf_size(&c->out) - before;
    if (rc < 0) {
        log_warnx("%s: cannot queue %s (%s); closing", c->peer,
                  proto_type_name(m->type), err.msg);
        c->closing = 1;
        return -1;
    }
    return 0;
}

int conn_send_frame(conn *c, const uint8_t *frame, size_t len)
{
    if (proto_buf_append(&c->out, frame, len) < 0) {
        log_warnx("%s: cannot queue a frame of %zu bytes (the output is full); "
                  "closing", c->peer, len);
        c->closing = 1;
        return -1;
    }
    C.out_total += len;
    c->tx_queued += len;
    return 0;
}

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

void conn_send_error(conn *c, uint32_t tag, uint64_t job_id, uint16_t code,
                     const char *msg)
{
    proto_err e;
    proto_err_set(&e, code, "%s", msg);
    conn_send_err(c, tag, job_id, &e);
}

void conn_fatal(conn *c, uint32_t tag, uint16_t code, const char *msg)
{
    proto_err e;
    proto_err_set(&e, code, "%s", msg);
    e.fatal = 1;
    conn_send_err(c, tag, 0, &e);
}

