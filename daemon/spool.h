/*
 * spool.h -- durable storage of jobs and their finished tiles.
 *
 * Layout under the spool folder:
 *   lock                 flock()ed by the daemon that serves the spool;
 *                        holds its PID
 *   next-id              the next job id (text), replaced atomically
 *   tmp/                 uploads in progress, and upload files no job needs
 *                        any more kept for reuse (emptied at start)
 *   jobs/<id>/meta.json  the job's settings and state, replaced atomically
 *   jobs/<id>/upload     the scene JSON followed by its attachments
 *   jobs/<id>/tiles      append-only log of encoded tiles (with CRCs)
 *   accounting.db        what every job used (daemon/acct.h), an SQLite
 *                        database with its -wal and -shm files; it outlives
 *                        the jobs
 *
 * A job exists once its folder has been renamed into jobs/ (after fsync of
 * everything in it): that is the moment "accepted" may be sent. A tile
 * exists once its whole record is in the log; a torn record at the end
 * (the daemon was killed while appending) is cut off when the log is
 * reopened, and that tile is rendered again.
 */
#ifndef TESSERA_SPOOL_H
#define TESSERA_SPOOL_H

#include <pthread.h>
#include <stddef.h>
#include <stdint.h>

#include "proto/proto.h"
#include "exrio/exrio.h"

/* What a job is, as kept on disk. */
typedef struct spool_meta {
    uint64_t id;
    uint8_t state;                  /* enum proto_state */
    int32_t priority;
    char label[PROTO_MAX_LABEL + 1];
    char scene_name[PROTO_MAX_NAME + 1];
    char owner[PROTO_MAX_USER + 1]; /* user name (PROTOCOL.md 9.1); a
                                     * spool older than users has "uid:N"
                                     * or "tcp:ADDR" (jobs.c converts) */
    int64_t owner_uid;              /* -1: none known */
    char origin[80];                /* where it was submitted from: the
                                     * user on the Unix socket, "tcp:ADDR"
                                     * on TCP (the connection reserve's
                                     * key before HELLO) */
    uint8_t owner_auth;             /* enum proto_owner_auth */
    uint64_t client_token;
    int64_t submitted_ms, started_ms, finished_ms;
    uint64_t elapsed_ms;            /* rendering time, summed over runs */
    uint64_t rays;                  /* summed over the tiles in the log */
    uint64_t render_ms;             /* worker time of its tiles, summed
                                     * (accounting; 0 in an older spool) */
    exrio_info info;                /* the output image */
    int32_t ov_width, ov_height, ov_spp, ov_depth;  /* as submitted */
    uint32_t spp, depth;            /* effective, after overrides */
    char message[PROTO_MAX_MESSAGE];/* why it failed or was cancelled */
    char isa[16];                   /* Embree ISA its tiles are rendered at
                                     * ("" in a spool older than this) */
    uint32_t scene_size;            /* JSON bytes at the start of upload */
    uint64_t scene_memory;          /* its built scene, estimated (bytes;
                                     * 0 in a spool older than this) */
    uint32_t nattach;
    char attach_name[PROTO_MAX_ATTACHMENTS][PROTO_MAX_NAME + 1];
    uint64_t attach_size[PROTO_MAX_ATTACHMENTS];
} spool_meta;

typedef struct spool spool;

/* Opens (creating as needed) the spool folder, takes its lock (DIR/lock,
 * for the life of the spool) and empties tmp/. Returns NULL with err set
 * when the folder cannot be used; *busy (may be NULL) is then 1 when
 * another process holds the spool. */
spool *spool_open(const char *dir, int *busy, char *err, size_t errlen);
void spool_close(spool *sp);
const char *spool_dir(const spool *sp);

/* A fresh job id (persisted before it is returned, so ids never repeat
 * across restarts). Returns 0 on failure (ids start at 1). */
uint64_t spool_next_id(spool *sp, char *err, size_t errlen);

/* Makes the next id at least floor (ids recorded elsewhere, such as the
 * accounting database, are never given again). 0, or -1 with err. */
int spool_next_id_floor(spool *sp, uint64_t floor, char *err, size_t errlen);

/* An upload file under tmp/ for size bytes: returns an fd open for writing
 * at offset 0 and stores its path in path[len]; -1 on failure. The file
 * may be a reused one that still holds old bytes: write the upload from
 * the start, then end it with spool_upload_end. */
int spool_upload_create(spool *sp, uint64_t size, char *path, size_t len,
                        char *err, size_t errlen);

/* Disk room: free bytes on the spool's file system (for an unprivileged
 * writer; UINT64_MAX if it cannot be told), and the bytes promised to
 * uploads in progress (reserved when READY is sent, released when intake
 * is done with the submission). */
uint64_t spool_free_bytes(spool *sp);
void spool_reserve_upload(spool *sp, uint64_t bytes);
void spool_release_upload(spool *sp, uint64_t bytes);
uint64_t spool_upload_reserved(spool *sp);

/* Cuts the upload file to the size bytes written and closes fd. 0, or -1
 * with errno set. */
int spool_upload_end(int fd, uint64_t size);

/* Done with an upload file (one under tmp/ or a job's, once the job has
 * ended): keeps it for a later upload to overwrite, or removes it. Nobody
 * may have it open or mapped. */
void spool_upload_drop(spool *sp, const char *path);

/*
 * Makes the job durable: moves the upload file (scene + attachments, all
 * written) into a new job folder with meta.json, fsyncs it all, and renames
 * the folder into jobs/. Returns 0; on failure -1 with err set, and the
 * upload file is left for the caller to remove.
 */
int spool_commit_job(spool *sp, const spool_meta *m, const char *upload_path,
                     char *err, size_t errlen);

/* Rewrites meta.json atomically (temporary file, fsync, rename). */
int spool_write_meta(spool *sp, const spool_meta *m, char *err, size_t errlen);

/* Reads meta.json of every job folder, calling fn for each; a folder whose
 * metadata cannot be read is logged and skipped (left in place). */
int spool_scan(spool *sp, void (*fn)(void *ctx, const spool_meta *m),
               void *ctx, char *err, size_t errlen);

/* Path of a job's upload file (for loading its scene). */
void spool_upload_path(const spool *sp, uint64_t id, char *path, size_t len);

/* Removes a job's folder and everything in it. */
int spool_remove_job(spool *sp, uint64_t id);

/*
 * A job's tile log. Appends come from worker threads (serialised inside);
 * reads from anyone (pread: no shared file offset).
 */
typedef struct spool_tiles spool_tiles;

/* Opens (creating) the log of job id for ntiles tiles, replays it, cuts a
 * torn tail, and fills *rays with the rays of the tiles it holds. */
spool_tiles *spool_tiles_open(spool *sp, uint64_t id, uint32_t ntiles,
                              uint64_t *rays, char *err, size_t errlen);
void spool_tiles_close(spool_tiles *t);

/* An ended job's log: its descriptor is closed, and reads open the file
 * on demand (a few stay open, shared by all parked logs), so that finished
 * jobs waiting for their retention hold no descriptor. An append reopens
 * it for writing. Call only while nothing appends. */
void spool_tiles_park(spool_tiles *t);
int spool_tiles_parked(spool_tiles *t);

/* Empties job id's tile log (its tiles are to be rendered again): 0, or
 * -1 with err set. The log must not be open. */
int spool_tiles_discard(spool *sp, uint64_t id, char *err, size_t errlen);

/* Tiles present, and whether tile i is. */
uint32_t spool_tiles_count(spool_tiles *t);
int spool_tiles_has(spool_tiles *t, uint32_t i);

/* The k-th tile appended (counting from 0, in the log's order): 1 with
 * *tile set, or 0 if fewer than k + 1 tiles are present. A reader that
 * keeps k finds each new tile in O(1). */
int spool_tiles_nth(spool_tiles *t, uint32_t k, uint32_t *tile);

/* Bytes in the log now, and the most a log of ntiles tiles whose image
 * takes image_bytes at worst (exrio_worst_bytes) can grow to. */
uint64_t spool_tiles_bytes(spool_tiles *t);
uint64_t spool_tiles_worst(uint32_t ntiles, uint64_t image_bytes);

/* spool_tiles_append's answer when the disk (or the quota) is full: the
 * tile is not in the log, and may be appended again once there is room. */
#define SPOOL_FULL  (-2)

/* Appends tile i's chunk (len bytes) with the rays it took. A tile already
 * present is left as it is (returns 0). SPOOL_FULL when the disk is full,
 * -1 on another I/O error. */
int spool_tiles_append(spool_tiles *t, uint32_t i, uint64_t rays,
                       const uint8_t *chunk, uint32_t len, char *err,
                       size_t errlen);

/* Length of tile i's chunk, 0 if absent. */
uint32_t spool_tiles_len(spool_tiles *t, uint32_t i);

/* Reads tile i's chunk into buf (cap bytes). Returns its length, or -1. */
int64_t spool_tiles_read(spool_tiles *t, uint32_t i, uint8_t *buf, size_t cap);

/* Flushes the log to stable storage (at the end of a job). */
int spool_tiles_sync(spool_tiles *t);

#endif
