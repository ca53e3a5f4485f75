/*
 * cmd_jobs.c -- the one-request commands: `tessera status JOB`, `list`,
 * `cancel JOB` and `priority JOB N`.
 *
 * Each opens a connection, sends one request, prints the answer (a block
 * or a table for people, JSON lines with --json) and closes. They do not
 * retry a broken connection: a CANCEL that may or may not have arrived is
 * for the user to look at, not to repeat blindly. A BUSY answer says the
 * request was not carried out, so that one is asked again (--wait-busy).
 */
#include <inttypes.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "client/cmd.h"
#include "client/net.h"
#include "client/ui.h"

#define LABEL_COLS  24      /* the label column of `tessera list` */

static void fmt_time(char *b, size_t n, int64_t ms, int seconds)
{
    time_t t = (time_t)(ms / 1000);
    struct tm tm;

    if (ms <= 0 || !localtime_r(&t, &tm)) {
        snprintf(b, n, "-");
        return;
    }
    strftime(b, n, seconds ? "%Y-%m-%d %H:%M:%S" : "%Y-%m-%d %H:%M", &tm);
}

static void fmt_duration(char *b, size_t n, int64_t ms)
{
    int64_t s = ms / 1000;

    if (ms < 0)
        snprintf(b, n, "unknown");
    else if (s >= 3600)
        snprintf(b, n, "%lldh%02lldm%02llds", (long long)(s / 3600),
                 (long long)(s / 60 % 60), (long long)(s % 60));
    else if (s >= 60)
        snprintf(b, n, "%lldm%02llds", (long long)(s / 60), (long long)(s % 60));
    else
        snprintf(b, n, "%.1fs", (double)ms / 1000.0);
}

static int percent(const proto_job_info *j)
{
    return j->tiles_total ? (int)((uint64_t)j->tiles_done * 100 / j->tiles_total) : 0;
}

static void json_job(const proto_job_info *j)
{
    ui_json_begin(NULL);
    ui_json_u64("job", j->job_id);
    ui_json_cstr("state", proto_state_name(j->state));
    ui_json_i64("priority", j->priority);
    ui_json_u64("tiles_done", j->tiles_done);
    ui_json_u64("tiles_total", j->tiles_total);
    ui_json_u64("width", j->width);
    ui_json_u64("height", j->height);
    ui_json_u64("spp", j->spp);
    ui_json_u64("queue_pos", j->queue_pos);
    ui_json_u64("rays", j->rays);
    ui_json_i64("submitted_ms", j->submitted_ms);
    ui_json_i64("started_ms", j->started_ms);
    ui_json_i64("finished_ms", j->finished_ms);
    ui_json_u64("elapsed_ms", j->elapsed_ms);
    ui_json_i64("eta_ms", j->eta_ms);
    ui_json_str("label", j->label.ptr, j->label.len);
    ui_json_str("scene", j->scene_name.ptr, j->scene_name.len);
    ui_json_str("message", j->message.ptr, j->message.len);
    ui_json_end();
}

static void print_status(const proto_job_info *j)
{
    char t[64];

    printf("job %" PRIu64 ": %s\n", j->job_id, proto_state_name(j->state));
    if (j->label.len)
        printf("  label:      %.*s\n", (int)j->label.len, j->label.ptr);
    printf("  scene:      %.*s\n", (int)j->scene_name.len, j->scene_name.ptr);
    printf("  image:      %ux%u, %u spp\n", (unsigned)j->width,
           (unsigned)j->height, (unsigned)j->spp);
    printf("  priority:   %d\n", (int)j->priority);
    printf("  progress:   %d%% (%u of %u tiles)\n", percent(j),
           (unsigned)j->tiles_done, (unsigned)j->tiles_total);
    if (j->state == PROTO_JOB_QUEUED && j->queue_pos)
        printf("  queue:      position %u\n", (unsigned)j->queue_pos);
    if (j->elapsed_ms > 0)
        printf("  rays:       %.3g (%.3g per second)\n", (double)j->rays,
               (double)j->rays * 1000.0 / (double)j->elapsed_ms);
    else
        printf("  rays:       %.3g\n", (double)j->rays);
    fmt_time(t, sizeof t, j->submitted_ms, 1);
    printf("  submitted:  %s\n", t);
    fmt_time(t, sizeof t, j->started_ms, 1);
    printf("  started:    %s\n", t);
    fmt_time(t, sizeof t, j->finished_ms, 1);
    printf("  finished:   %s\n", t);
    fmt_duration(t, sizeof t, (int64_t)j->elapsed_ms);
    printf("  rendering:  %s\n", t);
    if (j->state == PROTO_JOB_QUEUED || j->state == PROTO_JOB_RUNNING ||
        j->state == PROTO_JOB_BLOCKED) {
        fmt_duration(t, sizeof t, j->eta_ms);
        printf("  remaining:  %s%s\n", t, j->eta_ms >= 0 ? " (estimate)" : "");
    }
    if (j->message.len)
        printf("  message:    %.*s\n", (int)j->message.len, j->message.ptr);
}

/* Prints at most cols characters of s (n bytes of UTF-8), padded to cols;
 * a cut is marked with "...". */
static void print_cell(const char *s, size_t n, int cols)
{
    size_t chars = 0, i, cut = n;

    for (i = 0; i < n; i++)
        if (((unsigned char)s[i] & 0xc0) != 0x80)
            chars++;
    if (chars > (size_t)cols) {
        size_t c = 0;
        for (i = 0; i < n; i++) {
            if (((unsigned char)s[i] & 0xc0) != 0x80 && c++ == (size_t)cols - 3)
                break;
        }
        cut = i;
        printf("%.*s...", (int)cut, s);
        return;
    }
    printf("%.*s%*s", (int)n, s, cols - (int)chars, "");
}

static void print_row(const proto_job_info *j)
{
    char size[32], t[32], pct[8];

    snprintf(size, sizeof size, "%ux%u", (unsigned)j->width, (unsigned)j->height);
    snprintf(pct, sizeof pct, "%d%%", percent(j));
    fmt_time(t, sizeof t, j->submitted_ms, 0);
    printf("%6" PRIu64 "  %-9s  %4d  %8s  %-11s  %4u  ", j->job_id,
           proto_state_name(j->state), (int)j->priority, pct, size,
           (unsigned)j->spp);
    if (j->label.len)
        print_cell(j->label.ptr, j->label.len, LABEL_COLS);
    else
        print_cell(j->scene_name.ptr, j->scene_name.len, LABEL_COLS);
    printf("  %s\n", t);
}

/* Connects, sends m, waits for want; a BUSY answer has it all done again
 * after a pause (--wait-busy: the request was not carried out). On
 * failure prints and returns the status; on success returns 0 with c open
 * and r filled. */
static int ask(const net_addr *a, net_conn **c, proto_msg *m, uint16_t want,
               proto_msg *r, uint64_t job)
{
    net_busy busy;
    client_err e;

    memset(&busy, 0, sizeof busy);
    for (;;) {
        *c = net_open(a, &e);
        if (!*c)
            return ui_fail(&e, job);
        if (net_request(*c, m, want, r, CLIENT_REPLY_MS, &e) == 0)
            return 0;
        net_close(*c);
        *c = NULL;
        if (e.code != PROTO_E_BUSY || net_busy_wait(&busy, a, &e) < 0)
            return ui_fail(&e, job);
    }
}

static uint64_t job_arg(const client_opts *o)
{
    uint64_t id = 0;

    client_parse_job(o->args[0], &id);      /* main checked it */
    return id;
}

int cmd_jobs_status(const client_opts *o, const net_addr *a)
{
    proto_msg m, r;
    net_conn *c;
    int rc;

    memset(&m, 0, sizeof m);
    m.type = PROTO_STATUS;
    m.u.job.job_id = job_arg(o);
    if ((rc = ask(a, &c, &m, PROTO_STATUS_REPLY, &r, m.u.job.job_id)) != 0)
        return rc;
    if (ui_json_mode())
        json_job(&r.u.status.job);
    else
        print_status(&r.u.status.job);
    net_close(c);
    return 0;
}

int cmd_jobs_list(const client_opts *o, const net_addr *a)
{
    proto_msg m, r;
    proto_job_info j;
    net_conn *c;
    size_t cur = 0;
    int rc;

    memset(&m, 0, sizeof m);
    m.type = PROTO_LIST;
    m.u.list.state_mask = o->state_mask;
    if ((rc = ask(a, &c, &m, PROTO_LIST_REPLY, &r, 0)) != 0)
        return rc;
    if (!ui_json_mode() && r.u.list_reply.count > 0) {
        printf("%6s  %-9s  %4s  %8s  %-11s  %4s  %-*s  %s\n", "ID", "STATE",
               "PRI", "PROGRESS", "SIZE", "SPP", LABEL_COLS, "LABEL", "SUBMITTED");
    }
    while (proto_list_job(&r.u.list_reply, &cur, &j)) {
        if (ui_json_mode())
            json_job(&j);
        else
            print_row(&j);
    }
    if (r.u.list_reply.count < r.u.list_reply.total)
        ui_note("showing the first %u of %u jobs",
                (unsigned)r.u.list_reply.count, (unsigned)r.u.list_reply.total);
    else if (r.u.list_reply.total == 0)
        ui_note("no jobs");
    fflush(stdout);
    net_close(c);
    return 0;
}

/* CANCEL and SET_PRIORITY both answer OK with the job's state. */
static void print_ok(const proto_ok *ok, const char *what, int32_t priority)
{
    if (ui_json_mode()) {
        ui_json_begin(NULL);
        ui_json_u64("job", ok->job_id);
        ui_json_cstr("state", proto_state_name(ok->state));
        if (!strcmp(what, "priority"))
            ui_json_i64("priority", priority);
        ui_json_end();
    } else if (!ui_quiet_mode()) {
        if (!strcmp(what, "priority"))
            printf("job %" PRIu64 ": priority %d (%s)\n", ok->job_id,
                   (int)priority, proto_state_name(ok->state));
        else
            printf("job %" PRIu64 ": %s\n", ok->job_id, proto_state_name(ok->state));
    }
}

int cmd_jobs_cancel(const client_opts *o, const net_addr *a)
{
    proto_msg m, r;
    net_conn *c;
    int rc;

    memset(&m, 0, sizeof m);
    m.type = PROTO_CANCEL;
    m.u.job.job_id = job_arg(o);
    if ((rc = ask(a, &c, &m, PROTO_OK, &r, m.u.job.job_id)) != 0)
        return rc;
    print_ok(&r.u.ok, "cancel", 0);
    net_close(c);
    return 0;
}

int cmd_jobs_priority(const client_opts *o, const net_addr *a)
{
    proto_msg m, r;
    net_conn *c;
    int rc;

    memset(&m, 0, sizeof m);
    m.type = PROTO_SET_PRIORITY;
    m.u.set_priority.job_id = job_arg(o);
    m.u.set_priority.priority = o->priority;
    if ((rc = ask(a, &c, &m, PROTO_OK, &r, m.u.set_priority.job_id)) != 0)
        return rc;
    print_ok(&r.u.ok, "priority", o->priority);
    net_close(c);
    return 0;
}
