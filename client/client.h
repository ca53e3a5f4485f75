/*
 * client.h -- the plumbing every file of `tessera`, the command-line
 * client, shares (client.c): errors and the exit statuses they lead to,
 * the clock, signals, job ids, random tokens, UTF-8.
 *
 * The client is a few layers, each in its own file; a file includes the
 * headers of the layers below it and never one above, so calls run one
 * way (main.c down to client.c):
 *   main.c        command line: options, help, dispatch to a command
 *   cmd_*.c       one command each (submit, jobs = status/list/cancel/
 *                 priority/admin, usage, wait, fetch, whoami); cmd.h
 *   stream.c      one job's stream: IMAGE_INFO, TILE, PROGRESS, END, with
 *                 reconnect-and-ATTACH when the connection breaks
 *   output.c      the EXR being received: temporary file, writer, rename
 *   scene.c       the scene file and the mesh files it names (the upload)
 *   net.c         addresses, one connection, frames in and out, keep-alive
 *                 PING, waiting for a busy server (the codec in proto/ does
 *                 all encoding and decoding)
 *   auth.c, tls.c the credentials the HELLO carries (munge, a token), and
 *                 TLS with the server's certificate checked: net.c's helpers
 *   backoff.c     pauses that grow, with jitter, within a time budget
 *   ui.c          what the user sees: modes (-q, --json, -v), messages on
 *                 stderr, the progress bar, JSON lines on stdout
 *   client.c      errors and exit statuses, clock, signals (this header)
 *
 * Nothing here is exported outside the client. Every fallible function
 * returns 0 / -1 (or NULL) and fills a client_err saying what went wrong,
 * where, and which exit status it leads to. client.c calls nothing else
 * of the client.
 */
#ifndef CLIENT_CLIENT_H
#define CLIENT_CLIENT_H

#include <stddef.h>
#include <stdint.h>
#include <sysexits.h>

#include "proto/proto.h"

#define CLIENT_VERSION      "0.1.0"
#define CLIENT_SOFTWARE     "tessera " CLIENT_VERSION

/* Exit statuses beyond sysexits.h (EX_USAGE, EX_DATAERR, ...). */
#define CLIENT_EX_FAILED        1       /* the job failed */
#define CLIENT_EX_CANCELLED     2       /* the job was cancelled */
#define CLIENT_EX_INTERRUPTED   130     /* SIGINT (128 + 2) */

/* How long the client keeps trying to get a broken connection back before
 * it gives up with EX_TEMPFAIL (--reconnect): long enough for a daemon
 * restart. */
#define CLIENT_RECONNECT_MS     30000

/* How long the server may stay silent while the client waits for it before
 * the connection counts as lost (--server-timeout): the client sends PING
 * at half of it, so only a stopped or unreachable server stays silent. */
#define CLIENT_SERVER_TIMEOUT_MS    20000

/* How long a server that answers BUSY (its connections, its queue in all)
 * is asked again before the client gives up with EX_UNAVAILABLE
 * (--wait-busy): a burst of other users' work passes in this time. */
#define CLIENT_WAIT_BUSY_MS     60000

/* Replies to ordinary requests; the scene check after SUBMIT_END may parse
 * a 1 GiB mesh, so it gets longer. */
#define CLIENT_REPLY_MS         60000
#define CLIENT_ACCEPT_MS        600000

/* --- errors, clock, signals (client.c) ------------------------------------ */

typedef struct client_err {
    int status;         /* exit status: EX_*, CLIENT_EX_* */
    int lost;           /* 1: the connection broke; reconnecting may help */
    uint16_t code;      /* the server's ERROR code (PROTO_E_*), or 0 */
    char msg[1536];     /* for a person, without the "tessera: " prefix */
} client_err;

/* Fills e (status, printf message; lost = 0, code = 0). */
void client_err_set(client_err *e, int status, const char *fmt, ...)
    __attribute__((format(printf, 3, 4)));

/* Puts printf text before, or after, e's message (truncating it). */
void client_err_prefix(client_err *e, const char *fmt, ...)
    __attribute__((format(printf, 2, 3)));
void client_err_append(client_err *e, const char *fmt, ...)
    __attribute__((format(printf, 2, 3)));

/* The exit status for an ERROR code from the server (NO_SUCH_JOB -> 66,
 * BAD_SCENE -> 65, BUSY and LIMIT -> 69, ...). */
int client_status_of_code(uint16_t code);

/* Fills e from a server ERROR (e->code is its code): messages keep the
 * server's own text, which already says where (file:line:col: path). A
 * fatal BUSY, SHUTDOWN or TIMEOUT sets e->lost: the server closes, and a
 * new connection may do better. */
void client_err_server(client_err *e, const proto_error *er);

/* Milliseconds on the monotonic clock. */
int64_t client_now_ms(void);

/* Installs SIGINT/SIGTERM handlers (no SA_RESTART, so blocking calls
 * return EINTR) and ignores SIGPIPE. */
void client_signals_install(void);

/* The signal that interrupted us, or 0. */
int client_interrupted(void);

/* Sets e to "interrupted" with status 128 + signal; returns -1. */
int client_err_interrupted(client_err *e);

/* Length of the valid UTF-8 sequence at s (n > 0 bytes left), or 0 when
 * it is not valid (overlong, surrogate, above U+10FFFF, truncated). */
size_t client_utf8_seq(const unsigned char *s, size_t n);

/* s as one word for a POSIX shell, into buf (n bytes, truncating): as it
 * is when made of safe characters only, else in single quotes. */
void client_shell_word(char *buf, size_t n, const char *s);

/* Parses a job id: a decimal u64 > 0. Returns 0 or -1. */
int client_parse_job(const char *s, uint64_t *id);

/* A random non-zero 64-bit value from the kernel (getrandom, falling back
 * to /dev/urandom). Returns 0 or -1 with e set. */
int client_random_token(uint64_t *out, client_err *e);

#endif
