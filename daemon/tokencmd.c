/*
 * tokencmd.c -- `tesserad token`: the administrator's commands for token
 * users, on the users file that the config names (tokens.h has its format).
 *
 *   tesserad token create NAME [--admin] [--force]   print a new token once
 *   tesserad token revoke NAME                        it stops working at once
 *   tesserad token list                               names, roles, created
 *
 * Each takes --config FILE (the daemon's, for its users_file; default
 * /etc/tessera/tesserad.conf when it exists) or --users-file PATH. The
 * file is changed under an flock of its folder, so two admins do not lose
 * each other's change, and rewritten atomically; a running daemon sees the
 * change at the next HELLO without a reload. The token is printed on
 * stdout and nowhere else; only its SHA-256 is stored.
 */
#include <errno.h>
#include <fcntl.h>
#include <libgen.h>
#include <limits.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/file.h>
#include <time.h>
#include <unistd.h>

#include <openssl/crypto.h>

#include "daemon/config.h"
#include "daemon/daemon.h"
#include "daemon/tokens.h"

#define DEFAULT_CONFIG "/etc/tessera/tesserad.conf"

static int token_usage(FILE *f, int status)
{
    fprintf(f,
"usage: tesserad token create NAME [--admin] [--force] [--config FILE | --users-file PATH]\n"
"       tesserad token revoke NAME [--config FILE | --users-file PATH]\n"
"       tesserad token list [--config FILE | --users-file PATH]\n"
"\n"
"create prints a new bearer token for NAME on standard output, once; only its\n"
"SHA-256 is kept in the users file (mode 0600). --admin gives the token the\n"
"admin role; --force replaces NAME's token (the old one stops working).\n"
"revoke removes NAME's token. A running tesserad sees either at the next\n"
"connection, without a reload. The users file is --users-file, else the\n"
"users_file of --config FILE (default %s when it exists),\n"
"else /etc/tessera/users.\n"
"Exit status: 0 done, %d usage, %d a bad users file, %d no such token user,\n"
"%d the user has a token already (without --force) or the file cannot be\n"
"written.\n", DEFAULT_CONFIG, EX_USAGE, EX_DATAERR, EX_NOUSER, EX_CANTCREAT);
    return status;
}

/* flock of path's folder for the read-modify-write; -1 with err. */
static int lock_folder(const char *path, char *err, size_t errlen)
{
    char dir[PATH_MAX];
    char copy[PATH_MAX];
    snprintf(copy, sizeof copy, "%s", path);
    snprintf(dir, sizeof dir, "%s", dirname(copy));     /* dirname may write copy */
    int fd = open(dir, O_RDONLY | O_DIRECTORY | O_CLOEXEC);
    if (fd < 0) {
        snprintf(err, errlen, "%s: %s (create the folder, or set users_file)", dir,
                 strerror(errno));
        return -1;
    }
    while (flock(fd, LOCK_EX) < 0) {
        if (errno != EINTR) {
            snprintf(err, errlen, "%s: flock: %s", dir, strerror(errno));
            close(fd);
            return -1;
        }
    }
    return fd;
}

int tokencmd_main(int argc, char **argv)
{
    const char *verb = NULL, *name = NULL, *config_path = NULL, *users = NULL;
    int admin = 0, force = 0, rc = EX_OK, lock = -1;
    char err[2 * PATH_MAX + 256], path[PATH_MAX];
    static config cfg;          /* PATH_MAX fields: not on the stack */
    tokens_file f;

    memset(&f, 0, sizeof f);
    for (int i = 1; i < argc; i++) {
        const char *a = argv[i];
        if (!strcmp(a, "--help") || !strcmp(a, "-h"))
            return token_usage(stdout, EX_OK);
        if (!strcmp(a, "--admin"))
            admin = 1;
        else if (!strcmp(a, "--force"))
            force = 1;
        else if ((!strcmp(a, "--config") || !strcmp(a, "-c")) && i + 1 < argc)
            config_path = argv[++i];
        else if (!strncmp(a, "--config=", 9))
            config_path = a + 9;
        else if ((!strcmp(a, "--users-file") || !strcmp(a, "--users_file")) && i + 1 < argc)
            users = argv[++i];
        else if (!strncmp(a, "--users-file=", 13))
            users = a + 13;
        else if (a[0] == '-') {
            fprintf(stderr, "tesserad: token: unknown option '%s'\n", a);
            return token_usage(stderr, EX_USAGE);
        } else if (!verb)
            verb = a;
        else if (!name)
            name = a;
        else {
            fprintf(stderr, "tesserad: token: unexpected argument '%s'\n", a);
            return token_usage(stderr, EX_USAGE);
        }
    }
    if (!verb || (strcmp(verb, "create") && strcmp(verb, "revoke") && strcmp(verb, "list"))) {
        if (verb)
            fprintf(stderr, "tesserad: token: unknown command '%s'\n", verb);
        return token_usage(stderr, EX_USAGE);
    }
    if (!strcmp(verb, "list") ? name != NULL : name == NULL) {
        fprintf(stderr, "tesserad: token %s: %s\n", verb,
                name ? "takes no name" : "needs a NAME");
        return token_usage(stderr, EX_USAGE);
    }
    if ((admin || force) && strcmp(verb, "create")) {
        fprintf(stderr, "tesserad: token %s: --admin and --force are create's\n", verb);
        return EX_USAGE;
    }
    if (name && !tokens_name_ok(name)) {
        fprintf(stderr, "tesserad: token %s: '%s' is not a token user name: a letter, "
                "then letters, digits, '.', '_' or '-', at most %u bytes "
                "(and not '%s')\n", verb, name, PROTO_MAX_USER, "anonymous");
        return EX_USAGE;
    }

    config_defaults(&cfg);
    if (users) {
        snprintf(path, sizeof path, "%s", users);
    } else {
        if (!config_path && access(DEFAULT_CONFIG, F_OK) == 0)
            config_path = DEFAULT_CONFIG;
        if (config_path && config_load(&cfg, config_path, err, sizeof err) < 0) {
            fprintf(stderr, "tesserad: token: %s\n", err);
            return EX_USAGE;
        }
        snprintf(path, sizeof path, "%s", cfg.users_file);
    }
    if (!path[0]) {
        fprintf(stderr, "tesserad: token: users_file is empty\n");
        return EX_USAGE;
    }

    if (strcmp(verb, "list") && (lock = lock_folder(path, err, sizeof err)) < 0) {
        fprintf(stderr, "tesserad: token: %s\n", err);
        return EX_CANTCREAT;
    }
    int missing = 0;
    if (tokens_read(path, &f, &missing, err, sizeof err) < 0) {
        fprintf(stderr, "tesserad: token: %s\n", err);
        rc = EX_DATAERR;
        goto out;
    }

    if (!strcmp(verb, "list")) {
        printf("%-24s %-6s %s\n", "NAME", "ROLE", "CREATED");
        for (size_t i = 0; i < f.n; i++) {
            char when[32];
            struct tm tm;
            if (!gmtime_r(&f.users[i].created, &tm))
                memset(&tm, 0, sizeof tm);
            strftime(when, sizeof when, "%Y-%m-%dT%H:%M:%SZ", &tm);
            printf("%-24s %-6s %s\n", f.users[i].name, f.users[i].admin ? "admin" : "user",
                   when);
        }
        if (missing)
            fprintf(stderr, "tesserad: token: %s does not exist yet: no token users\n",
                    path);
        goto out;
    }

    long at = tokens_find(&f, name);
    if (!strcmp(verb, "revoke")) {
        if (at < 0) {
            fprintf(stderr, "tesserad: token revoke: %s has no token in %s\n", name, path);
            rc = EX_NOUSER;
            goto out;
        }
        tokens_remove(&f, (size_t)at);
        if (tokens_write(path, &f, err, sizeof err) < 0) {
            fprintf(stderr, "tesserad: token revoke: %s\n", err);
            rc = EX_CANTCREAT;
            goto out;
        }
        fprintf(stderr, "tesserad: token of %s revoked in %s\n", name, path);
        goto out;
    }

    /* create */
    if (at >= 0 && !force) {
        fprintf(stderr, "tesserad: token create: %s has a token already; --force "
                "replaces it (the old one stops working)\n", name);
        rc = EX_CANTCREAT;
        goto out;
    }
    char tok[TOKENS_TEXT_LEN + 1];
    uint8_t hash[TOKENS_HASH_BYTES];
    if (tokens_generate(tok, err, sizeof err) < 0) {
        fprintf(stderr, "tesserad: token create: %s\n", err);
        rc = EX_OSERR;
        goto out;
    }
    tokens_hash(tok, strlen(tok), hash);
    if (tokens_put(&f, name, admin, hash, time(NULL)) < 0) {
        fprintf(stderr, "tesserad: token create: %s has %d token users already\n",
                path, TOKENS_MAX_USERS);
        rc = EX_CANTCREAT;
    } else if (tokens_write(path, &f, err, sizeof err) < 0) {
        fprintf(stderr, "tesserad: token create: %s\n", err);
        rc = EX_CANTCREAT;
    } else {
        printf("%s\n", tok);
        fflush(stdout);
        fprintf(stderr, "tesserad: %s token for %s %s in %s. It is shown only now: "
                "the user puts it in ~/.config/tessera/token (chmod 600).\n",
                admin ? "an admin" : "a", name, at >= 0 ? "replaced" : "created", path);
    }
    OPENSSL_cleanse(tok, sizeof tok);
out:
    tokens_free(&f);
    if (lock >= 0)
        close(lock);
    return rc;
}
