/*
 * daemon.h -- what the daemon's files share (not used by the client).
 */
#ifndef TESSERA_DAEMON_H
#define TESSERA_DAEMON_H

#include <sysexits.h>

#include "proto/limits.h"
#include "exrio/exrio.h"

/* The one-shot's defaults are the protocol's (proto/limits.h), so that
 * `tesserad render` and a default job produce the same file. */
#define TESSERA_DEFAULT_TILE ((int)PROTO_DEFAULT_TILE)
#define TESSERA_DEFAULT_COMPRESSION ((int)PROTO_DEFAULT_COMPRESSION)

/* `tesserad render`: the one-shot renderer (oneshot.c). */
int oneshot_main(int argc, char **argv);

/* `tesserad token`: token users in the users file (tokencmd.c). */
int tokencmd_main(int argc, char **argv);

#endif
