/*
 * tls.h -- TLS on the daemon's TCP connections (tls.c), with OpenSSL 3 on
 * the event loop's non-blocking sockets: the server context (tls_cert,
 * tls_key; TLS 1.2 at least), one session per connection, and telling a
 * TLS ClientHello from plain TSRP on the first bytes (PROTOCOL.md 2).
 *
 * Knows nothing of connections: conn.c owns a session and drives it from
 * the events it gets; a call that cannot go on says which event it waits
 * for (TLS_WANT_READ, TLS_WANT_WRITE). Event loop thread only.
 */
#ifndef TESSERA_TLS_H
#define TESSERA_TLS_H

#include <stddef.h>
#include <stdint.h>

typedef struct tls_session tls_session;

enum tls_rc {
    TLS_DONE,           /* finished (the handshake), or moved bytes */
    TLS_WANT_READ,      /* call again when the socket is readable */
    TLS_WANT_WRITE,     /* ... writable */
    TLS_EOF,            /* the peer closed (close_notify or EOF) */
    TLS_FAIL            /* broken: tls_why() says how; close */
};

/*
 * Loads cert (a PEM chain) and key into a new server context, which new
 * sessions use from then on; sessions already open keep theirs. Both ""
 * turns TLS off for new connections. On failure the context in use stays
 * and -1 comes back with err naming the file and OpenSSL's reason.
 */
int tls_configure(const char *cert, const char *key, char *err, size_t errlen);

/* Whether new TCP connections speak TLS. */
int tls_on(void);

/* Frees the context (at exit). */
void tls_fini(void);

/* A session on the accepted socket fd, in the server role; NULL when TLS
 * is off or memory is short. */
tls_session *tls_session_new(int fd);

/* Frees s (the socket stays open). NULL is a no-op. */
void tls_session_free(tls_session *s);

/* Advances the handshake. */
enum tls_rc tls_handshake(tls_session *s);

/* Reads up to n bytes of application data; *got is set with TLS_DONE. */
enum tls_rc tls_read(tls_session *s, void *buf, size_t n, size_t *got);

/* Writes up to n bytes; *put is set with TLS_DONE (partial writes: a
 * record at a time). After TLS_WANT_*, call again with the same bytes at
 * their front (the buffer may have moved and grown). */
enum tls_rc tls_write(tls_session *s, const void *buf, size_t n, size_t *put);

/* Whether s holds received bytes that epoll cannot see (decrypted and
 * not yet read, or a record read only in part). */
int tls_pending(const tls_session *s);

/* Sends close_notify, best effort, without waiting for the peer's. */
void tls_close_notify(tls_session *s);

/* Why the last call failed, for the log ("no shared cipher", ...). */
const char *tls_why(const tls_session *s);

/* The protocol version negotiated ("TLSv1.3"), for the log. */
const char *tls_version(const tls_session *s);

/* What the first n bytes on a TLS port are; the first byte tells TLS
 * (so it may be peeked at), TSRP takes four. */
enum tls_sniff {
    TLS_SNIFF_MORE,     /* could be either: wait for more */
    TLS_SNIFF_TLS,      /* a TLS handshake record */
    TLS_SNIFF_TSRP,     /* the TSRP magic: a client without TLS */
    TLS_SNIFF_OTHER     /* neither */
};
enum tls_sniff tls_sniff(const uint8_t *b, size_t n);

#endif
