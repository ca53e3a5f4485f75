/*
 * net.c -- the client's side of a TSRP connection: server addresses,
 * connect and handshake, and frames in and out.
 *
 * Blocking sockets with poll() for every wait, so each wait has a timeout
 * and a signal (SIGINT) ends it. Every received frame goes through
 * proto_frame_decode: the header is checked (magic, flags, type, the
 * length against that type's limit) before the receive buffer grows to
 * hold the payload, and the payload is fully validated before anyone
 * looks at it. A server that sends garbage gets EX_PROTOCOL, never a
 * crash. This file knows nothing of jobs, scenes or images.
 *
 * Keep-alive: a server may be quiet for long (a stream's PROGRESS comes
 * every 30 s while a job waits), but a stopped one must not leave the
 * client waiting for ever. So while the client waits for a frame, it sends
 * PING once the server has been silent for half of --server-timeout (when
 * the protocol state allows one: not in a handshake, not while a SUBMIT
 * waits for READY, not during an upload), and when nothing at all has
 * arrived for the whole of it the connection is lost (e->lost), which the
 * callers treat as a broken link: reconnect, or give up with EX_TEMPFAIL.
 * The PONG is taken here; callers never see one.
 *
 * Identity: the HELLO carries what auth.c says (none on the Unix socket;
 * a token, over TLS only, or a munge credential, or nothing on TCP), and
 * HELLO_OK says whom the server took us for. On TCP with --tls the socket
 * is non-blocking and every byte goes through tls.c, which also checks
 * the server's certificate before the HELLO goes out.
 */
#include <arpa/inet.h>
#include <errno.h>
#include <fcntl.h>
#include <netdb.h>
#include <netinet/in.h>
#include <netinet/tcp.h>
#include <poll.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/socket.h>
#include <sys/stat.h>
#include <sys/un.h>
#include <unistd.h>

#include "client/auth.h"
#include "client/net.h"
#include "client/tls.h"
#include "client/ui.h"

/* Receive buffer to start with: most frames fit; tiles grow it. */
#define RBUF_INITIAL    (64u * 1024u)

#define CONNECT_MS      10000   /* TCP connect */
#define HANDSHAKE_MS    10000   /* HELLO to HELLO_OK (the server's own bound) */
#define SEND_STALL_MS   60000   /* a write that makes no progress */

struct net_conn {
    int fd;
    int is_unix;
    tls_link *tls;              /* TLS on TCP, or NULL */
    short recv_want, send_want; /* the poll events the next read, write
                                 * waits for (TLS may need the other) */
    net_ident who;
    uint16_t version;           /* chosen by the server in HELLO_OK */
    int timeout_ms;             /* --server-timeout; 0: wait for ever */
    int64_t last_rx_ms;         /* when a byte last arrived (or connected) */
    int may_ping;               /* the protocol state allows a PING now */
    uint32_t ping_tag;          /* of the PING awaiting its PONG, or 0 */
    int64_t ping_sent_ms;
    uint8_t *rbuf;
    size_t roff, rlen, rcap;    /* undecoded bytes are [roff, rlen) */
    size_t last;                /* size of the frame handed out last */
    proto_buf out;
    uint32_t next_tag;
    char software[PROTO_MAX_SOFTWARE + 1];
    char where[sizeof ((net_addr *)0)->text];
};

/* --- addresses ----------------------------------------------------------- */

int net_addr_parse(const char *spec, net_addr *a, client_err *e)
{
    const char *colon;
    size_t hl;

    memset(a, 0, sizeof *a);
    snprintf(a->text, sizeof a->text, "%s", spec);
    a->named = 1;
    a->busy_ms = CLIENT_WAIT_BUSY_MS;
    a->reconnect_ms = CLIENT_RECONNECT_MS;
    a->timeout_ms = CLIENT_SERVER_TIMEOUT_MS;
    a->auth = AUTH_AUTO;
    if (!*spec) {
        client_err_set(e, EX_USAGE, "empty server address");
        return -1;
    }
    if (strchr(spec, '/')) {
        if (strlen(spec) >= sizeof a->path) {
            client_err_set(e, EX_USAGE, "%s: socket path longer than %zu bytes",
                           spec, sizeof a->path - 1);
            return -1;
        }
        a->is_unix = 1;
        snprintf(a->path, sizeof a->path, "%s", spec);
        return 0;
    }
    if (spec[0] == '[') {                       /* [v6]:port */
        const char *close = strchr(spec, ']');
        if (!close || (close[1] && close[1] != ':'))
            goto bad;
        hl = (size_t)(close - spec - 1);
        colon = close[1] ? close + 1 : NULL;
        if (hl == 0 || hl >= sizeof a->host)
            goto bad;
        memcpy(a->host, spec + 1, hl);
    } else {
        colon = strrchr(spec, ':');
        if (colon && strchr(spec, ':') != colon)
            colon = NULL;                       /* a bare v6 address */
        hl = colon ? (size_t)(colon - spec) : strlen(spec);
        if (hl == 0 || hl >= sizeof a->host)
            goto bad;
        memcpy(a->host, spec, hl);
    }
    if (colon) {
        const char *p = colon + 1;
        long port = 0;
        if (!*p || strlen(p) > 5)
            goto bad;
        for (; *p; p++) {
            if (*p < '0' || *p > '9')
                goto bad;
            port = port * 10 + (*p - '0');
        }
        if (port < 1 || port > 65535)
            goto bad;
        snprintf(a->port, sizeof a->port, "%ld", port);
    } else {
        snprintf(a->port, sizeof a->port, "%d", PROTO_TCP_PORT);
    }
    return 0;
bad:
    client_err_set(e, EX_USAGE, "%s: expected HOST:PORT or a socket path "
                   "(containing '/')", spec);
    return -1;
}

int net_addr_default(net_addr *a, client_err *e)
{
    const char *env = getenv("TESSERA_SERVER");
    struct stat st;
    char spec[32];

    if (env && *env) {
        if (net_addr_parse(env, a, e) < 0) {
            client_err_prefix(e, "TESSERA_SERVER: ");
            return -1;
        }
        return 0;
    }
    if (stat(PROTO_UNIX_PATH, &st) == 0 && S_ISSOCK(st.st_mode))
        snprintf(spec, sizeof spec, "%s", PROTO_UNIX_PATH);
    else
        snprintf(spec, sizeof spec, "127.0.0.1:%d", PROTO_TCP_PORT);
    if (net_addr_parse(spec, a, e) < 0)
        return -1;
    a->named = 0;
    return 0;
}

int net_busy_wait(net_busy *w, const net_addr *a, client_err *e)
{
    if (!w->started) {
        w->started = 1;
        backoff_start(&w->b, a->busy_ms);
        if (a->busy_ms > 0)
            ui_warn("%s; waiting up to %lld s for it (--wait-busy)", e->msg,
                    (long long)((a->busy_ms + 999) / 1000));
    }
    int64_t pause = backoff_next(&w->b);
    if (pause <= 0) {
        if (a->busy_ms > 0)
            client_err_append(e, " (still busy after %lld s)",
                              (long long)((a->busy_ms + 999) / 1000));
        e->status = EX_UNAVAILABLE;
        return -1;
    }
    ui_debug("still busy; asking again in %.1f s", (double)pause / 1000.0);
    return backoff_sleep(pause, e);
}

/* --- waiting ------------------------------------------------------------- */

/* Waits for events on fd until deadline (monotonic ms, -1: none); looks
 * at least once, also when the deadline has passed. Returns 1 when ready,
 * 0 on timeout, -1 when interrupted by a signal (e set). */
static int wait_fd(int fd, short events, int64_t deadline, client_err *e)
{
    for (;;) {
        struct pollfd p = {.fd = fd, .events = events};
        int ms = -1;
        if (client_interrupted())
            return client_err_interrupted(e);
        if (deadline >= 0) {
            int64_t left = deadline - client_now_ms();
            ms = left <= 0 ? 0 : left > 1000000 ? 1000000 : (int)left;
        }
        int r = poll(&p, 1, ms);
        if (r > 0)
            return 1;
        if (r == 0 && ms == 0)
            return 0;
        if (r == 0)
            continue;               /* re-checks the deadline */
        if (errno != EINTR) {
            client_err_set(e, EX_OSERR, "poll: %s", strerror(errno));
            return -1;
        }
    }
}

static int64_t deadline_of(int timeout_ms)
{
    return timeout_ms < 0 ? -1 : client_now_ms() + timeout_ms;
}

static void set_lost(client_err *e, const net_conn *c, const char *what)
{
    client_err_set(e, EX_TEMPFAIL, "%s: %s", c->where, what);
    e->lost = 1;
}

/* --- connecting ---------------------------------------------------------- */

/* A socket connected to the Unix socket path, or -1 with errno. */
static int unix_socket_to(const char *path)
{
    struct sockaddr_un sun;
    int fd = socket(AF_UNIX, SOCK_STREAM | SOCK_CLOEXEC, 0);

    if (fd < 0)
        return -1;
    memset(&sun, 0, sizeof sun);
    sun.sun_family = AF_UNIX;
    snprintf(sun.sun_path, sizeof sun.sun_path, "%s", path);
    while (connect(fd, (struct sockaddr *)&sun, sizeof sun) < 0) {
        if (errno == EINTR && !client_interrupted())
            continue;
        int saved = errno;
        close(fd);
        errno = saved;
        return -1;
    }
    return fd;
}

/* Whether host names this host's loopback: 127/8, ::1, localhost. */
static int host_is_loopback(const char *host)
{
    struct in_addr a4;
    struct in6_addr a6;
    if (!strcmp(host, "localhost"))
        return 1;
    if (inet_pton(AF_INET, host, &a4) == 1)
        return (ntohl(a4.s_addr) >> 24) == 127;
    return inet_pton(AF_INET6, host, &a6) == 1 && IN6_IS_ADDR_LOOPBACK(&a6);
}

/*
 * The daemon's Unix socket in place of a loopback TCP address: the
 * kernel then says who we are, and no credential travels. The socket is
 * $TESSERA_SOCKET, or PROTO_UNIX_PATH when a names the default port (a
 * daemon on another port is another daemon). Returns the connected
 * socket with its path in path, or -1 to use TCP.
 */
static int connect_local(const net_addr *a, char *path, size_t n)
{
    const char *env = getenv("TESSERA_SOCKET");
    struct stat st;
    char port[16];

    if (a->is_unix || a->force_tcp || !host_is_loopback(a->host))
        return -1;
    snprintf(port, sizeof port, "%d", PROTO_TCP_PORT);
    if (env && *env)
        snprintf(path, n, "%s", env);
    else if (!strcmp(a->port, port))
        snprintf(path, n, "%s", PROTO_UNIX_PATH);
    else
        return -1;
    if (stat(path, &st) < 0 || !S_ISSOCK(st.st_mode))
        return -1;
    int fd = unix_socket_to(path);
    if (fd < 0)
        ui_debug("%s: the Unix socket %s does not answer (%s); using TCP", a->text,
                 path, strerror(errno));
    return fd;
}

static int connect_unix(const net_addr *a, client_err *e)
{
    int fd = unix_socket_to(a->path);

    if (fd < 0) {
        if (errno == EINTR)
            return client_err_interrupted(e);
        client_err_set(e, errno == EMFILE || errno == ENFILE ? EX_OSERR : EX_UNAVAILABLE,
                       "cannot connect to %s: %s", a->text, strerror(errno));
        e->lost = 1;
        return -1;
    }
    return fd;
}

/* Non-blocking connect to one address with a timeout; the socket is
 * blocking again on success. Returns fd, or -1 with errno-like *why. */
static int connect_one(const struct addrinfo *ai, int64_t deadline, int *why,
                       client_err *e)
{
    int fd = socket(ai->ai_family, ai->ai_socktype | SOCK_CLOEXEC | SOCK_NONBLOCK,
                    ai->ai_protocol);
    int soerr = 0;
    socklen_t sl = sizeof soerr;

    if (fd < 0) {
        *why = errno;
        return -1;
    }
    if (connect(fd, ai->ai_addr, ai->ai_addrlen) < 0) {
        if (errno != EINPROGRESS) {
            *why = errno;
            goto fail;
        }
        int r = wait_fd(fd, POLLOUT, deadline, e);
        if (r < 0) {
            *why = EINTR;
            goto fail;
        }
        if (r == 0) {
            *why = ETIMEDOUT;
            goto fail;
        }
        if (getsockopt(fd, SOL_SOCKET, SO_ERROR, &soerr, &sl) < 0 || soerr) {
            *why = soerr ? soerr : errno;
            goto fail;
        }
    }
    int fl = 1;
    setsockopt(fd, IPPROTO_TCP, TCP_NODELAY, &fl, sizeof fl);
    setsockopt(fd, SOL_SOCKET, SO_KEEPALIVE, &fl, sizeof fl);
    int flags = fcntl(fd, F_GETFL);
    if (flags < 0 || fcntl(fd, F_SETFL, flags & ~O_NONBLOCK) < 0) {
        *why = errno;
        goto fail;
    }
    return fd;
fail:
    close(fd);
    return -1;
}

static int connect_tcp(const net_addr *a, client_err *e)
{
    struct addrinfo hints, *res = NULL, *ai;
    int64_t deadline = deadline_of(CONNECT_MS);
    int fd = -1, why = 0, r;

    memset(&hints, 0, sizeof hints);
    hints.ai_family = AF_UNSPEC;
    hints.ai_socktype = SOCK_STREAM;
    r = getaddrinfo(a->host, a->port, &hints, &res);
    if (r != 0) {
        client_err_set(e, EX_UNAVAILABLE, "%s: %s", a->text,
                       r == EAI_SYSTEM ? strerror(errno) : gai_strerror(r));
        /* a name that does not resolve now may resolve in a moment */
        e->lost = r == EAI_AGAIN;
        return -1;
    }
    for (ai = res; ai && fd < 0; ai = ai->ai_next) {
        fd = connect_one(ai, deadline, &why, e);
        if (fd < 0 && why == EINTR) {
            freeaddrinfo(res);
            return client_err_interrupted(e);
        }
    }
    freeaddrinfo(res);
    if (fd < 0) {
        client_err_set(e, EX_UNAVAILABLE, "cannot connect to %s: %s", a->text,
                       strerror(why));
        e->lost = 1;
    }
    return fd;
}

static void conn_free(net_conn *c)
{
    if (!c)
        return;
    tls_free(c->tls);
    if (c->fd >= 0)
        close(c->fd);
    free(c->rbuf);
    proto_buf_free(&c->out);
    free(c);
}

/*
 * The TLS handshake on c (connected to a), within deadline. A server
 * without TLS answers the ClientHello in plain TSRP: its ERROR is read and
 * reported (a BUSY or SHUTDOWN keeps its code, so that the caller waits
 * or retries as for any server). 0, or -1 with e set.
 */
static int start_tls(net_conn *c, const net_addr *a, int64_t deadline, client_err *e)
{
    int flags = fcntl(c->fd, F_GETFL);
    short want = POLLOUT;

    if (flags < 0 || fcntl(c->fd, F_SETFL, flags | O_NONBLOCK) < 0) {
        client_err_set(e, EX_OSERR, "fcntl: %s", strerror(errno));
        return -1;
    }
    if (!(c->tls = tls_new(c->fd, a->host, a->ca, e)))
        return -1;
    for (;;) {
        int r = tls_handshake(c->tls, c->where, &want, e);
        if (r == 1)
            break;
        if (r < 0)
            return -1;
        if (r == 2) {
            proto_msg m;
            tls_free(c->tls);
            c->tls = NULL;
            int64_t left = deadline - client_now_ms();
            r = net_recv(c, &m, left > 0 ? (int)left : 0, e);
            if (r < 0)
                return -1;
            if (r > 0 && m.type == PROTO_ERROR) {
                client_err_server(e, &m.u.error);
                if (e->code == PROTO_E_BUSY || e->code == PROTO_E_SHUTDOWN)
                    return -1;
            }
            client_err_set(e, EX_NOPERM, "%s does not speak TLS on that port: it "
                           "answered our TLS handshake in plain TSRP%s%.*s%s; connect "
                           "without --tls (tokens, though, are sent only over TLS)",
                           c->where, r > 0 && m.type == PROTO_ERROR ? " (\"" : "",
                           r > 0 && m.type == PROTO_ERROR ? (int)m.u.error.message.len : 0,
                           r > 0 && m.type == PROTO_ERROR ? m.u.error.message.ptr : "",
                           r > 0 && m.type == PROTO_ERROR ? "\")" : "");
            return -1;
        }
        r = wait_fd(c->fd, want, deadline, e);
        if (r < 0)
            return -1;
        if (r == 0) {
            client_err_set(e, EX_UNAVAILABLE, "%s: no TLS handshake within %d s",
                           c->where, HANDSHAKE_MS / 1000);
            e->lost = 1;
            return -1;
        }
    }
    ui_debug("%s: TLS: %s", c->where, tls_describe(c->tls));
    return 0;
}

/* One connection and handshake, without waiting for a busy server. */
static net_conn *open_once(const net_addr *a, client_err *e)
{
    net_conn *c = calloc(1, sizeof *c);
    proto_msg m, r;
    char *cred = NULL, local[sizeof a->path];
    size_t credlen = 0;
    int method = PROTO_AUTH_NONE;

    if (!c) {
        client_err_set(e, EX_OSERR, "out of memory");
        return NULL;
    }
    c->fd = -1;
    c->recv_want = POLLIN;
    c->send_want = POLLOUT;
    c->who.uid = -1;
    proto_buf_init(&c->out, 0);
    snprintf(c->where, sizeof c->where, "%s", a->text);
    c->rbuf = malloc(RBUF_INITIAL);
    if (!c->rbuf) {
        client_err_set(e, EX_OSERR, "out of memory");
        goto fail;
    }
    c->rcap = RBUF_INITIAL;
    c->is_unix = a->is_unix;
    if (!a->is_unix && (c->fd = connect_local(a, local, sizeof local)) >= 0) {
        c->is_unix = 1;
        ui_debug("%s: on this host: using the Unix socket %s (--tcp keeps TCP)",
                 a->text, local);
        snprintf(c->where, sizeof c->where, "%s", local);
    }
    if (!c->is_unix) {
        method = auth_choose(a->auth, a->tls);
        if (method == PROTO_AUTH_TOKEN && !a->tls) {
            client_err_set(e, EX_NOPERM, "--auth token: a token is sent only over "
                           "TLS; add --tls, or --ca FILE (TESSERA_CA)");
            goto fail;
        }
        /* before connecting: a token file others can read is refused
         * whether or not the server is there */
        if (method == PROTO_AUTH_TOKEN && auth_token(&cred, &credlen, e) < 0)
            goto fail;
        ui_debug("%s: TCP%s, authentication %s%s", a->text, a->tls ? " with TLS" : "",
                 auth_name(method), a->auth == AUTH_AUTO ? " (the default for this "
                 "connection; --auth chooses)" : "");
    }
    if (c->fd < 0)
        c->fd = a->is_unix ? connect_unix(a, e) : connect_tcp(a, e);
    if (c->fd < 0)
        goto fail;
    c->timeout_ms = a->timeout_ms;
    c->last_rx_ms = client_now_ms();
    if (!c->is_unix && a->tls &&
        start_tls(c, a, client_now_ms() + HANDSHAKE_MS, e) < 0) {
        if (e->status == EX_TEMPFAIL)
            e->status = EX_UNAVAILABLE;
        goto fail;
    }
    /* made now, so that its time-to-live starts as late as it can */
    if (method == PROTO_AUTH_MUNGE && auth_munge(&cred, &credlen, e) < 0)
        goto fail;

    memset(&m, 0, sizeof m);
    m.type = PROTO_HELLO;
    m.u.hello.min_version = PROTO_VERSION_MIN;
    m.u.hello.max_version = PROTO_VERSION;
    m.u.hello.auth_method = (uint16_t)method;
    m.u.hello.software = proto_str_from(CLIENT_SOFTWARE);
    m.u.hello.credentials.ptr = (const uint8_t *)cred;
    m.u.hello.credentials.len = (uint32_t)credlen;
    int rc = net_request(c, &m, PROTO_HELLO_OK, &r, HANDSHAKE_MS, e);
    /* the HELLO went out (or never will): no copy of the credential
     * stays, neither ours nor the output buffer's */
    auth_wipe(cred, credlen);
    cred = NULL;
    if (c->out.data)
        explicit_bzero(c->out.data, c->out.cap);
    if (rc < 0) {
        /* a refusal during the handshake (BUSY, SHUTDOWN) is "try later" */
        if (e->status == EX_TEMPFAIL || e->lost)
            e->status = EX_UNAVAILABLE;
        goto fail;
    }
    if (r.u.hello_ok.version < PROTO_VERSION_MIN ||
        r.u.hello_ok.version > PROTO_VERSION) {
        client_err_set(e, EX_PROTOCOL, "%s: the server chose protocol version "
                       "%u; this client speaks %d to %d", c->where,
                       (unsigned)r.u.hello_ok.version, PROTO_VERSION_MIN,
                       PROTO_VERSION);
        goto fail;
    }
    c->version = r.u.hello_ok.version;
    snprintf(c->software, sizeof c->software, "%.*s",
             (int)r.u.hello_ok.software.len, r.u.hello_ok.software.ptr);
    if (c->version >= 4) {
        snprintf(c->who.user, sizeof c->who.user, "%.*s",
                 (int)r.u.hello_ok.user.len, r.u.hello_ok.user.ptr);
        c->who.uid = r.u.hello_ok.uid;
        c->who.auth = r.u.hello_ok.auth;
        c->who.admin = (r.u.hello_ok.flags & PROTO_HELLO_ADMIN) != 0;
    }
    c->may_ping = 1;
    ui_debug("%s: connected to %s, protocol version %u, over %s", c->where,
             c->software, (unsigned)c->version,
             c->is_unix ? "the Unix socket" : c->tls ? tls_describe(c->tls) : "TCP");
    if (c->version >= 4)
        ui_debug("%s: the server knows us as %s (uid %lld, by %s%s)", c->where,
                 c->who.user, (long long)c->who.uid,
                 c->who.auth == PROTO_OWNER_UNIX ? "the Unix socket" :
                 c->who.auth == PROTO_OWNER_MUNGE ? "munge" :
                 c->who.auth == PROTO_OWNER_TOKEN ? "token" : "nothing: anonymous",
                 c->who.admin ? ", admin" : "");
    return c;
fail:
    auth_wipe(cred, credlen);
    conn_free(c);
    return NULL;
}

net_conn *net_open(const net_addr *a, client_err *e)
{
    net_busy w;

    memset(&w, 0, sizeof w);
    for (;;) {
        net_conn *c = open_once(a, e);
        if (c || e->code != PROTO_E_BUSY)
            return c;
        if (net_busy_wait(&w, a, e) < 0)
            return NULL;
    }
}

net_conn *net_open_retry(const net_addr *a, int64_t budget_ms, client_err *e)
{
    backoff b;

    backoff_start(&b, budget_ms);
    for (;;) {
        net_conn *c = open_once(a, e);
        if (c || !e->lost)
            return c;
        int64_t pause = backoff_next(&b);
        if (pause <= 0) {
            client_err_append(e, " (gave up after %lld s)",
                              (long long)(budget_ms / 1000));
            e->status = EX_TEMPFAIL;
            return NULL;
        }
        ui_warn("%s; retrying in %.1f s", e->msg, (double)pause / 1000.0);
        if (backoff_sleep(pause, e) < 0)
            return NULL;
    }
}

void net_close(net_conn *c)
{
    conn_free(c);
}

uint32_t net_tag(net_conn *c)
{
    if (++c->next_tag == 0)
        c->next_tag = 1;
    return c->next_tag;
}

const char *net_where(const net_conn *c)
{
    return c->where;
}

const net_ident *net_who(const net_conn *c)
{
    return &c->who;
}

const char *net_transport(const net_conn *c, const char **detail)
{
    if (detail)
        *detail = c->tls ? tls_describe(c->tls) : "";
    return c->is_unix ? "unix" : c->tls ? "tls" : "tcp";
}

const char *net_software(const net_conn *c)
{
    return c->software;
}

unsigned net_version(const net_conn *c)
{
    return c->version;
}

/* --- frames -------------------------------------------------------------- */

/* Waits until c's socket takes more bytes, up to stall_ms. 0, or -1 with
 * e set (lost = 1 when the server stopped reading). */
static int wait_writable(net_conn *c, int stall_ms, client_err *e)
{
    int r = wait_fd(c->fd, c->send_want, deadline_of(stall_ms), e);
    if (r == 0)
        set_lost(e, c, "the server stopped reading");
    return r > 0 ? 0 : -1;
}

int net_can_pass_files(const net_conn *c)
{
    return c->is_unix && c->version >= 2;
}

/* send() of what c->out holds, with the descriptors fds[n] along
 * (SCM_RIGHTS) when n > 0: they travel with the first byte sent. */
static ssize_t send_some(net_conn *c, const int *fds, uint32_t n)
{
    if (c->tls) {               /* TCP: no descriptors travel */
        short want = POLLOUT;
        ssize_t w = tls_send(c->tls, proto_buf_pending(&c->out),
                             proto_buf_size(&c->out), &want);
        c->send_want = w < 0 && errno == EAGAIN ? want : POLLOUT;
        if (w < 0 && errno == EPROTO)
            errno = ECONNRESET;
        return w;
    }
    union {
        char buf[CMSG_SPACE(sizeof(int) * PROTO_MAX_ATTACHMENTS)];
        struct cmsghdr align;
    } u;
    struct iovec iov = {(void *)proto_buf_pending(&c->out), proto_buf_size(&c->out)};
    struct msghdr mh = {.msg_iov = &iov, .msg_iovlen = 1};
    if (n > 0) {
        mh.msg_control = u.buf;
        mh.msg_controllen = CMSG_SPACE(sizeof(int) * n);
        struct cmsghdr *cm = CMSG_FIRSTHDR(&mh);
        cm->cmsg_level = SOL_SOCKET;
        cm->cmsg_type = SCM_RIGHTS;
        cm->cmsg_len = CMSG_LEN(sizeof(int) * n);
        memcpy(CMSG_DATA(cm), fds, sizeof(int) * n);
    }
    return sendmsg(c->fd, &mh, MSG_NOSIGNAL | MSG_DONTWAIT);
}

/* Encodes m and writes all of c->out, fds[n] with its first byte, waiting
 * at most stall_ms at a time for the socket to take more. 0, or -1 with e
 * set (lost = 1: the link broke). */
static int send_frame(net_conn *c, const proto_msg *m, const int *fds,
                      uint32_t nfds, int stall_ms, client_err *e)
{
    proto_err perr;
    proto_msg mv = *m;

    mv.version = c->version;    /* 0 before HELLO_OK: HELLO's one layout */
    if (proto_encode(&c->out, &mv, &perr) < 0) {
        /* the codec checks what we send as the server would: our bug, or
         * an option the command line let through */
        client_err_set(e, perr.code == PROTO_E_INTERNAL ? EX_OSERR : EX_SOFTWARE,
                       "cannot send %s: %s", proto_type_name(m->type), perr.msg);
        return -1;
    }
    while (proto_buf_size(&c->out) > 0) {
        ssize_t n = send_some(c, fds, nfds);
        if (n > 0) {
            proto_buf_consume(&c->out, (size_t)n);
            nfds = 0;           /* they went with those bytes */
            continue;
        }
        if (n < 0 && (errno == EAGAIN || errno == EWOULDBLOCK)) {
            if (wait_writable(c, stall_ms, e) < 0)
                return -1;
            continue;
        }
        if (n < 0 && errno == EINTR) {
            if (client_interrupted())
                return client_err_interrupted(e);
            continue;
        }
        /* the server closed: what it said last (an ERROR) is worth more
         * than EPIPE; net_recv finds it */
        set_lost(e, c, n < 0 ? strerror(errno) : "connection closed");
        proto_buf_consume(&c->out, proto_buf_size(&c->out));
        return -1;
    }
    return 0;
}

int net_send_files(net_conn *c, const proto_msg *m, const int *fds, uint32_t n,
                   client_err *e)
{
    if (n == 0 || n > PROTO_MAX_ATTACHMENTS || !net_can_pass_files(c)) {
        client_err_set(e, EX_SOFTWARE, "cannot pass %u files on %s", n, c->where);
        return -1;
    }
    return send_frame(c, m, fds, n, SEND_STALL_MS, e);
}

int net_send(net_conn *c, const proto_msg *m, client_err *e)
{
    return send_frame(c, m, NULL, 0, SEND_STALL_MS, e);
}

void net_keepalive(net_conn *c, int on)
{
    c->may_ping = on;
}

/* The earlier of two deadlines (monotonic ms; -1: none). */
static int64_t earliest(int64_t a, int64_t b)
{
    if (a < 0)
        return b;
    if (b < 0)
        return a;
    return a < b ? a : b;
}

/* PING on a connection that has been quiet for half the server timeout.
 * Its write waits no longer than the server has before it counts as
 * gone. A broken link is left for the receive to find (with whatever the
 * server said before it closed); the PING then counts as unanswered. */
static int send_ping(net_conn *c, int64_t now, client_err *e)
{
    client_err serr;
    proto_msg m;
    int64_t left = c->last_rx_ms + c->timeout_ms - now;

    memset(&m, 0, sizeof m);
    m.type = PROTO_PING;
    m.tag = net_tag(c);
    m.u.ping.nonce = (uint64_t)now;
    if (send_frame(c, &m, NULL, 0, left > 0 ? (int)left : 0, &serr) < 0 &&
        !serr.lost) {
        *e = serr;
        return -1;
    }
    c->ping_tag = m.tag;
    c->ping_sent_ms = now;
    ui_debug("%s: nothing heard for %.1f s; sent PING", c->where,
             (double)(now - c->last_rx_ms) / 1000.0);
    return 0;
}

int net_recv(net_conn *c, proto_msg *m, int timeout_ms, client_err *e)
{
    int64_t deadline = deadline_of(timeout_ms);

    c->roff += c->last;
    c->last = 0;
    for (;;) {
        size_t used = 0;
        proto_err perr;
        if (c->roff == c->rlen)
            c->roff = c->rlen = 0;
        int r = proto_frame_decode(c->rbuf + c->roff, c->rlen - c->roff,
                                   c->version, m, &used, &perr);
        if (r > 0) {
            if (proto_type_from_client(m->type)) {
                client_err_set(e, EX_PROTOCOL, "%s: protocol error: the server "
                               "sent %s, a client message", c->where,
                               proto_type_name(m->type));
                return -1;
            }
            if (m->type == PROTO_PONG && c->ping_tag && m->tag == c->ping_tag) {
                ui_debug("%s: PONG after %.3f s", c->where,
                         (double)(client_now_ms() - c->ping_sent_ms) / 1000.0);
                c->ping_tag = 0;
                c->roff += used;
                continue;
            }
            c->last = used;
            return 1;
        }
        if (r < 0) {
            client_err_set(e, EX_PROTOCOL, "%s: protocol error: %s (%s)",
                           c->where, perr.msg, proto_error_name(perr.code));
            return -1;
        }
        /* used is what the frame needs: the header has been checked, so it
         * is at most a header plus PROTO_MAX_FRAME */
        if (c->roff + used > c->rcap) {
            memmove(c->rbuf, c->rbuf + c->roff, c->rlen - c->roff);
            c->rlen -= c->roff;
            c->roff = 0;
        }
        if (used > c->rcap) {
            uint8_t *nb = realloc(c->rbuf, used);
            if (!nb) {
                client_err_set(e, EX_OSERR, "out of memory for a frame of %zu "
                               "bytes", used);
                return -1;
            }
            c->rbuf = nb;
            c->rcap = used;
        }
        /* wake up for the caller's deadline, the PING, the server timeout */
        int64_t until = deadline;
        if (c->timeout_ms > 0) {
            if (c->may_ping && !c->ping_tag)
                until = earliest(until, c->last_rx_ms + c->timeout_ms / 2);
            until = earliest(until, c->last_rx_ms + c->timeout_ms);
        }
        /* bytes TLS holds already are not seen by poll */
        r = c->tls && tls_pending(c->tls) ? 1 : wait_fd(c->fd, c->recv_want, until, e);
        if (r < 0)
            return -1;
        if (r == 0) {
            int64_t now = client_now_ms();
            if (c->timeout_ms > 0 && now >= c->last_rx_ms + c->timeout_ms) {
                client_err_set(e, EX_TEMPFAIL, "%s: the server has not answered "
                               "for %d s", c->where, (c->timeout_ms + 999) / 1000);
                e->lost = 1;
                return -1;
            }
            if (c->timeout_ms > 0 && c->may_ping && !c->ping_tag &&
                now >= c->last_rx_ms + c->timeout_ms / 2) {
                if (send_ping(c, now, e) < 0)
                    return -1;
                continue;
            }
            if (deadline >= 0 && now >= deadline)
                return 0;
            continue;
        }
        ssize_t n;
        if (c->tls) {
            short want = POLLIN;
            n = tls_recv(c->tls, c->rbuf + c->rlen, c->rcap - c->rlen, &want);
            c->recv_want = n < 0 && errno == EAGAIN ? want : POLLIN;
            if (n < 0 && errno == EPROTO) {
                set_lost(e, c, tls_why(c->tls));
                return -1;
            }
        } else {
            n = recv(c->fd, c->rbuf + c->rlen, c->rcap - c->rlen, 0);
        }
        if (n > 0) {
            c->rlen += (size_t)n;
            c->last_rx_ms = client_now_ms();
        } else if (n == 0) {
            set_lost(e, c, c->rlen > c->roff ? "connection closed in the "
                     "middle of a frame" : "connection closed by the server");
            return -1;
        } else if (errno == EINTR) {
            if (client_interrupted())
                return client_err_interrupted(e);
        } else if (errno != EAGAIN) {
            set_lost(e, c, strerror(errno));
            return -1;
        }
    }
}

int net_await(net_conn *c, uint32_t tag, proto_msg *reply, int timeout_ms,
              client_err *e)
{
    int64_t deadline = deadline_of(timeout_ms);
    int left = -1;

    if (deadline >= 0) {
        int64_t l = deadline - client_now_ms();
        left = l < 0 ? 0 : (int)l;
    }
    reply->type = 0;
    int r = net_recv(c, reply, left, e);
    if (r < 0)
        return -1;
    if (r == 0) {
        client_err_set(e, EX_TEMPFAIL, "%s: no answer from the server in %d s",
                       c->where, timeout_ms / 1000);
        e->lost = 1;
        return -1;
    }
    if (reply->type == PROTO_ERROR && (reply->tag == tag || reply->tag == 0)) {
        client_err_server(e, &reply->u.error);
        return -1;
    }
    if (reply->tag != tag) {
        client_err_set(e, EX_PROTOCOL, "%s: protocol error: got %s with tag %u "
                       "while waiting for the answer to tag %u", c->where,
                       proto_type_name(reply->type), (unsigned)reply->tag,
                       (unsigned)tag);
        return -1;
    }
    return 0;
}

int net_request(net_conn *c, proto_msg *m, uint16_t want, proto_msg *reply,
                int timeout_ms, client_err *e)
{
    client_err serr;

    m->tag = net_tag(c);
    reply->type = 0;
    /* when the send fails the server may have said why it closed: its
     * ERROR, read below, tells more than EPIPE */
    if (net_send(c, m, &serr) < 0 && !serr.lost) {
        *e = serr;
        return -1;
    }
    if (net_await(c, m->tag, reply, timeout_ms, e) < 0)
        return -1;
    if (reply->type != want) {
        client_err_set(e, EX_PROTOCOL, "%s: protocol error: expected %s in "
                       "answer to %s, got %s", c->where, proto_type_name(want),
                       proto_type_name(m->type), proto_type_name(reply->type));
        return -1;
    }
    return 0;
}
