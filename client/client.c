/*
 * client.c -- the client's plumbing: errors and the exit statuses they map
 * to, clocks, signals, job ids, random tokens and UTF-8.
 *
 * It owns no connection and no file and prints nothing (ui.c does);
 * everything here is small and shared by the other files, and it calls
 * none of them. The exit status table itself is printed by main.c's
 * --help and follows sysexits.h.
 */
#include <errno.h>
#include <inttypes.h>
#include <fcntl.h>
#include <signal.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/random.h>
#include <time.h>
#include <unistd.h>

#include "client/client.h"

static volatile sig_atomic_t got_signal;

void client_err_set(client_err *e, int status, const char *fmt, ...)
{
    va_list ap;

    e->status = status;
    e->lost = 0;
    e->code = 0;
    va_start(ap, fmt);
    vsnprintf(e->msg, sizeof e->msg, fmt, ap);
    va_end(ap);
}

void client_err_prefix(client_err *e, const char *fmt, ...)
{
    char pre[512];
    va_list ap;
    size_t pl, ml;

    va_start(ap, fmt);
    vsnprintf(pre, sizeof pre, fmt, ap);
    va_end(ap);
    pl = strlen(pre);
    ml = strnlen(e->msg, sizeof e->msg - 1);
    if (pl + ml > sizeof e->msg - 1)
        ml = sizeof e->msg - 1 - pl;
    memmove(e->msg + pl, e->msg, ml);
    memcpy(e->msg, pre, pl);
    e->msg[pl + ml] = '\0';
}

void client_err_append(client_err *e, const char *fmt, ...)
{
    size_t ml = strnlen(e->msg, sizeof e->msg - 1);
    va_list ap;

    va_start(ap, fmt);
    vsnprintf(e->msg + ml, sizeof e->msg - ml, fmt, ap);
    va_end(ap);
}

int client_status_of_code(uint16_t code)
{
    switch (code) {
    case PROTO_E_BAD_SCENE:
    case PROTO_E_BAD_REQUEST:
    case PROTO_E_TOO_LARGE:
    case PROTO_E_JOB_STATE:
        return EX_DATAERR;
    case PROTO_E_NO_SUCH_JOB:
        return EX_NOINPUT;
    case PROTO_E_PERMISSION:
    case PROTO_E_AUTH:
        return EX_NOPERM;
    case PROTO_E_BAD_FRAME:         /* the server says we sent garbage */
    case PROTO_E_UNKNOWN_TYPE:
    case PROTO_E_SEQUENCE:
        return EX_PROTOCOL;
    case PROTO_E_TIMEOUT:
        return EX_TEMPFAIL;
    case PROTO_E_BUSY:              /* once --wait-busy is over */
    case PROTO_E_LIMIT:             /* the user's own jobs or work: at once */
        return EX_UNAVAILABLE;
    default:                        /* VERSION, INTERNAL, SHUTDOWN, new codes */
        return EX_UNAVAILABLE;
    }
}

void client_err_server(client_err *e, const proto_error *er)
{
    int status = client_status_of_code(er->code);
    const char *text = er->message.len ? er->message.ptr : "no reason given";
    int len = er->message.len ? (int)er->message.len : (int)strlen(text);

    if (er->code == PROTO_E_BAD_SCENE || er->code == PROTO_E_NO_SUCH_JOB)
        /* these already say where and what, in the user's terms */
        client_err_set(e, status, "%.*s", len, text);
    else if (er->code == PROTO_E_BUSY)
        /* for now: the waiting, or giving up, is said after it */
        client_err_set(e, status, "the server is busy: %.*s", len, text);
    else
        /* codes users rarely meet get named, so they can be looked up */
        client_err_set(e, status, "server: %.*s (%s)", len, text,
                       proto_error_name(er->code));
    e->code = er->code;
    /* the daemon stopping, dropping us or turning us away for now is a
     * broken link, not a refusal */
    if (er->fatal && (er->code == PROTO_E_SHUTDOWN || er->code == PROTO_E_TIMEOUT ||
                      er->code == PROTO_E_BUSY))
        e->lost = 1;
}

int64_t client_now_ms(void)
{
    struct timespec ts;

    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (int64_t)ts.tv_sec * 1000 + ts.tv_nsec / 1000000;
}

static void on_signal(int sig)
{
    got_signal = sig;
}

void client_signals_install(void)
{
    struct sigaction sa;

    memset(&sa, 0, sizeof sa);
    sa.sa_handler = on_signal;
    sigemptyset(&sa.sa_mask);
    sa.sa_flags = 0;                /* no SA_RESTART: poll() returns EINTR */
    sigaction(SIGINT, &sa, NULL);
    sigaction(SIGTERM, &sa, NULL);
    signal(SIGPIPE, SIG_IGN);
}

int client_interrupted(void)
{
    return got_signal;
}

int client_err_interrupted(client_err *e)
{
    int sig = got_signal ? got_signal : SIGINT;

    client_err_set(e, 128 + sig, "interrupted");
    return -1;
}

void client_shell_word(char *buf, size_t n, const char *s)
{
    static const char safe[] = "ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz"
                               "0123456789_@%+=:,./-";
    size_t k = 0;

    if (*s && strspn(s, safe) == strlen(s)) {
        snprintf(buf, n, "%s", s);
        return;
    }
    if (n < 3) {
        if (n)
            buf[0] = '\0';
        return;
    }
    buf[k++] = '\'';
    for (; *s; s++) {
        /* a quote inside: end the quoting, an escaped quote, go on */
        size_t pl = *s == '\'' ? 4 : 1;
        if (k + pl + 2 > n)         /* room for the closing quote and NUL */
            break;
        memcpy(buf + k, *s == '\'' ? "'\\''" : s, pl);
        k += pl;
    }
    buf[k++] = '\'';
    buf[k] = '\0';
}

int client_parse_job(const char *s, uint64_t *id)
{
    uint64_t v = 0;

    if (!*s)
        return -1;
    for (; *s; s++) {
        if (*s < '0' || *s > '9')
            return -1;
        if (v > (UINT64_MAX - (uint64_t)(*s - '0')) / 10)
            return -1;
        v = v * 10 + (uint64_t)(*s - '0');
    }
    if (v == 0)
        return -1;
    *id = v;
    return 0;
}

int client_random_token(uint64_t *out, client_err *e)
{
    uint64_t v = 0;
    int fd;

    do {
        ssize_t n = getrandom(&v, sizeof v, 0);
        if (n != (ssize_t)sizeof v) {
            /* an old kernel: the device does the same */
            fd = open("/dev/urandom", O_RDONLY | O_CLOEXEC);
            if (fd < 0 || read(fd, &v, sizeof v) != (ssize_t)sizeof v) {
                client_err_set(e, EX_OSERR, "cannot get random bytes: %s",
                               strerror(errno));
                if (fd >= 0)
                    close(fd);
                return -1;
            }
            close(fd);
        }
    } while (v == 0);
    *out = v;
    return 0;
}

size_t client_utf8_seq(const unsigned char *s, size_t n)
{
    size_t len, i;
    uint32_t cp;

    if (s[0] < 0x80)
        return 1;
    if (s[0] >= 0xc2 && s[0] <= 0xdf) {
        len = 2;
        cp = s[0] & 0x1f;
    } else if (s[0] >= 0xe0 && s[0] <= 0xef) {
        len = 3;
        cp = s[0] & 0x0f;
    } else if (s[0] >= 0xf0 && s[0] <= 0xf4) {
        len = 4;
        cp = s[0] & 0x07;
    } else {
        return 0;
    }
    if (n < len)
        return 0;
    for (i = 1; i < len; i++) {
        if ((s[i] & 0xc0) != 0x80)
            return 0;
        cp = cp << 6 | (s[i] & 0x3f);
    }
    if ((len == 3 && (cp < 0x800 || (cp >= 0xd800 && cp <= 0xdfff))) ||
        (len == 4 && (cp < 0x10000 || cp > 0x10ffff)))
        return 0;
    return len;
}
