/*
 * client.h -- what the files of `tessera`, the command-line client, share.
 *
 * The client is a few layers, each in its own file:
 *   main.c        command line: options, help, dispatch to a command
 *   cmd_*.c       one command each (submit, jobs = status/list/cancel/
 *                 priority, wait, fetch)
 *   stream.c      one job's stream: IMAGE_INFO, TILE, PROGRESS, END, with
 *                 reconnect-and-ATTACH when the connection breaks
 *   output.c      the EXR being received: temporary file, writer, rename
 *   scene.c       the scene file and the mesh files it names (the upload)
 *   net.c         addresses, one connection, frames in and out (the codec
 *                 in proto/ does all encoding and decoding)
 *   progress.c    the progress bar on a terminal and the --json events
 *   jsonout.c     writing one JSON object per line on stdout
 *   client.c      errors and exit statuses, messages, clock, signals
 *
 * Nothing here is exported outside the client. Every fallible function
 * returns 0 / -1 (or NULL) and fills a client_err saying what went wrong,
 * where, and which exit status it leads to.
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
 * it gives up with EX_TEMPFAIL: long enough for a daemon restart. */
#define CLIENT_RECONNECT_MS     30000

/* A stream with PROGRESS hears from the daemon at least every 30 s
 * (PROTO_PROGRESS_MAX_S); this much silence means the link is dead. */
#define CLIENT_STREAM_SILENCE_MS    90000

/* Replies to ordinary requests; the scene check after SUBMIT_END may parse
 * a 1 GiB mesh, so it gets longer. */
#define CLIENT_REPLY_MS         60000
#define CLIENT_ACCEPT_MS        600000

/* --- errors, messages (client.c) ---------------------------------------- */

typedef struct client_err {
    int status;         /* exit status: EX_*, CLIENT_EX_* */
    int lost;           /* 1: the connection broke; reconnecting may help */
    char msg[1536];     /* for a person, without the "tessera: " prefix */
} client_err;

/* Fills e (status, printf message; lost = 0). */
void client_err_set(client_err *e, int status, const char *fmt, ...)
    __attribute__((format(printf, 3, 4)));

/* Puts printf text before, or after, e's message (truncating it). */
void client_err_prefix(client_err *e, const char *fmt, ...)
    __attribute__((format(printf, 2, 3)));
void client_err_append(client_err *e, const char *fmt, ...)
    __attribute__((format(printf, 2, 3)));

/* The exit status for an ERROR code from the server (NO_SUCH_JOB -> 66,
 * BAD_SCENE -> 65, BUSY -> 69, ...). */
int client_status_of_code(uint16_t code);

/* Fills e from a server ERROR: "the server refused: " messages keep the
 * server's own text, which already says where (file:line:col: path). */
void client_err_server(client_err *e, const proto_error *er);

/* Prints "tessera: MSG" on stderr (always, also with --quiet). */
void client_err_print(const client_err *e);

/* Quiet mode and JSON mode, set once by main. */
extern int client_quiet;
extern int client_json;

/* An informational line on stderr, "tessera: ...", unless quiet or json;
 * erases the progress bar first. */
void client_note(const char *fmt, ...) __attribute__((format(printf, 1, 2)));

/* A warning on stderr, "tessera: ...", unless quiet (also with --json,
 * whose stdout it leaves alone): reconnecting, retrying. */
void client_warn(const char *fmt, ...) __attribute__((format(printf, 1, 2)));

/* Milliseconds on the monotonic clock. */
int64_t client_now_ms(void);

/* Installs SIGINT/SIGTERM handlers (no SA_RESTART, so blocking calls
 * return EINTR) and ignores SIGPIPE. */
void client_signals_install(void);

/* The signal that interrupted us, or 0. */
int client_interrupted(void);

/* Sets e to "interrupted" with status 128 + signal; returns -1. */
int client_err_interrupted(client_err *e);

/* Reports a command's failure: the message on stderr and, with --json,
 * an "error" event (job 0: none). Returns e->status. */
int client_fail(const client_err *e, uint64_t job);

/* Length of the valid UTF-8 sequence at s (n > 0 bytes left), or 0 when
 * it is not valid (overlong, surrogate, above U+10FFFF, truncated). */
size_t client_utf8_seq(const unsigned char *s, size_t n);

/* Parses a job id: a decimal u64 > 0. Returns 0 or -1. */
int client_parse_job(const char *s, uint64_t *id);

/* A random non-zero 64-bit value from the kernel (getrandom, falling back
 * to /dev/urandom). Returns 0 or -1 with e set. */
int client_random_token(uint64_t *out, client_err *e);

/* --- the command line, as main.c parsed it --------------------------- */

typedef struct client_opts {
    int json, quiet;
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
    uint32_t state_mask;            /* list --state */
    const char *args[2];            /* positional arguments */
    int nargs;
} client_opts;

/* --- addresses and connections (net.c) ------------------------------- */

typedef struct net_addr {
    int is_unix;
    char path[108];                 /* Unix socket (sun_path's size) */
    char host[256], port[16];       /* TCP */
    char text[400];                 /* as given, for messages */
} net_addr;

/*
 * Parses a server address: anything containing '/' is a Unix socket path,
 * otherwise HOST:PORT, [V6]:PORT or HOST (port PROTO_TCP_PORT). Returns 0,
 * or -1 with e set (EX_USAGE).
 */
int net_addr_parse(const char *spec, net_addr *a, client_err *e);

/* The default: $TESSERA_SERVER, else PROTO_UNIX_PATH when it exists, else
 * 127.0.0.1:PROTO_TCP_PORT. Returns 0 or -1 (a bad $TESSERA_SERVER). */
int net_addr_default(net_addr *a, client_err *e);

typedef struct net_conn net_conn;

/*
 * Connects to a and does the handshake (HELLO, wait HELLO_OK). Returns the
 * connection, or NULL with e set: EX_UNAVAILABLE (lost = 1) when the
 * server cannot be reached or refuses for now (BUSY, SHUTDOWN),
 * EX_PROTOCOL for garbage, 128 + signal when interrupted.
 */
net_conn *net_open(const net_addr *a, client_err *e);

/*
 * Like net_open, but keeps trying with a growing back-off (0.2 s ... 5 s)
 * for up to budget_ms while the failure is one that may pass (e->lost).
 * Prints a note before waiting.
 */
net_conn *net_open_retry(const net_addr *a, int64_t budget_ms, client_err *e);

/* Closes the connection. NULL is a no-op. */
void net_close(net_conn *c);

/* A fresh non-zero tag for a request on c. */
uint32_t net_tag(net_conn *c);

/* The address as the user gave it, for messages. */
const char *net_where(const net_conn *c);

/*
 * Encodes m (checked by the codec) and writes it all. Returns 0, or -1
 * with e set: lost = 1 when the connection broke.
 */
int net_send(net_conn *c, const proto_msg *m, client_err *e);

/* Whether c can pass open files (the Unix socket, protocol version 2). */
int net_can_pass_files(const net_conn *c);

/* Like net_send, with the descriptors fds[n] passed along (SCM_RIGHTS)
 * with the frame's first byte: a SUBMIT with FILES (PROTOCOL.md 5.3).
 * c->out must hold nothing else (every send flushes it). */
int net_send_files(net_conn *c, const proto_msg *m, const int *fds, uint32_t n,
                   client_err *e);

/*
 * Receives one frame, waiting up to timeout_ms (-1: forever). Returns 1
 * with *m filled (views valid until the next net_recv on c), 0 on timeout,
 * or -1 with e set: lost = 1 when the connection closed or broke,
 * EX_PROTOCOL when the server sent a malformed frame or a client-only
 * type, 128 + signal when interrupted. The frame is decoded and checked by
 * proto_frame_decode before anything uses it.
 */
int net_recv(net_conn *c, proto_msg *m, int timeout_ms, client_err *e);

/*
 * Waits for the next frame, which must carry tag (or be an ERROR with tag
 * 0, which the server sends on its own). An ERROR fills e from the
 * server's message and returns -1; a frame of another tag is EX_PROTOCOL.
 * Returns 0 with *reply filled.
 */
int net_await(net_conn *c, uint32_t tag, proto_msg *reply, int timeout_ms,
              client_err *e);

/*
 * Sends request m (its tag set from net_tag) and waits for the answer with
 * that tag: a frame of type want or an ERROR. An ERROR fills e from the
 * server's message and returns -1; any other frame is EX_PROTOCOL. Returns
 * 0 with *reply filled (views valid until the next receive).
 */
int net_request(net_conn *c, proto_msg *m, uint16_t want, proto_msg *reply,
                int timeout_ms, client_err *e);

/* --- the scene and its attachments (scene.c) ------------------------- */

typedef struct scene_attachment {
    char name[PROTO_MAX_NAME + 1];  /* as the scene spells it */
    int fd;                         /* open for reading */
    uint64_t size;
} scene_attachment;

typedef struct scene_upload {
    char name[PROTO_MAX_NAME + 1];  /* the scene's file name, or "" */
    uint8_t *json;
    size_t json_len;
    uint32_t natt;
    scene_attachment att[PROTO_MAX_ATTACHMENTS];
} scene_upload;

/*
 * Reads the scene at path and opens every mesh file its mesh objects name
 * ("file"), relative to the scene's folder. Errors say where: EX_NOINPUT
 * for a file that cannot be read ("scene.json:12:9: objects[3].file:
 * cannot read "m.tmsh": No such file or directory"), EX_DATAERR for one
 * that cannot be sent (empty, too large, a name with '/'). A scene that is
 * not valid JSON is sent as it is: the server's parser reports it best.
 * On failure s holds nothing (scene_free is still allowed).
 */
int scene_load(scene_upload *s, const char *path, client_err *e);

/* Closes the files and frees the text. Safe on a zeroed struct. */
void scene_free(scene_upload *s);

/* Bytes of the whole upload: the JSON, then each attachment. */
uint64_t scene_upload_size(const scene_upload *s);

/* Whether the server may read s's attachments from its open files (a
 * SUBMIT with FILES): not when one lives on FUSE, which the server
 * refuses. */
int scene_passable(const scene_upload *s);

/* Copies n bytes of the upload from offset off into buf. Returns 0, or -1
 * with e set (EX_NOINPUT: a file shrank or could not be read). */
int scene_read(const scene_upload *s, uint64_t off, uint8_t *buf, size_t n,
               client_err *e);

/* --- the EXR being received (output.c) ------------------------------- */

typedef struct output output;

/*
 * Prepares to write path through a temporary file next to it
 * ("PATH.tmp.PID"), and checks now that the folder takes a new file, so a
 * job is not submitted for nothing. Returns NULL with e set (EX_CANTCREAT).
 */
output *output_new(const char *path, client_err *e);

/* Also writes an 8-bit sRGB PNG preview to png once the EXR is complete
 * (read back from the final file). */
int output_set_preview(output *o, const char *png, client_err *e);

/* Opens the temporary EXR with the header IMAGE_INFO describes. */
int output_begin(output *o, const proto_image_info *ii, client_err *e);

/* 1 once output_begin succeeded. */
int output_started(const output *o);

/* Writes one tile's chunk (already checked by proto_tile_check). A tile
 * written before is EX_PROTOCOL (the server must send each tile once). */
int output_put(output *o, uint32_t tx, uint32_t ty, const uint8_t *chunk,
               size_t len, client_err *e);

/* The bitmap of tiles written (ATTACH.have), its length, and the count. */
const uint8_t *output_have(const output *o, size_t *len);
uint32_t output_tiles_written(const output *o);

/* Finishes the file (every tile must be there) and renames it into place.
 * Returns 0, or -1 with e set; either way the temporary file is gone. */
int output_commit(output *o, client_err *e);

/* The final path. */
const char *output_path(const output *o);

/* Removes the temporary file (if any) and frees o. NULL is a no-op. */
void output_free(output *o);

/* --- one job's stream (stream.c) ------------------------------------- */

typedef struct stream_ctx {
    uint64_t job_id;
    uint32_t flags;                 /* PROTO_STREAM_* */
    uint32_t tag;                   /* of the request that opened it here */
    output *out;                    /* with TILES; not owned */
    int have_info, info_here;       /* IMAGE_INFO seen, and on this conn */
    proto_image_info info;
    int ended;
    uint8_t end_state;
    uint64_t end_rays, end_elapsed_ms;
    char end_message[PROTO_MAX_MESSAGE + 1];
} stream_ctx;

/* Starts tracking job's stream opened on tag; out (may be NULL) receives
 * the tiles when flags has TILES. */
void stream_init(stream_ctx *s, uint64_t job, uint32_t flags, uint32_t tag,
                 output *out);

/* Sends ATTACH for the stream on c with the tiles already written. */
int stream_attach(stream_ctx *s, net_conn *c, client_err *e);

/*
 * Receives the stream's frames on *c until END. When the connection
 * breaks, reconnects to a (net_open_retry) and ATTACHes again, declaring
 * the tiles already written, so no tile arrives twice and none is lost;
 * *c is then the new connection. Returns 0 once END has arrived (see
 * s->end_state), or -1 with e set.
 */
int stream_run(stream_ctx *s, net_conn **c, const net_addr *a, client_err *e);

/*
 * Turns an ended stream into the command's result: for DONE commits the
 * output (when there is one) and returns 0; FAILED and CANCELLED return
 * CLIENT_EX_FAILED / CLIENT_EX_CANCELLED. Prints the final line or JSON
 * event ("done", "failed", "cancelled").
 */
int stream_result(stream_ctx *s, client_err *e);

/*
 * The whole of `wait` and `fetch`: connects to a, ATTACHes to job with
 * flags (tiles go to out, which may be NULL without PROTO_STREAM_TILES),
 * follows the stream to END and returns stream_result's status, or -1 with
 * e set.
 */
int stream_follow(uint64_t job, uint32_t flags, output *out, const net_addr *a,
                  client_err *e);

/* --- progress display (progress.c) ----------------------------------- */

enum progress_mode { PROGRESS_OFF, PROGRESS_BAR, PROGRESS_JSON };

/* Picks the mode: JSON events with --json, a bar when stderr is a terminal
 * and not --quiet, else nothing. */
void progress_start(uint64_t job);

/* A PROGRESS frame; received = tiles written here (or UINT32_MAX when the
 * stream carries no tiles). Redraws at most 10 times a second. */
void progress_update(const proto_progress *p, uint32_t received);

/* A tile arrived: redraws the bar when due. */
void progress_tile(uint32_t received, uint32_t total);

/* Time passes without frames: keeps the ETA counting down. */
void progress_tick(void);

/* Draws the last state and ends the bar's line. */
void progress_finish(void);

/* Erases the bar so that a message can be printed; it comes back on the
 * next update. */
void progress_suspend(void);

/* --- JSON lines (jsonout.c) ------------------------------------------ */

/* Starts an object on stdout; with event non-NULL its first member is
 * "event": event. */
void jsonout_begin(const char *event);
void jsonout_u64(const char *key, uint64_t v);
void jsonout_i64(const char *key, int64_t v);
void jsonout_bool(const char *key, int v);
void jsonout_str(const char *key, const char *s, size_t len);
void jsonout_cstr(const char *key, const char *s);
/* Ends the object with a newline and flushes stdout. */
void jsonout_end(void);

/* --- commands (cmd_*.c): each returns the exit status ---------------- */

int cmd_submit(const client_opts *o, const net_addr *a);
int cmd_jobs_status(const client_opts *o, const net_addr *a);
int cmd_jobs_list(const client_opts *o, const net_addr *a);
int cmd_jobs_cancel(const client_opts *o, const net_addr *a);
int cmd_jobs_priority(const client_opts *o, const net_addr *a);
int cmd_wait(const client_opts *o, const net_addr *a);
int cmd_fetch(const client_opts *o, const net_addr *a);

#endif
