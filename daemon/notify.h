/*
 * notify.h -- what tesserad tells the service manager and takes from it
 * (notify.c): readiness, reload and stop notices, a one-line STATUS, the
 * watchdog, and listening sockets passed by socket activation.
 *
 * Everything here is a no-op when the daemon is not run by systemd (no
 * NOTIFY_SOCKET, no LISTEN_FDS): tesserad then binds its own listeners.
 * Called from the event loop thread only.
 */
#ifndef TESSERA_NOTIFY_H
#define TESSERA_NOTIFY_H

#include <stddef.h>
#include <stdint.h>

/* Listening sockets received from systemd, by role. A socket's role is
 * the name systemd gave it (FileDescriptorName=tcp, unix or modbus); an
 * unnamed one is a job listener of its family (AF_UNIX: unix, else tcp). */
typedef struct notify_fds {
    int n;                      /* sockets received; 0: not activated */
    int tcp_fd, unix_fd, modbus_fd;     /* -1 when not passed */
    char tcp_addr[300];         /* what they are bound to, for the logs */
    char unix_path[108];
    char modbus_addr[300];
} notify_fds;

/* Takes the sockets passed by socket activation (and unsets LISTEN_FDS so
 * nothing inherits them). Each must be a listening stream socket of the
 * family its role needs; it is made non-blocking and close-on-exec.
 * Returns 0 (out->n is 0 without socket activation), or -1 with err set
 * when a socket is not what its name says. */
int notify_listen_fds(notify_fds *out, char *err, size_t errlen);

/* Reads NOTIFY_SOCKET and the watchdog settings (WATCHDOG_USEC). Call once,
 * before anything else here. */
void notify_init(void);

/* Free-form start-up news ("recovering the spool"), sent as STATUS=. */
void notify_starting(const char *what);

/* READY=1 with a first STATUS: the spool is recovered and every listener
 * accepts connections. */
void notify_ready(void);

/* RELOADING=1 before re-reading the config; notify_reloaded() after it,
 * with failure NULL on success or the reason the old configuration was
 * kept (shown in STATUS until a reload succeeds). Both send READY=1. */
void notify_reloading(void);
void notify_reloaded(const char *failure);

/* STOPPING=1: the daemon is shutting down. */
void notify_stopping(void);

/* From the event loop, as often as it turns: pings the watchdog at half
 * its interval and refreshes STATUS about once a second (only sent when
 * the text changes). now_ms is jobs_now_ms(). */
void notify_tick(int64_t now_ms);

/* A job changed state or progress: STATUS is refreshed soon (rate
 * limited, so that a stream of tile events costs next to nothing). */
void notify_jobs_changed(int64_t now_ms);

#endif
