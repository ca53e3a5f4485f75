/*
 * output.h -- the EXR file a stream fills (output.c).
 */
#ifndef CLIENT_OUTPUT_H
#define CLIENT_OUTPUT_H

#include <stddef.h>
#include <stdint.h>

#include "client/client.h"
#include "proto/proto.h"

typedef struct output output;

/*
 * Prepares to write path through a temporary file next to it
 * ("PATH.tmp.PID"), and checks now that the folder takes a new file, so a
 * job is not submitted for nothing. Returns NULL with e set (EX_CANTCREAT).
 */
output *output_new(const char *path, client_err *e);

/* Also writes an 8-bit sRGB PNG preview to png once the EXR is complete
 * (read back from the final file). */
int output_set_preview(output *o, const char *png, client_err *e);

/* Opens the temporary EXR with the header IMAGE_INFO describes. */
int output_begin(output *o, const proto_image_info *ii, client_err *e);

/* 1 once output_begin succeeded. */
int output_started(const output *o);

/* Writes one tile's chunk (already checked by proto_tile_check). A tile
 * written before is EX_PROTOCOL (the server must send each tile once). */
int output_put(output *o, uint32_t tx, uint32_t ty, const uint8_t *chunk,
               size_t len, client_err *e);

/* The bitmap of tiles written (ATTACH.have), its length, and the count. */
const uint8_t *output_have(const output *o, size_t *len);
uint32_t output_tiles_written(const output *o);

/* Finishes the file (every tile must be there) and renames it into place.
 * Returns 0, or -1 with e set; either way the temporary file is gone. */
int output_commit(output *o, client_err *e);

/* The final path. */
const char *output_path(const output *o);

/* Removes the temporary file (if any) and frees o. NULL is a no-op. */
void output_free(output *o);

#endif
