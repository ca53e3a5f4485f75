/*
 * cmd_whoami.c -- `tessera whoami`: who the server takes us for.
 *
 * It connects as every command does (the same address, transport and
 * authentication) and prints what HELLO_OK said: the user, the uid, how
 * the server identified us, whether we are an admin, and over what the
 * connection went. For people and, with --json, for scripts.
 */
#include <stdio.h>
#include <string.h>

#include "client/cmd.h"
#include "client/net.h"
#include "client/ui.h"

static const char *how(uint8_t auth)
{
    switch (auth) {
    case PROTO_OWNER_UNIX:  return "unix";
    case PROTO_OWNER_MUNGE: return "munge";
    case PROTO_OWNER_TOKEN: return "token";
    default:                return "none";
    }
}

int cmd_whoami(const client_opts *o, const net_addr *a)
{
    client_err e;
    net_conn *c = net_open(a, &e);
    const char *detail;

    if (!c)
        return ui_fail(&e, 0);
    const net_ident *w = net_who(c);
    const char *transport = net_transport(c, &detail);
    if (net_version(c) < 4) {
        client_err_set(&e, EX_UNAVAILABLE, "%s: the server speaks protocol version %u, "
                       "which does not say who it takes clients for", net_where(c),
                       net_version(c));
        net_close(c);
        return ui_fail(&e, 0);
    }
    if (o->json) {
        ui_json_begin(NULL);
        ui_json_cstr("user", w->user);
        ui_json_i64("uid", w->uid);
        ui_json_cstr("auth", how(w->auth));
        ui_json_bool("admin", w->admin);
        ui_json_cstr("transport", transport);
        if (detail[0])
            ui_json_cstr("tls", detail);
        ui_json_cstr("server", net_where(c));
        ui_json_cstr("software", net_software(c));
        ui_json_u64("protocol", net_version(c));
        ui_json_end();
    } else if (!o->quiet) {
        char uid[32];
        if (w->uid >= 0)
            snprintf(uid, sizeof uid, "uid %lld", (long long)w->uid);
        else
            snprintf(uid, sizeof uid, "no local uid");
        printf("%s (%s), identified by %s%s\n", w->user, uid, how(w->auth),
               w->admin ? ", admin" : "");
        printf("server %s over %s%s%s%s, %s\n", net_where(c),
               !strcmp(transport, "unix") ? "the Unix socket" :
               !strcmp(transport, "tls") ? "TLS" : "TCP",
               detail[0] ? " (" : "", detail, detail[0] ? ")" : "", net_software(c));
    }
    net_close(c);
    return 0;
}
