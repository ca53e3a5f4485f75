/*
 * tokens.c -- the users file of token users and checking a token against
 * it (see tokens.h). Knows nothing of connections or of TLS: auth.c asks
 * whether a token belongs to someone, tokencmd.c edits the file.
 */
#include <errno.h>
#include <fcntl.h>
#include <libgen.h>
#include <limits.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/random.h>
#include <sys/stat.h>
#include <time.h>
#include <unistd.h>

#include <openssl/crypto.h>
#include <openssl/evp.h>

#include "daemon/ident.h"
#include "daemon/log.h"
#include "daemon/tokens.h"

/* A line of the users file: name, role, 64 hex digits, a time, spaces. */
#define LINE_MAX_BYTES 512

int tokens_name_ok(const char *name)
{
    char c = name[0];
    return ((c >= 'a' && c <= 'z') || (c >= 'A' && c <= 'Z')) &&
           ident_name_ok(name) && strcmp(name, IDENT_ANONYMOUS) != 0;
}

/* --- the file -------------------------------------------------------- */

void tokens_free(tokens_file *f)
{
    if (!f)
        return;
    if (f->users)
        OPENSSL_cleanse(f->users, f->cap * sizeof *f->users);
    free(f->users);
    memset(f, 0, sizeof *f);
}

long tokens_find(const tokens_file *f, const char *name)
{
    for (size_t i = 0; i < f->n; i++)
        if (!strcmp(f->users[i].name, name))
            return (long)i;
    return -1;
}

int tokens_put(tokens_file *f, const char *name, int admin,
               const uint8_t hash[TOKENS_HASH_BYTES], time_t created)
{
    long i = tokens_find(f, name);
    if (i < 0) {
        if (f->n >= TOKENS_MAX_USERS)
            return -1;
        if (f->n == f->cap) {
            size_t ncap = f->cap ? f->cap * 2 : 16;
            tokens_user *nu = realloc(f->users, ncap * sizeof *nu);
            if (!nu)
                return -1;
            f->users = nu;
            f->cap = ncap;
        }
        i = (long)f->n++;
    }
    tokens_user *u = &f->users[i];
    memset(u, 0, sizeof *u);
    snprintf(u->name, sizeof u->name, "%s", name);
    u->admin = admin != 0;
    memcpy(u->hash, hash, TOKENS_HASH_BYTES);
    u->created = created;
    return 0;
}

void tokens_remove(tokens_file *f, size_t i)
{
    if (i >= f->n)
        return;
    memmove(&f->users[i], &f->users[i + 1], (f->n - i - 1) * sizeof *f->users);
    f->n--;
    OPENSSL_cleanse(&f->users[f->n], sizeof *f->users);
}

static int hexval(char c)
{
    if (c >= '0' && c <= '9')
        return c - '0';
    if (c >= 'a' && c <= 'f')
        return c - 'a' + 10;
    if (c >= 'A' && c <= 'F')
        return c - 'A' + 10;
    return -1;
}

/* "2026-12-19T03:52:49Z" -> seconds; -1 when it is not such a time. */
static time_t parse_time(const char *s)
{
    struct tm tm;
    int n = 0;
    memset(&tm, 0, sizeof tm);
    if (sscanf(s, "%4d-%2d-%2dT%2d:%2d:%2dZ%n", &tm.tm_year, &tm.tm_mon, &tm.tm_mday,
               &tm.tm_hour, &tm.tm_min, &tm.tm_sec, &n) != 6 || s[n] != '\0' ||
        tm.tm_mon < 1 || tm.tm_mon > 12 || tm.tm_mday < 1 || tm.tm_mday > 31 ||
        tm.tm_hour > 23 || tm.tm_min > 59 || tm.tm_sec > 60)
        return -1;
    tm.tm_year -= 1900;
    tm.tm_mon -= 1;
    return timegm(&tm);
}

/* One line of the users file (NUL-terminated, no newline) into f. */
static int parse_line(char *s, tokens_file *f, char *why, size_t whylen)
{
    char *save = NULL;
    char *name = strtok_r(s, " \t", &save);
    char *role = strtok_r(NULL, " \t", &save);
    char *hex = strtok_r(NULL, " \t", &save);
    char *when = strtok_r(NULL, " \t", &save);
    char *extra = strtok_r(NULL, " \t", &save);
    uint8_t hash[TOKENS_HASH_BYTES];

    if (!name || !role || !hex || !when || extra) {
        snprintf(why, whylen, "expected 'NAME ROLE SHA256 CREATED'");
        return -1;
    }
    if (!tokens_name_ok(name)) {
        snprintf(why, whylen, "'%.64s' is not a token user name (a letter, then "
                 "letters, digits, '.', '_', '-')", name);
        return -1;
    }
    if (strcmp(role, "user") && strcmp(role, "admin")) {
        snprintf(why, whylen, "role '%.16s' is neither user nor admin", role);
        return -1;
    }
    if (strlen(hex) != 2 * TOKENS_HASH_BYTES) {
        snprintf(why, whylen, "the hash is not 64 hex digits");
        return -1;
    }
    for (size_t i = 0; i < TOKENS_HASH_BYTES; i++) {
        int hi = hexval(hex[2 * i]), lo = hexval(hex[2 * i + 1]);
        if (hi < 0 || lo < 0) {
            snprintf(why, whylen, "the hash is not 64 hex digits");
            return -1;
        }
        hash[i] = (uint8_t)(hi << 4 | lo);
    }
    time_t created = parse_time(when);
    if (created < 0) {
        snprintf(why, whylen, "created '%.32s' is not a UTC time like "
                 "2026-12-19T03:52:49Z", when);
        return -1;
    }
    if (tokens_find(f, name) >= 0) {
        snprintf(why, whylen, "%s is listed twice", name);
        return -1;
    }
    if (tokens_put(f, name, !strcmp(role, "admin"), hash, created) < 0) {
        snprintf(why, whylen, "more than %d users, or out of memory", TOKENS_MAX_USERS);
        return -1;
    }
    return 0;
}

int tokens_read(const char *path, tokens_file *f, int *missing, char *err,
                size_t errlen)
{
    char line[LINE_MAX_BYTES], why[160];
    int lineno = 0;
    struct stat st;

    tokens_free(f);
    if (missing)
        *missing = 0;
    FILE *fp = fopen(path, "re");
    if (!fp) {
        if (errno == ENOENT) {
            if (missing)
                *missing = 1;
            return 0;
        }
        snprintf(err, errlen, "%s: %s", path, strerror(errno));
        return -1;
    }
    if (fstat(fileno(fp), &st) < 0 || !S_ISREG(st.st_mode)) {
        snprintf(err, errlen, "%s: not a regular file", path);
        goto fail;
    }
    /* whoever may write it may make tokens */
    if (st.st_mode & (S_IWGRP | S_IWOTH)) {
        snprintf(err, errlen, "%s: writable by group or others (mode %04o); "
                 "chmod 600 it", path, (unsigned)(st.st_mode & 07777));
        goto fail;
    }
    while (fgets(line, sizeof line, fp)) {
        lineno++;
        size_t n = strlen(line);
        if (n && line[n - 1] == '\n')
            line[--n] = '\0';
        else if (!feof(fp)) {
            snprintf(err, errlen, "%s:%d: line longer than %d bytes", path, lineno,
                     LINE_MAX_BYTES - 2);
            goto fail;
        }
        if (n && line[n - 1] == '\r')
            line[--n] = '\0';
        char *s = line + strspn(line, " \t");
        if (!*s || *s == '#')
            continue;
        if (parse_line(s, f, why, sizeof why) < 0) {
            snprintf(err, errlen, "%s:%d: %s", path, lineno, why);
            goto fail;
        }
    }
    if (ferror(fp)) {
        snprintf(err, errlen, "%s: read error", path);
        goto fail;
    }
    fclose(fp);
    return 0;
fail:
    OPENSSL_cleanse(line, sizeof line);
    fclose(fp);
    tokens_free(f);
    return -1;
}

int tokens_write(const char *path, const tokens_file *f, char *err, size_t errlen)
{
    char tmp[PATH_MAX], dir[PATH_MAX];
    struct stat st;
    int fd = -1;
    FILE *fp = NULL;

    if (snprintf(tmp, sizeof tmp, "%s.tmp.XXXXXX", path) >= (int)sizeof tmp) {
        snprintf(err, errlen, "%s: path too long", path);
        return -1;
    }
    char copy[PATH_MAX];
    snprintf(copy, sizeof copy, "%s", path);
    snprintf(dir, sizeof dir, "%s", dirname(copy));     /* dirname may write copy */
    /* the owner a daemon running as another user reads it as */
    int have_owner = stat(path, &st) == 0 || stat(dir, &st) == 0;
    fd = mkstemp(tmp);          /* mode 0600, whatever the umask */
    if (fd < 0) {
        snprintf(err, errlen, "cannot create %s: %s", tmp, strerror(errno));
        return -1;
    }
    if (fchmod(fd, 0600) < 0 ||
        (have_owner && geteuid() == 0 && (st.st_uid != 0 || st.st_gid != 0) &&
         fchown(fd, st.st_uid, st.st_gid) < 0)) {
        snprintf(err, errlen, "%s: %s", tmp, strerror(errno));
        goto fail;
    }
    if (!(fp = fdopen(fd, "w"))) {
        snprintf(err, errlen, "%s: %s", tmp, strerror(errno));
        goto fail;
    }
    fd = -1;
    fprintf(fp, "# Tessera token users: `tesserad token create|revoke|list`.\n"
                "# NAME ROLE SHA256-OF-TOKEN CREATED(UTC); the tokens themselves "
                "are not kept.\n");
    for (size_t i = 0; i < f->n; i++) {
        const tokens_user *u = &f->users[i];
        char hex[2 * TOKENS_HASH_BYTES + 1], when[32];
        struct tm tm;
        for (size_t k = 0; k < TOKENS_HASH_BYTES; k++)
            snprintf(hex + 2 * k, 3, "%02x", u->hash[k]);
        if (!gmtime_r(&u->created, &tm))
            memset(&tm, 0, sizeof tm);
        strftime(when, sizeof when, "%Y-%m-%dT%H:%M:%SZ", &tm);
        fprintf(fp, "%s %s %s %s\n", u->name, u->admin ? "admin" : "user", hex, when);
    }
    if (fflush(fp) != 0 || fsync(fileno(fp)) < 0) {
        snprintf(err, errlen, "%s: %s", tmp, strerror(errno));
        goto fail;
    }
    if (fclose(fp) != 0) {
        fp = NULL;
        snprintf(err, errlen, "%s: %s", tmp, strerror(errno));
        goto fail;
    }
    fp = NULL;
    if (rename(tmp, path) < 0) {
        snprintf(err, errlen, "cannot replace %s: %s", path, strerror(errno));
        goto fail;
    }
    int dfd = open(dir, O_RDONLY | O_DIRECTORY | O_CLOEXEC);
    if (dfd >= 0) {
        (void)fsync(dfd);
        close(dfd);
    }
    return 0;
fail:
    if (fp)
        fclose(fp);
    if (fd >= 0)
        close(fd);
    unlink(tmp);
    return -1;
}

/* --- tokens -------------------------------------------------------- */

/* base64url without padding of n bytes into out (4 * ceil(n / 3) + 1). */
static void base64url(const uint8_t *p, size_t n, char *out)
{
    static const char abc[] =
        "ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789-_";
    size_t k = 0;
    for (size_t i = 0; i < n; i += 3) {
        uint32_t v = (uint32_t)p[i] << 16;
        if (i + 1 < n)
            v |= (uint32_t)p[i + 1] << 8;
        if (i + 2 < n)
            v |= p[i + 2];
        out[k++] = abc[v >> 18 & 63];
        out[k++] = abc[v >> 12 & 63];
        if (i + 1 < n)
            out[k++] = abc[v >> 6 & 63];
        if (i + 2 < n)
            out[k++] = abc[v & 63];
    }
    out[k] = '\0';
}

int tokens_generate(char out[TOKENS_TEXT_LEN + 1], char *err, size_t errlen)
{
    uint8_t rnd[TOKENS_RANDOM_BYTES];
    size_t got = 0;
    while (got < sizeof rnd) {
        ssize_t r = getrandom(rnd + got, sizeof rnd - got, 0);
        if (r < 0 && errno == EINTR)
            continue;
        if (r <= 0) {
            snprintf(err, errlen, "getrandom: %s", strerror(errno));
            return -1;
        }
        got += (size_t)r;
    }
    memcpy(out, TOKENS_PREFIX, sizeof TOKENS_PREFIX - 1);
    base64url(rnd, sizeof rnd, out + sizeof TOKENS_PREFIX - 1);
    OPENSSL_cleanse(rnd, sizeof rnd);
    return 0;
}

void tokens_hash(const void *p, size_t n, uint8_t out[TOKENS_HASH_BYTES])
{
    unsigned len = 0;
    if (!EVP_Digest(p, n, out, &len, EVP_sha256(), NULL) || len != TOKENS_HASH_BYTES)
        memset(out, 0, TOKENS_HASH_BYTES);  /* matches no entry: no token is all 0 */
}

/* --- the daemon's view ---------------------------------------------- */

static struct {
    char path[PATH_MAX];
    tokens_file f;
    int loaded;                 /* f is what the file held at `st` */
    int bad;                    /* the file at `st` could not be used */
    char why[PATH_MAX + 320];
    struct stat st;
} T;

static void refresh(void);

void tokens_configure(const char *path)
{
    if (strcmp(path, T.path)) {
        snprintf(T.path, sizeof T.path, "%s", path);
        tokens_free(&T.f);
        T.loaded = T.bad = 0;
    }
    refresh();                  /* a broken file is in the log at once */
}

static int same_file(const struct stat *a, const struct stat *b)
{
    return a->st_dev == b->st_dev && a->st_ino == b->st_ino &&
           a->st_size == b->st_size && a->st_mtim.tv_sec == b->st_mtim.tv_sec &&
           a->st_mtim.tv_nsec == b->st_mtim.tv_nsec &&
           a->st_ctim.tv_sec == b->st_ctim.tv_sec &&
           a->st_ctim.tv_nsec == b->st_ctim.tv_nsec;
}

/* Reads the users file again when it changed since it was last read. */
static void refresh(void)
{
    struct stat st;
    if (stat(T.path, &st) < 0) {
        if (errno == ENOENT) {
            if (T.loaded || T.bad)
                log_warnx("users_file %s is gone: no token is accepted", T.path);
            tokens_free(&T.f);
            T.bad = 0;
            T.loaded = 0;       /* read again once it exists */
        } else if (!T.bad) {
            T.bad = 1;
            snprintf(T.why, sizeof T.why, "%s: %s", T.path, strerror(errno));
            log_warnx("users_file: %s; no token is accepted", T.why);
        }
        return;
    }
    if ((T.loaded || T.bad) && same_file(&st, &T.st))
        return;
    T.st = st;
    if (tokens_read(T.path, &T.f, NULL, T.why, sizeof T.why) < 0) {
        T.bad = 1;
        T.loaded = 0;
        log_warnx("users_file: %s; no token is accepted until it is fixed", T.why);
        return;
    }
    T.bad = 0;
    T.loaded = 1;
    log_info("users_file %s: %zu token user%s", T.path, T.f.n, T.f.n == 1 ? "" : "s");
}

int tokens_check(const uint8_t *tok, size_t n, char *name, int *admin,
                 char *err, size_t errlen)
{
    uint8_t h[TOKENS_HASH_BYTES];
    refresh();
    if (T.bad) {
        snprintf(err, errlen, "%s", T.why);
        return -1;
    }
    tokens_hash(tok, n, h);
    /* every entry, each in constant time; the match is picked with masks,
     * not a branch */
    size_t match = 0, found = 0;
    for (size_t i = 0; i < T.f.n; i++) {
        size_t eq = (size_t)(CRYPTO_memcmp(h, T.f.users[i].hash, sizeof h) == 0);
        size_t mask = (size_t)0 - eq;
        match = (match & ~mask) | (i & mask);
        found |= eq;
    }
    OPENSSL_cleanse(h, sizeof h);
    if (!found)
        return 0;
    snprintf(name, PROTO_MAX_USER + 1, "%s", T.f.users[match].name);
    *admin = T.f.users[match].admin;
    return 1;
}
