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
 * Work reaches the render threads through jobs.c, and usage reports the
 * accounting thread through ledger.c; their news comes back as events on
 * eventfds. Nothing here renders, validates scenes, reads the accounting
 * or fsyncs on the hot path.
 */
#define _GNU_SOURCE     /* accept4, struct ucred */
#include <arpa/inet.h>
#include <malloc.h>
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

#include "daemon/access.h"
#include "daemon/auth.h"
#include "daemon/conn.h"
#include "daemon/ident.h"
#include "daemon/quota.h"
#include "daemon/usage.h"
#include "daemon/request.h"
#include "daemon/stream.h"
#include "daemon/upload.h"
#include "daemon/daemon.h"
#include "daemon/jobs.h"
#include "daemon/ledger.h"
#include "daemon/listen.h"
#include "daemon/log.h"
#include "daemon/modbus.h"
#include "daemon/notify.h"
#include "daemon/server.h"
#include "daemon/tls.h"
#include "daemon/tokens.h"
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
    int ledger_fd;              /* usage reports answered (ledger.c) */
    int wake_armed;             /* wake_fd is in the epoll set */
    int64_t wake_rearm_ms;      /* when to put it back */
    int tcp_fd, unix_fd;
    int tcp_loopback;           /* tcp_fd is bound to a loopback address */
    int modbus_fd;              /* passed by systemd, or -1 */
    int stopping;
    int trim;                   /* memory was freed: give it back */
    int again;                  /* a connection has c->again set */
    spool *sp;
} S;

static void conn_close(conn *c, const char *why);

/* --- connections ------------------------------------------------------ */

/* Writes what the socket takes, handles requests that waited for the
 * output to drain, moves every stream of c forward and writes again. A
 * connection marked closing only flushes, and is closed once its output
 * (the final ERROR) is out. c may be freed on return. */
static void conn_pump(conn *c, int64_t now)
{
    if (conn_flush(c) < 0) {
        conn_close(c, c->fail[0] ? c->fail : "write failed");
        return;
    }
    if (!c->closing && !c->drain_ms && c->rlen >= PROTO_HEADER_SIZE &&
        conn_reading(c)) {
        request_input(c);
        conn_trim_input(c);
    }
    /* Streams refill the output to their low-water mark; while the socket
     * takes all of it at once, refill again (a fast reader would otherwise
     * wait for the next event), a few rounds a turn so one fast reader
     * cannot keep the loop to itself. */
    int dead = 0, round;
    c->again = 0;
    for (round = 0; round < 16 && !c->closing && c->nstreams; round++) {
        uint64_t queued = c->tx_queued;
        for (int k = 0; k < c->nstreams;)
            if (!stream_pump(c, k, now))
                k++;
        if ((dead = conn_flush(c) < 0))
            break;
        if (proto_buf_size(&c->out) > 0 || c->tx_queued == queued)
            break;      /* EPOLLOUT will call again, or nothing is new */
    }
    if (round == 16) {
        c->again = 1;   /* more to send: the loop comes back at once */
        S.again = 1;
    }
    if (dead || conn_flush(c) < 0) {
        conn_close(c, "write failed");
    } else if (c->closing && proto_buf_size(&c->out) == 0 && !c->drain_ms) {
        /* half-close and keep reading a moment: closing with unread input
         * would reset the connection and could destroy the ERROR in flight */
        conn_half_close(c);
        c->drain_ms = now;
    } else if (!c->closing && !c->drain_ms && conn_reading(c) && conn_rx_pending(c)) {
        /* TLS took more than one read's worth from the socket: epoll
         * will not say so, the loop reads again at once */
        c->rx_again = 1;
        S.again = 1;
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
    /* at most 16 reads a turn, and none while the replies are not read */
    for (int rounds = 0; rounds < 16 && !c->closing && conn_reading(c); rounds++) {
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
            conn_close(c, c->fail[0] ? c->fail : "read failed");
            return;
        }
        c->rlen += (size_t)r;
        c->rx_total += (uint64_t)r;
        request_input(c);
    }
    conn_trim_input(c);
    conn_pump(c, jobs_now_ms());
}

static void conn_close(conn *c, const char *why)
{
    if (!conn_is_live(c))
        return;
    log_debug("%s: connection closed: %s", c->peer, why);
    while (c->nstreams)
        stream_close(c, 0);
    upload_reset(c);
    conn_free(c);
    S.trim = 1;
}

/* Why a new connection of owner may not be admitted now, or NULL. The
 * table's last connection_reserve places are for owners who have a job
 * (and hold few connections), so a stranger filling the table cannot lock
 * them out of it. */
static const char *refusal(const char *owner)
{
    int n = conn_count(), max = S.cfg.max_connections;
    int reserve = S.cfg.connection_reserve < max ? S.cfg.connection_reserve : max - 1;
    if (S.stopping)
        return "the server is stopping";
    if (n >= max)
        return "too many connections; try again later";
    int mine = conn_count_owner(owner);
    quota q;        /* a TCP address's: the top-level value */
    quota_get(owner, &q);
    if (mine >= q.max_connections)
        return "too many connections from you; close some or try again later";
    if (n >= max - reserve &&
        (mine >= PROTO_RESERVE_PER_OWNER || !jobs_owner_has_job(owner)))
        return "too many connections; try again later";
    return NULL;
}

static void accept_on(int lfd, int is_unix)
{
    for (;;) {
        struct sockaddr_storage ss;
        socklen_t sl = sizeof ss;
        int fd = accept4(lfd, (struct sockaddr *)&ss, &sl, SOCK_NONBLOCK | SOCK_CLOEXEC);
        if (fd < 0) {
            if (errno == EMFILE || errno == ENFILE)
                log_warnx("accept: out of file descriptors (%d connections)",
                          conn_count());
            else if (errno != EAGAIN && errno != EWOULDBLOCK && errno != EINTR)
                log_warn("accept");
            return;
        }
        char owner[CONN_OWNER_MAX], peer[80];
        ident who;
        conn_identify(fd, is_unix, &ss, sl, owner, peer, &who);
        const char *why = refusal(owner);
        if (why) {
            /* a short, best-effort refusal, then close */
            log_debug("%s: refused: %s", peer, why);
            proto_buf b;
            proto_buf_init(&b, 0);
            proto_msg m = {.type = PROTO_ERROR};
            m.u.error.code = S.stopping ? PROTO_E_SHUTDOWN : PROTO_E_BUSY;
            m.u.error.fatal = 1;
            m.u.error.message = proto_str_from(why);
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
        conn *c = conn_new(fd, is_unix, owner, peer, &who);
        if (!c) {
            close(fd);
            continue;
        }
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
    if (e)
        S.trim = 1;     /* a scene checked or freed, at most once a second */
    while (e) {
        jobs_event *next = e->next;
        if (e->kind == JOBS_EV_CHANGED) {
            for (conn *c = conn_first(), *cn; c; c = cn) {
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

/* Sends the usage reports the accounting thread has answered, to the
 * connections still there. */
static void on_ledger_events(void)
{
    uint64_t v;
    ssize_t r = read(S.ledger_fd, &v, sizeof v);
    (void)r;
    int64_t now = jobs_now_ms();
    for (ledger_event *e = ledger_events_take(), *next; e; e = next) {
        next = e->next;
        conn *c = conn_by_id(e->conn_id);
        if (c && !c->closing) {
            if (e->err.code)
                conn_send_err(c, e->tag, 0, &e->err);
            else
                conn_send_frame(c, e->frame, e->len);
            conn_pump(c, now);
        }
        free(e);
    }
    S.trim = 1;     /* a report's buffers were freed */
}

/* --- timers ------------------------------------------------------------- */

static void on_tick(int64_t now)
{
    for (conn *c = conn_first(), *cn; c; c = cn) {
        cn = c->next;
        if (c->drain_ms) {
            if (now - c->drain_ms > 1000)
                conn_close(c, "closed after a fatal error");
            continue;
        }
        if (c->stall_ms && now - c->stall_ms > PROTO_WRITE_STALL_TIMEOUT_S * 1000) {
            conn_close(c, "the peer stopped reading (no write progress)");
            continue;
        }
        if (conn_tls_handshaking(c) &&
            now - c->created_ms > (int64_t)S.cfg.handshake_timeout * 1000) {
            /* no TSRP can reach it yet: the ERROR would not be TLS */
            conn_close(c, "no TLS handshake in time");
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
static char TAG_TCP, TAG_UNIX, TAG_WAKE, TAG_URGENT, TAG_SIG, TAG_LEDGER;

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
    jc.retention_s = c->retention;
    jc.fairshare_half_life_s = c->fairshare_half_life;
    jc.max_job_output = (uint64_t)c->max_job_output_mib << 20;
    jc.max_job_time_s = c->max_job_time;
    jc.spool_min_free = (uint64_t)c->spool_min_free_mib << 20;
    jc.scene_memory = (uint64_t)c->scene_memory_mib << 20;
    if (!jc.scene_memory) {     /* half the machine's memory */
        long pages = sysconf(_SC_PHYS_PAGES), psz = sysconf(_SC_PAGESIZE);
        jc.scene_memory = pages > 0 && psz > 0 ? (uint64_t)pages * (uint64_t)psz / 2
                                               : (uint64_t)4 << 30;
    }
    return jc;
}

/* Why the TCP listener cannot serve cfg's auth policy, or NULL: anonymous
 * clients only where only this host can connect. */
static const char *auth_refusal(const config *cfg)
{
    if ((cfg->auth & CONFIG_AUTH_NONE) && S.tcp_fd >= 0 && !S.tcp_loopback)
        return "auth: none (anonymous clients) is allowed only on a loopback "
               "listener, and the TCP socket is bound to another address";
    return NULL;
}

/* Hands the identity settings to the files that use them. */
static void auth_apply(const config *cfg)
{
    auth_configure(cfg->auth, cfg->munge_socket, tls_on());
    if (cfg->auth & CONFIG_AUTH_TOKEN)
        tokens_configure(cfg->users_file);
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
    const char *why = auth_refusal(&n);
    if (why || tls_configure(n.tls_cert, n.tls_key, err, sizeof err) < 0) {
        if (why)
            snprintf(err, sizeof err, "%s", why);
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
    quota_configure(&n);
    usage_configure(n.fairshare_half_life);
    request_configure(n.tile);
    access_configure(n.job_visibility);
    ident_configure(n.admin_group);     /* for connections from now on */
    auth_apply(&n);
    conn_configure(n.output_budget_mib);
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
    S.ledger_fd = -1;
    notify_init();

    raise_fd_limit();
    /* Buffers of 128 KiB and more are mapped and unmapped on their own,
     * at once; a fixed threshold also stops glibc from raising it after the
     * first big free, which would keep every later one in the heap. */
    mallopt(M_MMAP_THRESHOLD, 128 * 1024);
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
    S.tcp_loopback = S.tcp_fd >= 0 && listen_is_loopback(S.tcp_fd);
    const char *why = auth_refusal(cfg);
    if (why)
        fatalx(EX_USAGE, "%s (%s)", why, bound);
    if (tls_configure(cfg->tls_cert, cfg->tls_key, err, sizeof err) < 0)
        fatalx(EX_USAGE, "%s", err);
    auth_apply(cfg);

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
    S.ledger_fd = eventfd(0, EFD_NONBLOCK | EFD_CLOEXEC);
    S.ep = epoll_create1(EPOLL_CLOEXEC);
    if (S.sig_fd < 0 || S.wake_fd < 0 || S.urgent_fd < 0 || S.ledger_fd < 0 ||
        S.ep < 0)
        fatalx(EX_OSERR, "cannot set up the event loop: %s", strerror(errno));
    conn_setup(S.ep);
    conn_configure(cfg->output_budget_mib);
    quota_configure(cfg);
    usage_configure(cfg->fairshare_half_life);
    request_configure(cfg->tile);
    access_configure(cfg->job_visibility);
    ident_configure(cfg->admin_group);

    rt_error rerr;
    if (rt_device_init(cfg->embree_config, &rerr) < 0)
        fatalx(EX_USAGE, "embree_config: %s", rerr.msg);

    /* before the jobs: their recovery may record, and their ids and fair
     * share start from the accounting; without it the daemon runs on */
    (void)ledger_start(cfg->spool, S.ledger_fd, err, sizeof err);

    jobs_config jc = jobs_cfg_of(cfg);
    notify_starting("recovering the spool");
    if (jobs_start(S.sp, &jc, S.wake_fd, S.urgent_fd, err, sizeof err) < 0)
        fatalx(EX_SOFTWARE, "%s", err);
    if (modbus_start(&mcfg, S.modbus_fd, err, sizeof err) < 0)
        fatalx(EX_UNAVAILABLE, "%s", err);

    if ((S.tcp_fd >= 0 && ep_add(S.tcp_fd, &TAG_TCP) < 0) ||
        (S.unix_fd >= 0 && ep_add(S.unix_fd, &TAG_UNIX) < 0) ||
        ep_add(S.wake_fd, &TAG_WAKE) < 0 || ep_add(S.urgent_fd, &TAG_URGENT) < 0 ||
        ep_add(S.ledger_fd, &TAG_LEDGER) < 0 || ep_add(S.sig_fd, &TAG_SIG) < 0)
        fatalx(EX_OSERR, "epoll: %s", strerror(errno));

    char methods[32], tcp_info[80] = "";
    config_auth_text(cfg->auth, methods, sizeof methods);
    if (bound[0])
        snprintf(tcp_info, sizeof tcp_info, " (%sauth %s)", tls_on() ? "TLS, " : "",
                 methods);
    log_info("tesserad ready: %s%s%s%s%s, spool %s, %d workers, embree isa %s",
             bound[0] ? "tcp " : "", bound, tcp_info,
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
        if (S.again)
            timeout = 0;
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
            } else if (tag == &TAG_LEDGER) {
                on_ledger_events();
            } else if (tag == &TAG_SIG) {
                struct signalfd_siginfo si;
                while (read(S.sig_fd, &si, sizeof si) == (ssize_t)sizeof si) {
                    if (si.ssi_signo == SIGHUP) {
                        do_reload();
                    } else if (si.ssi_signo == SIGUSR1 || si.ssi_signo == SIGUSR2) {
                        /* the queue's hold, as Modbus's pause coil sets it */
                        jobs_set_paused(si.ssi_signo == SIGUSR1);
                        log_action(si.ssi_signo == SIGUSR1 ? "pause" : "resume",
                                   "signal", 0, "%s by SIG%s from pid %u",
                                   si.ssi_signo == SIGUSR1 ? "pause" : "resume",
                                   si.ssi_signo == SIGUSR1 ? "USR1" : "USR2",
                                   (unsigned)si.ssi_pid);
                    } else {
                        log_info("signal %u: shutting down", si.ssi_signo);
                        S.stopping = 1;
                    }
                }
            } else {
                conn *c = tag;
                /* c may have been closed by an earlier event of this batch */
                if (!conn_is_live(c))
                    continue;
                if ((evs[i].events & (EPOLLIN | EPOLLHUP | EPOLLERR)) ||
                    ((evs[i].events & EPOLLOUT) && c->tls_rd_want))
                    conn_readable(c);
                else if (evs[i].events & EPOLLOUT)
                    conn_pump(c, jobs_now_ms());
            }
        }
        int64_t now = jobs_now_ms();
        if (S.again) {
            /* fast readers whose turn ended with more to send */
            S.again = 0;
            for (conn *c = conn_first(), *cn; c; c = cn) {
                cn = c->next;
                if (c->rx_again) {
                    c->rx_again = 0;
                    conn_readable(c);   /* pumps too */
                } else if (c->again) {
                    conn_pump(c, now);
                }
            }
        }
        if (!S.wake_armed && now >= S.wake_rearm_ms)
            wake_arm(1, 0);     /* events since then fire at once */
        if (now - last_tick >= TICK_MS) {
            on_tick(now);
            last_tick = now;
        }
        if (now - last_expire >= 1000) {
            if (jobs_expire(now) > 0)
                S.trim = 1;
            last_expire = now;
            if (S.trim) {
                /* what closed connections, expired jobs, finished scenes
                 * and refused uploads freed goes back to the system
                 * (glibc keeps freed heap otherwise) */
                malloc_trim(0);
                S.trim = 0;
            }
        }
        notify_tick(now);
    }

    /* stop: tell clients, stop the workers (the tiles they finish are kept) */
    notify_stopping();
    for (conn *c = conn_first(), *cn; c; c = cn) {
        cn = c->next;
        conn_send_error(c, 0, 0, PROTO_E_SHUTDOWN, "the server is stopping");
        conn_flush(c);
        conn_close(c, "shutdown");
    }
    modbus_stop();
    jobs_stop();
    ledger_stop();              /* after the jobs: writes their last rows */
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
    close(S.ledger_fd);
    close(S.sig_fd);
    spool_close(S.sp);
    stream_fini();
    tls_fini();
    log_info("tesserad stopped");
    return status;
}
