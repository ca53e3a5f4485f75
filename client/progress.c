/*
 * progress.c -- how a watched job's progress reaches the user: a bar on a
 * terminal (stderr), or one JSON "progress" event per PROGRESS frame with
 * --json, or nothing.
 *
 * The bar is one line redrawn in place with "\r" and erase-to-end-of-line,
 * at most 10 times a second however fast tiles arrive, and ended with a
 * newline by progress_finish. Anything else printed on stderr first calls
 * progress_suspend (client_note and client_err_print do), so messages never
 * land in the middle of the bar. One job is shown at a time, so the state
 * is a single static record.
 */
#include <stdio.h>
#include <string.h>
#include <sys/ioctl.h>
#include <unistd.h>

#include "client/client.h"

#define REDRAW_MS   100     /* at most ~10 Hz */
#define TICK_MS     1000    /* ETA countdown when nothing arrives */
#define REST_COLS   52      /* " 100.0%  NNNN/NNNN tiles  NNN.N Mrays/s  ETA 1h02m" */

static struct {
    enum progress_mode mode;
    uint64_t job;
    int have;               /* a PROGRESS has arrived */
    proto_progress last;
    int64_t last_at;        /* monotonic ms it arrived */
    uint32_t received;      /* tiles written here; UINT32_MAX: no tiles */
    uint32_t total;
    int64_t drawn_at;
    int drawn;              /* the bar is on the terminal now */
} P;

void progress_start(uint64_t job)
{
    memset(&P, 0, sizeof P);
    P.job = job;
    P.received = UINT32_MAX;
    if (client_json)
        P.mode = PROGRESS_JSON;
    else if (!client_quiet && isatty(STDERR_FILENO))
        P.mode = PROGRESS_BAR;
    else
        P.mode = PROGRESS_OFF;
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

void progress_update(const proto_progress *p, uint32_t received)
{
    int changed = !P.have || p->state != P.last.state;

    P.last = *p;
    P.have = 1;
    P.last_at = client_now_ms();
    P.received = received;
    if (P.mode == PROGRESS_JSON) {
        jsonout_begin("progress");
        jsonout_u64("job", p->job_id);
        jsonout_u64("tiles_done", p->tiles_done);
        jsonout_u64("tiles_total", p->tiles_total);
        if (received != UINT32_MAX)
            jsonout_u64("tiles_received", received);
        jsonout_u64("rays", p->rays);
        jsonout_u64("elapsed_ms", p->elapsed_ms);
        jsonout_i64("eta_ms", p->eta_ms);
        jsonout_u64("queue_pos", p->queue_pos);
        jsonout_cstr("state", proto_state_name(p->state));
        jsonout_end();
    } else if (P.mode == PROGRESS_BAR &&
               (changed || P.last_at - P.drawn_at >= REDRAW_MS)) {
        draw();
    }
}

void progress_tile(uint32_t received, uint32_t total)
{
    P.received = received;
    P.total = total;
    if (P.mode == PROGRESS_BAR &&
        (client_now_ms() - P.drawn_at >= REDRAW_MS || received == total))
        draw();
}

void progress_tick(void)
{
    if (P.mode == PROGRESS_BAR && P.have &&
        client_now_ms() - P.drawn_at >= TICK_MS)
        draw();
}

void progress_finish(void)
{
    if (P.mode == PROGRESS_BAR && (P.drawn || P.have)) {
        draw();
        fputc('\n', stderr);
        fflush(stderr);
    }
    P.drawn = 0;
    P.mode = PROGRESS_OFF;
}

void progress_suspend(void)
{
    if (P.mode == PROGRESS_BAR && P.drawn) {
        fputs("\r\033[K", stderr);
        fflush(stderr);
        P.drawn = 0;
    }
}
