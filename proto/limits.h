/*
 * limits.h -- every bound the Tessera wire protocol puts on a peer.
 *
 * Both ends are untrusted by the other: the daemon checks what clients
 * send, the client checks what the daemon sends. Each bound here is checked
 * by the codec (proto.c) or by the connection code before anything of the
 * announced size is allocated. Renderer bounds (resolution, samples, mesh
 * size) live in render/limits.h and are reused, not repeated.
 *
 * Changing a value that appears on the wire (frame, string, list sizes) is a
 * protocol change: PROTOCOL.md's limits table must follow.
 */
#ifndef PROTO_LIMITS_H
#define PROTO_LIMITS_H

#include <stdint.h>

#include "render/limits.h"

/* --- frames -------------------------------------------------------- */

/* One raw tile at the largest size: 1024 x 1024 pixels, 4 float channels.
 * OpenEXR stores a chunk uncompressed when compressing would not shrink it,
 * so no compressed chunk is larger. */
#define PROTO_MAX_TILE_BYTES    ((uint32_t)RT_MAX_TILE * RT_MAX_TILE * 4u * 4u)

/* Largest frame payload either side may send: one raw tile plus its fields
 * and slack; every other message is far smaller. */
#define PROTO_MAX_FRAME         (PROTO_MAX_TILE_BYTES + 64u * 1024u)

/* Bytes of upload carried by one DATA frame: client frames stay near 1 MiB,
 * so 256 connections hold at most ~256 MiB of receive buffers. */
#define PROTO_MAX_DATA_CHUNK    (1024u * 1024u)

/* HELLO, HELLO_OK and ERROR payloads: frozen across versions so any two
 * versions can refuse each other cleanly; small so an unauthenticated peer
 * cannot make the daemon allocate much. */
#define PROTO_MAX_HANDSHAKE     4096u

/* --- strings ------------------------------------------------------- */

/* A job label: a line in `tessera list`, not a document. */
#define PROTO_MAX_LABEL         256u

/* Scene and attachment names: file names, as the renderer allows. */
#define PROTO_MAX_NAME          RT_MAX_NAME

/* Error and failure messages: the scene parser's message (rt_error, 512
 * bytes) plus a prefix fits with room to spare. */
#define PROTO_MAX_MESSAGE       1024u

/* Client and server software strings ("tessera 0.1.0 (embree 3.13.5)"). */
#define PROTO_MAX_SOFTWARE      128u

/* Credentials in HELLO (PROTOCOL.md 5.2): a munge credential of the
 * payload "tessera" is under 200 bytes of text, a token 47; room for
 * longer credentials of munged's other ciphers and MACs. */
#define PROTO_MAX_CREDENTIALS   1024u

/* --- submissions --------------------------------------------------- */

/* Scene JSON text: the renderer's own bound. */
#define PROTO_MAX_SCENE_BYTES   RT_MAX_SCENE_BYTES

/* Attachments per job: a scene names a handful of mesh files; 64 bounds the
 * manifest (and SUBMIT) to ~17 KiB. */
#define PROTO_MAX_ATTACHMENTS   64u

/* One attachment: the renderer's binary mesh bound (1 GiB). */
#define PROTO_MAX_ATTACHMENT_BYTES  RT_MAX_MESH_BYTES

/* All attachments of one job: the scene-wide triangle bound (16M) fits in
 * one maximal mesh, so two of them leave generous slack. */
#define PROTO_MAX_UPLOAD_BYTES  (2ull * RT_MAX_MESH_BYTES)

/* Priorities: higher runs first; a small symmetric range is all a queue of
 * a few hundred jobs needs. Users choose within it; an admin may raise a
 * job above it, to PROTO_MAX_ADMIN_PRIORITY (version 4), which puts it
 * ahead of every user's fair share (docs/SCHEDULING.md). */
#define PROTO_MIN_PRIORITY      (-100)
#define PROTO_MAX_PRIORITY      100
#define PROTO_MAX_ADMIN_PRIORITY 1000

/* A user name as jobs record it: POSIX allows 32 bytes in practice
 * (useradd), token names follow the same rule; 64 leaves room. */
#define PROTO_MAX_USER          64u

/* Tile side used when SUBMIT leaves it 0: a good balance of scheduling
 * granularity and per-chunk overhead at typical resolutions. */
#define PROTO_DEFAULT_TILE      64u

/* Compression a client asks for unless told otherwise (the value of
 * PROTO_COMPRESS_RLE): lossless and about 5% of the render time of even
 * the cheapest frames (docs/BENCH.md). `tesserad render` uses the same,
 * so a default job and a default one-shot render give the same file. */
#define PROTO_DEFAULT_COMPRESSION 1u

/* --- tiles and lists ----------------------------------------------- */

/* Tiles in one image at the smallest tile size and largest resolution:
 * (16384 / 8)^2 = 4M, so the ATTACH bitmap is at most 512 KiB. */
#define PROTO_MAX_TILES_ACROSS  ((RT_MAX_RESOLUTION + RT_MIN_TILE - 1) / RT_MIN_TILE)
#define PROTO_MAX_TILES         ((uint32_t)PROTO_MAX_TILES_ACROSS * PROTO_MAX_TILES_ACROSS)
#define PROTO_MAX_BITMAP_BYTES  ((PROTO_MAX_TILES + 7u) / 8u)

/* Jobs in one LIST_REPLY: 4096 records of at most ~1.6 KiB fit one frame;
 * a daemon keeping more reports the total and the first 4096. */
#define PROTO_MAX_LIST_JOBS     4096u

/* Records in one USAGE_REPLY (version 4), users or jobs: 4096 of at most
 * 158 bytes are 632 KiB, so a reply stays below the 1 MiB soft output
 * limit of a connection. A longer report is cut there, with a flag
 * saying so (a narrower window or one user shows the rest). */
#define PROTO_MAX_USAGE_RECORDS 4096u

/* --- daemon resources ---------------------------------------------- */
/* PROTO_MAX_CONNECTIONS, PROTO_MAX_CONNECTIONS_PER_OWNER,
 * PROTO_CONNECTION_RESERVE, PROTO_MAX_JOBS_PER_OWNER, PROTO_OUTPUT_BUDGET_MIB
 * and the two timeouts are the defaults of tesserad's config keys of those
 * names (daemon/config.c takes them from here; an admin may change them). */

/* Open connections: each may hold a 1 MiB receive buffer and an output
 * buffer; 256 keeps the worst case well under a GiB. */
#define PROTO_MAX_CONNECTIONS   256

/* Connections one owner may hold at once (handshake included): one user's
 * script, or one hostile peer, cannot fill the table for everyone. */
#define PROTO_MAX_CONNECTIONS_PER_OWNER 32

/* The last this many of max_connections admit only an owner who has a job
 * on the daemon and fewer than PROTO_RESERVE_PER_OWNER connections: with
 * the table full of strangers, the owner of a job can still reach it. */
#define PROTO_CONNECTION_RESERVE 16
#define PROTO_RESERVE_PER_OWNER  2

/* Pending output per connection, hard bound: a reply that would pass it
 * closes the connection. Four maximal tiles. It is reached only by a peer
 * that asks faster than it reads, and reading stops long before: */
#define PROTO_MAX_OUTPUT_BYTES  (64u * 1024u * 1024u)

/* ... at this much pending output the daemon reads no more requests from
 * the connection until its output drains below it (replies cannot pile
 * up behind a peer that does not read them). */
#define PROTO_OUTPUT_SOFT_BYTES (1024u * 1024u)

/* Streams refill a connection's output with tiles only while it holds
 * less than this (one tile always fits into an empty output): a reader
 * that stops reading pins this plus one tile, not its job. */
#define PROTO_STREAM_LOW_WATER  (256u * 1024u)

/* Pending output of all connections together, in MiB: above it no stream
 * refills until some output drains, so many slow readers together cannot
 * take more than this (plus one tile each). */
#define PROTO_OUTPUT_BUDGET_MIB 256

/* Write progress: with output pending, a connection must take at least this
 * many bytes (or all of it) every PROTO_WRITE_STALL_TIMEOUT_S seconds; a
 * trickle of a few bytes does not keep a stalled reader alive. */
#define PROTO_STALL_PROGRESS_BYTES (64u * 1024u)

/* Passed files (SUBMIT with FILES) that connections hold at once, not yet
 * claimed by their frame: one connection can hold 64 only while its SUBMIT
 * arrives, and all of them together stay far below the descriptor limit
 * the daemon raises itself to. */
#define PROTO_MAX_PARKED_FDS    1024

/* USAGE requests (version 4) waiting for the accounting thread at once,
 * per connection and in all: each holds its reply (up to 632 KiB) until the
 * event loop sends it, and the thread answers one at a time (a few ms to
 * read a month of rows), so a script cannot queue minutes of work or tens
 * of MiB of replies; beyond them, BUSY. */
#define PROTO_MAX_USAGE_QUERIES_PER_CONN 4
#define PROTO_MAX_USAGE_QUERIES 64

/* Jobs streamed at once on one connection (SUBMIT with streaming, ATTACH):
 * a client watches a few jobs, not the whole queue. */
#define PROTO_MAX_STREAMS       8

/* Jobs queued, running or blocked per user (config max_jobs_per_user, and
 * per user in [user NAME]): one user cannot fill the queue for the others
 * (fair share orders what is in it). */
#define PROTO_MAX_JOBS_PER_OWNER 64

/* One user's share of the spool, uploads and images together (config
 * max_spool_per_user, MiB): 20 GiB holds ten of the largest images a job
 * may make by default (max_job_output) with their scenes. */
#define PROTO_MAX_SPOOL_PER_USER_MIB 20480

/* One job's work (config max_job_samples, max_job_output, max_job_time):
 * the format allows 16384 x 16384 at 4096 spp (10^12 samples, days of
 * rendering, 4 GiB of float tiles); a shared host accepts less by default.
 * 2^34 samples is 4K UHD at 2048 spp; 2048 MiB is 16384 x 16384 in half
 * floats; a day of rendering. A job beyond them is refused with LIMIT, or
 * fails when its rendering time runs out. */
#define PROTO_MAX_JOB_SAMPLES   17179869184
#define PROTO_MAX_JOB_OUTPUT_MIB 2048
#define PROTO_MAX_JOB_TIME_S    86400

/* Token users in the daemon's users file (daemon/tokens.c): a lab's
 * people, with room; bounds the file's memory and the constant-time scan
 * of every entry at a token HELLO (4096 SHA-256 compares: microseconds). */
#define PROTO_MAX_TOKEN_USERS   4096

/* libmunge has no timeout: a munged that accepts and never answers holds
 * a HELLO's decode (and the event loop) about 10 s. A decode slower than
 * PROTO_MUNGE_STALL_MS was such a stall; munge is then refused at once
 * for PROTO_MUNGE_BACKOFF_S, so a wedged munged costs one stall in that
 * time, not one per client. */
#define PROTO_MUNGE_STALL_MS    1000
#define PROTO_MUNGE_BACKOFF_S   30

/* Seconds from accept to a complete HELLO: a port scanner or a stuck peer
 * must not hold a connection slot. On a TLS port the TLS handshake is
 * inside this time too. */
#define PROTO_HANDSHAKE_TIMEOUT_S   10

/* Seconds without a received frame on a connection that streams nothing:
 * then it is closed (clients PING to stay connected). */
#define PROTO_IDLE_TIMEOUT_S    300

/* Seconds the daemon waits while pending output makes no progress (see
 * PROTO_STALL_PROGRESS_BYTES): a reader that stopped reading is dropped. */
#define PROTO_WRITE_STALL_TIMEOUT_S 60

/* PROGRESS pacing per stream: no more often than every 250 ms (a progress
 * bar needs no more), and at least every 30 s while the stream is open so
 * that a client can tell a busy queue from a dead daemon. */
#define PROTO_PROGRESS_MIN_MS   250
#define PROTO_PROGRESS_MAX_S    30

#endif
