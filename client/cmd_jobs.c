/*
 * cmd_jobs.c -- the request-and-answer commands: `tessera status JOB`,
 * `list`, `cancel JOB...`, `priority JOB N` and `admin OP`.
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
#define USER_COLS   10      /* its user column */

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

/* The host's state in words, or NULL when it runs normally. */
static const char *host_state(uint32_t flags)
{
    if ((flags & PROTO_HOST_PAUSED) && (flags & PROTO_HOST_DRAINING))
        return "paused and draining";
    if (flags & PROTO_HOST_PAUSED)
        return "paused";
    if (flags & PROTO_HOST_DRAINING)
        return "draining";
    return NULL;
}

/* Tells people that the host holds work back (PROTOCOL.md 7.20). */
static void note_host(uint32_t flags)
{
    if (flags & PROTO_HOST_PAUSED)
        ui_note("the host is paused: no new tile starts until an admin resumes it");
    if (flags & PROTO_HOST_DRAINING)
        ui_note("the host is draining: queued jobs wait until an admin undrains it");
}

/* A job as JSON; the owner fields when the server said (version 4), the
 * host fields when host (status, list) is not NULL. */
static void json_job(const proto_job_info *j, const uint32_t *host)
{
    ui_json_begin(NULL);
    ui_json_u64("job", j->job_id);
    if (j->owner.len) {
        ui_json_str("owner", j->owner.ptr, j->owner.len);
        if (j->owner_uid >= 0)
            ui_json_i64("owner_uid", j->owner_uid);
        else
            ui_json_null("owner_uid");
        ui_json_cstr("auth", proto_owner_auth_name(j->owner_auth));
        ui_json_bool("hidden", (j->flags & PROTO_JOB_HIDDEN) != 0);
    }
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
    if (host) {
        ui_json_bool("host_paused", (*host & PROTO_HOST_PAUSED) != 0);
        ui_json_bool("host_draining", (*host & PROTO_HOST_DRAINING) != 0);
    }
    ui_json_end();
}

static void print_status(const proto_job_info *j)
{
    char t[64];

    printf("job %" PRIu64 ": %s\n", j->job_id, proto_state_name(j->state));
    if (j->owner.len && j->owner_uid >= 0)
        printf("  owner:      %.*s (uid %lld, %s)\n", (int)j->owner.len,
               j->owner.ptr, (long long)j->owner_uid, proto_owner_auth_name(j->owner_auth));
    else if (j->owner.len)
        printf("  owner:      %.*s (%s)\n", (int)j->owner.len, j->owner.ptr,
               proto_owner_auth_name(j->owner_auth));
    if (j->flags & PROTO_JOB_HIDDEN)
        printf("  label:      (another user's: not shown)\n");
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
    printf("%6" PRIu64 "  ", j->job_id);
    print_cell(j->owner.len ? j->owner.ptr : "-", j->owner.len ? j->owner.len : 1,
               USER_COLS);
    printf("  %-9s  %4d  %8s  %-11s  %4u  ", proto_state_name(j->state),
           (int)j->priority, pct, size, (unsigned)j->spp);
    if (j->flags & PROTO_JOB_HIDDEN)
        print_cell("-", 1, LABEL_COLS);
    else if (j->label.len)
        print_cell(j->label.ptr, j->label.len, LABEL_COLS);
    else
        print_cell(j->scene_name.ptr, j->scene_name.len, LABEL_COLS);
    printf("  %s\n", t);
}

/* Every request-and-answer command's exchange (cmd.h). */
int cmd_ask(const net_addr *a, net_conn **c, proto_msg *m, uint16_t want,
            proto_msg *r, uint64_t job)
{
    net_busy busy;
    client_err e;

    memset(&busy, 0, sizeof busy);
    for (;;) {
        *c = net_open(a, &e);
        if (!*c)
            return ui_fail(&e, job);
        if (proto_type_since(m->type) > net_version(*c)) {
            /* not sent: the server would call it an unknown type */
            ui_error("%s needs protocol version %u; %s speaks version %u",
                     proto_type_name(m->type), (unsigned)proto_type_since(m->type),
                     net_where(*c), (unsigned)net_version(*c));
            net_close(*c);
            *c = NULL;
            return EX_PROTOCOL;
        }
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
    if ((rc = cmd_ask(a, &c, &m, PROTO_STATUS_REPLY, &r, m.u.job.job_id)) != 0)
        return rc;
    if (ui_json_mode()) {
        json_job(&r.u.status.job, &r.u.status.host_flags);
    } else {
        print_status(&r.u.status.job);
        if (host_state(r.u.status.host_flags))
            printf("  host:       %s\n", host_state(r.u.status.host_flags));
    }
    net_close(c);
    return 0;
}

/* A v4 selection on a server older than version 4: an error, not a
 * silently wider list. */
static int need_v4(net_conn *c, const client_opts *o, const char *cmd)
{
    if (net_version(c) >= 4 || !(o->user || o->mine || o->limit))
        return 0;
    ui_error("%s: --user, --mine and --limit need protocol version 4; %s speaks "
             "version %u", cmd, net_where(c), (unsigned)net_version(c));
    net_close(c);
    return EX_PROTOCOL;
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
    m.u.list.flags = o->mine ? PROTO_LIST_MINE : 0;
    m.u.list.limit = o->limit;
    m.u.list.user = proto_str_from(o->user);
    if ((rc = cmd_ask(a, &c, &m, PROTO_LIST_REPLY, &r, 0)) != 0)
        return rc;
    if ((rc = need_v4(c, o, "list")) != 0)
        return rc;
    if (!ui_json_mode() && r.u.list_reply.count > 0) {
        printf("%6s  %-*s  %-9s  %4s  %8s  %-11s  %4s  %-*s  %s\n", "ID",
               USER_COLS, "USER", "STATE", "PRI", "PROGRESS", "SIZE", "SPP",
               LABEL_COLS, "LABEL", "SUBMITTED");
    }
    while (proto_list_job(&r.u.list_reply, &cur, &j)) {
        if (ui_json_mode())
            json_job(&j, &r.u.list_reply.host_flags);
        else
            print_row(&j);
    }
    if (r.u.list_reply.count < r.u.list_reply.total)
        ui_note("showing the %s %u of %u jobs", o->limit ? "newest" : "first",
                (unsigned)r.u.list_reply.count, (unsigned)r.u.list_reply.total);
    else if (r.u.list_reply.total == 0)
        ui_note("no jobs");
    note_host(r.u.list_reply.host_flags);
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

/* Cancels job id; its line printed, or its error. The exit status. */
static int cancel_one(const net_addr *a, uint64_t id)
{
    proto_msg m, r;
    net_conn *c;
    int rc;

    memset(&m, 0, sizeof m);
    m.type = PROTO_CANCEL;
    m.u.job.job_id = id;
    if ((rc = cmd_ask(a, &c, &m, PROTO_OK, &r, id)) != 0)
        return rc;
    print_ok(&r.u.ok, "cancel", 0);
    net_close(c);
    return 0;
}

/* The ids of the jobs --mine/--user and --state select (active ones when
 * no --state), into *ids (malloc'd); their count, or -1 with the status in
 * *rc. */
static int select_jobs(const client_opts *o, const net_addr *a, uint64_t **ids,
                       int *rc)
{
    proto_msg m, r;
    proto_job_info j;
    net_conn *c;
    size_t cur = 0;
    int n = 0;

    memset(&m, 0, sizeof m);
    m.type = PROTO_LIST;
    m.u.list.state_mask = o->have_state ? o->state_mask :
        1u << PROTO_JOB_QUEUED | 1u << PROTO_JOB_RUNNING | 1u << PROTO_JOB_BLOCKED;
    m.u.list.flags = o->mine ? PROTO_LIST_MINE : 0;
    m.u.list.user = proto_str_from(o->user);
    if ((*rc = cmd_ask(a, &c, &m, PROTO_LIST_REPLY, &r, 0)) != 0)
        return -1;
    if ((*rc = need_v4(c, o, "cancel")) != 0)
        return -1;
    *ids = calloc(r.u.list_reply.count + 1, sizeof **ids);
    if (!*ids) {
        net_close(c);
        ui_error("out of memory");
        *rc = EX_OSERR;
        return -1;
    }
    while (proto_list_job(&r.u.list_reply, &cur, &j))
        (*ids)[n++] = j.job_id;
    if (r.u.list_reply.count < r.u.list_reply.total)
        ui_note("%u jobs match; cancelling the first %u (run again for the rest)",
                (unsigned)r.u.list_reply.total, (unsigned)r.u.list_reply.count);
    net_close(c);
    return n;
}

int cmd_jobs_cancel(const client_opts *o, const net_addr *a)
{
    uint64_t *ids = NULL;
    int n = o->nargs, rc = 0;

    if (n == 0) {
        if ((n = select_jobs(o, a, &ids, &rc)) < 0)
            return rc;
        if (n == 0)
            ui_note("no jobs to cancel");
    }
    for (int k = 0; k < n; k++) {
        uint64_t id = ids ? ids[k] : 0;
        if (!ids)
            client_parse_job(o->args[k], &id);      /* main checked them */
        int one = cancel_one(a, id);
        if (one != 0 && rc == 0)
            rc = one;
    }
    free(ids);
    return rc;
}

int cmd_jobs_admin(const client_opts *o, const net_addr *a)
{
    static const char *ops[] = {"", "info", "pause", "resume", "drain", "undrain"};
    proto_msg m, r;
    net_conn *c;
    int rc;

    memset(&m, 0, sizeof m);
    m.type = PROTO_ADMIN;
    for (uint8_t k = 1; k <= PROTO_ADMIN_OP_MAX; k++)
        if (!strcmp(o->args[0], ops[k]))
            m.u.admin.op = k;
    if ((rc = cmd_ask(a, &c, &m, PROTO_ADMIN_REPLY, &r, 0)) != 0)
        return rc;
    const proto_admin_reply *h = &r.u.admin_reply;
    if (ui_json_mode()) {
        ui_json_begin(NULL);
        ui_json_bool("paused", (h->host_flags & PROTO_HOST_PAUSED) != 0);
        ui_json_bool("draining", (h->host_flags & PROTO_HOST_DRAINING) != 0);
        ui_json_u64("workers", h->workers);
        ui_json_u64("busy", h->busy);
        ui_json_u64("queued", h->queued);
        ui_json_u64("running", h->running);
        ui_json_u64("blocked", h->blocked);
        ui_json_u64("done", h->done);
        ui_json_u64("failed", h->failed);
        ui_json_u64("cancelled", h->cancelled);
        ui_json_u64("connections", h->connections);
        ui_json_u64("users", h->users);
        ui_json_u64("uptime_ms", h->uptime_ms);
        ui_json_u64("tiles_rendered", h->tiles_rendered);
        ui_json_u64("rays", h->rays);
        ui_json_str("software", h->software.ptr, h->software.len);
        ui_json_end();
    } else if (!ui_quiet_mode()) {
        char up[32];
        fmt_duration(up, sizeof up, (int64_t)h->uptime_ms);
        printf("host:        %s\n", host_state(h->host_flags) ?
               host_state(h->host_flags) : "running normally");
        printf("workers:     %u, %u rendering\n", (unsigned)h->workers,
               (unsigned)h->busy);
        printf("jobs:        %u queued, %u running, %u blocked; %u done, %u failed,"
               " %u cancelled (kept)\n", (unsigned)h->queued, (unsigned)h->running,
               (unsigned)h->blocked, (unsigned)h->done, (unsigned)h->failed,
               (unsigned)h->cancelled);
        printf("connections: %u, of %u users\n", (unsigned)h->connections,
               (unsigned)h->users);
        printf("rendered:    %" PRIu64 " tiles, %.3g rays since the start\n",
               h->tiles_rendered, (double)h->rays);
        printf("uptime:      %s\n", up);
        printf("server:      %.*s\n", (int)h->software.len, h->software.ptr);
    }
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
    if ((rc = cmd_ask(a, &c, &m, PROTO_OK, &r, m.u.set_priority.job_id)) != 0)
        return rc;
    print_ok(&r.u.ok, "priority", o->priority);
    net_close(c);
    return 0;
}
