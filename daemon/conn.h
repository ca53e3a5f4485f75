/*
 * conn.h -- a client connection of the event loop, shared by server.c
 * (which owns connections, their input and their requests), upload.c
 * (submissions) and stream.c (which streams jobs into their output). Internal to daemon/; everything
 * here runs on the event loop's thread.
 */
#ifndef TESSERA_CONN_H
#define TESSERA_CONN_H

#include <stdint.h>

#include "daemon/jobs.h"
#include "daemon/spool.h"
#include "proto/proto.h"

enum conn_state { C_HANDSHAKE, C_READY, C_UPLOAD };

typedef struct stream {
    job *j;
    uint64_t job_id;
    uint32_t flags;             /* PROTO_STREAM_* */
    uint32_t tag;               /* of the request that opened it */
    uint8_t *sent;              /* tiles the client has */
    uint32_t ntiles, nsent, scan;
    int info_sent;
    int64_t last_progress_ms;
    uint32_t last_progress_done;
    uint8_t last_progress_state;
} stream;

typedef struct conn {
    uint64_t id;
    int fd;
    int is_unix;
    uint16_t version;           /* chosen at HELLO */
    enum conn_state state;
    char owner[64];
    char peer[80];
    uint8_t *rbuf;
    size_t rlen, rcap;
    proto_buf out;
    int want_out;               /* EPOLLOUT is armed */
    int closing;                /* close once out is flushed */
    int64_t drain_ms;           /* when the write side was shut after a
                                 * fatal error; input is discarded */
    stream streams[PROTO_MAX_STREAMS];
    int nstreams;
    /* upload */
    int upload_fd;
    uint64_t upload_total, upload_got;  /* bytes to come as DATA, and come */
    uint64_t upload_size;       /* of the whole upload file */
    uint32_t upload_tag;        /* DATA and SUBMIT_END must carry it */
    jobs_submission *pending;
    int awaiting;               /* submissions handed to intake */
    /* File descriptors received on the Unix socket (at most one set),
     * and where in the input they came: just past the last byte of the
     * recvmsg that carried them, which is inside the frame they belong to
     * (PROTOCOL.md 5.3). conn_input hands them to that frame as
     * frame_fds, the frame's handler takes them or they are closed. */
    uint64_t rx_total;          /* bytes received so far */
    int fds[PROTO_MAX_ATTACHMENTS];
    uint32_t nfds;
    uint64_t fds_at;
    int frame_fds[PROTO_MAX_ATTACHMENTS];
    uint32_t nframe_fds;
    int64_t created_ms, last_rx_ms, stall_ms;
    int64_t upload_start_ms;    /* READY sent */
    struct conn *next;
} conn;

/* Queues m on c. A message that does not fit the output cap means the
 * peer stopped reading long ago: c is marked closing. 0, or -1. */
int conn_send(conn *c, proto_msg *m);

/* Queues an ERROR for e (a fatal one closes c once the output is out), or
 * for code and msg with the code's default fatality. */
void conn_send_err(conn *c, uint32_t tag, uint64_t job_id, const proto_err *e);
void conn_send_error(conn *c, uint32_t tag, uint64_t job_id, uint16_t code,
                     const char *msg);

/* Queues a fatal ERROR whatever the code's default, and marks c closing. */
void conn_fatal(conn *c, uint32_t tag, uint16_t code, const char *msg);

/* --- upload.c --- */

/* The spool that uploads go into. */
void upload_init(spool *sp);

/* SUBMIT (tile: the server's default tile side), DATA and SUBMIT_END. */
void upload_submit(conn *c, const proto_msg *m, int tile);
void upload_data(conn *c, const proto_msg *m);
void upload_end(conn *c, const proto_msg *m);

/* Drops c's upload in progress, if any; c is READY again. */
void upload_reset(conn *c);

/* Closes n descriptors received for a SUBMIT with FILES. */
void upload_close_files(const int *fds, uint32_t n);

/* Whether fd's file lives on FUSE, asked without calling into its file
 * system (whose server is some user's process): from the mount id in
 * /proc/self/fdinfo and the type in /proc/self/mountinfo. -1 when it
 * cannot be told. */
int upload_on_fuse(int fd);

/* --- stream.c --- */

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
