/*
 * usage.c -- USAGE (PROTOCOL.md 7.24): settles whose usage a request may
 * see, as 9.4 says (users their own, admins everyone's), and hands the
 * report to the accounting thread (ledger.c), which reads the database
 * and answers through an event that server.c sends. Nothing here reads
 * the database or waits for it.
 */
#include <stdio.h>
#include <string.h>

#include "daemon/conn.h"
#include "daemon/ledger.h"
#include "daemon/log.h"
#include "daemon/usage.h"
#include "proto/proto.h"

static double half_life_s;

void usage_configure(double half_life)
{
    half_life_s = half_life > 0 ? half_life : 0;
}

void usage_request(conn *c, const proto_msg *m)
{
    const proto_usage *u = &m->u.usage;
    char asked[PROTO_MAX_USER + 1], msg[300];
    ledger_request q;
    proto_err err;

    snprintf(asked, sizeof asked, "%.*s", (int)u->user.len, u->user.ptr);
    memset(&q, 0, sizeof q);
    q.conn_id = c->id;
    q.tag = m->tag;
    q.version = c->version;
    q.flags = u->flags & PROTO_USAGE_JOBS;
    q.since_ms = u->since_ms;
    q.until_ms = u->until_ms;
    q.limit = u->limit;
    q.half_life_s = half_life_s;
    if (u->flags & PROTO_USAGE_ALL) {
        if (!c->who.admin) {
            snprintf(msg, sizeof msg, "USAGE of every user is for admins (root, "
                     "the admin group, an admin token); %s is not one",
                     c->who.user);
            conn_send_error(c, m->tag, 0, PROTO_E_PERMISSION, msg);
            return;
        }
        q.user[0] = '\0';
    } else if (asked[0]) {
        if (strcmp(asked, c->who.user) != 0 && !c->who.admin) {
            snprintf(msg, sizeof msg, "USAGE: %s may see their own usage, not "
                     "%s's (admins see everyone's)", c->who.user, asked);
            conn_send_error(c, m->tag, 0, PROTO_E_PERMISSION, msg);
            return;
        }
        snprintf(q.user, sizeof q.user, "%s", asked);
    } else {
        /* an admin's view is everyone's, a user's their own (7.24) */
        snprintf(q.user, sizeof q.user, "%s", c->who.admin ? "" : c->who.user);
    }
    if (ledger_query(&q, &err) < 0) {
        conn_send_err(c, m->tag, 0, &err);
        return;
    }
    log_debug("%s: usage report of %s for %s", c->peer,
              q.user[0] ? q.user : "every user", c->who.user);
}
