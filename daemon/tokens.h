/*
 * tokens.h -- bearer tokens for TCP clients over TLS (PROTOCOL.md 5.2,
 * 9.1): the users file that holds them, and checking a presented token.
 *
 * The users file (config users_file) has one line per token user:
 *
 *     NAME ROLE SHA256 CREATED
 *     alice user 9f86d0...(64 hex digits) 2026-12-19T03:52:49Z
 *
 * ROLE is `user` or `admin`; SHA256 is the hash of the token's text; '#'
 * starts a comment line. Only hashes are stored: the token itself is
 * printed once, by `tesserad token create` (tokencmd.c), and never
 * written or logged anywhere by the daemon. The file is rewritten whole
 * (temporary file, fsync, rename) with mode 0600, and the daemon reads it
 * again whenever it changed, so a revoke takes effect at the next HELLO.
 *
 * A token is TOKENS_PREFIX and 43 characters of base64url: 32 bytes from
 * getrandom. Event loop thread only (the daemon side); no sockets here.
 */
#ifndef TESSERA_TOKENS_H
#define TESSERA_TOKENS_H

#include <stddef.h>
#include <stdint.h>
#include <time.h>

#include "proto/limits.h"

#define TOKENS_PREFIX       "tsr_"
#define TOKENS_RANDOM_BYTES 32
/* the prefix and ceil(32 * 4 / 3) base64url characters, no padding */
#define TOKENS_TEXT_LEN     (sizeof TOKENS_PREFIX - 1 + 43)
#define TOKENS_HASH_BYTES   32

/* Token users at most (proto/limits.h says why). */
#define TOKENS_MAX_USERS    PROTO_MAX_TOKEN_USERS

typedef struct tokens_user {
    char name[PROTO_MAX_USER + 1];
    int admin;
    uint8_t hash[TOKENS_HASH_BYTES];
    time_t created;
} tokens_user;

typedef struct tokens_file {
    tokens_user *users;
    size_t n, cap;
} tokens_file;

/* Whether name may be a token user: a letter, then the characters
 * ident_name_ok allows; not "anonymous", which is the anonymous owner. */
int tokens_name_ok(const char *name);

/* --- the file -------------------------------------------------------- */

/* Reads path into f (emptied first). A missing file is an empty list
 * (*missing = 1 when not NULL). Returns 0, or -1 with err naming the file
 * and line. f is left empty on error. */
int tokens_read(const char *path, tokens_file *f, int *missing, char *err,
                size_t errlen);

/* Replaces path with f's users atomically: a temporary file in the same
 * folder with mode 0600 (owned as the file it replaces, or as the folder
 * when there was none, so that a daemon running as another user still
 * reads it), fsync, rename, fsync of the folder. 0, or -1 with err. */
int tokens_write(const char *path, const tokens_file *f, char *err, size_t errlen);

/* The index of name in f, or -1. */
long tokens_find(const tokens_file *f, const char *name);

/* Appends (or, when name exists, replaces) a user. 0, or -1 when full or
 * out of memory. */
int tokens_put(tokens_file *f, const char *name, int admin,
               const uint8_t hash[TOKENS_HASH_BYTES], time_t created);

/* Removes f's user i. */
void tokens_remove(tokens_file *f, size_t i);

void tokens_free(tokens_file *f);

/* --- tokens -------------------------------------------------------- */

/* A new token's text (TOKENS_TEXT_LEN characters and a NUL) from
 * getrandom. 0, or -1 with err. */
int tokens_generate(char out[TOKENS_TEXT_LEN + 1], char *err, size_t errlen);

/* SHA-256 of n bytes. */
void tokens_hash(const void *p, size_t n, uint8_t out[TOKENS_HASH_BYTES]);

/* --- the daemon's view ---------------------------------------------- */

/* The users file the daemon checks tokens against (config users_file);
 * reads it now, so that a broken one is in the log at start-up. */
void tokens_configure(const char *path);

/*
 * Checks a presented token (n bytes, not NUL-terminated) against the
 * users file, read again first if it changed (inode, size, mtime). Every
 * entry is compared, in constant time each (CRYPTO_memcmp), whatever
 * matched. Returns 1 with name (PROTO_MAX_USER + 1 bytes) and *admin set
 * when it belongs to a user, 0 when it belongs to nobody (wrong, or
 * revoked), -1 when the file cannot be used (err says why, for the log
 * and the administrator; the client is told less).
 */
int tokens_check(const uint8_t *tok, size_t n, char *name, int *admin,
                 char *err, size_t errlen);

#endif
