/*
 * conn.h -- a client connection (conn.c): its state, its input buffer, its
 * bounded output queue, and the table of every open connection.
 *
 * The daemon's network files depend on one another in one direction:
 * server.c (the event loop) -> request.c (frames and requests) ->
 * upload.c (submissions) -> stream.c (jobs streamed) -> conn.c (->
 * tls.c, which knows nothing of connections). Nothing here calls up.
 * Internal to
 * daemon/; everything here runs on the event loop's thread.
 */
#ifndef TESSERA_CONN_H
#define TESSERA_CONN_H

#include <stdint.h>
#include <sys/types.h>

#include "daemon/ident.h"
#include "daemon/jobs.h"
#include "daemon/spool.h"
#include "daemon/tls.h"
#include "proto/proto.h"

enum conn_state { C_HANDSHAKE, C_READY, C_UPLOAD };

/* TLS on a TCP connection (PROTOCOL.md 2): the first byte is looked at
 * (TLS, plain TSRP, or neither), then the handshake, then frames. */
enum conn_tls { CONN_PLAIN, CONN_TLS_SNIFF, CONN_TLS_HANDSHAKE, CONN_TLS_OPEN };

/* A connection-cap key: a user name, or "tcp:" and an IPv6 address. */
#define CONN_OWNER_MAX (PROTO_MAX_USER + 8)

typedef struct stream {
    job *j;
    uint64_t job_id;
    uint32_t flags;             /* PROTO_STREAM_* */
    uint32_t tag;               /* of the request that opened it */
    uint8_t *sent;              /* tiles the client has */
    uint32_t ntiles, nsent;
    uint32_t cursor;            /* tiles of the log's order looked at */
    int info_sent;
    int64_t last_progress_ms;
    uint32_t last_progress_done;
    uint8_t last_progress_state;
} stream;

typedef struct conn {
    uint64_t id;
    int fd;
    int is_unix;
    uint16_t version;           /* chosen at HELLO */
    enum conn_state state;
    char owner[CONN_OWNER_MAX];             /* the key of the per-owner connection cap
                                 * at accept: the user on the Unix socket,
                                 * "tcp:ADDR" on TCP */
    char peer[80];
    ident who;                  /* the user it acts as: on the Unix socket
                                 * from accept, on TCP from HELLO (until
                                 * then who.user is empty) */
    uint8_t *rbuf;
    size_t rlen, rcap;
    proto_buf out;
    int armed;                  /* the epoll events asked for */
    int closing;                /* close once out is flushed */
    int64_t drain_ms;           /* when the write side was shut after a
                                 * fatal error; input is discarded */
    stream streams[PROTO_MAX_STREAMS];
    int nstreams;
    /* upload */
    int upload_fd;
    uint64_t upload_total, upload_got;  /* bytes to come as DATA, and come */
    uint64_t upload_size;       /* of the whole upload file */
    uint32_t upload_tag;        /* DATA and SUBMIT_END must carry it */
    jobs_submission *pending;
    int awaiting;               /* submissions handed to intake */
    /* File descriptors received on the Unix socket (at most one set),
     * and where in the input they came: just past the last byte of the
     * recvmsg that carried them, which is inside the frame they belong to
     * (PROTOCOL.md 5.3). conn_input hands them to that frame as
     * frame_fds, the frame's handler takes them or they are closed. */
    uint64_t rx_total;          /* bytes received so far */
    int fds[PROTO_MAX_ATTACHMENTS];
    uint32_t nfds;
    uint64_t fds_at;
    int frame_fds[PROTO_MAX_ATTACHMENTS];
    uint32_t nframe_fds;
    int64_t created_ms, last_rx_ms;
    int64_t stall_ms;           /* output pending and no progress since */
    uint64_t stall_written;     /* bytes written since stall_ms */
    uint64_t tx_queued;         /* bytes ever queued for output */
    int again;                  /* the event loop pumps it again at once */
    int64_t upload_start_ms;    /* READY sent */
    /* TLS (a TCP listener with tls_cert and tls_key) */
    tls_session *tls;
    uint8_t tls_state;          /* enum conn_tls */
    uint8_t nsniffed;
    uint8_t sniffed[4];         /* the first bytes, while they may be TSRP */
    uint32_t tls_rd_want;       /* epoll events a blocked TLS read waits for */
    uint32_t tls_wr_want;       /* ... a blocked TLS write (or handshake) */
    int rx_again;               /* TLS holds input that epoll cannot see:
                                 * the event loop reads again */
    char fail[160];             /* why the connection broke, for the log */
    struct conn *next;
} conn;

/* --- the table of connections -------------------------------------- */

/* The epoll set that connections are armed in. */
void conn_setup(int ep);

/* The output budget of all connections (config output_budget, MiB). */
void conn_configure(int output_budget_mib);

/* Fills owner (the user on the Unix socket, "tcp:ADDR" on TCP), peer (a
 * name for the log) and, on the Unix socket, who (the peer's user; on TCP
 * who is left empty for HELLO) for an accepted socket. */
void conn_identify(int fd, int is_unix, const void *addr, unsigned addrlen,
                   char owner[CONN_OWNER_MAX], char peer[80], ident *who);

/* A new connection in HANDSHAKE for fd, registered and in the epoll set;
 * NULL (fd left open) when out of memory or epoll refuses. */
conn *conn_new(int fd, int is_unix, const char *owner, const char *peer,
               const ident *who);

/* Unregisters and frees c: its socket, buffers and parked descriptors. Its
 * streams and upload must be gone already (server.c closes them). */
void conn_free(conn *c);

conn *conn_first(void);                 /* then c->next */
conn *conn_by_id(uint64_t id);
int conn_is_live(const conn *c);        /* still in the table */
int conn_count(void);
int conn_count_owner(const char *owner);
uint32_t conn_count_users(void);        /* distinct users identified */
uint32_t conn_parked_fds(void);         /* passed, not yet claimed, all */

/* A job state as c's protocol version knows it: BLOCKED (version 3) is
 * QUEUED to versions 1 and 2 (PROTOCOL.md 11). */
uint8_t conn_state_shown(const conn *c, uint8_t state);

/* Closes n descriptors (passed files nobody took). */
void conn_close_fds(const int *fds, uint32_t n);

/* --- input ----------------------------------------------------------- */

/* recv into c->rbuf (and, on the Unix socket, the descriptors passed with
 * it, SCM_RIGHTS); on a TLS connection first the TLS handshake, then
 * SSL_read. Returns what recv returns (-1 with errno EAGAIN: wait for the
 * next event; EPROTO: close, c->fail says why), or -2 after queueing a
 * fatal error (the peer passed descriptors it may not, or spoke plain
 * TSRP to a TLS port). */
ssize_t conn_recv(conn *c);

/* Whether c's TLS session holds input epoll does not report: read again
 * without waiting for an event. (A read that waits for EPOLLOUT says so
 * in c->tls_rd_want.) */
int conn_rx_pending(const conn *c);

/* Whether c has TLS and its handshake is done / not done yet. */
int conn_is_tls(const conn *c);
int conn_tls_handshaking(const conn *c);

/* Ends c's sending side after its last output: TLS close_notify, then
 * shutdown(SHUT_WR). */
void conn_half_close(conn *c);

/* --- output ---------------------------------------------------------- */

/* Writes what the socket takes and arms EPOLLOUT for the rest, and EPOLLIN
 * while c's output is below PROTO_OUTPUT_SOFT_BYTES. Keeps the stall
 * clock (stall_ms: output pending without PROTO_STALL_PROGRESS_BYTES
 * written since) and gives a big emptied buffer back. -1 when the
 * connection died. */
int conn_flush(conn *c);

/* Whether c's requests may be read now (its output is below the soft
 * limit); request.c stops taking frames when not. */
int conn_reading(const conn *c);

/* Whether a stream may add a tile to c's output: below the stream
 * low-water mark, and all connections' output below the budget. */
int conn_stream_room(const conn *c);

/* Frees c's receive buffer if it is empty and no upload is under way. */
void conn_trim_input(conn *c);

/* Queues m on c. A message that does not fit the output cap means the
 * peer stopped reading long ago: c is marked closing. 0, or -1. */
int conn_send(conn *c, proto_msg *m);

/* Queues a whole frame encoded elsewhere for c's protocol version (the
 * accounting thread's USAGE_REPLY), bound as conn_send's. 0, or -1. */
int conn_send_frame(conn *c, const uint8_t *frame, size_t len);

/* Queues an ERROR for e (a fatal one closes c once the output is out), or
 * for code and msg with the code's default fatality. */
void conn_send_err(conn *c, uint32_t tag, uint64_t job_id, const proto_err *e);
void conn_send_error(conn *c, uint32_t tag, uint64_t job_id, uint16_t code,
                     const char *msg);

/* Queues a fatal ERROR whatever the code's default, and marks c closing. */
void conn_fatal(conn *c, uint32_t tag, uint16_t code, const char *msg);

#endif
