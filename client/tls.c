/*
 * tls.c -- TLS for the client's TCP connections (see tls.h).
 *
 * Verification is either the usual chain check (a CA file from --ca, or
 * the system's CAs) with the host the user named -- a DNS name through
 * SSL_set1_host and SNI, an IP address through the verify parameters --
 * or a pinned SHA-256 fingerprint of the server's certificate, compared
 * after the handshake and before a byte of TSRP goes out. Either way a
 * server that fails it gets nothing from us.
 */
#include <arpa/inet.h>
#include <errno.h>
#include <poll.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/socket.h>
#include <unistd.h>

#include <openssl/err.h>
#include <openssl/ssl.h>
#include <openssl/x509v3.h>

#include "client/tls.h"

struct tls_link {
    SSL_CTX *ctx;
    SSL *ssl;
    int fd;
    int pinned;                 /* pin holds the expected fingerprint */
    unsigned char pin[32];
    int seen_server;            /* the server's first byte was TLS */
    BIO *sock;                  /* the socket; SSL reads it once seen_server */
    char host[256];
    char ca[400];
    char why[200];
    char desc[96];
};

/* "sha256:HEX" (pairs optionally ':'-separated) into pin; 0 or -1. */
static int parse_pin(const char *s, unsigned char pin[32])
{
    size_t k = 0;
    s += strlen(TLS_PIN_PREFIX);
    while (*s && k < 64) {
        if (*s == ':' && k % 2 == 0 && k > 0) {
            s++;
            continue;
        }
        char c = *s++;
        int v = c >= '0' && c <= '9' ? c - '0' : c >= 'a' && c <= 'f' ? c - 'a' + 10 :
                c >= 'A' && c <= 'F' ? c - 'A' + 10 : -1;
        if (v < 0)
            return -1;
        if (k % 2 == 0)
            pin[k / 2] = (unsigned char)(v << 4);
        else
            pin[k / 2] |= (unsigned char)v;
        k++;
    }
    return k == 64 && *s == '\0' ? 0 : -1;
}

int tls_ca_check(const char *ca, client_err *e)
{
    unsigned char pin[32];
    if (!ca[0])
        return 0;
    if (!strncmp(ca, TLS_PIN_PREFIX, strlen(TLS_PIN_PREFIX))) {
        if (parse_pin(ca, pin) < 0) {
            client_err_set(e, EX_USAGE, "--ca %s: expected sha256: and 64 hex digits "
                           "(as `openssl x509 -noout -fingerprint -sha256` prints)", ca);
            return -1;
        }
        return 0;
    }
    if (access(ca, R_OK) < 0) {
        client_err_set(e, EX_NOINPUT, "--ca %s: %s (a PEM file of CA certificates, "
                       "or sha256:FINGERPRINT)", ca, strerror(errno));
        return -1;
    }
    return 0;
}

/* OpenSSL's reason for the last failure, or fallback; clears the queue. */
static void reason(char *b, size_t n, const char *fallback)
{
    unsigned long err = ERR_peek_last_error();
    const char *r = err ? ERR_reason_error_string(err) : NULL;
    snprintf(b, n, "%s", r ? r : fallback);
    ERR_clear_error();
}

tls_link *tls_new(int fd, const char *host, const char *ca, client_err *e)
{
    char why[160];
    tls_link *t = calloc(1, sizeof *t);
    if (!t) {
        client_err_set(e, EX_OSERR, "out of memory");
        return NULL;
    }
    t->fd = fd;
    snprintf(t->host, sizeof t->host, "%s", host);
    snprintf(t->ca, sizeof t->ca, "%s", ca);
    ERR_clear_error();
    if (!(t->ctx = SSL_CTX_new(TLS_client_method()))) {
        reason(why, sizeof why, "out of memory");
        client_err_set(e, EX_OSERR, "TLS: %s", why);
        goto fail;
    }
    SSL_CTX_set_min_proto_version(t->ctx, TLS1_2_VERSION);
    SSL_CTX_set_options(t->ctx, SSL_OP_NO_RENEGOTIATION | SSL_OP_NO_COMPRESSION);
    SSL_CTX_set_mode(t->ctx, SSL_MODE_ENABLE_PARTIAL_WRITE |
                             SSL_MODE_ACCEPT_MOVING_WRITE_BUFFER);
    if (!strncmp(ca, TLS_PIN_PREFIX, strlen(TLS_PIN_PREFIX))) {
        if (parse_pin(ca, t->pin) < 0) {
            client_err_set(e, EX_USAGE, "--ca %s: not a sha256 fingerprint", ca);
            goto fail;
        }
        t->pinned = 1;
        /* the pin is checked after the handshake, before any TSRP */
        SSL_CTX_set_verify(t->ctx, SSL_VERIFY_NONE, NULL);
    } else {
        if (ca[0] ? SSL_CTX_load_verify_locations(t->ctx, ca, NULL) != 1
                  : SSL_CTX_set_default_verify_paths(t->ctx) != 1) {
            reason(why, sizeof why, "cannot read it");
            client_err_set(e, EX_NOINPUT, "--ca %s: %s", ca[0] ? ca : "(system CAs)", why);
            goto fail;
        }
        SSL_CTX_set_verify(t->ctx, SSL_VERIFY_PEER, NULL);
    }
    /* SSL writes to the socket from the start but reads an empty memory
     * BIO until the server's first bytes were looked at (tls_handshake):
     * a server without TLS answers in plain TSRP, and its frame must
     * stay on the socket for net.c */
    BIO *mem = NULL;
    if (!(t->ssl = SSL_new(t->ctx)) || !(t->sock = BIO_new_socket(fd, BIO_NOCLOSE)) ||
        !(mem = BIO_new(BIO_s_mem()))) {
        BIO_free(t->sock);
        t->sock = NULL;
        reason(why, sizeof why, "out of memory");
        client_err_set(e, EX_OSERR, "TLS: %s", why);
        goto fail;
    }
    BIO_set_mem_eof_return(mem, -1);    /* empty: "try again", not EOF */
    SSL_set_bio(t->ssl, mem, t->sock);  /* SSL owns both */
    if (!t->pinned) {
        struct in6_addr a6;
        struct in_addr a4;
        if (inet_pton(AF_INET, host, &a4) == 1 || inet_pton(AF_INET6, host, &a6) == 1) {
            if (X509_VERIFY_PARAM_set1_ip_asc(SSL_get0_param(t->ssl), host) != 1) {
                client_err_set(e, EX_USAGE, "TLS: cannot check address %s", host);
                goto fail;
            }
        } else if (SSL_set1_host(t->ssl, host) != 1 ||
                   SSL_set_tlsext_host_name(t->ssl, host) != 1) {
            client_err_set(e, EX_USAGE, "TLS: cannot check host name %s", host);
            goto fail;
        } else {
            /* subjectAltName only: no fallback to the subject's CN, which
             * RFC 6125 retired */
            SSL_set_hostflags(t->ssl, X509_CHECK_FLAG_NEVER_CHECK_SUBJECT);
        }
    }
    SSL_set_connect_state(t->ssl);
    return t;
fail:
    tls_free(t);
    return NULL;
}

void tls_free(tls_link *t)
{
    if (!t)
        return;
    SSL_free(t->ssl);
    SSL_CTX_free(t->ctx);
    free(t);
}

/* The server's certificate against the pin: 0 when it matches. */
static int check_pin(tls_link *t, const char *where, client_err *e)
{
    unsigned char md[EVP_MAX_MD_SIZE];
    unsigned int len = 0;
    X509 *cert = SSL_get1_peer_certificate(t->ssl);
    if (!cert) {
        client_err_set(e, EX_NOPERM, "%s: TLS: the server showed no certificate", where);
        return -1;
    }
    int ok = X509_digest(cert, EVP_sha256(), md, &len) == 1 && len == sizeof t->pin;
    X509_free(cert);
    if (ok && CRYPTO_memcmp(md, t->pin, sizeof t->pin) == 0)
        return 0;
    char got[3 * 32 + 1] = "";
    size_t k = 0;
    for (unsigned i = 0; ok && i < len; i++)
        k += (size_t)snprintf(got + k, sizeof got - k, i ? ":%02X" : "%02X", md[i]);
    client_err_set(e, EX_NOPERM, "%s: TLS: the server's certificate has fingerprint "
                   "sha256:%s, not the one --ca pins; nothing was sent to it", where,
                   got);
    return -1;
}

int tls_handshake(tls_link *t, const char *where, short *want, client_err *e)
{
    char why[160];
    if (!t->seen_server) {
        /* a server without TLS answers our ClientHello in plain TSRP:
         * leave its frame on the socket for net.c to read (2) */
        unsigned char b[4];
        ssize_t r = recv(t->fd, b, sizeof b, MSG_PEEK | MSG_DONTWAIT);
        if (r > 0 && !memcmp(b, "TSRP", (size_t)r)) {
            if (r == (ssize_t)sizeof b)
                return 2;
            *want = POLLIN;     /* the rest of the magic is on its way */
            return 0;
        }
        if (r >= 0) {
            /* TLS (or EOF): from now on SSL reads the socket itself */
            t->seen_server = 1;
            BIO_up_ref(t->sock);
            SSL_set0_rbio(t->ssl, t->sock);
        }
    }
    ERR_clear_error();
    int r = SSL_do_handshake(t->ssl);
    if (r == 1) {
        if (t->pinned && check_pin(t, where, e) < 0)
            return -1;
        snprintf(t->desc, sizeof t->desc, "%s, %s", SSL_get_version(t->ssl),
                 SSL_CIPHER_get_name(SSL_get_current_cipher(t->ssl)));
        return 1;
    }
    int err = SSL_get_error(t->ssl, r);
    if (err == SSL_ERROR_WANT_READ || err == SSL_ERROR_WANT_WRITE) {
        *want = err == SSL_ERROR_WANT_READ ? POLLIN : POLLOUT;
        return 0;
    }
    long vr = SSL_get_verify_result(t->ssl);
    if (!t->pinned && vr != X509_V_OK) {
        ERR_clear_error();
        int name = vr == X509_V_ERR_HOSTNAME_MISMATCH || vr == X509_V_ERR_IP_ADDRESS_MISMATCH;
        client_err_set(e, EX_NOPERM, "%s: TLS: the server's certificate %s: %s (%s); "
                       "nothing was sent to it", where,
                       name ? "is not for this address" : "is not trusted",
                       X509_verify_cert_error_string(vr),
                       t->ca[0] ? t->ca : "the system's CAs; --ca FILE names others");
        return -1;
    }
    if (err == SSL_ERROR_SYSCALL && ERR_peek_error() == 0) {
        client_err_set(e, EX_UNAVAILABLE, "%s: the connection closed during the TLS "
                       "handshake", where);
        e->lost = 1;
        return -1;
    }
    reason(why, sizeof why, "protocol error");
    client_err_set(e, EX_NOPERM, "%s: TLS handshake failed: %s (does that port speak "
                   "TLS?)", where, why);
    return -1;
}

/* The outcome of an SSL call that returned r <= 0, as errno. */
static ssize_t io_fail(tls_link *t, int r, short *want)
{
    int err = SSL_get_error(t->ssl, r);
    if (err == SSL_ERROR_WANT_READ || err == SSL_ERROR_WANT_WRITE) {
        *want = err == SSL_ERROR_WANT_READ ? POLLIN : POLLOUT;
        errno = EAGAIN;
        return -1;
    }
    if (err == SSL_ERROR_ZERO_RETURN)
        return 0;
    if (err == SSL_ERROR_SYSCALL && ERR_peek_error() == 0) {
        if (errno == 0 || errno == EAGAIN)
            return 0;           /* EOF without close_notify */
        return -1;              /* errno is the socket's */
    }
    reason(t->why, sizeof t->why, "TLS error");
    errno = EPROTO;
    return -1;
}

ssize_t tls_send(tls_link *t, const void *p, size_t n, short *want)
{
    size_t put = 0;
    ERR_clear_error();
    errno = 0;
    int r = SSL_write_ex(t->ssl, p, n, &put);
    if (r == 1)
        return (ssize_t)put;
    ssize_t rc = io_fail(t, r, want);
    if (rc == 0) {              /* a closed peer is a broken write */
        errno = EPIPE;
        return -1;
    }
    return rc;
}

ssize_t tls_recv(tls_link *t, void *p, size_t n, short *want)
{
    size_t got = 0;
    ERR_clear_error();
    errno = 0;
    int r = SSL_read_ex(t->ssl, p, n, &got);
    if (r == 1)
        return (ssize_t)got;
    return io_fail(t, r, want);
}

int tls_pending(const tls_link *t)
{
    return SSL_has_pending(t->ssl);
}

const char *tls_why(const tls_link *t)
{
    return t->why[0] ? t->why : "TLS error";
}

const char *tls_describe(const tls_link *t)
{
    return t->desc[0] ? t->desc : "TLS";
}
