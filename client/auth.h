/*
 * auth.h -- what the client tells the server it is (auth.c): the HELLO's
 * authentication method and credentials (PROTOCOL.md 5.2). On the Unix
 * socket the kernel says it and the method is none; on TCP a munge
 * credential from the local munged, a bearer token read from a private
 * file (over TLS only), or nothing (anonymous, where the server allows it).
 *
 * Beside net.c, below it: net.c asks for the credentials of each
 * connection. Calls client.c only.
 */
#ifndef CLIENT_AUTH_H
#define CLIENT_AUTH_H

#include <stddef.h>

#include "client/client.h"

/* --auth's default: chosen per connection (auth_choose). */
#define AUTH_AUTO   (-1)

/* --auth / $TESSERA_AUTH: "munge", "token", "none" or "auto" into
 * PROTO_AUTH_* or AUTH_AUTO. 0, or -1 for anything else. */
int auth_parse(const char *s, int *method);

/* "munge", "token", "none" or "auto". */
const char *auth_name(int method);

/* The method for a TCP connection: requested, or for AUTH_AUTO a token
 * when tls is on and the token file exists, else munge when munged's
 * socket exists, else none. */
int auth_choose(int requested, int tls);

/* Where the token is read from: $TESSERA_TOKEN_FILE, else
 * ~/.config/tessera/token. */
void auth_token_path(char *buf, size_t n);

/*
 * The token, read from auth_token_path: a regular file of this user, not
 * readable or writable by group or others, holding one line of printable
 * text. Into *out (malloc'd, NUL-terminated; auth_wipe it). 0, or -1 with
 * e set: EX_NOPERM for a file others may read or that is not ours,
 * EX_NOINPUT when it is missing or empty.
 */
int auth_token(char **out, size_t *len, client_err *e);

/* A new munge credential with Tessera's payload, from munged at
 * $TESSERA_MUNGE_SOCKET or libmunge's default. 0, or -1 with e set
 * (EX_UNAVAILABLE: munged cannot be reached). */
int auth_munge(char **out, size_t *len, client_err *e);

/* Wipes and frees a credential; NULL is a no-op. */
void auth_wipe(char *cred, size_t len);

#endif
