/*
 * cmd_usage.c -- `tessera usage`: what jobs used, from the server's
 * accounting (PROTOCOL.md 7.24, 9.4). Per-user totals like Slurm's
 * sreport, or with --jobs one row per job like sacct; users see their
 * own, admins everyone's (--user, --all). Also the DATE syntax of --since
 * and --until, which main.c checks with cmd_usage_date().
 *
 * One request, one answer, as the commands of cmd_jobs.c (whose cmd_ask
 * it uses): a table for people, JSON lines with --json.
 */
#include <ctype.h>
#include <inttypes.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "client/cmd.h"
#include "client/net.h"
#include "client/ui.h"

#define USER_COLS   12      /* the user columns */

/* --- dates ----------------------------------------------------------- */

/* Exactly n digits at *s into *v, moving *s past them. */
static int digits(const char **s, int n, int *v)
{
    *v = 0;
    for (int i = 0; i < n; i++, (*s)++) {
        if (!isdigit((unsigned char)**s))
            return -1;
        *v = *v * 10 + (**s - '0');
    }
    return 0;
}

/* "now", "now-7d", "-7d": now_ms less a count of units. */
static int relative(const char *s, int64_t now_ms, int64_t *ms)
{
    if (!strncmp(s, "now", 3))
        s += 3;
    if (!*s) {
        *ms = now_ms;
        return 0;
    }
    if (*s++ != '-' || !isdigit((unsigned char)*s))
        return -1;
    char *end;
    unsigned long long n = strtoull(s, &end, 10);
    int64_t unit;
    switch (*end) {
    case 's': unit = 1000; break;
    case 'm': unit = 60 * 1000; break;
    case 'h': unit = 3600 * 1000; break;
    case 'd': unit = 86400 * 1000; break;
    case 'w': unit = 7 * 86400 * 1000; break;
    default: return -1;
    }
    if (end[1] || n > (unsigned long long)(now_ms / unit))
        return -1;      /* not before 1970 */
    *ms = now_ms - (int64_t)n * unit;
    return 0;
}

int cmd_usage_date(const char *s, int64_t now_ms, int64_t *ms, char *why,
                   size_t n)
{
    const char *p = s;
    struct tm tm;
    int y, mo, d, h = 0, mi = 0, sec = 0;

    if ((s[0] == 'n' || s[0] == '-') && relative(s, now_ms, ms) == 0)
        return 0;
    memset(&tm, 0, sizeof tm);
    if (digits(&p, 4, &y) || *p++ != '-' || digits(&p, 2, &mo) || *p++ != '-' ||
        digits(&p, 2, &d))
        goto bad;
    if (*p == 'T' || *p == ' ') {
        p++;
        if (digits(&p, 2, &h) || *p++ != ':' || digits(&p, 2, &mi))
            goto bad;
        if (*p == ':' && (p++, digits(&p, 2, &sec)))
            goto bad;
    }
    if (*p || y < 1970 || mo < 1 || mo > 12 || d < 1 || d > 31 || h > 23 ||
        mi > 59 || sec > 59)
        goto bad;
    tm.tm_year = y - 1900;
    tm.tm_mon = mo - 1;
    tm.tm_mday = d;
    tm.tm_hour = h;
    tm.tm_min = mi;
    tm.tm_sec = sec;
    tm.tm_isdst = -1;           /* local time, summer or not */
    time_t t = mktime(&tm);
    /* mktime moves 31 April to 1 May: such a day does not exist */
    if (t == (time_t)-1 || tm.tm_mday != d || tm.tm_mon != mo - 1 || t < 0)
        goto bad;
    *ms = (int64_t)t * 1000;
    return 0;
bad:
    snprintf(why, n, "expected YYYY-MM-DD, YYYY-MM-DDTHH:MM[:SS] (local time), "
             "now, or now-N with a unit s, m, h, d or w (now-7d, -12h); got '%.40s'",
             s);
    return -1;
}

/* --- formatting ------------------------------------------------------ */

static void fmt_time(char *b, size_t n, int64_t ms)
{
    time_t t = (time_t)(ms / 1000);
    struct tm tm;

    if (ms <= 0 || !localtime_r(&t, &tm))
        snprintf(b, n, "-");
    else
        strftime(b, n, "%Y-%m-%d %H:%M", &tm);
}

/* Render time: 1234h05m, 3h02m09s, 4m05s, 12.3s. */
static void fmt_render(char *b, size_t n, uint64_t ms)
{
    uint64_t s = ms / 1000;

    if (s >= 100 * 3600)
        snprintf(b, n, "%" PRIu64 "h%02" PRIu64 "m", s / 3600, s / 60 % 60);
    else if (s >= 3600)
        snprintf(b, n, "%" PRIu64 "h%02" PRIu64 "m%02" PRIu64 "s", s / 3600,
                 s / 60 % 60, s % 60);
    else if (s >= 60)
        snprintf(b, n, "%" PRIu64 "m%02" PRIu64 "s", s / 60, s % 60);
    else
        snprintf(b, n, "%.1fs", (double)ms / 1000.0);
}

static void fmt_bytes(char *b, size_t n, uint64_t v)
{
    static const char *const units[] = {"KiB", "MiB", "GiB", "TiB", "PiB"};
    double x = (double)v;
    int u = -1;

    while (x >= 1024 && u < 4) {
        x /= 1024;
        u++;
    }
    if (u < 0)
        snprintf(b, n, "%" PRIu64 " B", v);
    else
        snprintf(b, n, "%.1f %s", x, units[u]);
}

/* A count for a table: exact below a million, else 3 digits (1.23e+09). */
static void fmt_count(char *b, size_t n, uint64_t v)
{
    if (v < 1000000)
        snprintf(b, n, "%" PRIu64, v);
    else
        snprintf(b, n, "%.3g", (double)v);
}

/* Prints at most cols characters of s (n bytes of UTF-8), padded; a cut
 * is marked with '~'. */
static void print_cell(const char *s, size_t n, int cols)
{
    size_t chars = 0, i, c = 0;

    for (i = 0; i < n; i++)
        if (((unsigned char)s[i] & 0xc0) != 0x80)
            chars++;
    if (chars <= (size_t)cols) {
        printf("%.*s%*s", (int)n, s, cols - (int)chars, "");
        return;
    }
    for (i = 0; i < n; i++)
        if (((unsigned char)s[i] & 0xc0) != 0x80 && c++ == (size_t)cols - 1)
            break;
    printf("%.*s~", (int)i, s);
}

/* A job's outcome in words: how it ended, or how it stood when last
 * recorded. */
static const char *outcome_name(const proto_usage_job *j)
{
    if (j->outcome)
        return proto_state_name(j->outcome);
    return j->started_ms ? "running" : "queued";
}

/* --- the tables ------------------------------------------------------ */

static void print_users(const proto_usage_reply *r)
{
    proto_usage_user u;
    size_t cur = 0;
    int share = r->half_life_s > 0;

    if (!ui_json_mode() && r->count > 0)
        printf("%-*s  %5s  %5s  %6s  %9s  %10s  %9s  %9s  %10s%s\n", USER_COLS,
               "USER", "JOBS", "DONE", "FAILED", "CANCELLED", "RENDER", "RAYS",
               "PIX*SPP", "BYTES", share ? "   SHARE" : "");
    while (proto_usage_next_user(r, &cur, &u)) {
        if (ui_json_mode()) {
            ui_json_begin(NULL);
            ui_json_str("user", u.user.ptr, u.user.len);
            if (u.uid >= 0)
                ui_json_i64("uid", u.uid);
            else
                ui_json_null("uid");
            ui_json_u64("jobs", u.jobs);
            ui_json_u64("done", u.done);
            ui_json_u64("failed", u.failed);
            ui_json_u64("cancelled", u.cancelled);
            ui_json_u64("render_ms", u.render_ms);
            ui_json_u64("rays", u.rays);
            ui_json_u64("tiles", u.tiles);
            ui_json_u64("pixel_samples", u.pixel_samples);
            ui_json_u64("bytes", u.bytes);
            ui_json_i64("first_ms", u.first_ms);
            ui_json_i64("last_ms", u.last_ms);
            if (share) {
                ui_json_u64("decayed_ms", u.decayed_ms);
                ui_json_u64("share_ppm", u.share_ppm);
            } else {
                ui_json_null("decayed_ms");
                ui_json_null("share_ppm");
            }
            ui_json_end();
            continue;
        }
        char render[32], rays[32], pix[32], bytes[32];
        fmt_render(render, sizeof render, u.render_ms);
        fmt_count(rays, sizeof rays, u.rays);
        fmt_count(pix, sizeof pix, u.pixel_samples);
        fmt_bytes(bytes, sizeof bytes, u.bytes);
        print_cell(u.user.ptr, u.user.len, USER_COLS);
        printf("  %5u  %5u  %6u  %9u  %10s  %9s  %9s  %10s", (unsigned)u.jobs,
               (unsigned)u.done, (unsigned)u.failed, (unsigned)u.cancelled,
               render, rays, pix, bytes);
        if (share)
            printf("  %5.1f%%", u.share_ppm / 10000.0);
        printf("\n");
    }
}

static void print_jobs(const proto_usage_reply *r)
{
    proto_usage_job j;
    size_t cur = 0;

    if (!ui_json_mode() && r->count > 0)
        printf("%6s  %-*s  %-9s  %-16s  %-16s  %-16s  %10s  %6s  %9s  %9s  %10s\n",
               "ID", USER_COLS, "USER", "OUTCOME", "SUBMITTED", "STARTED", "ENDED",
               "RENDER", "TILES", "RAYS", "PIX*SPP", "BYTES");
    while (proto_usage_next_job(r, &cur, &j)) {
        if (ui_json_mode()) {
            ui_json_begin(NULL);
            ui_json_u64("job", j.job_id);
            ui_json_str("owner", j.owner.ptr, j.owner.len);
            if (j.owner_uid >= 0)
                ui_json_i64("owner_uid", j.owner_uid);
            else
                ui_json_null("owner_uid");
            ui_json_cstr("auth", proto_owner_auth_name(j.owner_auth));
            ui_json_i64("submitted_ms", j.submitted_ms);
            ui_json_i64("started_ms", j.started_ms);
            ui_json_i64("ended_ms", j.ended_ms);
            if (j.outcome)
                ui_json_cstr("outcome", proto_state_name(j.outcome));
            else
                ui_json_null("outcome");
            ui_json_u64("render_ms", j.render_ms);
            ui_json_u64("rays", j.rays);
            ui_json_u64("tiles", j.tiles);
            ui_json_u64("pixel_samples", j.pixel_samples);
            ui_json_u64("bytes", j.bytes);
            ui_json_end();
            continue;
        }
        char sub[32], start[32], end[32], render[32], rays[32], pix[32], bytes[32];
        fmt_time(sub, sizeof sub, j.submitted_ms);
        fmt_time(start, sizeof start, j.started_ms);
        fmt_time(end, sizeof end, j.ended_ms);
        fmt_render(render, sizeof render, j.render_ms);
        fmt_count(rays, sizeof rays, j.rays);
        fmt_count(pix, sizeof pix, j.pixel_samples);
        fmt_bytes(bytes, sizeof bytes, j.bytes);
        printf("%6" PRIu64 "  ", j.job_id);
        print_cell(j.owner.ptr, j.owner.len, USER_COLS);
        printf("  %-9s  %-16s  %-16s  %-16s  %10s  %6" PRIu64 "  %9s  %9s  %10s\n",
               outcome_name(&j), sub, start, end, render, j.tiles, rays, pix, bytes);
    }
}

int cmd_usage(const client_opts *o, const net_addr *a)
{
    proto_msg m, r;
    net_conn *c;
    int rc;

    memset(&m, 0, sizeof m);
    m.type = PROTO_USAGE;
    m.u.usage.flags = (o->jobs ? PROTO_USAGE_JOBS : 0) | (o->all ? PROTO_USAGE_ALL : 0);
    m.u.usage.since_ms = o->since_ms;
    m.u.usage.until_ms = o->until_ms;
    m.u.usage.limit = o->limit;
    m.u.usage.user = proto_str_from(o->user);
    if ((rc = cmd_ask(a, &c, &m, PROTO_USAGE_REPLY, &r, 0)) != 0)
        return rc;
    const proto_usage_reply *u = &r.u.usage_reply;
    if (!ui_json_mode() && !ui_quiet_mode()) {
        char since[32] = "the beginning", until[32] = "now";
        if (o->since_ms)
            fmt_time(since, sizeof since, o->since_ms);
        if (o->until_ms)
            fmt_time(until, sizeof until, o->until_ms);
        char who[PROTO_MAX_USER + 16];
        if (o->all || !o->user)
            snprintf(who, sizeof who, o->all ? "every user's" : "your (an admin: "
                     "every user's)");
        else
            snprintf(who, sizeof who, "%s's", o->user);
        ui_note("%s %s from %s to %s", who, o->jobs ? "jobs" : "usage", since,
                until);
    }
    if (!ui_quiet_mode()) {
        if (u->flags & PROTO_USAGE_JOBS)
            print_jobs(u);
        else
            print_users(u);
    }
    if (u->flags & PROTO_USAGE_MORE)
        ui_warn("more %s matched than the %u shown: narrow --since/--until or "
                "--user%s", o->jobs ? "jobs" : "users", (unsigned)u->count,
                o->limit && o->limit < PROTO_MAX_USAGE_RECORDS ? ", or raise --limit" : "");
    else if (u->count == 0)
        ui_note("no usage recorded in that time");
    fflush(stdout);
    net_close(c);
    return 0;
}
