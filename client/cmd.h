/*
 * cmd.h -- the commands (cmd_*.c) and the command line they get, as
 * main.c parsed it.
 */
#ifndef CLIENT_CMD_H
#define CLIENT_CMD_H

#include <stddef.h>
#include <stdint.h>

#include "client/net.h"

typedef struct client_opts {
    int json, quiet, verbose;
    const char *output;             /* -o */
    const char *preview;            /* --preview */
    uint32_t spp, width, height;    /* 0: the scene's */
    int32_t depth;                  /* -1: the scene's */
    int32_t priority;
    const char *label;
    uint32_t tile;                  /* 0: server default */
    uint8_t pixel_type;             /* PROTO_PIXEL_* */
    uint8_t compression;            /* PROTO_COMPRESS_* */
    int detach;
    uint32_t state_mask;            /* list, cancel --state */
    int have_state;                 /* --state was given */
    const char *user;               /* list, cancel --user */
    int mine;                       /* list, cancel --mine */
    uint32_t limit;                 /* list, usage --limit, 0: none */
    int all, jobs;                  /* usage --all, --jobs */
    int64_t since_ms, until_ms;     /* usage --since, --until; 0: open */
    int64_t wait_busy_ms;           /* --wait-busy, --no-wait-busy */
    int64_t reconnect_ms;           /* --reconnect */
    int server_timeout_ms;          /* --server-timeout */
    int auth, auth_given;           /* --auth: PROTO_AUTH_* or AUTH_AUTO */
    int tls;                        /* --tls (or --ca) */
    const char *ca;                 /* --ca */
    int force_tcp;                  /* --tcp */
    const char *const *args;        /* positional arguments */
    int nargs;
} client_opts;

/*
 * The command line that picks job up again later, for a message: `tessera
 * [--server ADDR] fetch JOB -o OUT [--preview PNG]` (command "fetch", with
 * o's output, or OUT.exr without one) or `tessera [--server ADDR] wait
 * JOB`; --server when a was named (--server, $TESSERA_SERVER), each word
 * quoted for the shell where needed. Into buf (n bytes; cmd_fetch.c).
 */
void cmd_later(char *buf, size_t n, const char *command, uint64_t job,
               const client_opts *o, const net_addr *a);

/*
 * Connects, sends m, waits for want (cmd_jobs.c); a BUSY answer has it
 * all done again after a pause (--wait-busy: the request was not carried
 * out). A type the server's protocol version lacks is not sent: a clear
 * error and EX_PROTOCOL. On failure prints and returns the status; on
 * success returns 0 with *c open (net_close it) and r filled.
 */
int cmd_ask(const net_addr *a, net_conn **c, proto_msg *m, uint16_t want,
            proto_msg *r, uint64_t job);

/* A --since or --until DATE (cmd_usage.c): YYYY-MM-DD (its midnight),
 * YYYY-MM-DDTHH:MM[:SS] (a space for the T too), local time; now; or now
 * less a count of s, m, h, d or w ("now-7d", "-12h"), now_ms being Unix
 * ms. 0 with *ms set, or -1 with why saying what was expected. */
int cmd_usage_date(const char *s, int64_t now_ms, int64_t *ms, char *why,
                   size_t n);

/* Each returns the exit status. */
int cmd_submit(const client_opts *o, const net_addr *a);
int cmd_jobs_status(const client_opts *o, const net_addr *a);
int cmd_jobs_list(const client_opts *o, const net_addr *a);
int cmd_jobs_cancel(const client_opts *o, const net_addr *a);
int cmd_jobs_priority(const client_opts *o, const net_addr *a);
int cmd_jobs_admin(const client_opts *o, const net_addr *a);
int cmd_usage(const client_opts *o, const net_addr *a);
int cmd_wait(const client_opts *o, const net_addr *a);
int cmd_fetch(const client_opts *o, const net_addr *a);
int cmd_whoami(const client_opts *o, const net_addr *a);

#endif
