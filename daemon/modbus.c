/*
 * modbus.c -- the Modbus TCP status server (register map: proto/MODBUS.md).
 *
 * One thread owns every Modbus socket and runs one poll() loop over the
 * listener, the connections and a wake-up eventfd (modbus_stop). Nothing
 * here blocks: sockets are non-blocking, and requests are framed here, not
 * by libmodbus, whose modbus_receive() waits out its byte timeout on a
 * partial frame. Each connection reads a 7-byte MBAP header, checks it
 * (protocol id 0, length 2..254), then the rest of the frame; only a whole,
 * checked request reaches libmodbus:
 *  - modbus_reply() answers reads and coil writes from a mapping filled
 *    from one jobs_counts_get() snapshot just before it;
 *  - an exception reply built here (modbus_srv_exception) answers
 *    everything refused here: function codes the map does not use
 *    (libmodbus would answer 0x11 with its version, and delays an
 *    "illegal function" by the response timeout), bad quantities (also
 *    delayed by libmodbus), writes while modbus_writes = 0, unit ids other
 *    than 0, 1 and 255. Not modbus_reply_exception(): it adds 0x80 to the
 *    function code, which wraps for codes of 0x80 and up.
 * Both are sent with send() on the connection (libmodbus on the context's
 * socket, which is set to it right before); a reply that does not fit the
 * socket buffer at once (a peer that does not read its answers) closes the
 * connection.
 *
 * The render path never waits for this thread: it only takes the job
 * table's lock for a snapshot (jobs.h), and changes the queue through
 * jobs_set_paused() and jobs_set_draining(). It knows nothing of rays
 * beyond the counter it samples once a second for the rays-per-second
 * register.
 */
#define _GNU_SOURCE     /* accept4 */
#include <errno.h>
#include <fcntl.h>
#include <netdb.h>
#include <netinet/in.h>
#include <netinet/tcp.h>
#include <poll.h>
#include <pthread.h>
#include <stdatomic.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/eventfd.h>
#include <sys/socket.h>
#include <sys/statvfs.h>
#include <time.h>
#include <unistd.h>

#include <modbus/modbus.h>

#include "daemon/jobs.h"
#include "daemon/log.h"
#include "daemon/listen.h"
#include "daemon/modbus.h"

/* --- the register map (proto/MODBUS.md; bump MB_MAP_VERSION on change) */

#define MB_MAP_VERSION 1

enum mb_input_reg {             /* function 4; 32-bit values high word first */
    IR_MAP_VERSION = 0,
    IR_STATE = 1,
    IR_WORKERS = 2,
    IR_BUSY = 3,
    IR_QUEUED = 4,
    IR_RUNNING = 5,
    IR_DONE = 6,                /* 32-bit */
    IR_FAILED = 8,              /* 32-bit */
    IR_CANCELLED = 10,          /* 32-bit */
    IR_TILES = 12,              /* 32-bit, wraps */
    IR_RAYS_PER_S = 14,         /* 32-bit */
    IR_JOB_ID = 16,             /* 32-bit */
    IR_JOB_PERMILLE = 18,
    IR_UPTIME = 19,             /* 32-bit */
    IR_SPOOL_PERMILLE = 21,
    IR_SPOOL_USED_MIB = 22,     /* 32-bit */
    IR_SPOOL_AVAIL_MIB = 24,    /* 32-bit */
    IR_COUNT = 26
};

enum mb_coil { COIL_PAUSED, COIL_DRAINING, COIL_COUNT };          /* 1, 5, 15 */
enum mb_input { DI_PAUSED, DI_DRAINING, DI_WRITES, DI_COUNT };    /* 2 */

enum mb_state { ST_STARTING, ST_RUNNING, ST_PAUSED, ST_DRAINING, ST_STOPPING };

#define MB_HEADER       7       /* MBAP: transaction, protocol, length, unit */
#define MB_RATE_SAMPLES 6       /* one a second: a 5 s window */
#define MB_TICK_MS      1000

/* --- state ----------------------------------------------------------- */

enum mb_conn_state {
    MB_FREE,                    /* slot unused */
    MB_HEADER_WAIT,             /* reading the MBAP header */
    MB_BODY_WAIT                /* header checked, reading the rest */
};

typedef struct mb_conn {
    enum mb_conn_state state;
    int fd;
    size_t have, need;          /* bytes of the frame in buf, and wanted */
    int64_t frame_ms;           /* when its first byte came */
    int64_t last_ms;            /* last complete request (or the accept) */
    uint8_t buf[MODBUS_SRV_MAX_FRAME];
} mb_conn;

static struct {
    int started;
    pthread_t thread;
    int listen_fd, wake_fd;
    atomic_int writes, max_conns, stopping;
    char spool[PATH_MAX];
    modbus_t *ctx;
    modbus_mapping_t *map;
    mb_conn conns[MODBUS_SRV_MAX_CONNECTIONS];
    int nconns;
    int64_t start_ms, next_tick_ms, accept_after_ms;
    struct { int64_t ms; uint64_t rays; } samples[MB_RATE_SAMPLES];
    int nsamples;               /* samples[0] is the newest */
    uint32_t rays_per_s;
    uint32_t spool_permille, spool_used_mib, spool_avail_mib;
} M = {.listen_fd = -1, .wake_fd = -1};

static int64_t mb_now_ms(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (int64_t)ts.tv_sec * 1000 + ts.tv_nsec / 1000000;
}

static uint16_t sat16(uint64_t v) { return v > 0xFFFF ? 0xFFFF : (uint16_t)v; }

static void put32(uint16_t *r, int at, uint32_t v)
{
    r[at] = (uint16_t)(v >> 16);
    r[at + 1] = (uint16_t)(v & 0xFFFF);
}

/* --- once a second: rays per second and the spool's filesystem -------- */

static void mb_tick(int64_t now)
{
    jobs_counts c;
    jobs_counts_get(&c);
    memmove(&M.samples[1], &M.samples[0], sizeof M.samples - sizeof M.samples[0]);
    M.samples[0].ms = now;
    M.samples[0].rays = c.rays;
    if (M.nsamples < MB_RATE_SAMPLES)
        M.nsamples++;
    M.rays_per_s = 0;
    if (M.nsamples >= 2) {
        int o = M.nsamples - 1;
        int64_t dt = now - M.samples[o].ms;
        uint64_t dr = c.rays - M.samples[o].rays;
        if (dt > 0) {
            uint64_t r = dr * 1000u / (uint64_t)dt;
            M.rays_per_s = r > UINT32_MAX ? UINT32_MAX : (uint32_t)r;
        }
    }

    struct statvfs fs;
    if (statvfs(M.spool, &fs) == 0 && fs.f_blocks > 0) {
        uint64_t used = (uint64_t)(fs.f_blocks - fs.f_bfree);
        uint64_t avail = (uint64_t)fs.f_bavail;
        uint64_t bs = fs.f_frsize ? fs.f_frsize : fs.f_bsize;
        /* as df's Use%: blocks reserved for root count as neither */
        M.spool_permille = used + avail ? (uint32_t)(used * 1000u / (used + avail)) : 0;
        uint64_t um = used * bs >> 20, am = avail * bs >> 20;
        M.spool_used_mib = um > UINT32_MAX ? UINT32_MAX : (uint32_t)um;
        M.spool_avail_mib = am > UINT32_MAX ? UINT32_MAX : (uint32_t)am;
    }
}

/* Fills the mapping from one snapshot of the job table. */
static void mb_fill(int64_t now)
{
    jobs_counts c;
    jobs_counts_get(&c);
    uint16_t *r = M.map->tab_input_registers;
    enum mb_state st = atomic_load(&M.stopping) ? ST_STOPPING :
                       c.paused ? ST_PAUSED : c.draining ? ST_DRAINING : ST_RUNNING;

    r[IR_MAP_VERSION] = MB_MAP_VERSION;
    r[IR_STATE] = (uint16_t)st;
    r[IR_WORKERS] = sat16(c.workers);
    r[IR_BUSY] = sat16(c.busy);
    r[IR_QUEUED] = sat16(c.queued);
    r[IR_RUNNING] = sat16(c.running);
    put32(r, IR_DONE, c.done);
    put32(r, IR_FAILED, c.failed);
    put32(r, IR_CANCELLED, c.cancelled);
    put32(r, IR_TILES, (uint32_t)c.tiles_rendered);
    put32(r, IR_RAYS_PER_S, M.rays_per_s);
    put32(r, IR_JOB_ID, (uint32_t)c.running_job);
    r[IR_JOB_PERMILLE] = sat16(c.running_job ? c.running_permille : 0);
    put32(r, IR_UPTIME, (uint32_t)((now - M.start_ms) / 1000));
    r[IR_SPOOL_PERMILLE] = sat16(M.spool_permille);
    put32(r, IR_SPOOL_USED_MIB, M.spool_used_mib);
    put32(r, IR_SPOOL_AVAIL_MIB, M.spool_avail_mib);

    M.map->tab_bits[COIL_PAUSED] = c.paused ? 1 : 0;
    M.map->tab_bits[COIL_DRAINING] = c.draining ? 1 : 0;
    M.map->tab_input_bits[DI_PAUSED] = c.paused ? 1 : 0;
    M.map->tab_input_bits[DI_DRAINING] = c.draining ? 1 : 0;
    M.map->tab_input_bits[DI_WRITES] = atomic_load(&M.writes) ? 1 : 0;
}

/* --- requests ---------------------------------------------------------- */

size_t modbus_srv_frame_size(const uint8_t *hdr, const char **why)
{
    unsigned proto = (unsigned)hdr[2] << 8 | hdr[3];
    unsigned len = (unsigned)hdr[4] << 8 | hdr[5];

    if (proto != 0) {
        *why = "protocol id is not 0";
        return 0;
    }
    /* unit id + function code at least, a 253-byte PDU at most */
    if (len < 2 || len > MODBUS_SRV_MAX_FRAME - MB_HEADER + 1) {
        *why = "bad MBAP length";
        return 0;
    }
    return MB_HEADER - 1 + len;
}

size_t modbus_srv_exception(const uint8_t *req, int exc, uint8_t *rsp)
{
    memcpy(rsp, req, 2);                    /* transaction id */
    rsp[2] = rsp[3] = 0;                    /* protocol id */
    rsp[4] = 0;
    rsp[5] = 3;                             /* unit, function, code */
    rsp[6] = req[6];
    rsp[7] = req[7] | 0x80;
    rsp[8] = (uint8_t)exc;
    return MODBUS_SRV_EXCEPTION_SIZE;
}

/* libmodbus's own checks on what passes here (the address range, a coil
 * value) answer at once. */
int modbus_srv_refusal(const uint8_t *req, size_t len, int writes)
{
    size_t pdu = len - MB_HEADER;           /* function code + data */
    uint8_t unit = req[6], fc = req[7];
    unsigned qty = pdu >= 5 ? (unsigned)req[10] << 8 | req[11] : 0;

    if (unit != 0 && unit != 1 && unit != 0xFF)
        return MODBUS_EXCEPTION_GATEWAY_TARGET;
    switch (fc) {
    case MODBUS_FC_READ_COILS:
    case MODBUS_FC_READ_DISCRETE_INPUTS:
        if (pdu != 5 || qty < 1 || qty > MODBUS_MAX_READ_BITS)
            return MODBUS_EXCEPTION_ILLEGAL_DATA_VALUE;
        return 0;
    case MODBUS_FC_READ_INPUT_REGISTERS:
        if (pdu != 5 || qty < 1 || qty > MODBUS_MAX_READ_REGISTERS)
            return MODBUS_EXCEPTION_ILLEGAL_DATA_VALUE;
        return 0;
    case MODBUS_FC_WRITE_SINGLE_COIL:
        if (!writes)
            return MODBUS_EXCEPTION_ILLEGAL_FUNCTION;
        if (pdu != 5 || (qty != 0 && qty != 0xFF00))
            return MODBUS_EXCEPTION_ILLEGAL_DATA_VALUE;
        return 0;
    case MODBUS_FC_WRITE_MULTIPLE_COILS:
        if (!writes)
            return MODBUS_EXCEPTION_ILLEGAL_FUNCTION;
        if (pdu < 6 || qty < 1 || qty > MODBUS_MAX_WRITE_BITS ||
            req[12] != (qty + 7) / 8 || pdu != 6u + req[12])
            return MODBUS_EXCEPTION_ILLEGAL_DATA_VALUE;
        return 0;
    default:
        return MODBUS_EXCEPTION_ILLEGAL_FUNCTION;
    }
}

/* Answers the whole request in c->buf. Returns 0, or -1 when the reply
 * could not be sent whole (the caller closes). */
static int mb_answer(mb_conn *c, int64_t now)
{
    int exc = modbus_srv_refusal(c->buf, c->need, atomic_load(&M.writes));
    int rc;

    modbus_set_socket(M.ctx, c->fd);
    if (exc) {
        uint8_t rsp[MODBUS_SRV_EXCEPTION_SIZE];
        size_t n = modbus_srv_exception(c->buf, exc, rsp);
        ssize_t sent = send(c->fd, rsp, n, MSG_NOSIGNAL);
        if (sent >= 0 && (size_t)sent != n)
            errno = EMSGSIZE;
        rc = sent >= 0 && (size_t)sent == n ? (int)n : -1;
    } else {
        mb_fill(now);
        uint8_t paused = M.map->tab_bits[COIL_PAUSED];
        uint8_t draining = M.map->tab_bits[COIL_DRAINING];
        rc = modbus_reply(M.ctx, c->buf, (int)c->need, M.map);
        /* a valid write changed the mapping: apply it, sent or not */
        if (M.map->tab_bits[COIL_PAUSED] != paused) {
            jobs_set_paused(M.map->tab_bits[COIL_PAUSED]);
            log_action(paused ? "resume" : "pause", "modbus", 0, "%s by a Modbus "
                       "write", paused ? "resume" : "pause");
        }
        if (M.map->tab_bits[COIL_DRAINING] != draining) {
            jobs_set_draining(M.map->tab_bits[COIL_DRAINING]);
            log_action(draining ? "undrain" : "drain", "modbus", 0, "%s by a Modbus "
                       "write", draining ? "undrain" : "drain");
        }
    }
    modbus_set_socket(M.ctx, -1);
    if (rc < 0)
        log_debug("modbus: reply not sent: %s", modbus_strerror(errno));
    return rc < 0 ? -1 : 0;
}

/* --- connections ------------------------------------------------------- */

static void mb_conn_close(mb_conn *c, const char *why)
{
    log_debug("modbus: connection %d closed: %s", c->fd, why);
    close(c->fd);
    c->fd = -1;
    c->state = MB_FREE;
    M.nconns--;
}

static void mb_conn_reset(mb_conn *c)
{
    c->state = MB_HEADER_WAIT;
    c->have = 0;
    c->need = MB_HEADER;
}

/* Reads what the socket has of the current request, up to its end, and
 * answers it when whole: at most one request per call, so that one busy
 * peer does not starve the others (the rest stays in the socket and poll
 * reports it again). Closes c on EOF, error or a header that is not
 * Modbus TCP. */
static void mb_conn_readable(mb_conn *c, int64_t now)
{
    for (;;) {
        ssize_t n = recv(c->fd, c->buf + c->have, c->need - c->have, 0);
        if (n < 0 && errno == EINTR)
            continue;
        if (n < 0 && (errno == EAGAIN || errno == EWOULDBLOCK))
            return;
        if (n <= 0) {
            mb_conn_close(c, n == 0 ? (c->have ? "closed inside a frame" : "closed")
                                    : strerror(errno));
            return;
        }
        if (c->have == 0)
            c->frame_ms = now;
        c->have += (size_t)n;
        if (c->have < c->need)
            continue;
        if (c->state == MB_HEADER_WAIT) {
            const char *why;
            size_t need = modbus_srv_frame_size(c->buf, &why);
            if (need == 0) {
                mb_conn_close(c, why);
                return;
            }
            c->state = MB_BODY_WAIT;
            c->need = need;
            continue;
        }
        c->last_ms = now;
        if (mb_answer(c, now) < 0) {
            mb_conn_close(c, "reply not sent");
            return;
        }
        mb_conn_reset(c);
        return;
    }
}

static void mb_accept(int64_t now)
{
    for (;;) {
        int fd = accept4(M.listen_fd, NULL, NULL, SOCK_NONBLOCK | SOCK_CLOEXEC);
        if (fd < 0) {
            if (errno == EINTR || errno == ECONNABORTED)
                continue;
            if (errno != EAGAIN && errno != EWOULDBLOCK) {
                /* out of fds or memory: stop asking for a second */
                log_warn("modbus: accept");
                M.accept_after_ms = now + 1000;
            }
            return;
        }
        int cap = atomic_load(&M.max_conns);
        if (M.nconns >= cap || M.nconns >= MODBUS_SRV_MAX_CONNECTIONS) {
            log_debug("modbus: connection refused: %d open (modbus_max_connections)",
                      M.nconns);
            close(fd);
            continue;
        }
        mb_conn *c = NULL;
        for (int i = 0; i < MODBUS_SRV_MAX_CONNECTIONS && !c; i++)
            if (M.conns[i].state == MB_FREE)
                c = &M.conns[i];
        if (!c) {               /* cannot happen: nconns counts used slots */
            close(fd);
            continue;
        }
        int one = 1;
        setsockopt(fd, IPPROTO_TCP, TCP_NODELAY, &one, sizeof one);
        c->fd = fd;
        c->last_ms = now;
        mb_conn_reset(c);
        M.nconns++;
        log_debug("modbus: connection %d accepted (%d open)", fd, M.nconns);
    }
}

/* Closes connections past their deadline; returns ms until the next one. */
static int64_t mb_expire(int64_t now)
{
    int64_t next = MB_TICK_MS;
    for (int i = 0; i < MODBUS_SRV_MAX_CONNECTIONS; i++) {
        mb_conn *c = &M.conns[i];
        if (c->state == MB_FREE)
            continue;
        int64_t idle = c->last_ms + MODBUS_SRV_IDLE_TIMEOUT_S * 1000 - now;
        int64_t frame = c->have ? c->frame_ms + MODBUS_SRV_FRAME_TIMEOUT_S * 1000 - now
                                : INT64_MAX;
        if (frame <= 0) {
            mb_conn_close(c, "partial frame timed out");
            continue;
        }
        if (idle <= 0) {
            mb_conn_close(c, "idle");
            continue;
        }
        if (idle < next)
            next = idle;
        if (frame < next)
            next = frame;
    }
    return next;
}

static void *mb_main(void *arg)
{
    static struct pollfd pfd[2 + MODBUS_SRV_MAX_CONNECTIONS];
    static int slot[2 + MODBUS_SRV_MAX_CONNECTIONS];

    while (!atomic_load(&M.stopping)) {
        int64_t now = mb_now_ms();
        if (now >= M.next_tick_ms) {
            mb_tick(now);
            M.next_tick_ms = now + MB_TICK_MS;
        }
        int64_t wait = mb_expire(now);
        if (M.next_tick_ms - now < wait)
            wait = M.next_tick_ms - now;

        nfds_t n = 0;
        pfd[n++] = (struct pollfd){.fd = M.wake_fd, .events = POLLIN};
        int listening = now >= M.accept_after_ms;
        pfd[n++] = (struct pollfd){.fd = listening ? M.listen_fd : -1, .events = POLLIN};
        if (!listening && M.accept_after_ms - now < wait)
            wait = M.accept_after_ms - now;
        for (int i = 0; i < MODBUS_SRV_MAX_CONNECTIONS; i++) {
            if (M.conns[i].state == MB_FREE)
                continue;
            slot[n] = i;
            pfd[n++] = (struct pollfd){.fd = M.conns[i].fd, .events = POLLIN};
        }
        int rc = poll(pfd, n, wait < 0 ? 0 : (int)wait);
        if (rc < 0) {
            if (errno != EINTR) {
                log_warn("modbus: poll");
                usleep(100 * 1000);
            }
            continue;
        }
        now = mb_now_ms();
        if (pfd[0].revents) {
            uint64_t v;
            if (read(M.wake_fd, &v, sizeof v) < 0 && errno != EAGAIN)
                log_warn("modbus: wake-up fd");
        }
        for (nfds_t k = 2; k < n; k++)
            if (pfd[k].revents & (POLLIN | POLLHUP | POLLERR))
                mb_conn_readable(&M.conns[slot[k]], now);
        if (pfd[1].revents & POLLIN)
            mb_accept(now);
    }
    return arg;
}

/* --- start, reload, stop ------------------------------------------------- */

static void mb_release(void)
{
    for (int i = 0; i < MODBUS_SRV_MAX_CONNECTIONS; i++)
        if (M.conns[i].state != MB_FREE)
            mb_conn_close(&M.conns[i], "shutdown");
    if (M.listen_fd >= 0)
        close(M.listen_fd);
    if (M.wake_fd >= 0)
        close(M.wake_fd);
    M.listen_fd = M.wake_fd = -1;
    if (M.ctx)
        modbus_free(M.ctx);     /* its socket is -1: nothing to close */
    M.ctx = NULL;
    modbus_mapping_free(M.map);
    M.map = NULL;
}

int modbus_start(const config *cfg, int listen_fd, char *err, size_t errlen)
{
    if (!cfg->modbus[0] && listen_fd < 0)
        return 0;

    for (int i = 0; i < MODBUS_SRV_MAX_CONNECTIONS; i++) {
        M.conns[i].state = MB_FREE;
        M.conns[i].fd = -1;
    }
    M.nconns = 0;
    M.nsamples = 0;
    M.rays_per_s = 0;
    M.accept_after_ms = 0;
    atomic_store(&M.stopping, 0);
    modbus_reconfigure(cfg);
    snprintf(M.spool, sizeof M.spool, "%s", cfg->spool);

    if (listen_fd >= 0) {
        int fl = fcntl(listen_fd, F_GETFL);
        if (fl < 0 || fcntl(listen_fd, F_SETFL, fl | O_NONBLOCK) < 0) {
            snprintf(err, errlen, "modbus: passed socket: %s", strerror(errno));
            return -1;
        }
        M.listen_fd = listen_fd;
    } else if ((M.listen_fd = listen_tcp(cfg->modbus, "modbus", NULL, 0, err, errlen)) < 0) {
        return -1;
    }
    M.wake_fd = eventfd(0, EFD_NONBLOCK | EFD_CLOEXEC);
    /* the context only formats replies and sends them on a socket we set;
     * it never connects. A tiny response timeout: should a request that
     * libmodbus answers with a flush slip past modbus_srv_refusal, it
     * costs 1 us, not 0.5 s. */
    M.ctx = modbus_new_tcp("127.0.0.1", MODBUS_TCP_DEFAULT_PORT);
    M.map = modbus_mapping_new_start_address(0, COIL_COUNT, 0, DI_COUNT, 0, 0,
                                             0, IR_COUNT);
    if (M.wake_fd < 0 || !M.ctx || !M.map ||
        modbus_set_response_timeout(M.ctx, 0, 1) < 0) {
        snprintf(err, errlen, "modbus: cannot set up: %s", strerror(errno));
        goto fail;
    }
    M.start_ms = mb_now_ms();
    M.next_tick_ms = 0;
    int rc = pthread_create(&M.thread, NULL, mb_main, NULL);
    if (rc != 0) {
        snprintf(err, errlen, "modbus: thread: %s", strerror(rc));
        goto fail;
    }
    M.started = 1;
    if (listen_fd >= 0)
        log_info("modbus: serving on the socket passed by systemd%s",
                 atomic_load(&M.writes) ? ", writes allowed" : "");
    else
        log_info("modbus: listening on %s%s", cfg->modbus,
                 atomic_load(&M.writes) ? ", writes allowed" : "");
    return 0;

fail:
    if (listen_fd >= 0)
        M.listen_fd = -1;       /* the caller's */
    mb_release();
    return -1;
}

void modbus_reconfigure(const config *cfg)
{
    int cap = cfg->modbus_max_connections;
    if (cap < 1)
        cap = 1;
    if (cap > MODBUS_SRV_MAX_CONNECTIONS)
        cap = MODBUS_SRV_MAX_CONNECTIONS;
    atomic_store(&M.writes, cfg->modbus_writes ? 1 : 0);
    atomic_store(&M.max_conns, cap);
}

void modbus_stop(void)
{
    if (!M.started)
        return;
    atomic_store(&M.stopping, 1);
    uint64_t one = 1;
    if (write(M.wake_fd, &one, sizeof one) < 0)
        log_warn("modbus: waking the thread");
    pthread_join(M.thread, NULL);
    mb_release();
    M.started = 0;
}
