/*
 * net.h -- the client's side of a connection (net.c): server addresses,
 * connecting with the handshake, and frames in and out.
 */
#ifndef CLIENT_NET_H
#define CLIENT_NET_H

#include <stdint.h>

#include "client/auth.h"
#include "client/backoff.h"
#include "client/client.h"
#include "proto/proto.h"

/* A server: where it is, and how patient the client is with it. */
typedef struct net_addr {
    int is_unix;
    char path[108];                 /* Unix socket (sun_path's size) */
    char host[256], port[16];       /* TCP */
    char text[400];                 /* as given, for messages */
    int named;                      /* by --server or $TESSERA_SERVER */
    int64_t busy_ms;                /* --wait-busy: ask a BUSY server again
                                     * for this long; 0: never */
    int64_t reconnect_ms;           /* --reconnect: get a broken connection
                                     * back within this */
    int timeout_ms;                 /* --server-timeout: this much silence
                                     * means the server is gone; 0: never */
    /* TCP only */
    int tls;                        /* --tls, $TESSERA_TLS=1, or a --ca */
    char ca[400];                   /* --ca, $TESSERA_CA: a PEM file, or
                                     * sha256:HEX; "": the system's CAs */
    int auth;                       /* --auth, $TESSERA_AUTH: PROTO_AUTH_*,
                                     * or AUTH_AUTO (auth_choose) */
    int force_tcp;                  /* --tcp, $TESSERA_TCP=1: never the
                                     * Unix socket in place of loopback */
} net_addr;

/* Who the server took the client to be (HELLO_OK, version 4). */
typedef struct net_ident {
    char user[PROTO_MAX_USER + 1];  /* "" from a server before version 4 */
    int64_t uid;                    /* -1: none known */
    uint8_t auth;                   /* PROTO_OWNER_* */
    int admin;
} net_ident;

/*
 * Parses a server address: anything containing '/' is a Unix socket path,
 * otherwise HOST:PORT, [V6]:PORT or HOST (port PROTO_TCP_PORT). The
 * patience is the default (CLIENT_WAIT_BUSY_MS ...), TLS off, --auth
 * AUTH_AUTO; named is 1. Returns 0, or -1 with e set (EX_USAGE).
 */
int net_addr_parse(const char *spec, net_addr *a, client_err *e);

/* The default: $TESSERA_SERVER, else PROTO_UNIX_PATH when it exists, else
 * 127.0.0.1:PROTO_TCP_PORT (these two with named = 0). Returns 0 or -1 (a
 * bad $TESSERA_SERVER). */
int net_addr_default(net_addr *a, client_err *e);

/*
 * Waiting out a busy server: e holds a BUSY refusal (e->code). The first
 * call of a wait says once, unless --quiet, that the server is busy and
 * for how long the client waits; each call sleeps the next back-off pause
 * (backoff.h) and returns 0: send the same request again (on a new
 * connection when e->lost). Once a->busy_ms is spent (at once with 0) it
 * returns -1 with e kept as the refusal (EX_UNAVAILABLE), or with e set
 * when a signal ends the pause. A zeroed net_busy starts a wait.
 */
typedef struct net_busy {
    int started;
    backoff b;
} net_busy;
int net_busy_wait(net_busy *w, const net_addr *a, client_err *e);

typedef struct net_conn net_conn;

/*
 * Connects to a and does the handshake (TLS when a->tls, then HELLO with
 * the credentials of auth.c, wait HELLO_OK). A loopback TCP address of
 * this host is reached through the daemon's Unix socket when that is
 * there ($TESSERA_SOCKET, or PROTO_UNIX_PATH for the default port) and
 * a->force_tcp is not set. A server that refuses the connection with BUSY
 * is asked again (net_busy_wait). Returns the connection, or NULL with e
 * set: EX_UNAVAILABLE (lost = 1) when the server cannot be reached or
 * refuses for now (BUSY, SHUTDOWN), EX_NOPERM when authentication is
 * refused or the server's certificate fails, EX_PROTOCOL for garbage,
 * 128 + signal when interrupted.
 */
net_conn *net_open(const net_addr *a, client_err *e);

/*
 * Gets a broken connection back: connects and does the handshake, and
 * keeps trying with a growing back-off (0.2 s ... 5 s) for up to
 * budget_ms while the failure is one that may pass (e->lost: unreachable,
 * BUSY, SHUTDOWN). Prints a note before each pause.
 */
net_conn *net_open_retry(const net_addr *a, int64_t budget_ms, client_err *e);

/* Closes the connection. NULL is a no-op. */
void net_close(net_conn *c);

/* A fresh non-zero tag for a request on c. */
uint32_t net_tag(net_conn *c);

/* The address as the user gave it, for messages. */
const char *net_where(const net_conn *c);

/* Who the server says the client is; the transport ("unix", "tcp" or
 * "tls", with the TLS version and cipher in *detail, else ""); the
 * server's software and the protocol version chosen. */
const net_ident *net_who(const net_conn *c);
const char *net_transport(const net_conn *c, const char **detail);
const char *net_software(const net_conn *c);
unsigned net_version(const net_conn *c);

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
 * Whether c may send PING to a quiet server while it waits (on after the
 * handshake). Off from a SUBMIT until its READY (or other answer) has
 * come and, after READY, until SUBMIT_END has been sent: the protocol
 * allows no other frame then (PROTOCOL.md 5.1). The server timeout holds
 * either way.
 */
void net_keepalive(net_conn *c, int on);

/*
 * Receives one frame, waiting up to timeout_ms (-1: forever). Returns 1
 * with *m filled (views valid until the next net_recv on c), 0 on timeout,
 * or -1 with e set: lost = 1 when the connection closed or broke, or when
 * nothing at all arrived for the server timeout (a->timeout_ms; a PING
 * goes out at half of it, see net_keepalive), EX_PROTOCOL when the server
 * sent a malformed frame or a client-only type, 128 + signal when
 * interrupted. The frame is decoded and checked by proto_frame_decode
 * before anything uses it. The PONG of the keep-alive PING is consumed
 * here.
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

#endif
