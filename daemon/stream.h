/*
 * stream.h -- a job streamed into a connection's output (stream.c).
 * Internal to daemon/; event loop thread only.
 */
#ifndef TESSERA_STREAM_H
#define TESSERA_STREAM_H

#include "daemon/conn.h"

/* The tile buffer streams read the spool into: 0, or -1 out of memory. */
int stream_init(void);
void stream_fini(void);

/* Opens a stream of job id on c. have (may be empty) marks tiles the client
 * already holds. Returns 0, or -1 after sending an ERROR. */
int stream_open(conn *c, uint32_t tag, uint64_t id, uint32_t flags,
                const proto_bytes *have);

/* Closes stream k of c (the last one takes its place). */
void stream_close(conn *c, int k);

/* Moves stream k forward: image info, tiles while the output has room,
 * paced progress, and the end. Returns 1 if the stream closed. */
int stream_pump(conn *c, int k, int64_t now);

#endif
