/*
 * ident.c -- users as the daemon knows them (see ident.h): names from the
 * user database, the admin group, the anonymous user.
 */
#include <errno.h>
#include <grp.h>
#include <pwd.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

#include "daemon/ident.h"

static struct {
    char admin_group[64];
} I;

void ident_configure(const char *admin_group)
{
    snprintf(I.admin_group, sizeof I.admin_group, "%s", admin_group ? admin_group : "");
}

/* Whether user (with primary group gid, -1 unknown) is in the admin
 * group: by its gid, or listed as a member. */
static int in_admin_group(const char *user, int64_t gid)
{
    if (!I.admin_group[0])
        return 0;
    struct group gr, *res = NULL;
    long sz = sysconf(_SC_GETGR_R_SIZE_MAX);
    size_t cap = sz > 0 ? (size_t)sz : 16384;
    char *buf = NULL;
    int rc;
    for (;;) {
        char *nb = realloc(buf, cap);
        if (!nb) {
            free(buf);
            return 0;
        }
        buf = nb;
        rc = getgrnam_r(I.admin_group, &gr, buf, cap, &res);
        if (rc != ERANGE || cap >= (1u << 20))
            break;
        cap *= 2;
    }
    int yes = 0;
    if (rc == 0 && res) {
        if (gid >= 0 && (int64_t)gr.gr_gid == gid)
            yes = 1;
        for (char **m = gr.gr_mem; !yes && m && *m; m++)
            yes = !strcmp(*m, user);
    }
    free(buf);
    return yes;
}

void ident_from_uid(int64_t uid, int64_t gid, uint8_t auth, ident *out)
{
    memset(out, 0, sizeof *out);
    out->uid = uid;
    out->gid = gid;
    out->auth = auth;
    struct passwd pw, *res = NULL;
    char buf[4096];
    if (uid >= 0 && getpwuid_r((uid_t)uid, &pw, buf, sizeof buf, &res) == 0 && res &&
        ident_name_ok(pw.pw_name)) {
        snprintf(out->user, sizeof out->user, "%s", pw.pw_name);
        if (gid < 0)
            out->gid = pw.pw_gid;
    } else {
        snprintf(out->user, sizeof out->user, "%lld", (long long)uid);
    }
    out->admin = uid == 0 || in_admin_group(out->user, out->gid);
}

void ident_from_name(const char *name, int admin, uint8_t auth, ident *out)
{
    memset(out, 0, sizeof *out);
    snprintf(out->user, sizeof out->user, "%s", name);
    out->uid = out->gid = -1;
    out->auth = auth;
    struct passwd pw, *res = NULL;
    char buf[4096];
    if (getpwnam_r(name, &pw, buf, sizeof buf, &res) == 0 && res) {
        out->uid = pw.pw_uid;
        out->gid = pw.pw_gid;
    }
    out->admin = admin || in_admin_group(out->user, out->gid);
}

void ident_anonymous(ident *out)
{
    memset(out, 0, sizeof *out);
    snprintf(out->user, sizeof out->user, "%s", IDENT_ANONYMOUS);
    out->uid = out->gid = -1;
    out->auth = PROTO_OWNER_NONE;
}

int ident_name_ok(const char *s)
{
    size_t n = strlen(s);
    if (n == 0 || n > PROTO_MAX_USER || s[0] == '-')
        return 0;
    for (size_t i = 0; i < n; i++) {
        char ch = s[i];
        int ok = (ch >= 'a' && ch <= 'z') || (ch >= 'A' && ch <= 'Z') ||
                 (ch >= '0' && ch <= '9') || ch == '.' || ch == '_' || ch == '-' ||
                 (ch == '$' && i == n - 1);
        if (!ok)
            return 0;
    }
    return 1;
}
