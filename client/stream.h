/*
 * stream.h -- following one job's stream to its END, resuming it across
 * broken connections (stream.c).
 */
#ifndef CLIENT_STREAM_H
#define CLIENT_STREAM_H

#include <stdint.h>

#include "client/client.h"
#include "client/net.h"
#include "client/output.h"
#include "proto/proto.h"

typedef struct stream_ctx {
    uint64_t job_id;
    uint32_t flags;                 /* PROTO_STREAM_* */
    uint32_t tag;                   /* of the request that opened it here */
    output *out;                    /* with TILES; not owned */
    int have_info, info_here;       /* IMAGE_INFO seen, and on this conn */
    proto_image_info info;
    int ended;
    uint8_t end_state;
    uint64_t end_rays, end_elapsed_ms;
    char end_message[PROTO_MAX_MESSAGE + 1];
} stream_ctx;

/* Starts tracking job's stream opened on tag; out (may be NULL) receives
 * the tiles when flags has TILES. */
void stream_init(stream_ctx *s, uint64_t job, uint32_t flags, uint32_t tag,
                 output *out);

/* Sends ATTACH for the stream on c with the tiles already written. */
int stream_attach(stream_ctx *s, net_conn *c, client_err *e);

/*
 * Receives the stream's frames on *c until END. When the connection
 * breaks, reconnects to a (net_open_retry) and ATTACHes again, declaring
 * the tiles already written, so no tile arrives twice and none is lost;
 * *c is then the new connection. Returns 0 once END has arrived (see
 * s->end_state), or -1 with e set.
 */
int stream_run(stream_ctx *s, net_conn **c, const net_addr *a, client_err *e);

/*
 * Turns an ended stream into the command's result: for DONE commits the
 * output (when there is one) and returns 0; FAILED and CANCELLED return
 * CLIENT_EX_FAILED / CLIENT_EX_CANCELLED. Prints the final line or JSON
 * event ("done", "failed", "cancelled").
 */
int stream_result(stream_ctx *s, client_err *e);

/*
 * The whole of `wait` and `fetch`: connects to a, ATTACHes to job with
 * flags (tiles go to out, which may be NULL without PROTO_STREAM_TILES),
 * follows the stream to END and returns stream_result's status, or -1 with
 * e set.
 */
int stream_follow(uint64_t job, uint32_t flags, output *out, const net_addr *a,
                  client_err *e);

#endif
