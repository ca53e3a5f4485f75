/*
 * ui.c -- the user interface of `tessera`: the output modes, messages on
 * stderr, the progress bar, and JSON lines on stdout (ui.h).
 *
 * Messages: every "tessera: ..." line on stderr goes through say(), which
 * erases the progress bar first, so a message never lands in the middle
 * of it. Which lines appear depends on the modes main set with ui_init.
 *
 * The bar: one line on a terminal (stderr) redrawn in place with "\r" and
 * erase-to-end-of-line, at most 10 times a second however fast tiles
 * arrive, and ended with a newline by ui_progress_finish. With --json,
 * each PROGRESS frame becomes a "progress" event instead. One job is shown
 * at a time, so the state is a single static record.
 *
 * JSON: written straight to stdout, member by member, so nothing is ever
 * truncated; ui_json_end flushes so that a script reading the pipe sees
 * each event as it happens. Strings from the server are valid UTF-8 (the
 * codec checks); strings from the command line or the file system may not
 * be, and their invalid bytes become U+FFFD so the line always parses.
 *
 * It calls nothing of the client but client.h's plumbing (the clock, the
 * UTF-8 check).
 */
#include <inttypes.h>
#include <stdarg.h>
#include <stdio.h>
#include <string.h>
#include <sys/ioctl.h>
#include <unistd.h>

#include "client/ui.h"

#define REDRAW_MS   100     /* at most ~10 Hz */
#define TICK_MS     1000    /* ETA countdown when nothing arrives */
#define REST_COLS   52      /* " 100.0%  NNNN/NNNN tiles  NNN.N Mrays/s  ETA 1h02m" */

enum bar_mode { BAR_OFF, BAR_TERMINAL, BAR_JSON };

static int ui_flags;            /* UI_* */

static struct {
    enum bar_mode mode;
    uint64_t job;
    int have;               /* a PROGRESS has arrived */
    proto_progress last;
    int64_t last_at;        /* monotonic ms it arrived */
    uint32_t received;      /* tiles written here; UINT32_MAX: no tiles */
    uint32_t total;
    int64_t drawn_at;
    int drawn;              /* the bar is on the terminal now */
} P;

static int json_first;      /* no member yet in the object being written */

/* --- modes ------------------------------------------------------------------ */

void ui_init(int flags)
{
    ui_flags = flags;
}

int ui_json_mode(void)
{
    return (ui_flags & UI_JSON) != 0;
}

int ui_quiet_mode(void)
{
    return (ui_flags & UI_QUIET) != 0;
}

/* --- messages --------------------------------------------------------------- */

/* One "tessera: ..." line on stderr, with the progress bar out of the way. */
static void say(const char *fmt, va_list ap)
{
    ui_progress_suspend();
    fputs("tessera: ", stderr);
    vfprintf(stderr, fmt, ap);
    fputc('\n', stderr);
}

void ui_note(const char *fmt, ...)
{
    va_list ap;

    if (ui_flags & (UI_QUIET | UI_JSON))
        return;
    va_start(ap, fmt);
    say(fmt, ap);
    va_end(ap);
}

void ui_warn(const char *fmt, ...)
{
    va_list ap;

    if (ui_flags & UI_QUIET)
        return;
    va_start(ap, fmt);
    say(fmt, ap);
    va_end(ap);
}

void ui_error(const char *fmt, ...)
{
    va_list ap;

    va_start(ap, fmt);
    say(fmt, ap);
    va_end(ap);
}

void ui_debug(const char *fmt, ...)
{
    va_list ap;

    if (!(ui_flags & UI_VERBOSE))
        return;
    va_start(ap, fmt);
    say(fmt, ap);
    va_end(ap);
}

int ui_fail(const client_err *e, uint64_t job)
{
    ui_error("%s", e->msg);
    if (ui_flags & UI_JSON) {
        ui_json_begin("error");
        if (job)
            ui_json_u64("job", job);
        ui_json_i64("exit", e->status);
        ui_json_cstr("message", e->msg);
        ui_json_end();
    }
    return e->status;
}

/* --- the progress bar --------------------------------------------------------- */

void ui_progress_start(uint64_t job)
{
    memset(&P, 0, sizeof P);
    P.job = job;
    P.received = UINT32_MAX;
    if (ui_flags & UI_JSON)
        P.mode = BAR_JSON;
    else if (!(ui_flags & UI_QUIET) && isatty(STDERR_FILENO))
        P.mode = BAR_TERMINAL;
    else
        P.mode = BAR_OFF;
}

static void fmt_duration(char *b, size_t n, int64_t ms)
{
    int64_t s = (ms + 999) / 1000;

    if (s >= 3600)
        snprintf(b, n, "%lldh%02lldm", (long long)(s / 3600),
                 (long long)(s / 60 % 60));
    else if (s >= 60)
        snprintf(b, n, "%lldm%02llds", (long long)(s / 60), (long long)(s % 60));
    else
        snprintf(b, n, "%llds", (long long)s);
}

static void fmt_rate(char *b, size_t n, double per_s)
{
    if (per_s >= 1e9)
        snprintf(b, n, "%.1f Grays/s", per_s / 1e9);
    else if (per_s >= 1e6)
        snprintf(b, n, "%.1f Mrays/s", per_s / 1e6);
    else if (per_s >= 1e3)
        snprintf(b, n, "%.1f krays/s", per_s / 1e3);
    else
        snprintf(b, n, "%.0f rays/s", per_s);
}

static int term_cols(void)
{
    struct winsize ws;

    if (ioctl(STDERR_FILENO, TIOCGWINSZ, &ws) == 0 && ws.ws_col >= 20)
        return ws.ws_col;
    return 80;
}

static void draw(void)
{
    char line[512], rest[256], eta[32], rate[32];
    int64_t now = client_now_ms();
    uint32_t total = P.total ? P.total : P.last.tiles_total;
    uint32_t done = P.received != UINT32_MAX ? P.received : P.last.tiles_done;

    /* tiles may overtake the PROGRESS that says the job runs */
    if (P.have && P.last.state == PROTO_JOB_QUEUED && done == 0) {
        snprintf(line, sizeof line, "job %llu: queued, position %u",
                 (unsigned long long)P.job, (unsigned)P.last.queue_pos);
    } else if (P.have && P.last.state == PROTO_JOB_BLOCKED) {
        /* waiting for the server's disk or memory: status says which */
        snprintf(line, sizeof line, "job %llu: blocked at %u/%u tiles "
                 "(`tessera status %llu` says why)", (unsigned long long)P.job,
                 (unsigned)done, (unsigned)total, (unsigned long long)P.job);
    } else {
        double frac = total ? (double)done / total : 0.0;
        if (frac > 1.0)
            frac = 1.0;
        rate[0] = eta[0] = '\0';
        if (P.have && P.last.elapsed_ms > 0)
            fmt_rate(rate, sizeof rate,
                     (double)P.last.rays * 1000.0 / (double)P.last.elapsed_ms);
        if (P.have && P.last.eta_ms >= 0 && done < total) {
            int64_t left = P.last.eta_ms - (now - P.last_at);
            strcpy(eta, "ETA ");
            fmt_duration(eta + 4, sizeof eta - 4, left > 0 ? left : 0);
        }
        snprintf(rest, sizeof rest, " %5.1f%%  %u/%u tiles%s%s%s%s",
                 frac * 100.0, (unsigned)done, (unsigned)total,
                 rate[0] ? "  " : "", rate, eta[0] ? "  " : "", eta);
        char head[48];
        snprintf(head, sizeof head, "job %llu ", (unsigned long long)P.job);
        /* room for the longest rest, so the bar keeps its size */
        int width = term_cols() - 1 - (int)strlen(head) - 2 - REST_COLS;
        if (width > 40)
            width = 40;
        if (width >= 10) {
            char bar[48];
            int fill = (int)(frac * width + 0.5);
            for (int i = 0; i < width; i++)
                bar[i] = i < fill ? '#' : '.';
            bar[width] = '\0';
            snprintf(line, sizeof line, "%s[%s]%s", head, bar, rest);
        } else {
            snprintf(line, sizeof line, "%s%s", head, rest);
        }
    }
    fprintf(stderr, "\r%s\033[K", line);
    fflush(stderr);
    P.drawn = 1;
    P.drawn_at = now;
}

void ui_progress_update(const proto_progress *p, uint32_t received)
{
    int changed = !P.have || p->state != P.last.state;

    P.last = *p;
    P.have = 1;
    P.last_at = client_now_ms();
    P.received = received;
    if (P.mode == BAR_JSON) {
        ui_json_begin("progress");
        ui_json_u64("job", p->job_id);
        ui_json_u64("tiles_done", p->tiles_done);
        ui_json_u64("tiles_total", p->tiles_total);
        if (received != UINT32_MAX)
            ui_json_u64("tiles_received", received);
        ui_json_u64("rays", p->rays);
        ui_json_u64("elapsed_ms", p->elapsed_ms);
        ui_json_i64("eta_ms", p->eta_ms);
        ui_json_u64("queue_pos", p->queue_pos);
        ui_json_cstr("state", proto_state_name(p->state));
        ui_json_end();
    } else if (P.mode == BAR_TERMINAL &&
               (changed || P.last_at - P.drawn_at >= REDRAW_MS)) {
        draw();
    }
}

void ui_progress_tile(uint32_t received, uint32_t total)
{
    P.received = received;
    P.total = total;
    if (P.mode == BAR_TERMINAL &&
        (client_now_ms() - P.drawn_at >= REDRAW_MS || received == total))
        draw();
}

void ui_progress_tick(void)
{
    if (P.mode == BAR_TERMINAL && P.have &&
        client_now_ms() - P.drawn_at >= TICK_MS)
        draw();
}

void ui_progress_finish(void)
{
    if (P.mode == BAR_TERMINAL && (P.drawn || P.have)) {
        draw();
        fputc('\n', stderr);
        fflush(stderr);
    }
    P.drawn = 0;
    P.mode = BAR_OFF;
}

void ui_progress_suspend(void)
{
    if (P.mode == BAR_TERMINAL && P.drawn) {
        fputs("\r\033[K", stderr);
        fflush(stderr);
        P.drawn = 0;
    }
}

/* --- JSON lines --------------------------------------------------------------- */

static void put_string(const char *str, size_t len)
{
    const unsigned char *s = (const unsigned char *)str;
    size_t i = 0;

    putchar('"');
    while (i < len) {
        unsigned char ch = s[i];
        if (ch == '"' || ch == '\\') {
            putchar('\\');
            putchar(ch);
            i++;
        } else if (ch == '\n') {
            fputs("\\n", stdout);
            i++;
        } else if (ch == '\t') {
            fputs("\\t", stdout);
            i++;
        } else if (ch < 0x20 || ch == 0x7f) {
            printf("\\u%04x", ch);
            i++;
        } else {
            size_t n = client_utf8_seq(s + i, len - i);
            if (n == 0) {
                fputs("\\ufffd", stdout);
                i++;
            } else {
                fwrite(s + i, 1, n, stdout);
                i += n;
            }
        }
    }
    putchar('"');
}

static void key(const char *k)
{
    if (!json_first)
        putchar(',');
    json_first = 0;
    put_string(k, strlen(k));
    putchar(':');
}

void ui_json_begin(const char *event)
{
    putchar('{');
    json_first = 1;
    if (event)
        ui_json_cstr("event", event);
}

void ui_json_u64(const char *k, uint64_t v)
{
    key(k);
    printf("%" PRIu64, v);
}

void ui_json_i64(const char *k, int64_t v)
{
    key(k);
    printf("%" PRId64, v);
}

void ui_json_bool(const char *k, int v)
{
    key(k);
    fputs(v ? "true" : "false", stdout);
}

void ui_json_null(const char *k)
{
    key(k);
    fputs("null", stdout);
}

void ui_json_str(const char *k, const char *s, size_t len)
{
    key(k);
    put_string(s, len);
}

void ui_json_cstr(const char *k, const char *s)
{
    ui_json_str(k, s, strlen(s));
}

void ui_json_end(void)
{
    fputs("}\n", stdout);
    fflush(stdout);
}
