/*
 * notify.c -- tesserad and the service manager (see notify.h).
 *
 * Owns the sd_notify(3) messages (READY, RELOADING, STOPPING, STATUS,
 * WATCHDOG) and the intake of socket-activated listeners
 * (sd_listen_fds_with_names(3)). It does not own the listeners once taken
 * (server.c does) nor the job table it summarises (jobs.c).
 *
 * sd_notify() returns 0 when NOTIFY_SOCKET is unset: that is the normal
 * case outside systemd, not an error. A real send failure is logged once
 * and otherwise ignored: the daemon serves jobs whether or not anyone
 * listens to its news.
 */
#define _GNU_SOURCE
#include <errno.h>
#include <fcntl.h>
#include <netdb.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/socket.h>
#include <sys/un.h>
#include <time.h>
#include <unistd.h>

#include <systemd/sd-daemon.h>

#include "daemon/jobs.h"
#include "daemon/log.h"
#include "daemon/notify.h"

/* STATUS is recomputed at most this often on job events, and at least
 * this often from the tick (if it changed). */
#define STATUS_MIN_MS   200
#define STATUS_MAX_MS   1000

static struct {
    int enabled;                /* NOTIFY_SOCKET is set */
    int warned;                 /* a send failure was logged */
    int ready;                  /* READY=1 went out: STATUS shows jobs */
    uint64_t watchdog_ms;       /* ping interval (half WATCHDOG_USEC), 0: off */
    int64_t last_ping_ms;
    int64_t last_status_ms;
    int status_dirty;
    char status[512];           /* last STATUS sent */
    char note[320];             /* appended to STATUS: last reload failure */
} N;

/* Sends state (newline-separated assignments) if anyone listens. */
static void send_state(const char *state)
{
    if (!N.enabled)
        return;
    int r = sd_notify(0, state);
    if (r < 0 && !N.warned) {
        N.warned = 1;
        log_warnx("sd_notify: %s (further failures are not logged)", strerror(-r));
    }
}

static int64_t mono_ms(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (int64_t)ts.tv_sec * 1000 + ts.tv_nsec / 1000000;
}

/* The one-line summary: "2 queued, 1 running, 41% of job 17". */
static void status_text(char *buf, size_t len)
{
    jobs_counts c;
    jobs_counts_get(&c);
    int n = snprintf(buf, len, "%u queued, %u running", c.queued, c.running);
    if (c.running_job && n >= 0 && (size_t)n < len)
        n += snprintf(buf + n, len - (size_t)n, ", %u%% of job %llu",
                      c.running_permille / 10, (unsigned long long)c.running_job);
    if (c.paused && n >= 0 && (size_t)n < len)
        n += snprintf(buf + n, len - (size_t)n, "; paused");
    if (c.draining && n >= 0 && (size_t)n < len)
        n += snprintf(buf + n, len - (size_t)n, "; draining");
    if (N.note[0] && n >= 0 && (size_t)n < len)
        snprintf(buf + n, len - (size_t)n, "; %s", N.note);
}

/* Recomputes STATUS and sends it when the text changed. With extra (may be
 * NULL), the assignments in it go out in the same message. */
static void status_refresh(int64_t now, const char *extra)
{
    char text[sizeof N.status], msg[sizeof N.status + 64];
    N.last_status_ms = now;
    N.status_dirty = 0;
    status_text(text, sizeof text);
    if (!extra && !strcmp(text, N.status))
        return;
    snprintf(N.status, sizeof N.status, "%s", text);
    snprintf(msg, sizeof msg, "%s%sSTATUS=%s", extra ? extra : "",
             extra ? "\n" : "", text);
    send_state(msg);
}

void notify_init(void)
{
    uint64_t usec = 0;
    memset(&N, 0, sizeof N);
    N.enabled = getenv("NOTIFY_SOCKET") != NULL;
    /* > 0 only when WATCHDOG_USEC is set and WATCHDOG_PID (if set) is us */
    if (sd_watchdog_enabled(0, &usec) > 0 && usec > 0) {
        N.watchdog_ms = usec / 2000;
        if (N.watchdog_ms == 0)
            N.watchdog_ms = 1;
        log_info("watchdog: %llu ms, pinging every %llu ms",
                 (unsigned long long)(usec / 1000), (unsigned long long)N.watchdog_ms);
    }
}

void notify_starting(const char *what)
{
    char msg[256];
    snprintf(msg, sizeof msg, "STATUS=%s", what);
    send_state(msg);
    if (N.watchdog_ms) {    /* start-up steps between loop turns */
        send_state("WATCHDOG=1");
        N.last_ping_ms = mono_ms();
    }
}

void notify_ready(void)
{
    N.ready = 1;
    if (N.enabled)
        status_refresh(mono_ms(), N.watchdog_ms ? "READY=1\nWATCHDOG=1" : "READY=1");
    N.last_ping_ms = mono_ms();
}

void notify_reloading(void)
{
    char msg[96];
    snprintf(msg, sizeof msg, "RELOADING=1\nSTATUS=reloading the configuration\n"
             "MONOTONIC_USEC=%llu", (unsigned long long)mono_ms() * 1000ull);
    send_state(msg);
    N.status[0] = '\0';         /* the next refresh sends the summary again */
}

void notify_reloaded(const char *failure)
{
    if (failure)
        snprintf(N.note, sizeof N.note, "last reload failed: %s", failure);
    else
        N.note[0] = '\0';
    if (N.enabled)
        status_refresh(mono_ms(), "READY=1");
}

void notify_stopping(void)
{
    send_state("STOPPING=1\nSTATUS=stopping: finishing the tiles being rendered");
    N.ready = 0;
}

void notify_tick(int64_t now_ms)
{
    if (!N.enabled)
        return;
    if (N.watchdog_ms) {
        /* the loop's own clock would do, but the watchdog is about real
         * time: a wedged loop must not look alive */
        int64_t m = mono_ms();
        if (m - N.last_ping_ms >= (int64_t)N.watchdog_ms) {
            send_state("WATCHDOG=1");
            N.last_ping_ms = m;
        }
    }
    if (N.ready && (now_ms - N.last_status_ms >= STATUS_MAX_MS ||
                    (N.status_dirty && now_ms - N.last_status_ms >= STATUS_MIN_MS)))
        status_refresh(now_ms, NULL);
}

void notify_jobs_changed(int64_t now_ms)
{
    if (!N.enabled || !N.ready)
        return;
    if (now_ms - N.last_status_ms >= STATUS_MIN_MS)
        status_refresh(now_ms, NULL);
    else
        N.status_dirty = 1;     /* notify_tick sends it */
}

/* --- socket activation ------------------------------------------------ */

/* Writes what fd is bound to ("127.0.0.1:7411", "[::1]:7411", a path). */
static void describe(int fd, char *buf, size_t len)
{
    struct sockaddr_storage ss;
    socklen_t sl = sizeof ss;
    snprintf(buf, len, "fd %d", fd);
    if (getsockname(fd, (struct sockaddr *)&ss, &sl) < 0)
        return;
    if (ss.ss_family == AF_UNIX) {
        const struct sockaddr_un *su = (const struct sockaddr_un *)&ss;
        if (sl > offsetof(struct sockaddr_un, sun_path) && su->sun_path[0])
            snprintf(buf, len, "%.*s",
                     (int)(sl - offsetof(struct sockaddr_un, sun_path)), su->sun_path);
        return;
    }
    char h[INET6_ADDRSTRLEN] = "?", p[8] = "?";
    if (getnameinfo((struct sockaddr *)&ss, sl, h, sizeof h, p, sizeof p,
                    NI_NUMERICHOST | NI_NUMERICSERV) == 0)
        snprintf(buf, len, ss.ss_family == AF_INET6 ? "[%s]:%s" : "%s:%s", h, p);
}

/* A TCP listener: a listening stream socket of AF_INET or AF_INET6. */
static int is_inet_listener(int fd)
{
    return sd_is_socket_inet(fd, AF_UNSPEC, SOCK_STREAM, 1, 0) > 0;
}

static int is_unix_listener(int fd)
{
    return sd_is_socket_unix(fd, SOCK_STREAM, 1, NULL, 0) > 0;
}

int notify_listen_fds(notify_fds *out, char *err, size_t errlen)
{
    char **names = NULL;
    int rc = -1;

    memset(out, 0, sizeof *out);
    out->tcp_fd = out->unix_fd = out->modbus_fd = -1;
    int n = sd_listen_fds_with_names(1, &names);
    if (n < 0) {
        snprintf(err, errlen, "socket activation: %s", strerror(-n));
        return -1;
    }
    for (int i = 0; i < n; i++) {
        int fd = SD_LISTEN_FDS_START + i;
        const char *name = names && names[i] ? names[i] : "unknown";
        struct slot {
            const char *role;
            int *fd;
            char *addr;
            size_t addrlen;
            int is_unix;
        } slots[] = {
            {"tcp", &out->tcp_fd, out->tcp_addr, sizeof out->tcp_addr, 0},
            {"unix", &out->unix_fd, out->unix_path, sizeof out->unix_path, 1},
            {"modbus", &out->modbus_fd, out->modbus_addr, sizeof out->modbus_addr, 0},
        }, *sl = NULL;
        for (size_t k = 0; k < sizeof slots / sizeof slots[0]; k++)
            if (!strcmp(name, slots[k].role))
                sl = &slots[k];
        if (!sl)                /* unnamed: a job listener of its family */
            sl = is_unix_listener(fd) ? &slots[1] : &slots[0];
        if (sl->is_unix ? !is_unix_listener(fd) : !is_inet_listener(fd)) {
            snprintf(err, errlen, "socket activation: fd %d (\"%s\") is not a "
                     "listening %s stream socket", fd, name,
                     sl->is_unix ? "AF_UNIX" : "AF_INET or AF_INET6");
            goto out;
        }
        if (*sl->fd >= 0) {
            snprintf(err, errlen, "socket activation: more than one %s socket "
                     "(fds %d and %d); tesserad serves one of each", sl->role,
                     *sl->fd, fd);
            goto out;
        }
        /* systemd hands them over blocking; the loop accepts until EAGAIN */
        int fl = fcntl(fd, F_GETFL);
        if (fl < 0 || fcntl(fd, F_SETFL, fl | O_NONBLOCK) < 0 ||
            fcntl(fd, F_SETFD, FD_CLOEXEC) < 0) {
            snprintf(err, errlen, "socket activation: fd %d: %s", fd, strerror(errno));
            goto out;
        }
        *sl->fd = fd;
        describe(fd, sl->addr, sl->addrlen);
        log_info("socket activation: %s listener %s (fd %d, \"%s\")", sl->role,
                 sl->addr, fd, name);
    }
    out->n = n;
    rc = 0;
out:
    if (names)
        for (int i = 0; i < n; i++)
            free(names[i]);
    free(names);
    return rc;
}
