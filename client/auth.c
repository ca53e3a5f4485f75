/*
 * auth.c -- the client's credentials (see auth.h). Nothing here sends or
 * prints a credential: net.c puts it in the HELLO, and only there.
 */
#include <errno.h>
#include <fcntl.h>
#include <munge.h>
#include <pwd.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>
#include <unistd.h>

#include "client/auth.h"
#include "proto/proto.h"

int auth_parse(const char *s, int *method)
{
    if (!strcmp(s, "munge"))
        *method = PROTO_AUTH_MUNGE;
    else if (!strcmp(s, "token"))
        *method = PROTO_AUTH_TOKEN;
    else if (!strcmp(s, "none"))
        *method = PROTO_AUTH_NONE;
    else if (!strcmp(s, "auto") || !*s)
        *method = AUTH_AUTO;
    else
        return -1;
    return 0;
}

const char *auth_name(int method)
{
    switch (method) {
    case PROTO_AUTH_MUNGE: return "munge";
    case PROTO_AUTH_TOKEN: return "token";
    case PROTO_AUTH_NONE:  return "none";
    default:               return "auto";
    }
}

void auth_token_path(char *buf, size_t n)
{
    const char *env = getenv("TESSERA_TOKEN_FILE");
    if (env && *env) {
        snprintf(buf, n, "%s", env);
        return;
    }
    const char *home = getenv("HOME");
    struct passwd *pw;
    if ((!home || !*home) && (pw = getpwuid(getuid())) != NULL)
        home = pw->pw_dir;
    snprintf(buf, n, "%s/.config/tessera/token", home ? home : "");
}

/* munged's socket: $TESSERA_MUNGE_SOCKET, else libmunge's default. */
static void munge_socket(char *buf, size_t n)
{
    const char *env = getenv("TESSERA_MUNGE_SOCKET");
    char *def = NULL;
    munge_ctx_t ctx;
    buf[0] = '\0';
    if (env && *env) {
        snprintf(buf, n, "%s", env);
        return;
    }
    if ((ctx = munge_ctx_create()) != NULL) {
        if (munge_ctx_get(ctx, MUNGE_OPT_SOCKET, &def) == EMUNGE_SUCCESS && def)
            snprintf(buf, n, "%s", def);
        munge_ctx_destroy(ctx);
    }
}

int auth_choose(int requested, int tls)
{
    char path[4096];
    struct stat st;
    if (requested != AUTH_AUTO)
        return requested;
    auth_token_path(path, sizeof path);
    if (tls && stat(path, &st) == 0)
        return PROTO_AUTH_TOKEN;
    munge_socket(path, sizeof path);
    if (path[0] && stat(path, &st) == 0 && S_ISSOCK(st.st_mode))
        return PROTO_AUTH_MUNGE;
    return PROTO_AUTH_NONE;
}

int auth_token(char **out, size_t *len, client_err *e)
{
    char path[4096];
    struct stat st;
    auth_token_path(path, sizeof path);
    int fd = open(path, O_RDONLY | O_CLOEXEC | O_NOCTTY);
    if (fd < 0) {
        client_err_set(e, errno == EACCES ? EX_NOPERM : EX_NOINPUT,
                       "token file %s: %s (TESSERA_TOKEN_FILE names another; an "
                       "administrator makes tokens with `tesserad token create`)",
                       path, strerror(errno));
        return -1;
    }
    if (fstat(fd, &st) < 0 || !S_ISREG(st.st_mode)) {
        client_err_set(e, EX_NOINPUT, "token file %s: not a regular file", path);
        goto fail;
    }
    if (st.st_uid != geteuid()) {
        client_err_set(e, EX_NOPERM, "token file %s belongs to uid %u, not to you "
                       "(uid %u): refused", path, (unsigned)st.st_uid,
                       (unsigned)geteuid());
        goto fail;
    }
    if (st.st_mode & (S_IRWXG | S_IRWXO)) {
        client_err_set(e, EX_NOPERM, "token file %s is open to group or others (mode "
                       "%04o): refused; chmod 600 %s, and get a new token if others "
                       "could read it", path, (unsigned)(st.st_mode & 07777), path);
        goto fail;
    }
    char *buf = malloc(PROTO_MAX_CREDENTIALS + 2);
    if (!buf) {
        client_err_set(e, EX_OSERR, "out of memory");
        goto fail;
    }
    size_t n = 0;
    ssize_t r;
    while (n < PROTO_MAX_CREDENTIALS + 1 &&
           (r = read(fd, buf + n, PROTO_MAX_CREDENTIALS + 1 - n)) != 0) {
        if (r < 0 && errno == EINTR)
            continue;
        if (r < 0) {
            client_err_set(e, EX_NOINPUT, "token file %s: %s", path, strerror(errno));
            auth_wipe(buf, PROTO_MAX_CREDENTIALS + 2);
            goto fail;
        }
        n += (size_t)r;
    }
    while (n > 0 && (buf[n - 1] == '\n' || buf[n - 1] == '\r' || buf[n - 1] == ' ' ||
                     buf[n - 1] == '\t'))
        n--;
    buf[n] = '\0';
    const char *why = n == 0 ? "is empty" : n > PROTO_MAX_CREDENTIALS ? "is too long" : NULL;
    for (size_t i = 0; !why && i < n; i++)
        if ((unsigned char)buf[i] <= 0x20 || (unsigned char)buf[i] >= 0x7f)
            why = "holds more than one word of text";
    if (why) {
        client_err_set(e, EX_NOINPUT, "token file %s %s: it should hold the token "
                       "that `tesserad token create` printed", path, why);
        auth_wipe(buf, PROTO_MAX_CREDENTIALS + 2);
        goto fail;
    }
    close(fd);
    *out = buf;
    *len = n;
    return 0;
fail:
    close(fd);
    return -1;
}

int auth_munge(char **out, size_t *len, client_err *e)
{
    char sock[4096];
    char *cred = NULL;
    munge_ctx_t ctx = munge_ctx_create();
    if (!ctx) {
        client_err_set(e, EX_OSERR, "munge: out of memory");
        return -1;
    }
    munge_socket(sock, sizeof sock);
    if (getenv("TESSERA_MUNGE_SOCKET") && *getenv("TESSERA_MUNGE_SOCKET"))
        munge_ctx_set(ctx, MUNGE_OPT_SOCKET, sock);
    munge_err_t r = munge_encode(&cred, ctx, PROTO_MUNGE_PAYLOAD,
                                 (int)strlen(PROTO_MUNGE_PAYLOAD));
    if (r != EMUNGE_SUCCESS) {
        const char *why = munge_ctx_strerror(ctx);
        client_err_set(e, EX_UNAVAILABLE, "munge: cannot make a credential: %s%s",
                       why ? why : munge_strerror(r),
                       r == EMUNGE_SOCKET ? " (is munged running? TESSERA_MUNGE_SOCKET "
                       "names its socket)" : "");
        munge_ctx_destroy(ctx);
        free(cred);
        return -1;
    }
    munge_ctx_destroy(ctx);
    *out = cred;
    *len = strlen(cred);
    return 0;
}

void auth_wipe(char *cred, size_t len)
{
    if (!cred)
        return;
    explicit_bzero(cred, len);
    free(cred);
}
