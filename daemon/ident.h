/*
 * ident.h -- who a connection acts as (PROTOCOL.md 9.1): a user name, the
 * numeric ids where known, how the user was identified, and whether they
 * are an admin (9.3). ident.c turns what the transport or an
 * authentication method established (a uid from SO_PEERCRED or munged, a
 * token's user) into one; it knows nothing of sockets or credentials.
 *
 * The user name is the owner key: jobs, quotas and fair share are per
 * name, so one person is one owner over the Unix socket, munge and a token.
 * Event loop thread only (the user database lookups may block briefly on
 * NSS, as every daemon's do).
 */
#ifndef TESSERA_IDENT_H
#define TESSERA_IDENT_H

#include <stdint.h>

#include "proto/limits.h"
#include "proto/proto.h"

#define IDENT_ANONYMOUS "anonymous"

typedef struct ident {
    char user[PROTO_MAX_USER + 1];
    int64_t uid, gid;           /* -1: not known */
    uint8_t auth;               /* enum proto_owner_auth */
    uint8_t admin;              /* may act on every job, send ADMIN */
} ident;

/* The Unix group whose members are admins ("" or NULL: none but root). */
void ident_configure(const char *admin_group);

/* A local user by id, as SO_PEERCRED or munged reported it: the name from
 * the user database (the id in decimal when it has none), admin when the
 * uid is 0 or the user is in the admin group (gid counts as a member). */
void ident_from_uid(int64_t uid, int64_t gid, uint8_t auth, ident *out);

/* A named user (a token's): the uid and gid of the local account of that
 * name, if there is one; admin as the token says, or as the group says. */
void ident_from_name(const char *name, int admin, uint8_t auth, ident *out);

/* The one anonymous user. */
void ident_anonymous(ident *out);

/* Whether s may be a user name: 1 .. PROTO_MAX_USER bytes of letters,
 * digits, '.', '_', '-' (and '$' last, as Samba's machine accounts),
 * not starting with '-' (as useradd's rule, relaxed). */
int ident_name_ok(const char *s);

#endif
