/*
 * auth.c -- authentication of a HELLO (see auth.h): the TCP policy
 * (config auth), munge credentials through libmunge, tokens through
 * tokens.c. Every refusal says what this server accepts and which
 * tessera option uses it; no refusal repeats a credential.
 */
#include <munge.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include <openssl/crypto.h>

#include "daemon/auth.h"
#include "daemon/config.h"
#include "daemon/log.h"
#include "daemon/tokens.h"


static struct {
    unsigned methods;
    char munge_socket[108];
    int tls_on;
    int64_t munge_down_until;   /* monotonic ms: munged stalled */
} A = {.methods = CONFIG_AUTH_MUNGE | CONFIG_AUTH_TOKEN};

void auth_configure(unsigned methods, const char *munge_socket, int tls_on)
{
    if (!munge_socket)
        munge_socket = "";
    if (strcmp(munge_socket, A.munge_socket))
        A.munge_down_until = 0;     /* another munged: not known to stall */
    A.methods = methods;
    snprintf(A.munge_socket, sizeof A.munge_socket, "%s", munge_socket);
    A.tls_on = tls_on;
}

static int64_t mono_ms(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (int64_t)ts.tv_sec * 1000 + ts.tv_nsec / 1000000;
}

/* What TCP accepts but the CONFIG_AUTH_* methods in `except`, with the
 * tessera options that use it, for messages: "munge (tessera --auth
 * munge) or a token over TLS (tessera --auth token --ca FILE)"; "" when
 * that leaves nothing. */
static void accepted(char *b, size_t n, unsigned except)
{
    const char *part[3];
    int k = 0;
    unsigned m = A.methods & ~except;
    if (m & CONFIG_AUTH_MUNGE)
        part[k++] = "munge (tessera --auth munge)";
    if ((m & CONFIG_AUTH_TOKEN) && A.tls_on)
        part[k++] = "a token over TLS (tessera --auth token --ca FILE)";
    if (m & CONFIG_AUTH_NONE)
        part[k++] = "anonymous clients (tessera --auth none)";
    if (k == 0)
        b[0] = '\0';
    else if (k == 1)
        snprintf(b, n, "%s", part[0]);
    else if (k == 2)
        snprintf(b, n, "%s or %s", part[0], part[1]);
    else
        snprintf(b, n, "%s, %s or %s", part[0], part[1], part[2]);
}

/* " It accepts X." or, when nothing is left, what to do instead. */
static void accepts(char *b, size_t n, unsigned except)
{
    char acc[400];
    accepted(acc, sizeof acc, except);
    if (acc[0])
        snprintf(b, n, " It accepts %s.", acc);
    else if ((A.methods & CONFIG_AUTH_TOKEN) && !A.tls_on && !(except & CONFIG_AUTH_TOKEN))
        snprintf(b, n, " Its tokens need TLS, which is not configured (tls_cert, "
                 "tls_key): tell its administrator, or use the Unix socket on its host.");
    else
        snprintf(b, n, " Tell its administrator, or use the Unix socket on its host.");
}

static int refuse(proto_err *err, const char *fmt, ...)
    __attribute__((format(printf, 2, 3)));

/* Sets err to a fatal AUTH with the printf message; returns -1. */
static int refuse(proto_err *err, const char *fmt, ...)
{
    char msg[PROTO_MAX_MESSAGE];
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(msg, sizeof msg, fmt, ap);
    va_end(ap);
    proto_err_set(err, PROTO_E_AUTH, "%s", msg);
    err->fatal = 1;
    return -1;
}

/* A munge credential's meaning, or -1 with err. */
static int by_munge(const proto_bytes *cred, ident *who, proto_err *err)
{
    char acc[512];
    if (cred->len == 0)
        return refuse(err, "munge: the HELLO carries no credential (tessera --auth "
                      "munge makes one)");
    if (memchr(cred->ptr, '\0', cred->len))
        return refuse(err, "munge: the credential is not text");
    int64_t now = mono_ms();
    if (now < A.munge_down_until) {
        accepts(acc, sizeof acc, CONFIG_AUTH_MUNGE);
        return refuse(err, "munge: the server's munged did not answer a moment ago; "
                      "try again in %lld s.%s",
                      (long long)((A.munge_down_until - now + 999) / 1000), acc);
    }
    char *text = malloc(cred->len + 1);
    munge_ctx_t ctx = munge_ctx_create();
    if (!text || !ctx) {
        free(text);
        if (ctx)
            munge_ctx_destroy(ctx);
        proto_err_set(err, PROTO_E_INTERNAL, "out of memory");
        err->fatal = 1;
        return -1;
    }
    memcpy(text, cred->ptr, cred->len);
    text[cred->len] = '\0';
    if (A.munge_socket[0] &&
        munge_ctx_set(ctx, MUNGE_OPT_SOCKET, A.munge_socket) != EMUNGE_SUCCESS) {
        log_warnx("munge_socket %s: %s", A.munge_socket, munge_ctx_strerror(ctx));
    }
    void *payload = NULL;
    int plen = 0;
    uid_t uid = (uid_t)-1;
    gid_t gid = (gid_t)-1;
    munge_err_t e = munge_decode(text, ctx, &payload, &plen, &uid, &gid);
    int64_t took = mono_ms() - now;
    char detail[256];
    snprintf(detail, sizeof detail, "%s",
             munge_ctx_strerror(ctx) ? munge_ctx_strerror(ctx) : munge_strerror(e));
    munge_ctx_destroy(ctx);
    OPENSSL_cleanse(text, cred->len);
    free(text);
    /* for some errors (replayed, expired) libmunge fills the payload and
     * the ids all the same: only the code says whether to believe them */
    int ok = e == EMUNGE_SUCCESS && payload && plen == (int)strlen(PROTO_MUNGE_PAYLOAD) &&
             memcmp(payload, PROTO_MUNGE_PAYLOAD, (size_t)plen) == 0;
    free(payload);
    switch (e) {
    case EMUNGE_SUCCESS:
        if (!ok)
            return refuse(err, "munge: the credential was not made for Tessera (its "
                          "payload is not \"%s\"); tessera --auth munge makes one",
                          PROTO_MUNGE_PAYLOAD);
        ident_from_uid(uid, gid, PROTO_OWNER_MUNGE, who);
        return 0;
    case EMUNGE_CRED_REPLAYED:
        return refuse(err, "munge: the credential was used before (replayed); "
                      "every connection needs a new one");
    case EMUNGE_CRED_EXPIRED:
        return refuse(err, "munge: the credential has expired (it is older than its "
                      "time-to-live; do the clocks of the two hosts agree?)");
    case EMUNGE_CRED_REWOUND:
        return refuse(err, "munge: the credential was made in the future (rewound): "
                      "the client's clock is ahead of the server's");
    case EMUNGE_CRED_UNAUTHORIZED:
        return refuse(err, "munge: the credential is restricted to another user or "
                      "group than the server's");
    case EMUNGE_BAD_CRED:
    case EMUNGE_BAD_VERSION:
    case EMUNGE_BAD_CIPHER:
    case EMUNGE_BAD_MAC:
    case EMUNGE_BAD_ZIP:
    case EMUNGE_BAD_REALM:
    case EMUNGE_CRED_INVALID:
        return refuse(err, "munge: invalid credential (%s); was it made with this "
                      "server's munge key?", detail);
    case EMUNGE_SOCKET:
    case EMUNGE_TIMEOUT:
        if (took >= PROTO_MUNGE_STALL_MS) {
            A.munge_down_until = mono_ms() + AUTH_MUNGE_BACKOFF_S * 1000;
            log_warnx("munge: munged took %lld ms and failed (%s); munge is refused "
                      "for %d s", (long long)took, detail, AUTH_MUNGE_BACKOFF_S);
        } else {
            log_warnx("munge: cannot reach munged: %s", detail);
        }
        accepts(acc, sizeof acc, CONFIG_AUTH_MUNGE);
        return refuse(err, "munge: the server cannot check munge credentials now: "
                      "its munged is not reachable.%s", acc);
    default:
        return refuse(err, "munge: credential refused: %s", detail);
    }
}

/* A token's owner, or -1 with err. */
static int by_token(const proto_bytes *cred, ident *who, proto_err *err)
{
    char name[PROTO_MAX_USER + 1], why[400];
    int admin = 0;
    if (cred->len == 0)
        return refuse(err, "token: the HELLO carries no token");
    size_t pl = sizeof TOKENS_PREFIX - 1;
    if (cred->len < pl || memcmp(cred->ptr, TOKENS_PREFIX, pl) != 0)
        return refuse(err, "token refused: not a Tessera token (they begin with "
                      "\"%s\"; `tesserad token create NAME` makes them)", TOKENS_PREFIX);
    int r = tokens_check(cred->ptr, cred->len, name, &admin, why, sizeof why);
    if (r < 0) {
        log_warnx("token: %s", why);
        return refuse(err, "token: the server cannot check tokens now (its users "
                      "file is unusable); tell its administrator");
    }
    if (r == 0)
        return refuse(err, "token refused: it is no token of this server (wrong, or "
                      "revoked); ask the server's administrator for one");
    ident_from_name(name, admin, PROTO_OWNER_TOKEN, who);
    return 0;
}

int auth_hello(const proto_hello *h, uint16_t version, enum auth_transport t,
               ident *who, proto_err *err)
{
    char acc[512];
    uint16_t m = h->auth_method;

    if (m == PROTO_AUTH_NONE && h->credentials.len != 0)
        return refuse(err, "method 0 (none) takes no credentials");
    if (t == AUTH_UNIX) {
        if (m != PROTO_AUTH_NONE)
            return refuse(err, "on the Unix socket the kernel tells the server who you "
                          "are: send method 0 (none) with no credentials");
        return 0;
    }
    if (m > PROTO_AUTH_MAX) {
        accepts(acc, sizeof acc, 0);
        return refuse(err, "unknown authentication method %u.%s", (unsigned)m, acc);
    }
    if (m == PROTO_AUTH_NONE) {
        if (!(A.methods & CONFIG_AUTH_NONE)) {
            accepts(acc, sizeof acc, 0);
            if (version < 4)
                return refuse(err, "this server requires authentication on TCP, which "
                              "needs protocol version 4, and the client speaks versions "
                              "up to %u: upgrade it.%s", (unsigned)version, acc);
            return refuse(err, "this server requires authentication on TCP.%s See "
                          "tessera(1).", acc);
        }
        ident_anonymous(who);
        return 0;
    }
    if (version < 4)
        return refuse(err, "authentication method %u is protocol version 4's; the "
                      "client offered versions up to %u", (unsigned)m, (unsigned)version);
    if (m == PROTO_AUTH_MUNGE) {
        if (!(A.methods & CONFIG_AUTH_MUNGE)) {
            accepts(acc, sizeof acc, CONFIG_AUTH_MUNGE);
            return refuse(err, "this server does not accept munge.%s", acc);
        }
        return by_munge(&h->credentials, who, err);
    }
    /* token */
    if (!(A.methods & CONFIG_AUTH_TOKEN)) {
        accepts(acc, sizeof acc, CONFIG_AUTH_TOKEN);
        return refuse(err, "this server does not accept tokens.%s", acc);
    }
    if (t != AUTH_TLS) {
        accepts(acc, sizeof acc, CONFIG_AUTH_TOKEN);
        return refuse(err, "a token is accepted only over TLS, and %s.%s",
                      A.tls_on ? "this connection is not TLS" :
                      "this server has no TLS configured (tls_cert, tls_key)", acc);
    }
    return by_token(&h->credentials, who, err);
}
