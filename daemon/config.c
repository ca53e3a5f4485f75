/*
 * config.c -- the table of tesserad's settings and its parsers.
 *
 * Each key has a type, bounds, a default and a line of help; the file
 * parser, the command line (main.c) and --help all read this one table, so
 * a setting is added in exactly one place. Values are checked here; what
 * they mean is up to the code that uses them.
 */
#include <arpa/inet.h>
#include <ctype.h>
#include <netinet/in.h>
#include <stdint.h>
#include <errno.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "daemon/config.h"
#include "daemon/daemon.h"
#include "daemon/log.h"
#include "proto/limits.h"
#include "render/limits.h"
#include "render/render.h"

/* K_CHOICE: a string that must be one of arg's "a|b|c" words */
enum key_type { K_INT, K_I64, K_STR, K_LOGLEVEL, K_EMBREE, K_CHOICE, K_AUTH };

typedef struct key {
    const char *name;
    enum key_type type;
    size_t off;
    size_t size;            /* K_STR: buffer size */
    long min, max;          /* K_INT */
    const char *def;
    const char *arg;        /* placeholder in --help */
    const char *help;
    size_t uoff;            /* per-user key: 1 + its offset in config_user;
                             * 0: top-level only */
} key;

#define OFF(f) offsetof(config, f)
#define UOFF(f) (offsetof(config_user, f) + 1)
#define SZ(f) sizeof(((config *)0)->f)
/* a default that proto/limits.h owns, as the table's text */
#define DEF_(x) #x
#define DEF(x) DEF_(x)

static const key keys[] = {
    {"listen", K_STR, OFF(listen), SZ(listen), 0, 0, "127.0.0.1:7411",
     "HOST:PORT", "TCP address to serve jobs on (\"\" for none)", 0},
    {"socket", K_STR, OFF(socket_path), SZ(socket_path), 0, 0,
     "/run/tesserad/tesserad.sock", "PATH", "Unix socket for local users (\"\" for none)", 0},
    {"spool", K_STR, OFF(spool), SZ(spool), 0, 0, "/var/lib/tesserad",
     "DIR", "where accepted jobs and their tiles are kept", 0},
    {"spool_min_free", K_INT, OFF(spool_min_free_mib), 0, 0, 1 << 20, "64",
     "MIB", "disk the spool keeps free: jobs that would need it are refused", 0},
    {"scene_memory", K_INT, OFF(scene_memory_mib), 0, 0, 1 << 30, "0",
     "MIB", "memory of built scenes at once (0: half the machine's)", 0},
    {"threads", K_INT, OFF(threads), 0, 0, 1024, "0",
     "N", "render worker threads (0: one per core)", 0},
    {"retention", K_INT, OFF(retention), 0, 0, 365 * 86400, "86400",
     "SECONDS", "how long finished jobs stay fetchable", 0},
    {"job_visibility", K_CHOICE, OFF(job_visibility), SZ(job_visibility), 0, 0,
     "summary", "private|summary|open",
     "what users see of others' jobs: nothing, owner/state/progress, or all", 0},
    {"admin_group", K_STR, OFF(admin_group), SZ(admin_group), 0, 0, "",
     "GROUP", "Unix group whose members are admins (\"\": root only)", 0},
    {"max_connections", K_INT, OFF(max_connections), 0, 1, 4096,
     DEF(PROTO_MAX_CONNECTIONS),
     "N", "open client connections at most", 0},
    {"max_connections_per_user", K_INT, OFF(max_connections_per_user), 0, 1, 4096,
     DEF(PROTO_MAX_CONNECTIONS_PER_OWNER),
     "N", "open connections of one user (before HELLO: of one TCP address)",
     UOFF(max_connections_per_user)},
    {"connection_reserve", K_INT, OFF(connection_reserve), 0, 0, 4096,
     DEF(PROTO_CONNECTION_RESERVE),
     "N", "of max_connections, the last N only for owners of a job", 0},
    {"output_budget", K_INT, OFF(output_budget_mib), 0, 16, 1 << 20,
     DEF(PROTO_OUTPUT_BUDGET_MIB),
     "MIB", "pending output of all connections before streams wait", 0},
    {"max_jobs", K_INT, OFF(max_jobs), 0, 1, 100000, "1000",
     "N", "queued and running jobs at most", 0},
    {"max_jobs_per_user", K_INT, OFF(max_jobs_per_user), 0, 1, 100000,
     DEF(PROTO_MAX_JOBS_PER_OWNER),
     "N", "jobs of one user queued, running or blocked at most",
     UOFF(max_jobs_per_user)},
    {"max_running_per_user", K_INT, OFF(max_running_per_user), 0, 0, 100000, "0",
     "N", "jobs of one user running at once (0: no limit but the workers)",
     UOFF(max_running_per_user)},
    {"max_spool_per_user", K_INT, OFF(max_spool_per_user_mib), 0, 0, 1 << 30,
     DEF(PROTO_MAX_SPOOL_PER_USER_MIB),
     "MIB", "one user's uploads and images in the spool (0: no limit)",
     UOFF(max_spool_per_user_mib)},
    {"max_job_samples", K_I64, OFF(max_job_samples), 0, 1, 1L << 41,
     DEF(PROTO_MAX_JOB_SAMPLES),
     "N", "width x height x spp of one job at most", UOFF(max_job_samples)},
    {"fairshare_weight", K_INT, OFF(fairshare_weight), 0, 1, 1000000, "100",
     "N", "a user's share of the workers, relative to the others' weights",
     UOFF(fairshare_weight)},
    {"fairshare_half_life", K_INT, OFF(fairshare_half_life), 0, 60, 365 * 86400,
     "86400", "SECONDS", "how long past render time takes to count half", 0},
    {"max_job_output", K_INT, OFF(max_job_output_mib), 0, 1, 1 << 20,
     DEF(PROTO_MAX_JOB_OUTPUT_MIB),
     "MIB", "one job's image (its tiles, uncompressed) at most", 0},
    {"max_job_time", K_INT, OFF(max_job_time), 0, 0, 365 * 86400,
     DEF(PROTO_MAX_JOB_TIME_S),
     "SECONDS", "render time of one job before it fails (0: no limit)", 0},
    {"handshake_timeout", K_INT, OFF(handshake_timeout), 0, 1, 3600,
     DEF(PROTO_HANDSHAKE_TIMEOUT_S),
     "SECONDS", "time a new connection has to say HELLO", 0},
    {"idle_timeout", K_INT, OFF(idle_timeout), 0, 1, 86400,
     DEF(PROTO_IDLE_TIMEOUT_S),
     "SECONDS", "silence after which an idle connection is closed", 0},
    {"log_level", K_LOGLEVEL, OFF(log_level), 0, 0, 0, "info",
     "LEVEL", "error, warn, info or debug", 0},
    /* "64": PROTO_DEFAULT_TILE (an unsigned literal, so not DEF()),
     * checked in config_defaults */
    {"tile", K_INT, OFF(tile), 0, RT_MIN_TILE, RT_MAX_TILE, "64",
     "N", "default tile side in pixels", 0},
    {"modbus", K_STR, OFF(modbus), SZ(modbus), 0, 0, "",
     "HOST:PORT", "Modbus TCP status server (\"\" for off; e.g. 127.0.0.1:1502)", 0},
    {"modbus_writes", K_INT, OFF(modbus_writes), 0, 0, 1, "0",
     "0|1", "allow Modbus writes (pause, resume, drain)", 0},
    {"modbus_max_connections", K_INT, OFF(modbus_max_connections), 0, 1, 256, "16",
     "N", "Modbus connections at most", 0},
    {"embree_config", K_EMBREE, OFF(embree_config), SZ(embree_config), 0, 0, "",
     "STRING", "Embree device settings, e.g. isa=avx2 (\"\": the CPU's widest)", 0},
    {"auth", K_AUTH, OFF(auth), 0, 0, 0, "munge, token",
     "METHODS", "what TCP clients may authenticate with: munge, token, none", 0},
    {"tls_cert", K_STR, OFF(tls_cert), SZ(tls_cert), 0, 0, "",
     "FILE", "PEM certificate chain: with tls_key, TCP speaks TLS (1.2+)", 0},
    {"tls_key", K_STR, OFF(tls_key), SZ(tls_key), 0, 0, "",
     "FILE", "PEM private key of tls_cert", 0},
    {"users_file", K_STR, OFF(users_file), SZ(users_file), 0, 0, "/etc/tessera/users",
     "FILE", "token users (tesserad token create NAME)", 0},
    {"munge_socket", K_STR, OFF(munge_socket), SZ(munge_socket), 0, 0, "",
     "PATH", "munged's socket (\"\": libmunge's default)", 0},
};

#define NKEYS ((int)(sizeof keys / sizeof keys[0]))

int config_nkeys(void) { return NKEYS; }
const char *config_key_name(int i) { return keys[i].name; }
const char *config_key_help(int i) { return keys[i].help; }
const char *config_key_arg(int i) { return keys[i].arg; }

/* Keys of earlier versions, taken as their new names (with a warning) so
 * that an old config file still loads. */
static const struct { const char *old, *now; } renamed[] = {
    {"max_jobs_per_owner", "max_jobs_per_user"},
    {"max_connections_per_owner", "max_connections_per_user"},
};

static const key *find_key(const char *name)
{
    char norm[64];
    size_t n = strlen(name);
    if (n >= sizeof norm)
        return NULL;
    for (size_t i = 0; i <= n; i++)
        norm[i] = name[i] == '-' ? '_' : name[i];
    for (size_t i = 0; i < sizeof renamed / sizeof renamed[0]; i++)
        if (!strcmp(norm, renamed[i].old)) {
            log_warnx("%s is now called %s (per user: docs/SCHEDULING.md); "
                      "please rename it", renamed[i].old, renamed[i].now);
            snprintf(norm, sizeof norm, "%s", renamed[i].now);
        }
    for (int i = 0; i < NKEYS; i++)
        if (!strcmp(keys[i].name, norm))
            return &keys[i];
    return NULL;
}

/* Sets the value at p (k's field of a config, or of a config_user). */
static int set_value_at(char *p, const key *k, const char *v, char *err,
                        size_t errlen)
{
    switch (k->type) {
    case K_INT: {
        char *end;
        errno = 0;
        long x = strtol(v, &end, 10);
        if (errno || end == v || *end || x < k->min || x > k->max) {
            snprintf(err, errlen, "%s: expected an integer %ld..%ld, got '%s'",
                     k->name, k->min, k->max, v);
            return -1;
        }
        *(int *)p = (int)x;
        return 0;
    }
    case K_I64: {
        char *end;
        errno = 0;
        long long x = strtoll(v, &end, 10);
        if (errno || end == v || *end || x < k->min || x > k->max) {
            snprintf(err, errlen, "%s: expected an integer %ld..%ld, got '%s'",
                     k->name, k->min, k->max, v);
            return -1;
        }
        *(int64_t *)p = (int64_t)x;
        return 0;
    }
    case K_EMBREE: {            /* a string the renderer checks first */
        rt_error e;
        if (rt_device_check(v, &e) < 0) {
            snprintf(err, errlen, "%s: %s", k->name, e.msg);
            return -1;
        }
    }
        /* fall through */
    case K_STR:
        if (strlen(v) >= k->size) {
            snprintf(err, errlen, "%s: longer than %zu bytes", k->name, k->size - 1);
            return -1;
        }
        memcpy(p, v, strlen(v) + 1);
        return 0;
    case K_CHOICE: {
        size_t n = strlen(v);
        for (const char *w = k->arg; n > 0 && *w;) {
            size_t wl = strcspn(w, "|");
            if (wl == n && !strncmp(w, v, n) && n < k->size) {
                memcpy(p, v, n + 1);
                return 0;
            }
            w += wl + (w[wl] == '|');
        }
        snprintf(err, errlen, "%s: expected %s, got '%s'", k->name, k->arg, v);
        return -1;
    }
    case K_AUTH: {
        unsigned bits = 0;
        const char *q = v;
        while (*q) {
            size_t n = strcspn(q, ", \t");
            if (n == 5 && !strncmp(q, "munge", 5))
                bits |= CONFIG_AUTH_MUNGE;
            else if (n == 5 && !strncmp(q, "token", 5))
                bits |= CONFIG_AUTH_TOKEN;
            else if (n == 4 && !strncmp(q, "none", 4))
                bits |= CONFIG_AUTH_NONE;
            else if (n > 0) {
                snprintf(err, errlen, "%s: unknown method '%.*s' (munge, token, none)",
                         k->name, (int)(n > 32 ? 32 : n), q);
                return -1;
            }
            q += n;
            q += strspn(q, ", \t");
        }
        if (!bits) {
            snprintf(err, errlen, "%s: expected one or more of munge, token, none "
                     "(e.g. \"munge, token\")", k->name);
            return -1;
        }
        *(unsigned *)p = bits;
        return 0;
    }
    case K_LOGLEVEL: {
        int lv = log_level_parse(v);
        if (lv < 0) {
            snprintf(err, errlen, "%s: expected error, warn, info or debug, got '%s'",
                     k->name, v);
            return -1;
        }
        *(int *)p = lv;
        return 0;
    }
    }
    return -1;
}

void config_defaults(config *c)
{
    char err[256];
    memset(c, 0, sizeof *c);
    for (int i = 0; i < NKEYS; i++)
        if (set_value_at((char *)c + keys[i].off, &keys[i], keys[i].def, err,
                         sizeof err) < 0)
            fatalx(EX_SOFTWARE, "built-in default: %s", err);
    if (c->tile != (int)PROTO_DEFAULT_TILE)
        fatalx(EX_SOFTWARE, "built-in default tile %d is not the protocol's %u",
               c->tile, PROTO_DEFAULT_TILE);
}

int config_set(config *c, const char *name, const char *value, char *err,
               size_t errlen)
{
    const key *k = find_key(name);
    if (!k) {
        snprintf(err, errlen, "unknown key '%s'", name);
        return -1;
    }
    return set_value_at((char *)c + k->off, k, value, err, errlen);
}

static char *trim(char *s)
{
    while (isspace((unsigned char)*s))
        s++;
    char *e = s + strlen(s);
    while (e > s && isspace((unsigned char)e[-1]))
        *--e = '\0';
    return s;
}

int config_listen_is_loopback(const char *listen)
{
    char host[256];
    const char *colon = strrchr(listen, ':');
    size_t n = colon ? (size_t)(colon - listen) : strlen(listen);
    if (n >= sizeof host)
        return 0;
    memcpy(host, listen, n);
    host[n] = '\0';
    if (n >= 2 && host[0] == '[' && host[n - 1] == ']') {
        memmove(host, host + 1, n - 2);
        host[n - 2] = '\0';
    }
    struct in_addr a4;
    struct in6_addr a6;
    if (!strcmp(host, "localhost"))
        return 1;
    if (inet_pton(AF_INET, host, &a4) == 1)
        return (ntohl(a4.s_addr) >> 24) == 127;
    if (inet_pton(AF_INET6, host, &a6) == 1)
        return IN6_IS_ADDR_LOOPBACK(&a6) ||
               (IN6_IS_ADDR_V4MAPPED(&a6) && a6.s6_addr[12] == 127);
    return 0;
}

void config_auth_text(unsigned auth, char *buf, size_t n)
{
    snprintf(buf, n, "%s%s%s%s%s",
             auth & CONFIG_AUTH_MUNGE ? "munge" : "",
             (auth & CONFIG_AUTH_MUNGE) && (auth & ~CONFIG_AUTH_MUNGE & 7u) ? ", " : "",
             auth & CONFIG_AUTH_TOKEN ? "token" : "",
             (auth & CONFIG_AUTH_TOKEN) && (auth & CONFIG_AUTH_NONE) ? ", " : "",
             auth & CONFIG_AUTH_NONE ? "none" : "");
}

static int key_index(const char *name)
{
    const key *k = find_key(name);
    return k ? (int)(k - keys) : -1;
}

/* "FILE:LINE: " for the key that was set at line[key] of file name, or ""
 * when it was not set there (line NULL: not read from a file). */
static void where(char *b, size_t n, const int *line, const char *name,
                  const char *keyname)
{
    int i = key_index(keyname);
    if (line && i >= 0 && line[i] > 0)
        snprintf(b, n, "%s:%d: ", name, line[i]);
    else
        b[0] = '\0';
}

/* config_check's rules; line[i] is the line of file name that set key i
 * (0: not set there), or line is NULL. */
static int check_combinations(const config *c, const int *line, const char *name,
                              char *err, size_t errlen)
{
    char at[PATH_MAX + 16], also[PATH_MAX + 32] = "";
    if ((c->auth & CONFIG_AUTH_NONE) && c->listen[0] &&
        !config_listen_is_loopback(c->listen)) {
        /* the line that allowed anonymous clients, or else the listen line */
        int ia = key_index("auth"), il = key_index("listen");
        where(at, sizeof at, line, name, line && line[ia] > 0 ? "auth" : "listen");
        if (line && line[ia] > 0 && line[il] > 0)
            snprintf(also, sizeof also, " (line %d)", line[il]);
        snprintf(err, errlen, "%sauth: none (anonymous clients) is allowed only "
                 "with a loopback listen address, and listen is '%s'%s; use munge "
                 "or token, or listen on 127.0.0.1", at, c->listen, also);
        return -1;
    }
    if (!c->tls_cert[0] != !c->tls_key[0]) {
        where(at, sizeof at, line, name, c->tls_cert[0] ? "tls_cert" : "tls_key");
        snprintf(err, errlen, "%s%s is set but %s is not: TLS needs both",
                 at, c->tls_cert[0] ? "tls_cert" : "tls_key",
                 c->tls_cert[0] ? "tls_key" : "tls_cert");
        return -1;
    }
    return 0;
}

int config_check(const config *c, char *err, size_t errlen)
{
    return check_combinations(c, NULL, NULL, err, errlen);
}

/* A line holds any setting config_dump writes: the longest value (a
 * PATH_MAX path) quoted after the longest key, so that --print-config's
 * output loads again. */
#define CONFIG_MAX_LINE (PATH_MAX + 64)

/* A new [user NAME] section's values (all unset), or NULL with msg. */
static config_user *user_section(config *c, const char *s, char *msg, size_t n)
{
    size_t len = strlen(s);
    if (len < 7 || strncmp(s, "[user ", 6) || s[len - 1] != ']') {
        snprintf(msg, n, "expected '[user NAME]', got '%.80s'", s);
        return NULL;
    }
    char nm[PROTO_MAX_USER + 2];
    size_t k = len - 7;
    const char *p = s + 6;
    while (k > 0 && *p == ' ') {
        p++;
        k--;
    }
    while (k > 0 && p[k - 1] == ' ')
        k--;
    int ok = k > 0 && k <= PROTO_MAX_USER && p[0] != '-';
    for (size_t i = 0; ok && i < k; i++)
        ok = isalnum((unsigned char)p[i]) || p[i] == '.' || p[i] == '_' ||
             p[i] == '-' || (p[i] == '$' && i == k - 1);
    if (!ok) {
        snprintf(msg, n, "[user NAME]: '%.*s' is not a user name (letters, "
                 "digits, '.', '_', '-', at most %u bytes)", (int)(k > 80 ? 80 : k),
                 p, PROTO_MAX_USER);
        return NULL;
    }
    memcpy(nm, p, k);
    nm[k] = '\0';
    for (int i = 0; i < c->nusers; i++)
        if (!strcmp(c->users[i].name, nm)) {
            snprintf(msg, n, "[user %s] appears twice", nm);
            return NULL;
        }
    if (c->nusers == CONFIG_MAX_USERS) {
        snprintf(msg, n, "more than %d [user] sections", CONFIG_MAX_USERS);
        return NULL;
    }
    config_user *u = &c->users[c->nusers++];
    memset(u, 0, sizeof *u);
    memcpy(u->name, nm, k + 1);
    u->fairshare_weight = u->max_jobs_per_user = u->max_running_per_user =
        u->max_connections_per_user = u->max_spool_per_user_mib = -1;
    u->max_job_samples = -1;
    return u;
}

/* The lines of f into c; name (a path) is what errors call it. */
static int config_read(config *c, FILE *f, const char *name, char *err,
                       size_t errlen)
{
    char line[CONFIG_MAX_LINE], msg[512];
    int lineno = 0, rc = 0;
    config_user *user = NULL;       /* inside its [user NAME] section */
    int line_of[NKEYS];         /* where each key was set (0: not here) */

    memset(line_of, 0, sizeof line_of);
    while (fgets(line, sizeof line, f)) {
        lineno++;
        if (!strchr(line, '\n') && !feof(f)) {
            snprintf(err, errlen, "%s:%d: line longer than %zu bytes", name,
                     lineno, sizeof line - 2);
            rc = -1;
            break;
        }
        char *s = trim(line);
        if (*s == '\0' || *s == '#')
            continue;
        if (*s == '[') {
            if (!(user = user_section(c, s, msg, sizeof msg))) {
                snprintf(err, errlen, "%s:%d: %s", name, lineno, msg);
                rc = -1;
                break;
            }
            continue;
        }
        char *eq = strchr(s, '=');
        if (!eq) {
            snprintf(err, errlen, "%s:%d: expected 'key = value', got '%s'",
                     name, lineno, s);
            rc = -1;
            break;
        }
        *eq = '\0';
        char *k = trim(s), *v = trim(eq + 1);
        size_t vl = strlen(v);
        if (vl >= 2 && v[0] == '"' && v[vl - 1] == '"') {   /* "quoted" */
            v[vl - 1] = '\0';
            v++;
        }
        const key *kk = find_key(k);
        if (user && kk && !kk->uoff) {
            snprintf(err, errlen, "%s:%d: %s is not a per-user setting: put it "
                     "before the first [user] section", name, lineno, kk->name);
            rc = -1;
            break;
        }
        if (!kk ? (snprintf(msg, sizeof msg, "unknown key '%s'", k), -1)
                : set_value_at(user ? (char *)user + kk->uoff - 1 : (char *)c + kk->off,
                               kk, v, msg, sizeof msg) < 0) {
            snprintf(err, errlen, "%s:%d: %s%s%s", name, lineno,
                     user ? "[user " : "", user ? user->name : "", user ? "] " : "");
            size_t at = strlen(err);
            snprintf(err + at, errlen - at, "%s", msg);
            rc = -1;
            break;
        }
        if (!user)
            line_of[kk - keys] = lineno;
    }
    if (rc == 0 && ferror(f)) {
        snprintf(err, errlen, "%s: read error", name);
        rc = -1;
    }
    if (rc == 0)
        rc = check_combinations(c, line_of, name, err, errlen);
    return rc;
}

int config_load(config *c, const char *path, char *err, size_t errlen)
{
    FILE *f = fopen(path, "r");
    int rc;

    if (!f) {
        snprintf(err, errlen, "%s: %s", path, strerror(errno));
        return -1;
    }
    rc = config_read(c, f, path, err, errlen);
    fclose(f);
    return rc;
}

int config_parse(config *c, const char *text, size_t len, const char *name,
                 char *err, size_t errlen)
{
    FILE *f;
    int rc;

    if (len == 0)               /* no lines; fmemopen may refuse size 0 */
        return 0;
    /* a stream over the text, so that a buffer is read by exactly the
     * code that reads a file; "r" never writes to it */
    if (!(f = fmemopen((void *)text, len, "r"))) {
        snprintf(err, errlen, "%s: %s", name, strerror(errno));
        return -1;
    }
    rc = config_read(c, f, name, err, errlen);
    fclose(f);
    return rc;
}

void config_dump(const config *c, FILE *f)
{
    static const char *levels[] = {"error", "warn", "info", "debug"};
    for (int i = 0; i < NKEYS; i++) {
        const key *k = &keys[i];
        const char *p = (const char *)c + k->off;
        switch (k->type) {
        case K_INT: fprintf(f, "%s = %d\n", k->name, *(const int *)p); break;
        case K_I64: fprintf(f, "%s = %lld\n", k->name, (long long)*(const int64_t *)p); break;
        case K_STR:
        case K_EMBREE:
        case K_CHOICE: fprintf(f, "%s = \"%s\"\n", k->name, p); break;
        case K_LOGLEVEL: fprintf(f, "%s = %s\n", k->name, levels[*(const int *)p]); break;
        case K_AUTH: {
            char t[32];
            config_auth_text(*(const unsigned *)p, t, sizeof t);
            fprintf(f, "%s = \"%s\"\n", k->name, t);
            break;
        }
        }
    }
    /* the [user] sections, with what each sets */
    for (int u = 0; u < c->nusers; u++) {
        const config_user *cu = &c->users[u];
        fprintf(f, "\n[user %s]\n", cu->name);
        for (int i = 0; i < NKEYS; i++) {
            const key *k = &keys[i];
            if (!k->uoff)
                continue;
            const char *p = (const char *)cu + k->uoff - 1;
            if (k->type == K_I64 && *(const int64_t *)p >= 0)
                fprintf(f, "%s = %lld\n", k->name, (long long)*(const int64_t *)p);
            else if (k->type == K_INT && *(const int *)p >= 0)
                fprintf(f, "%s = %d\n", k->name, *(const int *)p);
        }
    }
}
