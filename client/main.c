/*
 * main.c -- `tessera`, the command-line client of tesserad: the command
 * line, --help and --version, the server address, then one command.
 *
 *   tessera [GLOBAL OPTIONS] COMMAND [ARGS] [OPTIONS]
 *
 * Two tables drive the parser: the commands (name, arguments, help) and
 * the options (name, argument, bounds, the commands that take it).
 * Options may come before or after the command, in any order; "--" ends
 * them. An argument that looks like a negative number ("-5") is an
 * argument, not an option, so `tessera priority 17 -5` works. What the
 * commands do is in cmd_*.c; this file only checks and fills client_opts.
 */
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "client/auth.h"
#include "client/cmd.h"
#include "client/tls.h"
#include "client/ui.h"
#include "exrio/exrio.h"

enum cmd { C_SUBMIT, C_STATUS, C_LIST, C_WAIT, C_CANCEL, C_PRIORITY, C_FETCH,
           C_ADMIN, C_USAGE, C_WHOAMI, C_HELP, NCMDS };

/* command.nargs: any number of positional arguments (cancel's ids) */
#define ANY_ARGS    (-2)

typedef struct command {
    const char *name;
    int nargs;                          /* positional arguments, exactly;
                                         * ANY_ARGS; -1: at most one */
    int (*run)(const client_opts *, const net_addr *);
    const char *synopsis;               /* after "tessera NAME " */
    const char *summary;
    const char *help;                   /* details for `tessera NAME --help` */
} command;

static const command commands[NCMDS] = {
    [C_SUBMIT] = {"submit", 1, cmd_submit, "SCENE -o OUT.exr [options]",
        "render a scene on the server, write the image",
        "Uploads SCENE.json and the mesh files it names (\"file\" of mesh\n"
        "objects, read relative to the scene's folder), then receives the\n"
        "image tile by tile into OUT.exr (written as OUT.exr.tmp.PID, renamed\n"
        "when complete; a device or FIFO such as /dev/null is written into,\n"
        "never replaced, and - is standard output). A broken connection, or\n"
        "a server silent for --server-timeout, is retried for --reconnect\n"
        "(30 s) and the stream resumed without losing or repeating a tile.\n"
        "On Ctrl-C the job keeps rendering on the server: `tessera fetch JOB`\n"
        "gets it.\n"},
    [C_STATUS] = {"status", 1, cmd_jobs_status, "JOB", "show one job", ""},
    [C_LIST] = {"list", 0, cmd_jobs_list, "[--state S] [--user U|--mine] [--limit N]",
        "list the jobs",
        "Columns: id, user, state, priority, progress, size, spp, label (or\n"
        "scene), submitted. Another user's label and scene are not shown\n"
        "(unless the server's job_visibility is open), and on a private\n"
        "server their jobs not at all. --state takes a comma-separated list\n"
        "of queued, running, blocked (waiting for the server's disk or\n"
        "memory), done, failed, cancelled, active (queued,running,blocked),\n"
        "finished (done,failed,cancelled) or all. --limit N shows the newest\n"
        "N, newest first.\n"},
    [C_WAIT] = {"wait", 1, cmd_wait, "JOB",
        "wait for a job to end (exit status: how)", ""},
    [C_CANCEL] = {"cancel", ANY_ARGS, cmd_jobs_cancel,
        "JOB... | --mine|--user U [--state S]", "cancel jobs",
        "Cancels the jobs named, or those of --mine/--user in the --state\n"
        "states (default active: queued, running and blocked). Only your own\n"
        "jobs, unless you are an admin. Each job gets a line; the exit status\n"
        "is the first failure's (0 when every job was cancelled).\n"},
    [C_PRIORITY] = {"priority", 2, cmd_jobs_priority, "JOB N",
        "set a job's priority (-100..100; admins to 1000)", ""},
    [C_FETCH] = {"fetch", 1, cmd_fetch, "JOB -o OUT.exr",
        "write a job's image (waiting for missing tiles)",
        "Works while the job renders, after it finished and after the daemon\n"
        "restarted. The file is written as OUT.exr.tmp.PID and renamed when\n"
        "complete (a device or FIFO is written into; - is standard output).\n"},
    [C_ADMIN] = {"admin", 1, cmd_jobs_admin, "pause|resume|drain|undrain|info",
        "control the host (admins)",
        "pause: no new tile starts (those rendering finish) until resume.\n"
        "drain: no queued job starts, running ones finish, new jobs wait,\n"
        "until undrain. info: the host's state, workers and jobs. Each\n"
        "prints the host's state afterwards. For admins only: root, members\n"
        "of the server's admin_group, holders of an admin token.\n"},
    [C_USAGE] = {"usage", 0, cmd_usage,
        "[--user U|--all] [--since D] [--until D] [--jobs]",
        "what jobs used: render time, rays, bytes (accounting)",
        "Per-user totals (jobs, how they ended, render time, rays, pixels x\n"
        "samples, bytes), or with --jobs one row per job, newest first, from\n"
        "the server's accounting, which outlives the jobs and restarts. A job\n"
        "counts at its end (a running one at its last record). You see your\n"
        "own usage; admins see every user's (--user U for one). D is\n"
        "YYYY-MM-DD (midnight), YYYY-MM-DDTHH:MM[:SS] (local time), now, or\n"
        "now-7d / -12h (s, m, h, d, w); --until is exclusive. Render time is\n"
        "worker time: two workers for an hour count 2 h. With fair share, a\n"
        "share column: each user's part of all users' recent render time.\n"},
    [C_WHOAMI] = {"whoami", 0, cmd_whoami, "", "who the server takes you for",
        "Connects as every command does and prints the user the server\n"
        "identified (name, uid, how: unix, munge, token or none, admin or not)\n"
        "and the connection (Unix socket, TCP, TLS). With --json, one object:\n"
        "{\"user\", \"uid\", \"auth\", \"admin\", \"transport\", \"server\", ...}.\n"},
    [C_HELP] = {"help", -1, NULL, "[COMMAND]", "this help, or a command's", ""},
};

enum opt_id { O_SERVER, O_JSON, O_QUIET, O_HELP, O_VERSION, O_OUTPUT, O_SPP,
              O_WIDTH, O_HEIGHT, O_DEPTH, O_PRIORITY, O_LABEL, O_TILE, O_FLOAT,
              O_HALF, O_COMPRESSION, O_DETACH, O_STATE, O_PREVIEW, O_WAIT_BUSY,
              O_NO_WAIT_BUSY, O_SERVER_TIMEOUT, O_RECONNECT, O_VERBOSE,
              O_USER, O_MINE, O_LIMIT, O_ALL, O_SINCE, O_UNTIL, O_JOBS, O_AUTH,
              O_TLS, O_CA, O_TCP };

#define MAX_WAIT_S  86400       /* bound of the time options: a day */

#define ALL_CMDS    ((1u << NCMDS) - 1)
#define ONLY(c)     (1u << (c))

typedef struct option_def {
    const char *name;
    char short_name;
    const char *arg;                    /* NULL: takes no argument; "[=X]":
                                         * an optional one, after '=' */
    long lo, hi;                        /* bounds of an integer argument */
    unsigned cmds;                      /* ONLY(C_...) bits */
    enum opt_id id;
    const char *help;
} option_def;

static const option_def options[] = {
    {"server", 0, "ADDR", 0, 0, ALL_CMDS, O_SERVER,
     "HOST:PORT, or a Unix socket path (anything with a '/')"},
    {"json", 0, NULL, 0, 0, ALL_CMDS, O_JSON,
     "print one JSON object per line on stdout, for scripts"},
    {"quiet", 'q', NULL, 0, 0, ALL_CMDS, O_QUIET, "print nothing but errors"},
    {"verbose", 'v', NULL, 0, 0, ALL_CMDS, O_VERBOSE,
     "also tell what the connection does: who you are, pings, retries"},
    {"wait-busy", 0, "[=SECONDS]", 0, MAX_WAIT_S, ALL_CMDS, O_WAIT_BUSY,
     "ask a busy server again for SECONDS (on; default 60)"},
    {"no-wait-busy", 0, NULL, 0, 0, ALL_CMDS, O_NO_WAIT_BUSY,
     "a busy server is an error at once (--wait-busy=0)"},
    {"server-timeout", 0, "SECONDS", 0, MAX_WAIT_S, ALL_CMDS, O_SERVER_TIMEOUT,
     "a server silent for SECONDS is gone (20; 0: never)"},
    {"auth", 0, "METHOD", 0, 0, ALL_CMDS, O_AUTH,
     "TCP: munge, token (with TLS) or none (default: see below)"},
    {"tls", 0, NULL, 0, 0, ALL_CMDS, O_TLS, "TCP: speak TLS (implied by --ca)"},
    {"ca", 0, "FILE|sha256:HEX", 0, 0, ALL_CMDS, O_CA,
     "TLS: trust this CA file, or only this certificate"},
    {"tcp", 0, NULL, 0, 0, ALL_CMDS, O_TCP,
     "TCP even where this host's Unix socket would do"},
    {"help", 'h', NULL, 0, 0, ALL_CMDS, O_HELP, "show help and exit"},
    {"version", 0, NULL, 0, 0, ALL_CMDS, O_VERSION, "show the version and exit"},
    {"output", 'o', "FILE", 0, 0, ONLY(C_SUBMIT) | ONLY(C_FETCH), O_OUTPUT,
     "the EXR file to write"},
    {"preview", 0, "FILE", 0, 0, ONLY(C_SUBMIT) | ONLY(C_FETCH), O_PREVIEW,
     "also write an 8-bit sRGB PNG preview of the finished image"},
    {"spp", 0, "N", 1, RT_MAX_SPP, ONLY(C_SUBMIT), O_SPP,
     "samples per pixel (overrides the scene)"},
    {"width", 0, "W", 1, RT_MAX_RESOLUTION, ONLY(C_SUBMIT), O_WIDTH,
     "image width (overrides the scene)"},
    {"height", 0, "H", 1, RT_MAX_RESOLUTION, ONLY(C_SUBMIT), O_HEIGHT,
     "image height (overrides the scene)"},
    {"depth", 0, "D", 0, RT_MAX_DEPTH, ONLY(C_SUBMIT), O_DEPTH,
     "maximum recursion depth (overrides the scene)"},
    {"priority", 0, "N", PROTO_MIN_PRIORITY, PROTO_MAX_ADMIN_PRIORITY, ONLY(C_SUBMIT),
     O_PRIORITY, "-100..100, higher first among your jobs (default 0; admins"
     " to 1000)"},
    {"label", 0, "TEXT", 0, 0, ONLY(C_SUBMIT), O_LABEL,
     "a label shown by `tessera list`"},
    {"tile", 0, "N", RT_MIN_TILE, RT_MAX_TILE, ONLY(C_SUBMIT), O_TILE,
     "tile size in pixels (default: the server's, 64)"},
    {"float", 0, NULL, 0, 0, ONLY(C_SUBMIT), O_FLOAT,
     "32-bit float channels (default: half)"},
    {"half", 0, NULL, 0, 0, ONLY(C_SUBMIT), O_HALF, "16-bit half channels"},
    {"compression", 0, "C", 0, 0, ONLY(C_SUBMIT), O_COMPRESSION,
     "none, rle (default), zips, zip, piz, pxr24, b44, b44a"},
    {"detach", 0, NULL, 0, 0, ONLY(C_SUBMIT), O_DETACH,
     "print the job id once accepted and exit; no image"},
    {"state", 0, "S", 0, 0, ONLY(C_LIST) | ONLY(C_CANCEL), O_STATE,
     "only jobs in these states (see `tessera list --help`)"},
    {"user", 0, "NAME", 0, 0, ONLY(C_LIST) | ONLY(C_CANCEL) | ONLY(C_USAGE), O_USER,
     "only this user's jobs"},
    {"mine", 0, NULL, 0, 0, ONLY(C_LIST) | ONLY(C_CANCEL), O_MINE,
     "only your own jobs"},
    {"limit", 0, "N", 1, PROTO_MAX_LIST_JOBS, ONLY(C_LIST) | ONLY(C_USAGE), O_LIMIT,
     "the newest N jobs, newest first (usage: N rows)"},
    {"all", 0, NULL, 0, 0, ONLY(C_USAGE), O_ALL, "every user's (admins)"},
    {"since", 0, "DATE", 0, 0, ONLY(C_USAGE), O_SINCE,
     "from DATE on (YYYY-MM-DD[THH:MM[:SS]], now-7d)"},
    {"until", 0, "DATE", 0, 0, ONLY(C_USAGE), O_UNTIL, "before DATE"},
    {"jobs", 0, NULL, 0, 0, ONLY(C_USAGE), O_JOBS, "one row per job, not totals"},
    {"reconnect", 0, "SECONDS", 0, MAX_WAIT_S,
     ONLY(C_SUBMIT) | ONLY(C_WAIT) | ONLY(C_FETCH), O_RECONNECT,
     "get a lost connection back within SECONDS (30)"},
};
#define NOPTIONS (sizeof options / sizeof options[0])

static const char exit_table[] =
    "Exit status:\n"
    "    0  success (the job is done)\n"
    "    1  the job failed (submit, wait, fetch)\n"
    "    2  the job was cancelled (submit, wait, fetch)\n"
    "   64  usage: a bad command line\n"
    "   65  data error: the server refused the scene (the message says\n"
    "       file:line:col and the JSON path) or the request (e.g. cancelling\n"
    "       a finished job)\n"
    "   66  cannot read the scene or a mesh file; no such job\n"
    "   69  unavailable: cannot connect; the server refused, or stayed busy\n"
    "       past --wait-busy; a limit on your own jobs or work (LIMIT, not\n"
    "       retried: e.g. max_jobs_per_user jobs queued or running already);\n"
    "       the server keeps no accounting now (usage)\n"
    "   73  cannot create or write the output file\n"
    "   75  temporary failure: the connection broke, or the server stopped\n"
    "       answering (--server-timeout), and it did not come back within\n"
    "       --reconnect (30 s); the job is kept by the server, and the\n"
    "       message says the command that gets it later\n"
    "   76  protocol error: the server sent something invalid\n"
    "   77  permission denied: the job belongs to another user; another\n"
    "       user's usage (admins only); the server refused the\n"
    "       authentication (AUTH); its TLS certificate failed --ca; the\n"
    "       token file is open to others\n"
    "  130  interrupted (Ctrl-C); a submitted job keeps rendering\n";

/* Whether d's argument is optional ("--wait-busy" or "--wait-busy=N"). */
static int optional_arg(const option_def *d)
{
    return d->arg && d->arg[0] == '[';
}

static void print_option(FILE *f, const option_def *d)
{
    char left[48];
    const char *sep = d->arg && !optional_arg(d) ? " " : "";

    if (d->short_name)
        snprintf(left, sizeof left, "-%c, --%s%s%s", d->short_name, d->name,
                 sep, d->arg ? d->arg : "");
    else
        snprintf(left, sizeof left, "    --%s%s%s", d->name, sep,
                 d->arg ? d->arg : "");
    if (strlen(left) > 22)      /* the help on a line of its own */
        fprintf(f, "  %s\n  %-22s %s\n", left, "", d->help);
    else
        fprintf(f, "  %-22s %s\n", left, d->help);
}

static void usage(FILE *f)
{
    fprintf(f, "usage: tessera [--server ADDR] [--json] [-q] COMMAND [ARGS] "
            "[OPTIONS]\n\nCommands:\n");
    for (int i = 0; i < NCMDS; i++) {
        if (strlen(commands[i].synopsis) > 27)     /* the summary below */
            fprintf(f, "  %-9s %s\n  %-9s %-27s %s\n", commands[i].name,
                    commands[i].synopsis, "", "", commands[i].summary);
        else
            fprintf(f, "  %-9s %-27s %s\n", commands[i].name,
                    commands[i].synopsis, commands[i].summary);
    }
    fprintf(f, "\nGlobal options (before or after the command):\n");
    for (size_t i = 0; i < NOPTIONS; i++) {
        if (options[i].cmds != ALL_CMDS)
            continue;
        print_option(f, &options[i]);
    }
    fprintf(f, "\nThe server is --server, else $TESSERA_SERVER (same syntax), "
            "else the\nUnix socket %s if it exists, else 127.0.0.1:%d.\n"
            "A loopback address with port %d goes to that socket when it answers\n"
            "(another port: to $TESSERA_SOCKET), unless --tcp or TESSERA_TCP=1.\n"
            "\nOn the Unix socket the server knows you from the kernel. On TCP the\n"
            "client authenticates with --auth ($TESSERA_AUTH): token (sent only\n"
            "over TLS; read from $TESSERA_TOKEN_FILE or ~/.config/tessera/token,\n"
            "which must be yours with mode 0600), munge (a credential from munged,\n"
            "$TESSERA_MUNGE_SOCKET) or none. By default: token when TLS is on and\n"
            "the token file exists, else munge when munged's socket exists, else\n"
            "none. --tls ($TESSERA_TLS=1) and --ca ($TESSERA_CA) turn TLS on.\n"
            "`tessera COMMAND --help` describes a command.\n\n%s",
            PROTO_UNIX_PATH, PROTO_TCP_PORT, PROTO_TCP_PORT, exit_table);
}

static void command_help(FILE *f, enum cmd c)
{
    fprintf(f, "usage: tessera %s %s\n\n%s.\n", commands[c].name,
            commands[c].synopsis, commands[c].summary);
    if (commands[c].help[0])
        fprintf(f, "\n%s", commands[c].help);
    int any = 0;
    for (size_t i = 0; i < NOPTIONS; i++) {
        if (options[i].cmds == ALL_CMDS || !(options[i].cmds & ONLY(c)))
            continue;
        if (!any++)
            fprintf(f, "\nOptions:\n");
        print_option(f, &options[i]);
    }
    fprintf(f, "\nGlobal options: --server ADDR, --json, -q/--quiet, -v/--verbose,"
            "\n--wait-busy[=SECONDS], --no-wait-busy, --server-timeout SECONDS,"
            "\n--auth METHOD, --tls, --ca FILE|sha256:HEX, --tcp; see `tessera --help`."
            "\n\n%s", exit_table);
}

static int usage_error(const char *fmt, ...) __attribute__((format(printf, 1, 2)));

/* Prints "tessera: ..." and a hint; returns EX_USAGE. */
static int usage_error(const char *fmt, ...)
{
    va_list ap;

    fputs("tessera: ", stderr);
    va_start(ap, fmt);
    vfprintf(stderr, fmt, ap);
    va_end(ap);
    fputs("\n(try `tessera --help`)\n", stderr);
    return EX_USAGE;
}

/* A decimal integer in [lo, hi], the whole string. */
static int parse_long(const char *s, long lo, long hi, long *out)
{
    char *end;
    long v;

    if (!*s)
        return -1;
    v = strtol(s, &end, 10);
    if (*end || v < lo || v > hi)
        return -1;
    *out = v;
    return 0;
}

static int looks_negative(const char *s)
{
    return s[0] == '-' && s[1] >= '0' && s[1] <= '9';
}

static int parse_states(const char *s, uint32_t *mask)
{
    static const struct { const char *name; uint32_t bits; } names[] = {
        {"queued", 1u << PROTO_JOB_QUEUED}, {"running", 1u << PROTO_JOB_RUNNING},
        {"done", 1u << PROTO_JOB_DONE}, {"failed", 1u << PROTO_JOB_FAILED},
        {"cancelled", 1u << PROTO_JOB_CANCELLED},
        {"blocked", 1u << PROTO_JOB_BLOCKED},
        {"active", 1u << PROTO_JOB_QUEUED | 1u << PROTO_JOB_RUNNING |
                   1u << PROTO_JOB_BLOCKED},
        {"finished", 1u << PROTO_JOB_DONE | 1u << PROTO_JOB_FAILED |
                     1u << PROTO_JOB_CANCELLED},
        {"all", 0},
    };
    *mask = 0;
    while (*s) {
        size_t n = strcspn(s, ","), i;
        for (i = 0; i < sizeof names / sizeof names[0]; i++)
            if (strlen(names[i].name) == n && !strncmp(names[i].name, s, n))
                break;
        if (i == sizeof names / sizeof names[0])
            return -1;
        *mask |= names[i].bits;
        s += n;
        if (*s == ',')
            s++;
    }
    return 0;
}

/* Applies one option with its argument (NULL when it takes none). */
static int apply(client_opts *o, const option_def *d, const char *arg,
                 const char **server, int *want_help, int *want_version)
{
    long v = 0;
    char flag[40];

    snprintf(flag, sizeof flag, "--%s", d->name);
    if ((d->lo != 0 || d->hi != 0) && arg) {
        if (parse_long(arg, d->lo, d->hi, &v) < 0) {
            char range[64];
            snprintf(range, sizeof range, "%ld..%ld, got '%.20s'", d->lo, d->hi, arg);
            return usage_error("%s: expected an integer %s", flag, range);
        }
    }
    switch (d->id) {
    case O_SERVER:  *server = arg; break;
    case O_JSON:    o->json = 1; break;
    case O_QUIET:   o->quiet = 1; break;
    case O_HELP:    *want_help = 1; break;
    case O_VERSION: *want_version = 1; break;
    case O_OUTPUT:  o->output = arg; break;
    case O_PREVIEW: o->preview = arg; break;
    case O_SPP:     o->spp = (uint32_t)v; break;
    case O_WIDTH:   o->width = (uint32_t)v; break;
    case O_HEIGHT:  o->height = (uint32_t)v; break;
    case O_DEPTH:   o->depth = (int32_t)v; break;
    case O_PRIORITY: o->priority = (int32_t)v; break;
    case O_TILE:    o->tile = (uint32_t)v; break;
    case O_FLOAT:   o->pixel_type = PROTO_PIXEL_FLOAT; break;
    case O_HALF:    o->pixel_type = PROTO_PIXEL_HALF; break;
    case O_DETACH:  o->detach = 1; break;
    case O_WAIT_BUSY: o->wait_busy_ms = arg ? v * 1000 : CLIENT_WAIT_BUSY_MS; break;
    case O_NO_WAIT_BUSY: o->wait_busy_ms = 0; break;
    case O_SERVER_TIMEOUT: o->server_timeout_ms = (int)v * 1000; break;
    case O_RECONNECT: o->reconnect_ms = v * 1000; break;
    case O_VERBOSE: o->verbose = 1; break;
    case O_MINE:    o->mine = 1; break;
    case O_LIMIT:   o->limit = (uint32_t)v; break;
    case O_ALL:     o->all = 1; break;
    case O_JOBS:    o->jobs = 1; break;
    case O_SINCE:
    case O_UNTIL: {
        char why[160];
        struct timespec ts;
        clock_gettime(CLOCK_REALTIME, &ts);
        if (cmd_usage_date(arg, (int64_t)ts.tv_sec * 1000 + ts.tv_nsec / 1000000,
                           d->id == O_SINCE ? &o->since_ms : &o->until_ms, why,
                           sizeof why) < 0)
            return usage_error("%s: %s", flag, why);
        break;
    }
    case O_USER:
        if (!*arg || strlen(arg) > PROTO_MAX_USER || proto_label_problem(arg))
            return usage_error("%s: expected a user name, got '%.40s'", flag, arg);
        o->user = arg;
        break;
    case O_AUTH:
        if (auth_parse(arg, &o->auth) < 0)
            return usage_error("%s: unknown method '%s' (munge, token, none)", flag, arg);
        o->auth_given = 1;
        break;
    case O_TLS:     o->tls = 1; break;
    case O_CA:      o->ca = arg; o->tls = 1; break;
    case O_TCP:     o->force_tcp = 1; break;
    case O_LABEL: {
        const char *why = proto_label_problem(arg);
        if (why)
            return usage_error("%s: %s (a label is a line of at most 256 bytes "
                               "of UTF-8)", flag, why);
        o->label = arg;
        break;
    }
    case O_COMPRESSION: {
        int c = exrio_compression_parse(arg);
        if (c < 0 || c > PROTO_COMPRESS_MAX)
            return usage_error("%s: unknown '%s' (none, rle, zips, zip, piz, "
                               "pxr24, b44, b44a)", flag, arg);
        o->compression = (uint8_t)c;
        break;
    }
    case O_STATE:
        o->have_state = 1;
        if (parse_states(arg, &o->state_mask) < 0)
            return usage_error("%s: unknown state in '%s' (queued, running, "
                               "blocked, done, failed, cancelled, active, "
                               "finished, all)",
                               flag, arg);
        break;
    }
    return 0;
}

/* Whether environment variable name is set to a true value (1, yes, on,
 * true); -1 when set to something else. */
static int env_flag(const char *name)
{
    const char *v = getenv(name);
    if (!v || !*v || !strcmp(v, "0") || !strcmp(v, "no") || !strcmp(v, "off") ||
        !strcmp(v, "false"))
        return 0;
    if (!strcmp(v, "1") || !strcmp(v, "yes") || !strcmp(v, "on") || !strcmp(v, "true"))
        return 1;
    return -1;
}

/* The transport and authentication settings of a: the options, else the
 * environment. 0, or the exit status of a usage error. */
static int security(const client_opts *o, net_addr *a)
{
    const char *ca = o->ca ? o->ca : getenv("TESSERA_CA");
    const char *env_auth = getenv("TESSERA_AUTH");
    client_err e;
    int tls = env_flag("TESSERA_TLS"), tcp = env_flag("TESSERA_TCP");

    if (tls < 0 || tcp < 0)
        return usage_error("TESSERA_%s: expected 1 or 0, got '%s'", tls < 0 ? "TLS" : "TCP",
                           getenv(tls < 0 ? "TESSERA_TLS" : "TESSERA_TCP"));
    a->auth = o->auth;
    if (!o->auth_given && env_auth && *env_auth && auth_parse(env_auth, &a->auth) < 0)
        return usage_error("TESSERA_AUTH: unknown method '%s' (munge, token, none)",
                           env_auth);
    a->tls = o->tls || tls || (ca && *ca);
    a->force_tcp = o->force_tcp || tcp;
    if (ca && *ca) {
        if (strlen(ca) >= sizeof a->ca)
            return usage_error("--ca: longer than %zu bytes", sizeof a->ca - 1);
        snprintf(a->ca, sizeof a->ca, "%s", ca);
        if (tls_ca_check(a->ca, &e) < 0) {
            ui_error("%s%s", o->ca ? "" : "TESSERA_CA: ", e.msg);
            return e.status;
        }
    }
    if (a->is_unix && (a->tls || (a->auth != AUTH_AUTO && a->auth != PROTO_AUTH_NONE)))
        ui_debug("%s is the Unix socket: no TLS, and the kernel says who you are "
                 "(--tls, --ca and --auth concern TCP)", a->text);
    return 0;
}

typedef struct seen {
    const option_def *def;
    const char *arg;
} seen;

/* Parses the command line into the storage of opts and pos (argc entries
 * each) and runs the command. */
static int run(int argc, char **argv, seen *opts, const char **pos)
{
    client_opts o;
    net_addr addr;
    client_err e;
    const char *server = NULL, *cmdname = NULL;
    int npos = 0, want_help = 0, want_version = 0, only_args = 0, rc;
    int cmd = -1;
    int nopts = 0;

    memset(&o, 0, sizeof o);
    o.depth = -1;
    o.auth = AUTH_AUTO;
    o.wait_busy_ms = CLIENT_WAIT_BUSY_MS;
    o.reconnect_ms = CLIENT_RECONNECT_MS;
    o.server_timeout_ms = CLIENT_SERVER_TIMEOUT_MS;
    o.pixel_type = PROTO_PIXEL_HALF;
    o.compression = PROTO_DEFAULT_COMPRESSION;

    /* pass 1: split options from arguments */
    for (int i = 1; i < argc; i++) {
        const char *s = argv[i];
        const option_def *d = NULL;
        const char *arg = NULL;

        if (only_args || s[0] != '-' || !s[1] || looks_negative(s)) {
            if (!cmdname)
                cmdname = s;
            else
                pos[npos++] = s;
            continue;
        }
        if (!strcmp(s, "--")) {
            only_args = 1;
            continue;
        }
        if (s[1] == '-') {
            const char *eq = strchr(s + 2, '=');
            size_t n = eq ? (size_t)(eq - s - 2) : strlen(s + 2);
            for (size_t k = 0; k < NOPTIONS; k++)
                if (strlen(options[k].name) == n && !strncmp(options[k].name, s + 2, n))
                    d = &options[k];
            if (!d)
                return usage_error("unknown option '%s'", s);
            if (eq && !d->arg)
                return usage_error("%s takes no value", s);
            if (eq)
                arg = eq + 1;
        } else {
            for (size_t k = 0; k < NOPTIONS; k++)
                if (options[k].short_name == s[1])
                    d = &options[k];
            if (!d || (!d->arg && s[2]))
                return usage_error("unknown option '%s'", s);
            if (s[2])
                arg = s + 2;
        }
        if (d->arg && !arg && !optional_arg(d)) {
            if (i + 1 >= argc)
                return usage_error("--%s needs a value (%s)", d->name, d->arg);
            arg = argv[++i];
        }
        opts[nopts].def = d;
        opts[nopts++].arg = arg;
    }

    if (cmdname) {
        for (int k = 0; k < NCMDS; k++)
            if (!strcmp(commands[k].name, cmdname))
                cmd = k;
        if (cmd < 0)
            return usage_error("unknown command '%s'", cmdname);
    }
    /* pass 2: check each option against the command, in order */
    for (int k = 0; k < nopts; k++) {
        const option_def *d = opts[k].def;
        if (cmd >= 0 && cmd != C_HELP && !(d->cmds & ONLY(cmd)))
            return usage_error("--%s is not an option of `tessera %s`", d->name,
                               commands[cmd].name);
        if (cmd < 0 && d->cmds != ALL_CMDS)
            return usage_error("--%s needs a command", d->name);
        if ((rc = apply(&o, d, opts[k].arg, &server, &want_help, &want_version)))
            return rc;
    }

    if (want_version) {
        printf("%s (protocol version %d)\n", CLIENT_SOFTWARE, PROTO_VERSION);
        return 0;
    }
    if (cmd == C_HELP) {
        if (npos == 0) {
            usage(stdout);
            return 0;
        }
        for (int k = 0; k < NCMDS; k++)
            if (!strcmp(commands[k].name, pos[0])) {
                command_help(stdout, (enum cmd)k);
                return 0;
            }
        return usage_error("unknown command '%s'", pos[0]);
    }
    if (want_help) {
        if (cmd < 0)
            usage(stdout);
        else
            command_help(stdout, (enum cmd)cmd);
        return 0;
    }
    if (cmd < 0) {
        usage(stderr);
        return EX_USAGE;
    }
    if (commands[cmd].nargs != ANY_ARGS && npos != commands[cmd].nargs)
        return usage_error("usage: tessera %s %s", commands[cmd].name,
                           commands[cmd].synopsis);
    o.args = pos;
    o.nargs = npos;

    /* what the commands take for granted */
    uint64_t job;
    int ids = cmd == C_STATUS || cmd == C_WAIT || cmd == C_PRIORITY ||
              cmd == C_FETCH ? 1 : cmd == C_CANCEL ? npos : 0;
    for (int k = 0; k < ids; k++)
        if (client_parse_job(o.args[k], &job) < 0)
            return usage_error("%s: expected a job id (a number > 0), got '%s'",
                               commands[cmd].name, o.args[k]);
    if (cmd == C_CANCEL && (npos > 0) == (o.mine || o.user))
        return usage_error("cancel: name the jobs, or select them with --mine "
                           "or --user (not both)");
    if (cmd == C_CANCEL && o.have_state && npos > 0)
        return usage_error("cancel: --state selects with --mine or --user, "
                           "not with job ids");
    if ((cmd == C_LIST || cmd == C_CANCEL) && o.mine && o.user)
        return usage_error("%s: --mine or --user, not both", commands[cmd].name);
    if (cmd == C_USAGE && o.all && o.user)
        return usage_error("usage: --all or --user, not both");
    if (cmd == C_USAGE && o.since_ms && o.until_ms && o.until_ms <= o.since_ms)
        return usage_error("usage: --until must be after --since");
    if (cmd == C_ADMIN && strcmp(o.args[0], "pause") && strcmp(o.args[0], "resume") &&
        strcmp(o.args[0], "drain") && strcmp(o.args[0], "undrain") &&
        strcmp(o.args[0], "info"))
        return usage_error("admin: expected pause, resume, drain, undrain or "
                           "info, got '%s'", o.args[0]);
    if (cmd == C_PRIORITY) {
        long v;
        if (parse_long(o.args[1], PROTO_MIN_PRIORITY, PROTO_MAX_ADMIN_PRIORITY,
                       &v) < 0)
            return usage_error("priority: expected an integer -100..100 (admins "
                               "to 1000), got '%s'", o.args[1]);
        o.priority = (int32_t)v;
    }
    ui_init((o.quiet ? UI_QUIET : 0) | (o.json ? UI_JSON : 0) |
            (o.verbose ? UI_VERBOSE : 0));
    if (cmd == C_SUBMIT && o.detach && o.output)
        ui_note("--detach: %s is not written now; `tessera fetch JOB -o %s` "
                "writes it", o.output, o.output);
    if ((cmd == C_SUBMIT && !o.detach && !o.output) || (cmd == C_FETCH && !o.output))
        return usage_error("%s: no output file (-o OUT.exr)%s", commands[cmd].name,
                           cmd == C_SUBMIT ? ", or --detach" : "");

    if (server ? net_addr_parse(server, &addr, &e) < 0
               : net_addr_default(&addr, &e) < 0) {
        ui_error("%s", e.msg);
        return EX_USAGE;
    }
    addr.busy_ms = o.wait_busy_ms;
    addr.reconnect_ms = o.reconnect_ms;
    addr.timeout_ms = o.server_timeout_ms;
    if ((rc = security(&o, &addr)) != 0)
        return rc;
    client_signals_install();
    return commands[cmd].run(&o, &addr);
}

int main(int argc, char **argv)
{
    seen *opts = calloc((size_t)argc + 1, sizeof *opts);
    const char **pos = calloc((size_t)argc + 1, sizeof *pos);
    int rc;

    if (!opts || !pos) {
        fputs("tessera: out of memory\n", stderr);
        free(opts);
        free(pos);
        return EX_OSERR;
    }
    rc = run(argc, argv, opts, pos);
    free(opts);
    free(pos);
    return rc;
}
