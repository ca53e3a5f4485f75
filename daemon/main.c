/*
 * main.c -- tesserad's entry point: the command line and the subcommands.
 *
 *   tesserad [--config FILE] [--KEY VALUE ...]   serve jobs (server.c)
 *   tesserad render SCENE -o OUT.exr [...]       render one frame (oneshot.c)
 *   tesserad token create|revoke|list [...]      token users (tokencmd.c)
 *
 * Settings come from the built-in defaults, then the config file, then the
 * command line; every config key is also a flag (config.c's table).
 */
#include <getopt.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/prctl.h>
#include <unistd.h>

#include "daemon/config.h"
#include "daemon/daemon.h"
#include "daemon/log.h"
#include "daemon/server.h"
#include "render/render.h"

static int g_argc;
static char **g_argv;

static void usage(FILE *f)
{
    fprintf(f,
"usage: tesserad [--config FILE] [options]     serve render jobs\n"
"       tesserad render SCENE.json -o OUT.exr   render one frame to a file\n"
"       tesserad token create|revoke|list ...   token users (tesserad token --help)\n"
"       tesserad --version [--embree-config S] | --help\n"
"\n"
"Serving options (each is also a config file key, with '_' for '-'):\n"
"  -c, --config FILE            read settings from FILE (key = value lines)\n"
"      --print-config           print the resulting settings and exit\n");
    for (int i = 0; i < config_nkeys(); i++) {
        char flag[96];
        snprintf(flag, sizeof flag, "--%s %s", config_key_name(i), config_key_arg(i));
        for (char *p = flag + 2; *p && *p != ' '; p++)
            if (*p == '_')
                *p = '-';
        fprintf(f, "      %-26s %s\n", flag, config_key_help(i));
    }
    fprintf(f,
"\n"
"'tesserad render --help' lists the one-shot options. Signals: SIGTERM or\n"
"SIGINT stop the daemon (accepted jobs stay in the spool), SIGHUP reloads\n"
"the config file, SIGUSR1 holds the queue and SIGUSR2 releases it. Exit\n"
"status: 0 stopped cleanly, %d usage or config error, %d cannot listen,\n"
"%d cannot use the spool, %d the spool is in use by another tesserad.\n"
"Under systemd (readiness, status, watchdog, socket activation of the fds\n"
"named tcp, unix and modbus): see tesserad(8).\n",
            EX_USAGE, EX_UNAVAILABLE, EX_CANTCREAT, EX_TEMPFAIL);
}

/*
 * Builds the configuration from defaults, the config file and the command
 * line (g_argv). With print set, --print-config was given. Returns 0, or -1
 * with err set.
 */
static int build_config(config *c, int *print, char *err, size_t errlen)
{
    int nk = config_nkeys();
    struct option *opts = calloc((size_t)nk + 4, sizeof *opts);
    char (*names)[64] = calloc((size_t)nk, sizeof *names);
    const char *config_path = NULL;
    int rc = -1, ch, idx;

    if (!opts || !names) {
        snprintf(err, errlen, "out of memory");
        goto out;
    }
    for (int i = 0; i < nk; i++) {
        snprintf(names[i], sizeof names[i], "%s", config_key_name(i));
        for (char *p = names[i]; *p; p++)
            if (*p == '_')
                *p = '-';
        opts[i] = (struct option){names[i], required_argument, NULL, 1000 + i};
    }
    opts[nk] = (struct option){"config", required_argument, NULL, 'c'};
    opts[nk + 1] = (struct option){"print-config", no_argument, NULL, 'p'};
    opts[nk + 2] = (struct option){"help", no_argument, NULL, 'h'};

    /* first pass: only find the config file */
    optind = 1;
    opterr = 0;
    while ((ch = getopt_long(g_argc, g_argv, "c:h", opts, &idx)) != -1) {
        if (ch == 'c')
            config_path = optarg;
        else if (ch == '?') {
            snprintf(err, errlen, "unknown option '%s' (see --help)",
                     g_argv[optind - 1]);
            goto out;
        }
    }
    if (optind < g_argc) {
        snprintf(err, errlen, "unexpected argument '%s' (see --help)", g_argv[optind]);
        goto out;
    }
    config_defaults(c);
    if (config_path && config_load(c, config_path, err, errlen) < 0)
        goto out;
    /* second pass: flags override the file */
    optind = 1;
    while ((ch = getopt_long(g_argc, g_argv, "c:h", opts, &idx)) != -1) {
        if (ch >= 1000) {
            char msg[512];
            if (config_set(c, config_key_name(ch - 1000), optarg, msg, sizeof msg) < 0) {
                snprintf(err, errlen, "--%s", msg);
                for (char *p = err + 2; *p && *p != ':'; p++)
                    if (*p == '_')
                        *p = '-';
                goto out;
            }
        } else if (ch == 'p' && print) {
            *print = 1;
        } else if (ch == 'h') {
            usage(stdout);
            exit(0);
        }
    }
    if (config_check(c, err, errlen) < 0)
        goto out;
    rc = 0;
out:
    free(opts);
    free(names);
    return rc;
}

static int reload_config(config *out, char *err, size_t errlen)
{
    return build_config(out, NULL, err, errlen);
}

/*
 * tesserad --version [--embree-config S]: the version, and the ISA level
 * Embree's kernels run at here (with S, at that configuration).
 */
static int version(int argc, char **argv)
{
    const char *cfg = "";
    rt_error err;

    if (argc == 3 && !strcmp(argv[1], "--embree-config"))
        cfg = argv[2];
    else if (argc == 2 && !strncmp(argv[1], "--embree-config=", 16))
        cfg = argv[1] + 16;
    else if (argc != 1) {
        fprintf(stderr, "tesserad: --version takes only --embree-config S\n");
        return EX_USAGE;
    }
    printf("tesserad: %s\n", rt_version());
    if (rt_device_init(cfg, &err) < 0) {
        fprintf(stderr, "tesserad: --embree-config: %s\n", err.msg);
        return EX_USAGE;
    }
    printf("embree isa: %s\n", rt_device_isa());
    return 0;
}

int main(int argc, char **argv)
{
    /* Small pages only. Embree takes its BVH memory as transparent huge
     * pages, and a huge page fault (finding and zeroing 2 MB) happens with
     * an allocator lock held, so the other build thread spins: the 1M-
     * triangle build took 0.21-0.34 s with them and 0.18 s without, the
     * 4M one 0.85-1.15 s against 0.78-0.80 s, rendering no slower
     * (docs/RENDERING.md). A hint: where prctl refuses, nothing changes. */
    (void)prctl(PR_SET_THP_DISABLE, 1, 0, 0, 0);
    if (argc >= 2 && !strcmp(argv[1], "render"))
        return oneshot_main(argc - 1, argv + 1);
    if (argc >= 2 && !strcmp(argv[1], "token"))
        return tokencmd_main(argc - 1, argv + 1);
    if (argc >= 2 && (!strcmp(argv[1], "--version") || !strcmp(argv[1], "-V")))
        return version(argc - 1, argv + 1);
    g_argc = argc;
    g_argv = argv;
    if (argc >= 2 && !strcmp(argv[1], "serve")) {   /* optional verb */
        g_argv = argv + 1;
        g_argc = argc - 1;
    }

    config cfg;
    char err[1024];
    int print = 0;
    if (build_config(&cfg, &print, err, sizeof err) < 0) {
        fprintf(stderr, "tesserad: %s\n", err);
        return EX_USAGE;
    }
    if (print) {
        config_dump(&cfg, stdout);
        return 0;
    }
    log_init((enum log_level)cfg.log_level, getenv("JOURNAL_STREAM") != NULL);
    return server_run(&cfg, reload_config);
}
