/*
 * tls.h -- the client's side of TLS (tls.c), with OpenSSL 3: TLS 1.2 or
 * later to the server, whose certificate is checked against a CA file
 * (with the host name or IP address the user gave), a pinned SHA-256
 * fingerprint, or the system's CAs (PROTOCOL.md 2).
 *
 * Knows nothing of TSRP and does not wait: net.c owns the socket (made
 * non-blocking for TLS) and polls for the event a call asks for. Sits
 * beside net.c, below it; calls client.c only.
 */
#ifndef CLIENT_TLS_H
#define CLIENT_TLS_H

#include <stddef.h>
#include <sys/types.h>

#include "client/client.h"

typedef struct tls_link tls_link;

/* The prefix of a pinned fingerprint in --ca / $TESSERA_CA. */
#define TLS_PIN_PREFIX "sha256:"

/*
 * Checks a --ca value before anything connects: a readable file, or
 * "sha256:" and 64 hex digits (':' between pairs allowed, as `openssl x509
 * -fingerprint -sha256` prints them). "" is the system's CAs. 0, or -1
 * with e set (EX_USAGE, EX_NOINPUT).
 */
int tls_ca_check(const char *ca, client_err *e);

/*
 * A TLS client on the connected socket fd, for host (the name or address
 * the user gave: checked against the certificate unless ca is a pin).
 * NULL with e set when OpenSSL cannot set it up (a CA file it cannot read:
 * EX_NOINPUT).
 */
tls_link *tls_new(int fd, const char *host, const char *ca, client_err *e);

/* Frees t (the socket stays open). NULL is a no-op. */
void tls_free(tls_link *t);

/*
 * Advances the handshake. Returns 1 when it is done and the server's
 * certificate passed; 0 when it waits for *want (POLLIN or POLLOUT) on
 * the socket; -1 with e set: EX_NOPERM when the certificate is not
 * trusted, names another host or does not match the pin (nothing was
 * sent to that server), EX_PROTOCOL when the server does not speak TLS,
 * EX_UNAVAILABLE (lost) when the connection broke.
 */
int tls_handshake(tls_link *t, const char *where, short *want, client_err *e);

/*
 * send()/recv() through TLS on the non-blocking socket: bytes moved, 0
 * (recv) when the server closed, or -1 with errno: EAGAIN with *want the
 * poll event to wait for, EPROTO for a TLS failure (tls_why says which),
 * or the socket's error. After EAGAIN, tls_send is called again with the
 * same bytes first.
 */
ssize_t tls_send(tls_link *t, const void *p, size_t n, short *want);
ssize_t tls_recv(tls_link *t, void *p, size_t n, short *want);

/* Whether t holds received bytes poll() cannot see. */
int tls_pending(const tls_link *t);

/* Why the last call failed; and the version and cipher, for -v. */
const char *tls_why(const tls_link *t);
const char *tls_describe(const tls_link *t);

#endif
