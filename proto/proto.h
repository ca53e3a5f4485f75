/*
 * proto.h -- the Tessera wire protocol (TSRP), shared by tesserad and tessera.
 *
 * This is the codec only: frame headers, message structs, and functions
 * that turn one into bytes and back. It does no I/O at all -- no sockets, no
 * files, no clocks -- so both sides, the tests and the fuzzer link the same
 * code. What the messages mean, and when each may be sent, is specified in
 * proto/PROTOCOL.md; the bounds are in proto/limits.h.
 *
 * Reading a frame, for either side:
 *   1. read exactly PROTO_HEADER_SIZE bytes;
 *   2. proto_header_parse() checks magic, flags, type and the announced
 *      length against that type's limit -- only then allocate h.len bytes;
 *   3. read the payload and call proto_decode(), which bounds-checks every
 *      field and every value range and says what was wrong and where.
 * Any failure fills a proto_err whose code and message can be sent back
 * verbatim in an ERROR frame.
 *
 * Decoded strings and byte blobs are views (pointer + length) into the
 * payload buffer handed to proto_decode(): they stay valid exactly as long
 * as that buffer, and they are NOT NUL-terminated (print with "%.*s").
 * Decoded strings are guaranteed valid UTF-8 without NUL bytes.
 */
#ifndef PROTO_PROTO_H
#define PROTO_PROTO_H

#include <stddef.h>
#include <stdint.h>

#include "proto/limits.h"

#define PROTO_MAGIC         "TSRP"      /* 4 bytes, first in every frame */
#define PROTO_VERSION_MIN   1           /* the versions this code speaks */
#define PROTO_VERSION       4
#define PROTO_HEADER_SIZE   16

#define PROTO_TCP_PORT      7411
#define PROTO_UNIX_PATH     "/run/tesserad/tesserad.sock"

/* Message types. 0x01..0x3f travel client -> server, 0x40..0x7f server ->
 * client. */
enum proto_type {
    PROTO_HELLO         = 0x01,
    PROTO_PING          = 0x02,
    PROTO_SUBMIT        = 0x03,
    PROTO_DATA          = 0x04,
    PROTO_SUBMIT_END    = 0x05,
    PROTO_ATTACH        = 0x06,
    PROTO_STATUS        = 0x07,
    PROTO_LIST          = 0x08,
    PROTO_CANCEL        = 0x09,
    PROTO_SET_PRIORITY  = 0x0a,
    PROTO_ADMIN         = 0x0b,     /* version 4 */
    PROTO_USAGE         = 0x0c,     /* version 4 */

    PROTO_ERROR         = 0x40,
    PROTO_HELLO_OK      = 0x41,
    PROTO_PONG          = 0x42,
    PROTO_READY         = 0x43,
    PROTO_ACCEPTED      = 0x44,
    PROTO_IMAGE_INFO    = 0x45,
    PROTO_TILE          = 0x46,
    PROTO_PROGRESS      = 0x47,
    PROTO_END           = 0x48,
    PROTO_STATUS_REPLY  = 0x49,
    PROTO_LIST_REPLY    = 0x4a,
    PROTO_OK            = 0x4b,
    PROTO_ADMIN_REPLY   = 0x4c,     /* version 4 */
    PROTO_USAGE_REPLY   = 0x4d      /* version 4 */
};

/* Error codes carried by ERROR and by proto_err. */
enum proto_errcode {
    PROTO_E_NONE            = 0,
    PROTO_E_BAD_FRAME       = 1,    /* malformed header or payload */
    PROTO_E_VERSION         = 2,    /* no protocol version in common */
    PROTO_E_TOO_LARGE       = 3,    /* a length or count above its limit */
    PROTO_E_UNKNOWN_TYPE    = 4,    /* message type not defined */
    PROTO_E_SEQUENCE        = 5,    /* message not allowed in this state */
    PROTO_E_BAD_REQUEST     = 6,    /* a field value out of range */
    PROTO_E_BAD_SCENE       = 7,    /* the scene failed to parse/validate */
    PROTO_E_NO_SUCH_JOB     = 8,
    PROTO_E_BUSY            = 9,    /* a daemon limit was reached */
    PROTO_E_INTERNAL        = 10,
    PROTO_E_AUTH            = 11,   /* credentials refused */
    PROTO_E_PERMISSION      = 12,   /* the job belongs to someone else */
    PROTO_E_JOB_STATE       = 13,   /* not possible in the job's state */
    PROTO_E_TIMEOUT         = 14,
    PROTO_E_SHUTDOWN        = 15,   /* the daemon is stopping */
    PROTO_E_LIMIT           = 16    /* a limit on the requester's own jobs
                                     * or on this job's work: retrying the
                                     * same request will not help */
};
#define PROTO_E_MAX 16

/* Job states (STATUS, LIST, PROGRESS, END, OK). */
enum proto_state {
    PROTO_JOB_QUEUED    = 1,
    PROTO_JOB_RUNNING   = 2,
    PROTO_JOB_DONE      = 3,
    PROTO_JOB_FAILED    = 4,
    PROTO_JOB_CANCELLED = 5,
    PROTO_JOB_BLOCKED   = 6     /* version 3: waits for a resource (disk,
                                 * memory); the message says which. Shown
                                 * to versions 1 and 2 as QUEUED */
};
#define PROTO_JOB_STATE_MAX 6

/* Pixel types, numbered as OpenEXR's exr_pixel_type_t. */
enum proto_pixel {
    PROTO_PIXEL_HALF    = 1,
    PROTO_PIXEL_FLOAT   = 2
};

/* Compression, numbered as OpenEXR's exr_compression_t. */
enum proto_compression {
    PROTO_COMPRESS_NONE  = 0,
    PROTO_COMPRESS_RLE   = 1,
    PROTO_COMPRESS_ZIPS  = 2,
    PROTO_COMPRESS_ZIP   = 3,
    PROTO_COMPRESS_PIZ   = 4,
    PROTO_COMPRESS_PXR24 = 5,
    PROTO_COMPRESS_B44   = 6,
    PROTO_COMPRESS_B44A  = 7
};
#define PROTO_COMPRESS_MAX 7
_Static_assert(PROTO_DEFAULT_COMPRESSION == PROTO_COMPRESS_RLE,
               "proto/limits.h names RLE by value");

/* Stream flags (SUBMIT.flags, ATTACH.flags). */
#define PROTO_STREAM_TILES      0x1u    /* send TILE frames */
#define PROTO_STREAM_PROGRESS   0x2u    /* send PROGRESS frames */
/* SUBMIT.flags, version 2, Unix socket: the attachments come as open file
 * descriptors with the SUBMIT frame, not as DATA (PROTOCOL.md 5.3). */
#define PROTO_SUBMIT_FILES      0x4u

/* ACCEPTED.flags: the client token matched a job that already exists. */
#define PROTO_ACCEPTED_EXISTING 0x1u

/* HELLO.auth_method values (PROTOCOL.md 4.1). */
#define PROTO_AUTH_NONE         0   /* the Unix socket's peer, or anonymous */
#define PROTO_AUTH_MUNGE        1   /* version 4: a MUNGE credential */
#define PROTO_AUTH_TOKEN        2   /* version 4: a bearer token, TLS only */
#define PROTO_AUTH_MAX          2

/* The payload of a munge credential made for Tessera (PROTOCOL.md 5.2):
 * a credential with any other payload was made for another service and
 * is refused. */
#define PROTO_MUNGE_PAYLOAD     "tessera"

/* How an owner was identified (HELLO_OK.auth, proto_job_info.owner_auth):
 * version 4. */
enum proto_owner_auth {
    PROTO_OWNER_NONE    = 0,    /* anonymous */
    PROTO_OWNER_UNIX    = 1,    /* SO_PEERCRED on the Unix socket */
    PROTO_OWNER_MUNGE   = 2,
    PROTO_OWNER_TOKEN   = 3
};
#define PROTO_OWNER_AUTH_MAX 3

/* HELLO_OK.flags, version 4. */
#define PROTO_HELLO_ADMIN       0x1u    /* the user may act on every job */

/* proto_job_info.flags, version 4. */
#define PROTO_JOB_HIDDEN        0x1u    /* another user's job: label and
                                         * scene name withheld (empty) */

/* Host state in STATUS_REPLY, LIST_REPLY and ADMIN_REPLY, version 4. */
#define PROTO_HOST_PAUSED       0x1u    /* no new tile starts */
#define PROTO_HOST_DRAINING     0x2u    /* no queued job starts */

/* LIST.flags, version 4. */
#define PROTO_LIST_MINE         0x1u    /* only the requester's jobs */

/* ADMIN.op, version 4. */
enum proto_admin_op {
    PROTO_ADMIN_INFO    = 1,
    PROTO_ADMIN_PAUSE   = 2,
    PROTO_ADMIN_RESUME  = 3,
    PROTO_ADMIN_DRAIN   = 4,
    PROTO_ADMIN_UNDRAIN = 5
};
#define PROTO_ADMIN_OP_MAX 5

/* USAGE.flags and USAGE_REPLY.flags, version 4. */
#define PROTO_USAGE_JOBS        0x1u    /* both: per-job rows (like sacct),
                                         * not per-user totals (sreport) */
#define PROTO_USAGE_ALL         0x2u    /* USAGE: every user's (admins) */
#define PROTO_USAGE_MORE        0x2u    /* USAGE_REPLY: more records matched
                                         * than the reply holds */

/* The image has four channels, R, G, B and A. */
#define PROTO_CHANNELS          4

/* --- errors -------------------------------------------------------- */

/* The first error found, formatted for a person, with its wire code and
 * whether the connection must close after reporting it (the ERROR frame's
 * fatal flag). The message always fits an ERROR frame. */
typedef struct proto_err {
    uint16_t code;                      /* enum proto_errcode */
    uint8_t fatal;
    char msg[PROTO_MAX_MESSAGE];
} proto_err;

/* Sets err (if not NULL) to code and a printf-formatted message, truncated
 * to fit, with fatal set to the code's default (PROTOCOL.md section 6); a
 * caller that knows better may change err->fatal afterwards. Exported so
 * the daemon reports its own errors the same way. */
void proto_err_set(proto_err *err, uint16_t code, const char *fmt, ...)
    __attribute__((format(printf, 3, 4)));

/* --- views --------------------------------------------------------- */

typedef struct proto_str {
    const char *ptr;
    uint32_t len;
} proto_str;

typedef struct proto_bytes {
    const uint8_t *ptr;
    uint32_t len;
} proto_bytes;

/* A view of NUL-terminated s (NULL gives the empty string). */
proto_str proto_str_from(const char *s);

/* --- frame header -------------------------------------------------- */

typedef struct proto_header {
    uint16_t type;      /* enum proto_type */
    uint16_t flags;     /* 0 in version 1 */
    uint32_t len;       /* payload bytes after the header */
    uint32_t tag;       /* chosen by the client, echoed by the server */
} proto_header;

/*
 * Checks a received header: magic, zero flags, a known type, and a length
 * within that type's limit (proto_type_max_len). Does not check direction
 * or connection state (see proto_type_from_client). Returns 0 and fills *h,
 * or -1 with err set (BAD_FRAME, UNKNOWN_TYPE or TOO_LARGE).
 */
int proto_header_parse(const uint8_t buf[PROTO_HEADER_SIZE], proto_header *h,
                       proto_err *err);

/* Writes a header as-is (no checks). */
void proto_header_write(uint8_t buf[PROTO_HEADER_SIZE], const proto_header *h);

/* The type's name ("TILE"), or NULL for an unknown type. */
const char *proto_type_name(uint16_t type);

/* The largest payload a frame of this type may announce; 0 for an unknown
 * type (SUBMIT_END's limit is also 0: check proto_type_name first). */
uint32_t proto_type_max_len(uint16_t type);

/* The first protocol version that has this type (0 for an unknown one). */
uint16_t proto_type_since(uint16_t type);

/* 1 if a client may send this type, 0 if only a server may (or unknown). */
int proto_type_from_client(uint16_t type);

/* Names for logs and the client ("BAD_SCENE", "running"); never NULL. */
const char *proto_error_name(uint16_t code);

/* Why s cannot be a label (a line string of PROTOCOL.md section 3, at
 * most PROTO_MAX_LABEL bytes), or NULL when it can. For clients, to refuse
 * a bad --label before they connect. */
const char *proto_label_problem(const char *s);
const char *proto_state_name(uint8_t state);
/* "none", "unix", "munge" or "token" (enum proto_owner_auth; "none" for
 * anything else): how an owner was identified, for JSON and logs. */
const char *proto_owner_auth_name(uint8_t auth);

/* --- messages ------------------------------------------------------ */

typedef struct proto_hello {
    uint16_t min_version, max_version;  /* versions the client speaks */
    uint16_t auth_method;               /* PROTO_AUTH_NONE for now */
    proto_str software;                 /* e.g. "tessera 0.1.0" */
    proto_bytes credentials;            /* empty with PROTO_AUTH_NONE */
} proto_hello;

typedef struct proto_hello_ok {
    uint16_t version;                   /* the version chosen */
    proto_str software;                 /* e.g. "tesserad 0.1.0 (...)" */
    /* version 4 (present when version >= 4): who the server took the
     * client to be */
    proto_str user;                     /* user name, or "anonymous" */
    int64_t uid;                        /* -1: none known */
    uint8_t auth;                       /* enum proto_owner_auth */
    uint8_t flags;                      /* PROTO_HELLO_* */
} proto_hello_ok;

typedef struct proto_ping {             /* PING and PONG */
    uint64_t nonce;                     /* echoed unchanged */
} proto_ping;

typedef struct proto_attachment {
    proto_str name;                     /* as the scene's "file" names it: a
                                         * relative path such as
                                         * "meshes/rock.tmsh" (PROTOCOL.md 3) */
    uint64_t size;                      /* bytes, 1 .. PROTO_MAX_ATTACHMENT_BYTES */
} proto_attachment;

/* The job and its manifest; the bytes follow in DATA frames (PROTOCOL.md
 * section 5.3). Zero width/height/spp and depth -1 keep the scene's. */
typedef struct proto_submit {
    uint32_t flags;                     /* PROTO_STREAM_* */
    int32_t priority;
    uint64_t client_token;              /* 0, or a random resubmission key */
    uint32_t width, height, spp;
    int32_t depth;
    uint32_t tile_w, tile_h;            /* 0: PROTO_DEFAULT_TILE */
    uint8_t pixel_type;                 /* enum proto_pixel */
    uint8_t compression;                /* enum proto_compression */
    uint32_t scene_size;                /* JSON bytes, first in the upload */
    proto_str label;
    proto_str scene_name;               /* for error messages; may be empty;
                                         * a file name, never a path */
    uint32_t nattachments;
    proto_attachment attachments[PROTO_MAX_ATTACHMENTS];
} proto_submit;

typedef struct proto_data {
    uint64_t offset;                    /* position in the whole upload */
    proto_bytes bytes;                  /* 1 .. PROTO_MAX_DATA_CHUNK */
} proto_data;

typedef struct proto_attach {
    uint64_t job_id;
    uint32_t flags;                     /* PROTO_STREAM_* */
    proto_bytes have;                   /* tile bitmap, or empty */
} proto_attach;

typedef struct proto_job_ref {          /* STATUS and CANCEL */
    uint64_t job_id;
} proto_job_ref;

typedef struct proto_list {
    uint32_t state_mask;                /* bit (1 << state); 0 for all */
    /* version 4 */
    uint32_t flags;                     /* PROTO_LIST_* */
    uint32_t limit;                     /* at most this many, newest first
                                         * when set; 0: the first
                                         * PROTO_MAX_LIST_JOBS, oldest first */
    proto_str user;                     /* only this owner's; empty: all */
} proto_list;

typedef struct proto_set_priority {
    uint64_t job_id;
    int32_t priority;
} proto_set_priority;

typedef struct proto_error {
    uint64_t job_id;                    /* 0 when about no job */
    uint16_t code;                      /* enum proto_errcode */
    uint8_t fatal;                      /* 1: the server closes next */
    proto_str message;
} proto_error;

typedef struct proto_ready {            /* SUBMIT accepted: upload now */
    uint64_t upload_bytes;              /* scene + attachments, in DATA */
} proto_ready;

typedef struct proto_accepted {
    uint64_t job_id;
    uint32_t flags;                     /* PROTO_ACCEPTED_* */
    uint32_t queue_pos;                 /* 1 = next to run, 0 = running */
} proto_accepted;

/* Everything needed to declare the server's EXR header (PROTOCOL.md 8). */
typedef struct proto_image_info {
    uint64_t job_id;
    uint32_t width, height;
    uint32_t tile_w, tile_h;
    uint32_t tiles_x, tiles_y;          /* ceil(width / tile_w), ... */
    uint32_t spp, depth;                /* after overrides */
    uint8_t pixel_type, compression, channels;
} proto_image_info;

typedef struct proto_tile {
    uint64_t job_id;
    uint32_t tx, ty;                    /* tile column and row */
    proto_bytes chunk;                  /* for exr_write_tile_chunk */
} proto_tile;

typedef struct proto_progress {
    uint64_t job_id;
    uint32_t tiles_done, tiles_total;
    uint64_t rays;
    uint64_t elapsed_ms;                /* rendering time so far */
    int64_t eta_ms;                     /* -1: unknown */
    uint32_t queue_pos;                 /* 0 unless queued */
    uint8_t state;
} proto_progress;

typedef struct proto_end {
    uint64_t job_id;
    uint64_t rays, elapsed_ms;
    uint8_t state;                      /* DONE, FAILED or CANCELLED */
    proto_str message;                  /* why, when not DONE */
} proto_end;

/* One job as STATUS_REPLY and LIST_REPLY describe it. Times are Unix
 * milliseconds, 0 for "not yet". */
typedef struct proto_job_info {
    uint64_t job_id;
    int32_t priority;
    uint32_t tiles_done, tiles_total;
    uint32_t width, height, spp;
    uint32_t queue_pos;
    uint64_t rays;
    int64_t submitted_ms, started_ms, finished_ms;
    uint64_t elapsed_ms;
    int64_t eta_ms;
    uint8_t state;
    proto_str label, scene_name, message;
    /* version 4 */
    proto_str owner;                    /* user name */
    int64_t owner_uid;                  /* -1: none known */
    uint8_t owner_auth;                 /* enum proto_owner_auth */
    uint8_t flags;                      /* PROTO_JOB_* */
} proto_job_info;

typedef struct proto_status_reply {
    proto_job_info job;
    uint32_t host_flags;                /* version 4: PROTO_HOST_* */
} proto_status_reply;

/* Encoding reads jobs[0 .. count), or, when jobs is NULL, the records of a
 * decoded reply. Decoding leaves jobs NULL and keeps the validated records
 * as a view: walk them with proto_list_job(). */
typedef struct proto_list_reply {
    uint32_t total;                     /* matching jobs, >= count */
    uint32_t count;
    uint32_t host_flags;                /* version 4: PROTO_HOST_* */
    uint16_t version;                   /* decoded: the records' layout */
    const proto_job_info *jobs;
    proto_bytes records;
} proto_list_reply;

typedef struct proto_ok {               /* reply to CANCEL, SET_PRIORITY */
    uint64_t job_id;
    uint8_t state;                      /* the job's state afterwards */
} proto_ok;

typedef struct proto_admin {            /* version 4 */
    uint8_t op;                         /* enum proto_admin_op */
} proto_admin;

/* The host as an admin sees it, after the ADMIN op took effect. */
typedef struct proto_admin_reply {      /* version 4 */
    uint32_t host_flags;                /* PROTO_HOST_* */
    uint32_t workers, busy;             /* render threads, and rendering */
    uint32_t queued, running, blocked;  /* jobs */
    uint32_t done, failed, cancelled;   /* ended, not yet expired */
    uint32_t connections, users;        /* open, and distinct users */
    uint64_t uptime_ms;
    uint64_t tiles_rendered, rays;      /* by this process */
    proto_str software;
} proto_admin_reply;

/* What a user (or, for admins, every user) used in a window of time
 * (PROTOCOL.md 7.24). Times are Unix ms; 0 leaves that side open. */
typedef struct proto_usage {            /* version 4 */
    uint32_t flags;                     /* PROTO_USAGE_JOBS, PROTO_USAGE_ALL */
    int64_t since_ms, until_ms;         /* rows whose time t has since <= t
                                         * < until */
    uint32_t limit;                     /* at most this many records; 0:
                                         * PROTO_MAX_USAGE_RECORDS */
    proto_str user;                     /* only this user's; empty: the
                                         * requester's, or an admin's view
                                         * of every user */
} proto_usage;

/* One user's totals in a USAGE_REPLY (7.25). */
typedef struct proto_usage_user {
    uint32_t jobs, done, failed, cancelled;
    uint64_t render_ms, rays, tiles, pixel_samples, bytes;
    int64_t first_ms, last_ms;
    uint64_t decayed_ms;                /* fair share's usage now; 0 when the
                                         * reply's half_life_s is 0 */
    uint32_t share_ppm;                 /* of every user's decayed usage, in
                                         * millionths; 0 likewise */
    int64_t uid;                        /* -1: none known */
    proto_str user;
} proto_usage_user;

/* One job's row in a USAGE_REPLY with PROTO_USAGE_JOBS (7.25). */
typedef struct proto_usage_job {
    uint64_t job_id;
    int64_t submitted_ms, started_ms, ended_ms;
    uint8_t outcome;                    /* PROTO_JOB_DONE, _FAILED,
                                         * _CANCELLED; 0: not ended */
    uint64_t render_ms, rays, tiles, pixel_samples, bytes;
    int64_t owner_uid;                  /* -1: none known */
    uint8_t owner_auth;                 /* enum proto_owner_auth */
    proto_str owner;
} proto_usage_job;

/* Encoding reads users[0 .. count) or, with PROTO_USAGE_JOBS, jobs[0 ..
 * count); when that array is NULL, the records of a decoded reply.
 * Decoding leaves both NULL and keeps the validated records as a view:
 * walk them with proto_usage_next_user() or proto_usage_next_job(). */
typedef struct proto_usage_reply {      /* version 4 */
    uint32_t flags;                     /* PROTO_USAGE_JOBS, PROTO_USAGE_MORE */
    int64_t now_ms;                     /* the server's clock: decay's now */
    uint32_t half_life_s;               /* fair share's; 0: not known */
    uint32_t count;
    uint16_t version;                   /* decoded: the records' layout */
    const proto_usage_user *users;
    const proto_usage_job *jobs;
    proto_bytes records;
} proto_usage_reply;

/* A frame: its type, its tag, and the member of u that the type names.
 * SUBMIT_END has no payload and uses no member. version is the protocol
 * version whose layout the payload has: proto_encode writes that layout
 * (0: PROTO_VERSION), proto_decode sets it to the version it read. */
typedef struct proto_msg {
    uint16_t type;
    uint16_t version;
    uint32_t tag;
    union {
        proto_hello hello;
        proto_hello_ok hello_ok;
        proto_ping ping;                /* PING, PONG */
        proto_submit submit;
        proto_data data;
        proto_attach attach;
        proto_job_ref job;              /* STATUS, CANCEL */
        proto_list list;
        proto_set_priority set_priority;
        proto_error error;
        proto_ready ready;
        proto_accepted accepted;
        proto_image_info image_info;
        proto_tile tile;
        proto_progress progress;
        proto_end end;
        proto_status_reply status;      /* STATUS_REPLY */
        proto_list_reply list_reply;
        proto_ok ok;
        proto_admin admin;
        proto_admin_reply admin_reply;
        proto_usage usage;
        proto_usage_reply usage_reply;
    } u;
} proto_msg;

/*
 * Decodes the payload of a frame whose header h came from
 * proto_header_parse(); payload holds h->len bytes (may be NULL when 0),
 * laid out as protocol version `version` has it (the one HELLO_OK chose;
 * 0: PROTO_VERSION). A type that version does not know is UNKNOWN_TYPE.
 * Every field is bounds-checked and range-checked as PROTOCOL.md states;
 * bytes after the last field are an error except for HELLO, HELLO_OK and
 * ERROR, which later versions may extend. On success fills *m (views into
 * payload) and returns 0; on failure returns -1 with err set.
 */
int proto_decode(const proto_header *h, const uint8_t *payload,
                 uint16_t version, proto_msg *m, proto_err *err);

/*
 * Decodes one frame from the front of buf (avail bytes, possibly more than
 * one frame). Returns 1 with *m filled and *used set to the frame's size;
 * 0 when buf holds no complete frame yet (*used is then the total size
 * needed, or PROTO_HEADER_SIZE while the header is incomplete); -1 with err
 * set when the bytes can never form a valid frame.
 */
int proto_frame_decode(const uint8_t *buf, size_t avail, uint16_t version,
                       proto_msg *m, size_t *used, proto_err *err);

/* Walks a decoded LIST_REPLY: start with *cursor = 0; each call returning 1
 * fills *out (views into the payload); 0 at the end. */
int proto_list_job(const proto_list_reply *r, size_t *cursor,
                   proto_job_info *out);

/* Walk a decoded USAGE_REPLY the same way: the user records (without
 * PROTO_USAGE_JOBS) or the job records (with it); 0 at the end, and at
 * once for the other kind. */
int proto_usage_next_user(const proto_usage_reply *r, size_t *cursor,
                          proto_usage_user *out);
int proto_usage_next_job(const proto_usage_reply *r, size_t *cursor,
                         proto_usage_job *out);

/* --- output buffer and encoding ------------------------------------ */

/* A growable byte queue: encoders append at the end, the writer takes from
 * the front. Bytes [off, len) of data are pending. */
typedef struct proto_buf {
    uint8_t *data;
    size_t off, len, cap;
    size_t limit;       /* pending bytes never exceed it; 0: no limit */
} proto_buf;

/* Starts an empty buffer (allocates nothing yet). */
void proto_buf_init(proto_buf *b, size_t limit);

/* Releases the memory; the buffer may be initialised again. NULL is a
 * no-op. */
void proto_buf_free(proto_buf *b);

/* Appends n bytes. Returns 0, or -1 (buffer unchanged) when memory runs
 * out or the pending bytes would pass the limit. */
int proto_buf_append(proto_buf *b, const void *p, size_t n);

/* The pending bytes and their count. */
const uint8_t *proto_buf_pending(const proto_buf *b);
size_t proto_buf_size(const proto_buf *b);

/* Drops n (<= size) bytes from the front, e.g. after a write(). */
void proto_buf_consume(proto_buf *b, size_t n);

/*
 * Appends the frame for *m (header, then payload) to b. The message is
 * checked exactly as proto_decode would check it, so a bug on the sending
 * side fails here rather than at the peer. Returns 0, or -1 with err set
 * (BAD_REQUEST/TOO_LARGE for a bad message, INTERNAL when the buffer
 * cannot grow) and b unchanged.
 */
int proto_encode(proto_buf *b, const proto_msg *m, proto_err *err);

/* --- tiles ---------------------------------------------------------- */

/* ceil(size / tile), for tile > 0. */
uint32_t proto_tiles_across(uint32_t size, uint32_t tile);

/* Bytes of an ATTACH bitmap for ntiles tiles: ceil(ntiles / 8). */
size_t proto_bitmap_bytes(uint32_t ntiles);

/* Tile i (ty * tiles_x + tx) in a bitmap of len bytes: bit i % 8 of byte
 * i / 8. Get returns 0 past the end; set requires i < len * 8. */
int proto_bitmap_get(const uint8_t *bm, size_t len, uint32_t i);
void proto_bitmap_set(uint8_t *bm, size_t len, uint32_t i);

/*
 * Checks an ATTACH bitmap against a job of ntiles tiles: it must be empty
 * or exactly proto_bitmap_bytes(ntiles) long with no bit set past ntiles.
 * Returns 0 or -1 with err set (BAD_REQUEST). For the server.
 */
int proto_attach_check(const proto_attach *a, uint32_t ntiles,
                       proto_err *err);

/*
 * Checks a TILE against the stream's IMAGE_INFO: same job, tx < tiles_x,
 * ty < tiles_y, and a chunk no larger than that tile's raw pixels. Returns
 * 0 or -1 with err set (BAD_REQUEST). For the client.
 */
int proto_tile_check(const proto_image_info *ii, const proto_tile *t,
                     proto_err *err);

#endif
