/*
 * tls.c -- server-side TLS with OpenSSL (see tls.h).
 *
 * The context: TLS 1.2 or 1.3, no renegotiation, no compression, no
 * session cache or tickets (a client makes one connection per command;
 * resumption would keep state for nothing), partial writes and a write
 * buffer that may move (the connection's output queue grows and is
 * reallocated between retries), and buffers released while idle (most
 * connections are idle most of the time).
 *
 * OpenSSL's error queue is per thread; every call here clears it first,
 * so SSL_get_error and the reason reported are this call's.
 */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include <openssl/err.h>
#include <openssl/ssl.h>

#include "daemon/tls.h"
#include "proto/proto.h"

struct tls_session {
    SSL *ssl;
    char why[160];
};

static SSL_CTX *ctx;

/* OpenSSL's reason for the last failure, or fallback. */
static void reason(char *b, size_t n, const char *fallback)
{
    unsigned long e = ERR_peek_last_error();
    if (e) {
        const char *r = ERR_reason_error_string(e);
        snprintf(b, n, "%s", r ? r : "error");
    } else {
        snprintf(b, n, "%s", fallback);
    }
    ERR_clear_error();
}

int tls_configure(const char *cert, const char *key, char *err, size_t errlen)
{
    char why[160];
    if (!cert[0] && !key[0]) {
        SSL_CTX_free(ctx);
        ctx = NULL;
        return 0;
    }
    ERR_clear_error();
    SSL_CTX *c = SSL_CTX_new(TLS_server_method());
    if (!c) {
        reason(why, sizeof why, "out of memory");
        snprintf(err, errlen, "TLS: %s", why);
        return -1;
    }
    SSL_CTX_set_min_proto_version(c, TLS1_2_VERSION);
    SSL_CTX_set_options(c, SSL_OP_NO_RENEGOTIATION | SSL_OP_NO_COMPRESSION |
                           SSL_OP_NO_TICKET | SSL_OP_CIPHER_SERVER_PREFERENCE);
    SSL_CTX_set_session_cache_mode(c, SSL_SESS_CACHE_OFF);
    SSL_CTX_set_num_tickets(c, 0);
    SSL_CTX_set_mode(c, SSL_MODE_ENABLE_PARTIAL_WRITE |
                        SSL_MODE_ACCEPT_MOVING_WRITE_BUFFER | SSL_MODE_RELEASE_BUFFERS);
    if (SSL_CTX_use_certificate_chain_file(c, cert) != 1) {
        reason(why, sizeof why, "cannot read it");
        snprintf(err, errlen, "tls_cert %s: %s", cert, why);
        goto fail;
    }
    if (SSL_CTX_use_PrivateKey_file(c, key, SSL_FILETYPE_PEM) != 1) {
        reason(why, sizeof why, "cannot read it");
        snprintf(err, errlen, "tls_key %s: %s", key, why);
        goto fail;
    }
    if (SSL_CTX_check_private_key(c) != 1) {
        reason(why, sizeof why, "it does not match");
        snprintf(err, errlen, "tls_key %s does not belong to tls_cert %s: %s", key,
                 cert, why);
        goto fail;
    }
    SSL_CTX_free(ctx);          /* open sessions hold their own reference */
    ctx = c;
    return 0;
fail:
    SSL_CTX_free(c);
    return -1;
}

int tls_on(void)
{
    return ctx != NULL;
}

void tls_fini(void)
{
    SSL_CTX_free(ctx);
    ctx = NULL;
}

tls_session *tls_session_new(int fd)
{
    if (!ctx)
        return NULL;
    tls_session *s = calloc(1, sizeof *s);
    if (!s)
        return NULL;
    ERR_clear_error();
    if (!(s->ssl = SSL_new(ctx)) || SSL_set_fd(s->ssl, fd) != 1) {
        SSL_free(s->ssl);
        free(s);
        ERR_clear_error();
        return NULL;
    }
    SSL_set_accept_state(s->ssl);
    return s;
}

void tls_session_free(tls_session *s)
{
    if (!s)
        return;
    SSL_free(s->ssl);
    free(s);
}

/* The result of an SSL call that returned r (<= 0 for failure). */
static enum tls_rc outcome(tls_session *s, int r, const char *what)
{
    switch (SSL_get_error(s->ssl, r)) {
    case SSL_ERROR_WANT_READ:
        return TLS_WANT_READ;
    case SSL_ERROR_WANT_WRITE:
        return TLS_WANT_WRITE;
    case SSL_ERROR_ZERO_RETURN:
        return TLS_EOF;
    case SSL_ERROR_SYSCALL:
        if (ERR_peek_error() == 0) {
            /* EOF without close_notify, or a socket error */
            snprintf(s->why, sizeof s->why, "%s: the connection closed", what);
            return TLS_EOF;
        }
        /* fall through */
    default: {
        char r2[120];
        reason(r2, sizeof r2, "protocol error");
        snprintf(s->why, sizeof s->why, "%s: %s", what, r2);
        return TLS_FAIL;
    }
    }
}

enum tls_rc tls_handshake(tls_session *s)
{
    ERR_clear_error();
    int r = SSL_do_handshake(s->ssl);
    return r == 1 ? TLS_DONE : outcome(s, r, "TLS handshake");
}

enum tls_rc tls_read(tls_session *s, void *buf, size_t n, size_t *got)
{
    ERR_clear_error();
    int r = SSL_read_ex(s->ssl, buf, n, got);
    return r == 1 ? TLS_DONE : outcome(s, r, "TLS read");
}

enum tls_rc tls_write(tls_session *s, const void *buf, size_t n, size_t *put)
{
    ERR_clear_error();
    int r = SSL_write_ex(s->ssl, buf, n, put);
    return r == 1 ? TLS_DONE : outcome(s, r, "TLS write");
}

int tls_pending(const tls_session *s)
{
    return SSL_has_pending(s->ssl);
}

void tls_close_notify(tls_session *s)
{
    ERR_clear_error();
    (void)SSL_shutdown(s->ssl);
    ERR_clear_error();
}

const char *tls_why(const tls_session *s)
{
    return s->why[0] ? s->why : "TLS failed";
}

const char *tls_version(const tls_session *s)
{
    return SSL_get_version(s->ssl);
}

enum tls_sniff tls_sniff(const uint8_t *b, size_t n)
{
    /* a TLS record of content type 22 (handshake); OpenSSL judges the rest.
     * One byte decides, so the caller can peek at it without consuming. */
    if (n >= 1 && b[0] == 0x16)
        return TLS_SNIFF_TLS;
    size_t k = n < 4 ? n : 4;
    if (memcmp(b, PROTO_MAGIC, k) != 0)
        return TLS_SNIFF_OTHER;
    return k == 4 ? TLS_SNIFF_TSRP : TLS_SNIFF_MORE;
}
