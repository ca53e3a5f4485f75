/*
 * proto.c -- encoding and decoding of TSRP frames (see proto.h, PROTOCOL.md).
 *
 * Owns: the frame header, the byte layout of every message, the checks on
 * every field, and the output byte queue (proto_buf). Does not own: sockets,
 * timeouts, connection state, or what a message makes the daemon do -- the
 * connection code decides whether a message is allowed in its state.
 *
 * Each message layout is written once, as a "visitor" that walks the fields
 * in wire order through a codec that either writes them or reads them. The
 * same function therefore defines encoding and decoding, and the two cannot
 * drift apart. The codec keeps the first error (like SQLite's parse
 * context): after a failure every later read yields zero and does nothing,
 * so a visitor needs no error checks between fields.
 */
#include "proto/proto.h"

#include <assert.h>
#include <inttypes.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

/* --- wire sizes ------------------------------------------------------ */

#define STR_SIZE(max)       (2u + (max))        /* u16 length + bytes */
#define BLOB_SIZE(max)      (4u + (max))        /* u32 length + bytes */

#define SUBMIT_FIXED        46u
#define ATTACHMENT_MAX      (STR_SIZE(PROTO_MAX_NAME) + 8u)
#define SUBMIT_MAX          (SUBMIT_FIXED + STR_SIZE(PROTO_MAX_LABEL) + \
                             STR_SIZE(PROTO_MAX_NAME) + 4u + \
                             PROTO_MAX_ATTACHMENTS * ATTACHMENT_MAX)
#define JOB_INFO_FIXED      85u
#define JOB_INFO_MIN        (JOB_INFO_FIXED + 3u * 2u)
/* version 4 adds the owner (string), its uid (8), auth and flags (1 each) */
#define JOB_INFO_V4         (STR_SIZE(PROTO_MAX_USER) + 10u)
#define JOB_INFO_MAX        (JOB_INFO_FIXED + STR_SIZE(PROTO_MAX_LABEL) + \
                             STR_SIZE(PROTO_MAX_NAME) + \
                             STR_SIZE(PROTO_MAX_MESSAGE) + JOB_INFO_V4)
#define LIST_REPLY_MAX      (12u + PROTO_MAX_LIST_JOBS * JOB_INFO_MAX)
#define LIST_MAX            (12u + STR_SIZE(PROTO_MAX_USER))
#define ADMIN_REPLY_MAX     (68u + STR_SIZE(PROTO_MAX_SOFTWARE))
#define TILE_MAX            (16u + BLOB_SIZE(PROTO_MAX_TILE_BYTES))
#define USAGE_MAX           (24u + STR_SIZE(PROTO_MAX_USER))
/* USAGE_REPLY: a header, then records of fixed fields and a name each */
#define USAGE_REPLY_FIXED   20u
#define USAGE_USER_FIXED    92u
#define USAGE_JOB_FIXED     82u
#define USAGE_USER_MIN      (USAGE_USER_FIXED + STR_SIZE(1))
#define USAGE_JOB_MIN       (USAGE_JOB_FIXED + STR_SIZE(1))
#define USAGE_USER_MAX      (USAGE_USER_FIXED + STR_SIZE(PROTO_MAX_USER))
#define USAGE_JOB_MAX       (USAGE_JOB_FIXED + STR_SIZE(PROTO_MAX_USER))
#define USAGE_REPLY_MAX     (USAGE_REPLY_FIXED + PROTO_MAX_USAGE_RECORDS * USAGE_USER_MAX)

/* Offsets within the upload may not pass the largest possible upload. */
#define UPLOAD_END_MAX      ((uint64_t)PROTO_MAX_SCENE_BYTES + PROTO_MAX_UPLOAD_BYTES)

_Static_assert(SUBMIT_MAX <= 64u * 1024u, "SUBMIT must stay small");
_Static_assert(LIST_REPLY_MAX <= PROTO_MAX_FRAME, "LIST_REPLY must fit a frame");
_Static_assert(TILE_MAX <= PROTO_MAX_FRAME, "a raw tile must fit a frame");
_Static_assert(16u + BLOB_SIZE(PROTO_MAX_BITMAP_BYTES) <= 1024u * 1024u,
               "ATTACH must stay near the client frame size");
_Static_assert(USAGE_JOB_MAX <= USAGE_USER_MAX, "USAGE_REPLY's limit holds "
               "the larger kind of record");
_Static_assert(USAGE_REPLY_MAX <= PROTO_OUTPUT_SOFT_BYTES,
               "a USAGE_REPLY fits below a connection's soft output limit");
_Static_assert(PROTO_MAX_MESSAGE + 64u <= PROTO_MAX_HANDSHAKE,
               "an ERROR with the longest message fits its limit");

/* --- message types --------------------------------------------------- */

struct type_info {
    uint16_t type;
    uint8_t from_client;
    uint8_t extensible;     /* later versions may append fields */
    uint32_t max_len;
    const char *name;
    uint16_t since;         /* the first version that has it (0: 1) */
};

static const struct type_info type_table[] = {
    { PROTO_HELLO,        1, 1, PROTO_MAX_HANDSHAKE, "HELLO", 1 },
    { PROTO_PING,         1, 0, 8, "PING", 1 },
    { PROTO_SUBMIT,       1, 0, SUBMIT_MAX, "SUBMIT", 1 },
    { PROTO_DATA,         1, 0, 8u + BLOB_SIZE(PROTO_MAX_DATA_CHUNK), "DATA", 1 },
    { PROTO_SUBMIT_END,   1, 0, 0, "SUBMIT_END", 1 },
    { PROTO_ATTACH,       1, 0, 12u + BLOB_SIZE(PROTO_MAX_BITMAP_BYTES), "ATTACH", 1 },
    { PROTO_STATUS,       1, 0, 8, "STATUS", 1 },
    { PROTO_LIST,         1, 0, LIST_MAX, "LIST", 1 },
    { PROTO_CANCEL,       1, 0, 8, "CANCEL", 1 },
    { PROTO_SET_PRIORITY, 1, 0, 12, "SET_PRIORITY", 1 },
    { PROTO_ADMIN,        1, 0, 1, "ADMIN", 4 },
    { PROTO_USAGE,        1, 0, USAGE_MAX, "USAGE", 4 },
    { PROTO_ERROR,        0, 1, PROTO_MAX_HANDSHAKE, "ERROR", 1 },
    { PROTO_HELLO_OK,     0, 1, PROTO_MAX_HANDSHAKE, "HELLO_OK", 1 },
    { PROTO_PONG,         0, 0, 8, "PONG", 1 },
    { PROTO_READY,        0, 0, 8, "READY", 1 },
    { PROTO_ACCEPTED,     0, 0, 16, "ACCEPTED", 1 },
    { PROTO_IMAGE_INFO,   0, 0, 43, "IMAGE_INFO", 1 },
    { PROTO_TILE,         0, 0, TILE_MAX, "TILE", 1 },
    { PROTO_PROGRESS,     0, 0, 45, "PROGRESS", 1 },
    { PROTO_END,          0, 0, 25u + STR_SIZE(PROTO_MAX_MESSAGE), "END", 1 },
    { PROTO_STATUS_REPLY, 0, 0, JOB_INFO_MAX + 4u, "STATUS_REPLY", 1 },
    { PROTO_LIST_REPLY,   0, 0, LIST_REPLY_MAX, "LIST_REPLY", 1 },
    { PROTO_OK,           0, 0, 9, "OK", 1 },
    { PROTO_ADMIN_REPLY,  0, 0, ADMIN_REPLY_MAX, "ADMIN_REPLY", 4 },
    { PROTO_USAGE_REPLY,  0, 0, USAGE_REPLY_MAX, "USAGE_REPLY", 4 },
};

static const struct type_info *type_find(uint16_t type)
{
    size_t i;

    for (i = 0; i < sizeof type_table / sizeof type_table[0]; i++)
        if (type_table[i].type == type)
            return &type_table[i];
    return NULL;
}

const char *proto_type_name(uint16_t type)
{
    const struct type_info *t = type_find(type);

    return t ? t->name : NULL;
}

uint32_t proto_type_max_len(uint16_t type)
{
    const struct type_info *t = type_find(type);

    return t ? t->max_len : 0;
}

uint16_t proto_type_since(uint16_t type)
{
    const struct type_info *t = type_find(type);
    return t ? t->since : 0;
}

int proto_type_from_client(uint16_t type)
{
    const struct type_info *t = type_find(type);

    return t ? t->from_client : 0;
}

/* --- errors and names ------------------------------------------------ */

static const char *const error_names[PROTO_E_MAX + 1] = {
    "NONE", "BAD_FRAME", "VERSION", "TOO_LARGE", "UNKNOWN_TYPE",
    "SEQUENCE", "BAD_REQUEST", "BAD_SCENE", "NO_SUCH_JOB", "BUSY",
    "INTERNAL", "AUTH", "PERMISSION", "JOB_STATE", "TIMEOUT", "SHUTDOWN",
    "LIMIT",
};

const char *proto_error_name(uint16_t code)
{
    return code <= PROTO_E_MAX ? error_names[code] : "UNKNOWN_ERROR";
}

const char *proto_owner_auth_name(uint8_t auth)
{
    static const char *const names[] = {"none", "unix", "munge", "token"};
    return auth <= PROTO_OWNER_AUTH_MAX ? names[auth] : "none";
}

const char *proto_state_name(uint8_t state)
{
    switch (state) {
    case PROTO_JOB_QUEUED:      return "queued";
    case PROTO_JOB_RUNNING:     return "running";
    case PROTO_JOB_DONE:        return "done";
    case PROTO_JOB_FAILED:      return "failed";
    case PROTO_JOB_CANCELLED:   return "cancelled";
    case PROTO_JOB_BLOCKED:     return "blocked";
    default:                    return "unknown";
    }
}

/* Codes after which the byte stream or the session cannot be trusted. */
static int errcode_fatal(uint16_t code)
{
    switch (code) {
    case PROTO_E_BAD_FRAME:
    case PROTO_E_VERSION:
    case PROTO_E_UNKNOWN_TYPE:
    case PROTO_E_SEQUENCE:
    case PROTO_E_AUTH:
    case PROTO_E_TIMEOUT:
    case PROTO_E_SHUTDOWN:
        return 1;
    default:
        return 0;
    }
}

static void err_vset(proto_err *err, uint16_t code, const char *fmt,
                     va_list ap) __attribute__((format(printf, 3, 0)));

static void err_vset(proto_err *err, uint16_t code, const char *fmt,
                     va_list ap)
{
    if (!err)
        return;
    err->code = code;
    err->fatal = (uint8_t)errcode_fatal(code);
    vsnprintf(err->msg, sizeof err->msg, fmt, ap);
}

void proto_err_set(proto_err *err, uint16_t code, const char *fmt, ...)
{
    va_list ap;

    va_start(ap, fmt);
    err_vset(err, code, fmt, ap);
    va_end(ap);
}

proto_str proto_str_from(const char *s)
{
    proto_str v;

    v.ptr = s ? s : "";
    v.len = (uint32_t)strlen(v.ptr);
    return v;
}

/* --- little-endian integers ------------------------------------------ */

static uint64_t get_le(const uint8_t *p, unsigned n)
{
    uint64_t v = 0;

    while (n--)
        v = (v << 8) | p[n];
    return v;
}

static void put_le(uint8_t *p, uint64_t v, unsigned n)
{
    unsigned i;

    for (i = 0; i < n; i++, v >>= 8)
        p[i] = (uint8_t)v;
}

/* Two's complement reinterpretation without implementation-defined casts. */
static int64_t to_signed(uint64_t v, unsigned bytes)
{
    uint64_t sign = (uint64_t)1 << (bytes * 8 - 1);

    if (!(v & sign))
        return (int64_t)v;
    if (bytes == 8)
        return -(int64_t)(~v) - 1;
    return (int64_t)v - (int64_t)(sign << 1);
}

/* --- frame header ---------------------------------------------------- */

void proto_header_write(uint8_t buf[PROTO_HEADER_SIZE], const proto_header *h)
{
    memcpy(buf, PROTO_MAGIC, 4);
    put_le(buf + 4, h->type, 2);
    put_le(buf + 6, h->flags, 2);
    put_le(buf + 8, h->len, 4);
    put_le(buf + 12, h->tag, 4);
}

int proto_header_parse(const uint8_t buf[PROTO_HEADER_SIZE], proto_header *h,
                       proto_err *err)
{
    const struct type_info *t;

    if (memcmp(buf, PROTO_MAGIC, 4) != 0) {
        proto_err_set(err, PROTO_E_BAD_FRAME,
                      "bad magic %02x %02x %02x %02x: not a TSRP peer",
                      buf[0], buf[1], buf[2], buf[3]);
        return -1;
    }
    h->type = (uint16_t)get_le(buf + 4, 2);
    h->flags = (uint16_t)get_le(buf + 6, 2);
    h->len = (uint32_t)get_le(buf + 8, 4);
    h->tag = (uint32_t)get_le(buf + 12, 4);
    if (h->flags != 0) {
        proto_err_set(err, PROTO_E_BAD_FRAME,
                      "header flags 0x%04x: must be 0", h->flags);
        return -1;
    }
    if (!(t = type_find(h->type))) {
        proto_err_set(err, PROTO_E_UNKNOWN_TYPE,
                      "unknown message type 0x%04x", h->type);
        return -1;
    }
    if (h->len > t->max_len) {
        proto_err_set(err, PROTO_E_TOO_LARGE,
                      "%s payload of %" PRIu32 " bytes exceeds the limit of %"
                      PRIu32, t->name, h->len, t->max_len);
        if (err)
            err->fatal = 1;     /* the payload was never read */
        return -1;
    }
    return 0;
}

/* --- output buffer --------------------------------------------------- */

void proto_buf_init(proto_buf *b, size_t limit)
{
    memset(b, 0, sizeof *b);
    b->limit = limit;
}

void proto_buf_free(proto_buf *b)
{
    if (!b)
        return;
    free(b->data);
    b->data = NULL;
    b->off = b->len = b->cap = 0;
}

const uint8_t *proto_buf_pending(const proto_buf *b)
{
    return b->data ? b->data + b->off : NULL;
}

size_t proto_buf_size(const proto_buf *b)
{
    return b->len - b->off;
}

void proto_buf_consume(proto_buf *b, size_t n)
{
    assert(n <= b->len - b->off);
    if (n > b->len - b->off)
        n = b->len - b->off;
    b->off += n;
    if (b->off == b->len)
        b->off = b->len = 0;
}

int proto_buf_append(proto_buf *b, const void *p, size_t n)
{
    size_t pending = b->len - b->off;

    if (n == 0)
        return 0;
    if (b->limit && (n > b->limit || pending > b->limit - n))
        return -1;
    if (n > SIZE_MAX / 4 - pending)
        return -1;
    if (b->cap - b->len < n && b->off > 0) {
        /* Reclaim the consumed front before growing. */
        memmove(b->data, b->data + b->off, pending);
        b->off = 0;
        b->len = pending;
    }
    if (b->cap - b->len < n) {
        size_t cap = b->cap ? b->cap : 4096;
        uint8_t *data;

        while (cap - b->len < n)
            cap *= 2;
        if (!(data = realloc(b->data, cap)))
            return -1;
        b->data = data;
        b->cap = cap;
    }
    memcpy(b->data + b->len, p, n);
    b->len += n;
    return 0;
}

/* --- the codec ------------------------------------------------------- */

typedef struct codec {
    int writing;
    const uint8_t *in;      /* reading: the payload */
    size_t in_len, pos;
    proto_buf *out;         /* writing */
    proto_err *err;
    int failed;
    uint16_t version;       /* the layout: the protocol version */
    const char *msg_name;   /* prefixes every message */
    char item[32];          /* "attachments[3]." inside arrays */
} codec;

static void fail(codec *c, uint16_t code, const char *fmt, ...)
    __attribute__((format(printf, 3, 4)));

static void fail(codec *c, uint16_t code, const char *fmt, ...)
{
    char what[PROTO_MAX_MESSAGE];
    va_list ap;

    if (c->failed)
        return;
    c->failed = 1;
    va_start(ap, fmt);
    vsnprintf(what, sizeof what, fmt, ap);
    va_end(ap);
    proto_err_set(c->err, code, "%s: %s%s", c->msg_name, c->item, what);
}

/* Reading: the next n payload bytes, or NULL (and the codec failed). */
static const uint8_t *take(codec *c, size_t n, const char *what)
{
    const uint8_t *p;

    if (c->failed)
        return NULL;
    if (c->in_len - c->pos < n) {
        fail(c, PROTO_E_BAD_FRAME,
             "%s: truncated, needs %zu bytes at offset %zu, %zu left",
             what, n, c->pos, c->in_len - c->pos);
        return NULL;
    }
    p = c->in + c->pos;
    c->pos += n;
    return p;
}

static void give(codec *c, const void *p, size_t n)
{
    if (c->failed)
        return;
    if (proto_buf_append(c->out, p, n) < 0)
        fail(c, PROTO_E_INTERNAL, "cannot grow the output buffer "
             "(out of memory or over its limit)");
}

/* An unsigned integer of n bytes. */
static void c_uint(codec *c, uint64_t *v, unsigned n, const char *what)
{
    uint8_t tmp[8];
    const uint8_t *p;

    if (c->writing) {
        put_le(tmp, *v, n);
        give(c, tmp, n);
        return;
    }
    p = take(c, n, what);
    *v = p ? get_le(p, n) : 0;
}

static void c_u8(codec *c, uint8_t *v, const char *what)
{
    uint64_t x = *v;

    c_uint(c, &x, 1, what);
    *v = (uint8_t)x;
}

static void c_u16(codec *c, uint16_t *v, const char *what)
{
    uint64_t x = *v;

    c_uint(c, &x, 2, what);
    *v = (uint16_t)x;
}

static void c_u32(codec *c, uint32_t *v, const char *what)
{
    uint64_t x = *v;

    c_uint(c, &x, 4, what);
    *v = (uint32_t)x;
}

static void c_u64(codec *c, uint64_t *v, const char *what)
{
    c_uint(c, v, 8, what);
}

static void c_i32(codec *c, int32_t *v, const char *what)
{
    uint64_t x = (uint32_t)*v;

    c_uint(c, &x, 4, what);
    *v = (int32_t)to_signed(x, 4);
}

static void c_i64(codec *c, int64_t *v, const char *what)
{
    uint64_t x = (uint64_t)*v;

    c_uint(c, &x, 8, what);
    *v = to_signed(x, 8);
}

/* What a string may contain, beyond being UTF-8 without NUL
 * (PROTOCOL.md section 3). */
enum str_kind {
    STR_TEXT,       /* messages: tab and newline allowed */
    STR_LINE,       /* labels, software: no control characters */
    STR_NAME,       /* the scene name: a line without '/' or '\\', not "."
                     * or ".."; may be empty */
    STR_PATH        /* an attachment name: a non-empty relative path, see
                     * path_problem() */
};

/* 1 if s[0..n) is "." or "..". */
static int is_dot_name(const uint8_t *s, size_t n)
{
    return (n == 1 && s[0] == '.') || (n == 2 && s[0] == '.' && s[1] == '.');
}

/*
 * The path rules of an attachment name, checked after str_problem() has
 * found a line without backslashes: not empty, not starting with '/', and
 * every component between slashes non-empty and neither "." nor "..". So a
 * name never leaves the job's own files, and has no redundant spelling
 * ("./a", "a//b") that a byte-wise lookup would miss.
 * Returns NULL, or why not with *at the offset of the bad component.
 */
static const char *path_problem(const uint8_t *s, size_t n, size_t *at)
{
    size_t start = 0, i;

    *at = 0;
    if (n == 0)
        return "must not be empty";
    if (s[0] == '/')
        return "must be a relative path, not start with '/'";
    for (i = 0; i <= n; i++) {
        if (i < n && s[i] != '/')
            continue;
        *at = start;
        if (i == start)
            return "has an empty path component (\"//\" or a trailing '/')";
        if (is_dot_name(s + start, i - start))
            return "has a \".\" or \"..\" path component";
        start = i + 1;
    }
    return NULL;
}

/*
 * 1 if the valid UTF-8 sequence s[0..len) is a code point that changes how
 * a terminal shows what follows it: a C1 control (U+009B is CSI on many
 * terminals), a bidirectional formatting character (U+202E turns the rest
 * of a line around, so one user's label could disguise another's job in
 * `tessera list`), or a line or paragraph separator. No string of the
 * protocol may hold one, whatever its kind: they reach other users'
 * terminals and the log.
 */
static int display_control(const uint8_t *s, size_t len)
{
    uint32_t cp;

    if (len == 2)
        cp = ((uint32_t)(s[0] & 0x1f) << 6) | (s[1] & 0x3f);
    else if (len == 3)
        cp = ((uint32_t)(s[0] & 0x0f) << 12) | ((uint32_t)(s[1] & 0x3f) << 6) |
             (s[2] & 0x3f);
    else
        return 0;
    return (cp >= 0x80 && cp <= 0x9f) || cp == 0x061c || cp == 0x200e ||
           cp == 0x200f || (cp >= 0x2028 && cp <= 0x202e) ||
           (cp >= 0x2066 && cp <= 0x2069);
}

/* Returns NULL if s[0..n) is acceptable for kind, else why not. */
static const char *str_problem(const uint8_t *s, size_t n, enum str_kind kind,
                               size_t *at)
{
    size_t i = 0;

    *at = 0;
    if (kind == STR_NAME && is_dot_name(s, n))
        return "must not be \".\" or \"..\"";
    while (i < n) {
        uint8_t b = s[i];
        size_t len, k;
        uint8_t lo = 0x80, hi = 0xbf;

        *at = i;
        if (b < 0x80) {
            if (b == 0)
                return "contains a NUL byte";
            if ((b < 0x20 || b == 0x7f) &&
                (kind != STR_TEXT || (b != '\t' && b != '\n')))
                return "contains a control character";
            if ((kind == STR_NAME || kind == STR_PATH) && b == '\\')
                return "contains a backslash";
            if (kind == STR_NAME && b == '/')
                return "contains a path separator '/'";
            i++;
            continue;
        }
        if (b >= 0xc2 && b <= 0xdf)
            len = 2;
        else if (b >= 0xe0 && b <= 0xef)
            len = 3;
        else if (b >= 0xf0 && b <= 0xf4)
            len = 4;
        else
            return "is not valid UTF-8";
        /* Overlong forms, surrogates and code points past U+10FFFF. */
        if (b == 0xe0)
            lo = 0xa0;
        else if (b == 0xed)
            hi = 0x9f;
        else if (b == 0xf0)
            lo = 0x90;
        else if (b == 0xf4)
            hi = 0x8f;
        if (n - i < len)
            return "is not valid UTF-8";
        for (k = 1; k < len; k++) {
            uint8_t cb = s[i + k];

            if (cb < (k == 1 ? lo : 0x80) || cb > (k == 1 ? hi : 0xbf))
                return "is not valid UTF-8";
        }
        if (display_control(s + i, len))
            return "contains a C1 control or a bidirectional or line-breaking "
                   "formatting character (U+0080-U+009F, U+061C, U+200E, U+200F, "
                   "U+2028-U+202E, U+2066-U+2069)";
        i += len;
    }
    return kind == STR_PATH ? path_problem(s, n, at) : NULL;
}

/* A string: u16 length, then UTF-8 bytes. */
static void c_str(codec *c, proto_str *s, uint32_t max, enum str_kind kind,
                  const char *what)
{
    const char *why;
    size_t at = 0;
    uint16_t len = 0;

    if (c->failed)
        return;
    if (c->writing) {
        if (s->len > max) {
            fail(c, PROTO_E_TOO_LARGE, "%s: %" PRIu32 " bytes, the limit is %"
                 PRIu32, what, s->len, max);
            return;
        }
        if (s->len > 0 && !s->ptr) {
            fail(c, PROTO_E_BAD_REQUEST, "%s: NULL with a length", what);
            return;
        }
        len = (uint16_t)s->len;
        c_u16(c, &len, what);
        if (s->len > 0)
            give(c, s->ptr, s->len);
    } else {
        const uint8_t *p;

        s->ptr = "";
        s->len = 0;
        c_u16(c, &len, what);
        if (c->failed)
            return;
        if (len > max) {
            fail(c, PROTO_E_TOO_LARGE, "%s: %u bytes, the limit is %" PRIu32,
                 what, (unsigned)len, max);
            return;
        }
        if (!(p = take(c, len, what)))
            return;
        s->ptr = (const char *)p;
        s->len = len;
    }
    why = str_problem((const uint8_t *)s->ptr, s->len, kind, &at);
    if (why)
        fail(c, c->writing ? PROTO_E_BAD_REQUEST : PROTO_E_BAD_FRAME,
             "%s %s (at byte %zu)", what, why, at);
}

/* A byte blob: u32 length, then the bytes. */
static void c_bytes(codec *c, proto_bytes *b, uint32_t max, const char *what)
{
    if (c->failed)
        return;
    if (c->writing) {
        if (b->len > max) {
            fail(c, PROTO_E_TOO_LARGE, "%s: %" PRIu32 " bytes, the limit is %"
                 PRIu32, what, b->len, max);
            return;
        }
        if (b->len > 0 && !b->ptr) {
            fail(c, PROTO_E_BAD_REQUEST, "%s: NULL with a length", what);
            return;
        }
        c_u32(c, &b->len, what);
        if (b->len > 0)
            give(c, b->ptr, b->len);
    } else {
        uint32_t len = 0;

        b->ptr = NULL;
        b->len = 0;
        c_u32(c, &len, what);
        if (c->failed)
            return;
        if (len > max) {
            fail(c, PROTO_E_TOO_LARGE, "%s: %" PRIu32 " bytes, the limit is %"
                 PRIu32, what, len, max);
            return;
        }
        if (!(b->ptr = take(c, len, what)))
            return;
        b->len = len;
    }
}

/* Range checks: BAD_REQUEST for a value outside [lo, hi]. */
static void want_u(codec *c, uint64_t v, uint64_t lo, uint64_t hi,
                   const char *what)
{
    if (!c->failed && (v < lo || v > hi))
        fail(c, PROTO_E_BAD_REQUEST, "%s: %" PRIu64 " is outside %" PRIu64
             " .. %" PRIu64, what, v, lo, hi);
}

static void want_i(codec *c, int64_t v, int64_t lo, int64_t hi,
                   const char *what)
{
    if (!c->failed && (v < lo || v > hi))
        fail(c, PROTO_E_BAD_REQUEST, "%s: %" PRId64 " is outside %" PRId64
             " .. %" PRId64, what, v, lo, hi);
}

/* TOO_LARGE for a size or count above its limit. */
static void want_max(codec *c, uint64_t v, uint64_t max, const char *what)
{
    if (!c->failed && v > max)
        fail(c, PROTO_E_TOO_LARGE, "%s: %" PRIu64 " exceeds the limit of %"
             PRIu64, what, v, max);
}

static void want_flags(codec *c, uint32_t v, uint32_t known, const char *what)
{
    if (!c->failed && (v & ~known))
        fail(c, PROTO_E_BAD_REQUEST, "%s: unknown bits 0x%" PRIx32, what,
             v & ~known);
}

/* Reading a count of items of at least min_item bytes each: the count must
 * fit both its limit and what is left of the payload, before any loop. */
static void want_count(codec *c, uint32_t n, uint32_t max, size_t min_item,
                       const char *what)
{
    want_max(c, n, max, what);
    if (!c->failed && !c->writing && n > (c->in_len - c->pos) / min_item)
        fail(c, PROTO_E_BAD_FRAME, "%s: %" PRIu32 " items need at least %zu "
             "bytes, %zu left", what, n, (size_t)n * min_item,
             c->in_len - c->pos);
}

static void want_job(codec *c, uint64_t id)
{
    if (!c->failed && id == 0)
        fail(c, PROTO_E_BAD_REQUEST, "job id: 0 is not a job");
}

static void want_tile_side(codec *c, uint32_t v, int zero_ok, const char *what)
{
    if (zero_ok && v == 0)
        return;
    want_u(c, v, RT_MIN_TILE, RT_MAX_TILE, what);
}

static void want_output(codec *c, uint8_t pixel, uint8_t compression)
{
    want_u(c, pixel, PROTO_PIXEL_HALF, PROTO_PIXEL_FLOAT, "pixel type");
    want_u(c, compression, 0, PROTO_COMPRESS_MAX, "compression");
}

/* --- message layouts ------------------------------------------------- */

static void visit_hello(codec *c, proto_hello *m)
{
    c_u16(c, &m->min_version, "min version");
    c_u16(c, &m->max_version, "max version");
    c_u16(c, &m->auth_method, "auth method");
    c_str(c, &m->software, PROTO_MAX_SOFTWARE, STR_LINE, "software");
    c_bytes(c, &m->credentials, PROTO_MAX_CREDENTIALS, "credentials");
    want_u(c, m->min_version, 1, UINT16_MAX, "min version");
    want_u(c, m->max_version, m->min_version, UINT16_MAX, "max version");
}

/* A user name: a line string of at most PROTO_MAX_USER bytes. */
static void c_user(codec *c, proto_str *s, const char *what)
{
    c_str(c, s, PROTO_MAX_USER, STR_LINE, what);
}

/* The range of uids: -1 for none, else what uid_t holds. */
static void want_uid(codec *c, int64_t uid, const char *what)
{
    want_i(c, uid, -1, UINT32_MAX, what);
}

/* The highest priority a message of c's version may carry. */
static int32_t max_priority(const codec *c)
{
    return c->version >= 4 ? PROTO_MAX_ADMIN_PRIORITY : PROTO_MAX_PRIORITY;
}

/* HELLO_OK is read before the version is settled: its own version field
 * says whether the identity that version 4 adds follows. */
static void visit_hello_ok(codec *c, proto_hello_ok *m)
{
    c_u16(c, &m->version, "version");
    c_str(c, &m->software, PROTO_MAX_SOFTWARE, STR_LINE, "software");
    want_u(c, m->version, 1, UINT16_MAX, "version");
    if (m->version >= 4 && !c->failed) {
        c_user(c, &m->user, "user");
        c_i64(c, &m->uid, "uid");
        c_u8(c, &m->auth, "auth");
        c_u8(c, &m->flags, "flags");
        want_uid(c, m->uid, "uid");
        want_max(c, m->auth, PROTO_OWNER_AUTH_MAX, "auth");
        want_flags(c, m->flags, PROTO_HELLO_ADMIN, "flags");
    }
}

static void visit_ping(codec *c, proto_ping *m)
{
    c_u64(c, &m->nonce, "nonce");
}

static void visit_attachments(codec *c, proto_submit *m)
{
    uint64_t total = 0;
    uint32_t i, j;

    c_u32(c, &m->nattachments, "attachment count");
    want_count(c, m->nattachments, PROTO_MAX_ATTACHMENTS, 2u + 8u,
               "attachment count");
    if (c->failed)
        return;
    for (i = 0; i < m->nattachments && !c->failed; i++) {
        proto_attachment *a = &m->attachments[i];

        snprintf(c->item, sizeof c->item, "attachments[%" PRIu32 "].", i);
        c_str(c, &a->name, PROTO_MAX_NAME, STR_PATH, "name");
        c_u64(c, &a->size, "size");
        want_max(c, a->size, PROTO_MAX_ATTACHMENT_BYTES, "size");
        want_u(c, a->size, 1, UINT64_MAX, "size");
        for (j = 0; j < i && !c->failed; j++)
            if (m->attachments[j].name.len == a->name.len &&
                memcmp(m->attachments[j].name.ptr, a->name.ptr,
                       a->name.len) == 0)
                fail(c, PROTO_E_BAD_REQUEST, "name: \"%.*s\" repeats "
                     "attachments[%" PRIu32 "]", (int)a->name.len,
                     a->name.ptr, j);
        total += a->size;   /* each <= 1 GiB: cannot overflow */
    }
    c->item[0] = '\0';
    want_max(c, total, PROTO_MAX_UPLOAD_BYTES, "attachments: total size");
}

static void visit_submit(codec *c, proto_submit *m)
{
    c_u32(c, &m->flags, "flags");
    c_i32(c, &m->priority, "priority");
    c_u64(c, &m->client_token, "client token");
    c_u32(c, &m->width, "width");
    c_u32(c, &m->height, "height");
    c_u32(c, &m->spp, "spp");
    c_i32(c, &m->depth, "depth");
    c_u32(c, &m->tile_w, "tile width");
    c_u32(c, &m->tile_h, "tile height");
    c_u8(c, &m->pixel_type, "pixel type");
    c_u8(c, &m->compression, "compression");
    c_u32(c, &m->scene_size, "scene size");
    c_str(c, &m->label, PROTO_MAX_LABEL, STR_LINE, "label");
    c_str(c, &m->scene_name, PROTO_MAX_NAME, STR_NAME, "scene name");

    /* FILES is version 2's; the server refuses it on a version 1
     * connection, where the codec cannot tell */
    want_flags(c, m->flags, PROTO_STREAM_TILES | PROTO_STREAM_PROGRESS |
               PROTO_SUBMIT_FILES, "flags");
    want_i(c, m->priority, PROTO_MIN_PRIORITY, max_priority(c), "priority");
    want_u(c, m->width, 0, RT_MAX_RESOLUTION, "width");
    want_u(c, m->height, 0, RT_MAX_RESOLUTION, "height");
    want_u(c, m->spp, 0, RT_MAX_SPP, "spp");
    want_i(c, m->depth, -1, RT_MAX_DEPTH, "depth");
    want_tile_side(c, m->tile_w, 1, "tile width");
    want_tile_side(c, m->tile_h, 1, "tile height");
    want_output(c, m->pixel_type, m->compression);
    want_max(c, m->scene_size, PROTO_MAX_SCENE_BYTES, "scene size");
    want_u(c, m->scene_size, 1, UINT32_MAX, "scene size");

    visit_attachments(c, m);
}

static void visit_data(codec *c, proto_data *m)
{
    c_u64(c, &m->offset, "offset");
    c_bytes(c, &m->bytes, PROTO_MAX_DATA_CHUNK, "bytes");
    want_u(c, m->bytes.len, 1, UINT32_MAX, "bytes: length");
    want_u(c, m->offset, 0, UPLOAD_END_MAX - m->bytes.len, "offset");
}

static void visit_attach(codec *c, proto_attach *m)
{
    c_u64(c, &m->job_id, "job id");
    c_u32(c, &m->flags, "flags");
    c_bytes(c, &m->have, PROTO_MAX_BITMAP_BYTES, "tile bitmap");
    want_job(c, m->job_id);
    want_flags(c, m->flags, PROTO_STREAM_TILES | PROTO_STREAM_PROGRESS, "flags");
}

static void visit_job_ref(codec *c, proto_job_ref *m)
{
    c_u64(c, &m->job_id, "job id");
    want_job(c, m->job_id);
}

static void visit_list(codec *c, proto_list *m)
{
    uint32_t all = 0;
    int s;

    for (s = PROTO_JOB_QUEUED; s <= PROTO_JOB_STATE_MAX; s++)
        all |= 1u << s;
    c_u32(c, &m->state_mask, "state mask");
    want_flags(c, m->state_mask, all, "state mask");
    if (c->version >= 4) {
        c_u32(c, &m->flags, "flags");
        c_u32(c, &m->limit, "limit");
        c_user(c, &m->user, "user");
        want_flags(c, m->flags, PROTO_LIST_MINE, "flags");
        want_max(c, m->limit, PROTO_MAX_LIST_JOBS, "limit");
    }
}

static void visit_set_priority(codec *c, proto_set_priority *m)
{
    c_u64(c, &m->job_id, "job id");
    c_i32(c, &m->priority, "priority");
    want_job(c, m->job_id);
    want_i(c, m->priority, PROTO_MIN_PRIORITY, max_priority(c), "priority");
}

static void visit_error(codec *c, proto_error *m)
{
    c_u64(c, &m->job_id, "job id");
    c_u16(c, &m->code, "code");
    c_u8(c, &m->fatal, "fatal");
    c_str(c, &m->message, PROTO_MAX_MESSAGE, STR_TEXT, "message");
    /* Unknown codes are accepted: a newer server may add some. */
    want_u(c, m->code, 1, UINT16_MAX, "code");
    want_u(c, m->fatal, 0, 1, "fatal");
}

static void visit_ready(codec *c, proto_ready *m)
{
    c_u64(c, &m->upload_bytes, "upload bytes");
    want_u(c, m->upload_bytes, 1, UPLOAD_END_MAX, "upload bytes");
}

static void visit_accepted(codec *c, proto_accepted *m)
{
    c_u64(c, &m->job_id, "job id");
    c_u32(c, &m->flags, "flags");
    c_u32(c, &m->queue_pos, "queue position");
    want_job(c, m->job_id);
    want_flags(c, m->flags, PROTO_ACCEPTED_EXISTING, "flags");
}

static void visit_image_info(codec *c, proto_image_info *m)
{
    c_u64(c, &m->job_id, "job id");
    c_u32(c, &m->width, "width");
    c_u32(c, &m->height, "height");
    c_u32(c, &m->tile_w, "tile width");
    c_u32(c, &m->tile_h, "tile height");
    c_u32(c, &m->tiles_x, "tiles across");
    c_u32(c, &m->tiles_y, "tiles down");
    c_u32(c, &m->spp, "spp");
    c_u32(c, &m->depth, "depth");
    c_u8(c, &m->pixel_type, "pixel type");
    c_u8(c, &m->compression, "compression");
    c_u8(c, &m->channels, "channels");

    want_job(c, m->job_id);
    want_u(c, m->width, 1, RT_MAX_RESOLUTION, "width");
    want_u(c, m->height, 1, RT_MAX_RESOLUTION, "height");
    want_tile_side(c, m->tile_w, 0, "tile width");
    want_tile_side(c, m->tile_h, 0, "tile height");
    if (c->failed)
        return;
    want_u(c, m->tiles_x, proto_tiles_across(m->width, m->tile_w),
           proto_tiles_across(m->width, m->tile_w), "tiles across");
    want_u(c, m->tiles_y, proto_tiles_across(m->height, m->tile_h),
           proto_tiles_across(m->height, m->tile_h), "tiles down");
    want_u(c, m->spp, 1, RT_MAX_SPP, "spp");
    want_u(c, m->depth, 0, RT_MAX_DEPTH, "depth");
    want_output(c, m->pixel_type, m->compression);
    want_u(c, m->channels, PROTO_CHANNELS, PROTO_CHANNELS, "channels");
}

static void visit_tile(codec *c, proto_tile *m)
{
    c_u64(c, &m->job_id, "job id");
    c_u32(c, &m->tx, "tile x");
    c_u32(c, &m->ty, "tile y");
    c_bytes(c, &m->chunk, PROTO_MAX_TILE_BYTES, "chunk");
    want_job(c, m->job_id);
    want_u(c, m->tx, 0, PROTO_MAX_TILES_ACROSS - 1, "tile x");
    want_u(c, m->ty, 0, PROTO_MAX_TILES_ACROSS - 1, "tile y");
    want_u(c, m->chunk.len, 1, UINT32_MAX, "chunk: length");
}

/* A job state: any (lo QUEUED), or a final one (lo DONE: END). */
static void want_state(codec *c, uint8_t state, uint8_t lo, const char *what)
{
    want_u(c, state, lo, lo == PROTO_JOB_DONE ? PROTO_JOB_CANCELLED :
           PROTO_JOB_STATE_MAX, what);
}

static void want_tiles(codec *c, uint32_t done, uint32_t total)
{
    want_u(c, total, 0, PROTO_MAX_TILES, "tiles total");
    want_u(c, done, 0, total, "tiles done");
}

static void visit_progress(codec *c, proto_progress *m)
{
    c_u64(c, &m->job_id, "job id");
    c_u32(c, &m->tiles_done, "tiles done");
    c_u32(c, &m->tiles_total, "tiles total");
    c_u64(c, &m->rays, "rays");
    c_u64(c, &m->elapsed_ms, "elapsed");
    c_i64(c, &m->eta_ms, "remaining");
    c_u32(c, &m->queue_pos, "queue position");
    c_u8(c, &m->state, "state");
    want_job(c, m->job_id);
    want_tiles(c, m->tiles_done, m->tiles_total);
    want_i(c, m->eta_ms, -1, INT64_MAX, "remaining");
    want_state(c, m->state, PROTO_JOB_QUEUED, "state");
}

static void visit_end(codec *c, proto_end *m)
{
    c_u64(c, &m->job_id, "job id");
    c_u64(c, &m->rays, "rays");
    c_u64(c, &m->elapsed_ms, "elapsed");
    c_u8(c, &m->state, "state");
    c_str(c, &m->message, PROTO_MAX_MESSAGE, STR_TEXT, "message");
    want_job(c, m->job_id);
    want_state(c, m->state, PROTO_JOB_DONE, "state");
}

static void visit_job_info(codec *c, proto_job_info *m)
{
    c_u64(c, &m->job_id, "job id");
    c_i32(c, &m->priority, "priority");
    c_u32(c, &m->tiles_done, "tiles done");
    c_u32(c, &m->tiles_total, "tiles total");
    c_u32(c, &m->width, "width");
    c_u32(c, &m->height, "height");
    c_u32(c, &m->spp, "spp");
    c_u32(c, &m->queue_pos, "queue position");
    c_u64(c, &m->rays, "rays");
    c_i64(c, &m->submitted_ms, "submitted");
    c_i64(c, &m->started_ms, "started");
    c_i64(c, &m->finished_ms, "finished");
    c_u64(c, &m->elapsed_ms, "elapsed");
    c_i64(c, &m->eta_ms, "remaining");
    c_u8(c, &m->state, "state");
    c_str(c, &m->label, PROTO_MAX_LABEL, STR_LINE, "label");
    c_str(c, &m->scene_name, PROTO_MAX_NAME, STR_NAME, "scene name");
    c_str(c, &m->message, PROTO_MAX_MESSAGE, STR_TEXT, "message");
    if (c->version >= 4) {
        c_user(c, &m->owner, "owner");
        c_i64(c, &m->owner_uid, "owner uid");
        c_u8(c, &m->owner_auth, "owner auth");
        c_u8(c, &m->flags, "flags");
        want_uid(c, m->owner_uid, "owner uid");
        want_max(c, m->owner_auth, PROTO_OWNER_AUTH_MAX, "owner auth");
        want_flags(c, m->flags, PROTO_JOB_HIDDEN, "flags");
    }

    want_job(c, m->job_id);
    want_i(c, m->priority, PROTO_MIN_PRIORITY, max_priority(c), "priority");
    want_tiles(c, m->tiles_done, m->tiles_total);
    want_u(c, m->width, 1, RT_MAX_RESOLUTION, "width");
    want_u(c, m->height, 1, RT_MAX_RESOLUTION, "height");
    want_u(c, m->spp, 1, RT_MAX_SPP, "spp");
    want_i(c, m->submitted_ms, 0, INT64_MAX, "submitted");
    want_i(c, m->started_ms, 0, INT64_MAX, "started");
    want_i(c, m->finished_ms, 0, INT64_MAX, "finished");
    want_i(c, m->eta_ms, -1, INT64_MAX, "remaining");
    want_state(c, m->state, PROTO_JOB_QUEUED, "state");
}

static void visit_status_reply(codec *c, proto_status_reply *m)
{
    visit_job_info(c, &m->job);
    if (c->version >= 4) {
        c_u32(c, &m->host_flags, "host flags");
        want_flags(c, m->host_flags, PROTO_HOST_PAUSED | PROTO_HOST_DRAINING,
                   "host flags");
    }
}

static void visit_list_reply(codec *c, proto_list_reply *m)
{
    uint32_t i;
    size_t start, cursor;

    c_u32(c, &m->total, "total");
    c_u32(c, &m->count, "count");
    if (c->version >= 4) {
        c_u32(c, &m->host_flags, "host flags");
        want_flags(c, m->host_flags, PROTO_HOST_PAUSED | PROTO_HOST_DRAINING,
                   "host flags");
    }
    want_count(c, m->count, PROTO_MAX_LIST_JOBS, JOB_INFO_MIN, "count");
    want_u(c, m->count, 0, m->total, "count");
    if (c->failed)
        return;
    if (c->writing && m->count > 0 && !m->jobs && !m->records.ptr) {
        fail(c, PROTO_E_BAD_REQUEST, "jobs: NULL with a count");
        return;
    }
    start = c->pos;
    cursor = 0;
    for (i = 0; i < m->count && !c->failed; i++) {
        proto_job_info scratch;

        snprintf(c->item, sizeof c->item, "jobs[%" PRIu32 "].", i);
        memset(&scratch, 0, sizeof scratch);
        if (c->writing && m->jobs)
            scratch = m->jobs[i];
        else if (c->writing && proto_list_job(m, &cursor, &scratch) != 1) {
            /* Re-encoding a decoded reply: its records must hold count. */
            fail(c, PROTO_E_BAD_REQUEST, "records: fewer than count");
            break;
        }
        visit_job_info(c, &scratch);
    }
    c->item[0] = '\0';
    if (!c->writing && !c->failed) {
        m->jobs = NULL;
        m->version = c->version;
        m->records.ptr = c->in + start;
        m->records.len = (uint32_t)(c->pos - start);
    }
}

static void visit_ok(codec *c, proto_ok *m)
{
    c_u64(c, &m->job_id, "job id");
    c_u8(c, &m->state, "state");
    want_job(c, m->job_id);
    want_state(c, m->state, PROTO_JOB_QUEUED, "state");
}

static void visit_admin(codec *c, proto_admin *m)
{
    c_u8(c, &m->op, "op");
    want_u(c, m->op, 1, PROTO_ADMIN_OP_MAX, "op");
}

static void visit_admin_reply(codec *c, proto_admin_reply *m)
{
    c_u32(c, &m->host_flags, "host flags");
    c_u32(c, &m->workers, "workers");
    c_u32(c, &m->busy, "busy");
    c_u32(c, &m->queued, "queued");
    c_u32(c, &m->running, "running");
    c_u32(c, &m->blocked, "blocked");
    c_u32(c, &m->done, "done");
    c_u32(c, &m->failed, "failed");
    c_u32(c, &m->cancelled, "cancelled");
    c_u32(c, &m->connections, "connections");
    c_u32(c, &m->users, "users");
    c_u64(c, &m->uptime_ms, "uptime");
    c_u64(c, &m->tiles_rendered, "tiles rendered");
    c_u64(c, &m->rays, "rays");
    c_str(c, &m->software, PROTO_MAX_SOFTWARE, STR_LINE, "software");
    want_flags(c, m->host_flags, PROTO_HOST_PAUSED | PROTO_HOST_DRAINING,
               "host flags");
    want_u(c, m->busy, 0, m->workers, "busy");
}

static void visit_usage(codec *c, proto_usage *m)
{
    c_u32(c, &m->flags, "flags");
    c_i64(c, &m->since_ms, "since");
    c_i64(c, &m->until_ms, "until");
    c_u32(c, &m->limit, "limit");
    c_user(c, &m->user, "user");
    want_flags(c, m->flags, PROTO_USAGE_JOBS | PROTO_USAGE_ALL, "flags");
    want_i(c, m->since_ms, 0, INT64_MAX, "since");
    want_i(c, m->until_ms, 0, INT64_MAX, "until");
    if (!c->failed && m->since_ms && m->until_ms && m->until_ms <= m->since_ms)
        fail(c, PROTO_E_BAD_REQUEST, "until: %" PRId64 " is not after since %"
             PRId64 " (an empty window)", m->until_ms, m->since_ms);
    want_max(c, m->limit, PROTO_MAX_USAGE_RECORDS, "limit");
    if (!c->failed && (m->flags & PROTO_USAGE_ALL) && m->user.len)
        fail(c, PROTO_E_BAD_REQUEST, "user: \"%.*s\" with the ALL flag (one "
             "or the other)", (int)m->user.len, m->user.ptr);
}

/* A Unix time of a record: 0 (not yet) or later. */
static void want_time(codec *c, int64_t v, const char *what)
{
    want_i(c, v, 0, INT64_MAX, what);
}

/* One user's totals; half_life_s is the reply's (0: no decayed usage). */
static void visit_usage_user(codec *c, proto_usage_user *u, uint32_t half_life_s)
{
    c_u32(c, &u->jobs, "jobs");
    c_u32(c, &u->done, "done");
    c_u32(c, &u->failed, "failed");
    c_u32(c, &u->cancelled, "cancelled");
    c_u64(c, &u->render_ms, "render time");
    c_u64(c, &u->rays, "rays");
    c_u64(c, &u->tiles, "tiles");
    c_u64(c, &u->pixel_samples, "pixel samples");
    c_u64(c, &u->bytes, "bytes");
    c_i64(c, &u->first_ms, "first");
    c_i64(c, &u->last_ms, "last");
    c_u64(c, &u->decayed_ms, "decayed usage");
    c_u32(c, &u->share_ppm, "share");
    c_i64(c, &u->uid, "uid");
    c_user(c, &u->user, "user");
    want_u(c, (uint64_t)u->done + u->failed + u->cancelled, 0, u->jobs,
           "done + failed + cancelled");
    want_time(c, u->first_ms, "first");
    want_time(c, u->last_ms, "last");
    want_u(c, u->share_ppm, 0, 1000000, "share");
    if (!c->failed && !half_life_s && (u->decayed_ms || u->share_ppm))
        fail(c, PROTO_E_BAD_REQUEST, "decayed usage or share without a "
             "half-life (both must be 0)");
    want_uid(c, u->uid, "uid");
    want_u(c, u->user.len, 1, PROTO_MAX_USER, "user: length");
}

static void visit_usage_job(codec *c, proto_usage_job *j)
{
    c_u64(c, &j->job_id, "job id");
    c_i64(c, &j->submitted_ms, "submitted");
    c_i64(c, &j->started_ms, "started");
    c_i64(c, &j->ended_ms, "ended");
    c_u8(c, &j->outcome, "outcome");
    c_u64(c, &j->render_ms, "render time");
    c_u64(c, &j->rays, "rays");
    c_u64(c, &j->tiles, "tiles");
    c_u64(c, &j->pixel_samples, "pixel samples");
    c_u64(c, &j->bytes, "bytes");
    c_i64(c, &j->owner_uid, "owner uid");
    c_u8(c, &j->owner_auth, "owner auth");
    c_user(c, &j->owner, "owner");
    want_job(c, j->job_id);
    want_time(c, j->submitted_ms, "submitted");
    want_time(c, j->started_ms, "started");
    want_time(c, j->ended_ms, "ended");
    if (!c->failed && j->outcome != 0)
        want_state(c, j->outcome, PROTO_JOB_DONE, "outcome");
    want_uid(c, j->owner_uid, "owner uid");
    want_max(c, j->owner_auth, PROTO_OWNER_AUTH_MAX, "owner auth");
    want_u(c, j->owner.len, 1, PROTO_MAX_USER, "owner: length");
}

static int usage_next(const proto_usage_reply *r, size_t *cursor, int jobs,
                      proto_usage_user *u, proto_usage_job *j);

static void visit_usage_reply(codec *c, proto_usage_reply *m)
{
    int jobs;
    uint32_t i;
    size_t start, cursor;

    c_u32(c, &m->flags, "flags");
    c_i64(c, &m->now_ms, "now");
    c_u32(c, &m->half_life_s, "half-life");
    c_u32(c, &m->count, "count");
    want_flags(c, m->flags, PROTO_USAGE_JOBS | PROTO_USAGE_MORE, "flags");
    want_time(c, m->now_ms, "now");
    jobs = (m->flags & PROTO_USAGE_JOBS) != 0;
    want_count(c, m->count, PROTO_MAX_USAGE_RECORDS,
               jobs ? USAGE_JOB_MIN : USAGE_USER_MIN, "count");
    if (c->failed)
        return;
    if (c->writing && m->count > 0 && !(jobs ? (const void *)m->jobs :
                                        (const void *)m->users) && !m->records.ptr) {
        fail(c, PROTO_E_BAD_REQUEST, "%s: NULL with a count", jobs ? "jobs" : "users");
        return;
    }
    start = c->pos;
    cursor = 0;
    for (i = 0; i < m->count && !c->failed; i++) {
        proto_usage_user u;
        proto_usage_job j;

        snprintf(c->item, sizeof c->item, "%s[%" PRIu32 "].",
                 jobs ? "jobs" : "users", i);
        memset(&u, 0, sizeof u);
        memset(&j, 0, sizeof j);
        if (c->writing && jobs && m->jobs)
            j = m->jobs[i];
        else if (c->writing && !jobs && m->users)
            u = m->users[i];
        else if (c->writing && !usage_next(m, &cursor, jobs, &u, &j)) {
            /* Re-encoding a decoded reply: its records must hold count. */
            fail(c, PROTO_E_BAD_REQUEST, "records: fewer than count");
            break;
        }
        if (jobs)
            visit_usage_job(c, &j);
        else
            visit_usage_user(c, &u, m->half_life_s);
    }
    c->item[0] = '\0';
    if (!c->writing && !c->failed) {
        m->users = NULL;
        m->jobs = NULL;
        m->version = c->version;
        m->records.ptr = c->in + start;
        m->records.len = (uint32_t)(c->pos - start);
    }
}

/* Walks the payload of m->type in either direction. */
static void visit(codec *c, proto_msg *m)
{
    switch (m->type) {
    case PROTO_HELLO:           visit_hello(c, &m->u.hello); break;
    case PROTO_PING:            visit_ping(c, &m->u.ping); break;
    case PROTO_SUBMIT:          visit_submit(c, &m->u.submit); break;
    case PROTO_DATA:            visit_data(c, &m->u.data); break;
    case PROTO_SUBMIT_END:      break;
    case PROTO_ATTACH:          visit_attach(c, &m->u.attach); break;
    case PROTO_STATUS:          visit_job_ref(c, &m->u.job); break;
    case PROTO_LIST:            visit_list(c, &m->u.list); break;
    case PROTO_CANCEL:          visit_job_ref(c, &m->u.job); break;
    case PROTO_SET_PRIORITY:    visit_set_priority(c, &m->u.set_priority); break;
    case PROTO_ERROR:           visit_error(c, &m->u.error); break;
    case PROTO_HELLO_OK:        visit_hello_ok(c, &m->u.hello_ok); break;
    case PROTO_PONG:            visit_ping(c, &m->u.ping); break;
    case PROTO_READY:           visit_ready(c, &m->u.ready); break;
    case PROTO_ACCEPTED:        visit_accepted(c, &m->u.accepted); break;
    case PROTO_IMAGE_INFO:      visit_image_info(c, &m->u.image_info); break;
    case PROTO_TILE:            visit_tile(c, &m->u.tile); break;
    case PROTO_PROGRESS:        visit_progress(c, &m->u.progress); break;
    case PROTO_END:             visit_end(c, &m->u.end); break;
    case PROTO_STATUS_REPLY:    visit_status_reply(c, &m->u.status); break;
    case PROTO_LIST_REPLY:      visit_list_reply(c, &m->u.list_reply); break;
    case PROTO_OK:              visit_ok(c, &m->u.ok); break;
    case PROTO_ADMIN:           visit_admin(c, &m->u.admin); break;
    case PROTO_ADMIN_REPLY:     visit_admin_reply(c, &m->u.admin_reply); break;
    case PROTO_USAGE:           visit_usage(c, &m->u.usage); break;
    case PROTO_USAGE_REPLY:     visit_usage_reply(c, &m->u.usage_reply); break;
    default:
        fail(c, PROTO_E_UNKNOWN_TYPE, "unknown message type 0x%04x", m->type);
        break;
    }
}

/* --- entry points ---------------------------------------------------- */

/* The type's entry, or NULL when version does not define it. */
static const struct type_info *type_in(uint16_t type, uint16_t version)
{
    const struct type_info *t = type_find(type);
    return t && t->since <= version ? t : NULL;
}

static void unknown_type(uint16_t type, uint16_t version, proto_err *err)
{
    const struct type_info *t = type_find(type);
    if (t)
        proto_err_set(err, PROTO_E_UNKNOWN_TYPE, "%s is protocol version %u's; "
                      "this connection speaks version %u", t->name, t->since,
                      version);
    else
        proto_err_set(err, PROTO_E_UNKNOWN_TYPE, "unknown message type 0x%04x",
                      type);
}

int proto_decode(const proto_header *h, const uint8_t *payload,
                 uint16_t version, proto_msg *m, proto_err *err)
{
    if (version == 0)
        version = PROTO_VERSION;
    const struct type_info *t = type_in(h->type, version);
    codec c;

    memset(m, 0, sizeof *m);
    m->type = h->type;
    m->tag = h->tag;
    m->version = version;
    if (!t) {
        unknown_type(h->type, version, err);
        return -1;
    }
    if (h->len > t->max_len) {
        proto_err_set(err, PROTO_E_TOO_LARGE, "%s payload of %" PRIu32
                      " bytes exceeds the limit of %" PRIu32, t->name, h->len,
                      t->max_len);
        if (err)
            err->fatal = 1;
        return -1;
    }
    if (h->len > 0 && !payload) {
        proto_err_set(err, PROTO_E_INTERNAL, "%s: no payload buffer", t->name);
        return -1;
    }
    memset(&c, 0, sizeof c);
    c.in = payload;
    c.in_len = h->len;
    c.err = err;
    c.version = version;
    c.msg_name = t->name;
    visit(&c, m);
    if (!c.failed && c.pos != c.in_len && !t->extensible)
        fail(&c, PROTO_E_BAD_FRAME, "%zu unexpected bytes after the last field",
             c.in_len - c.pos);
    if (c.failed) {
        /* Payload errors leave the stream in step, but a peer that sends
         * malformed frames is not trusted further. */
        if (err && err->code == PROTO_E_BAD_FRAME)
            err->fatal = 1;
        return -1;
    }
    return 0;
}

int proto_frame_decode(const uint8_t *buf, size_t avail, uint16_t version,
                       proto_msg *m, size_t *used, proto_err *err)
{
    proto_header h;

    if (avail < PROTO_HEADER_SIZE) {
        *used = PROTO_HEADER_SIZE;
        return 0;
    }
    if (proto_header_parse(buf, &h, err) < 0)
        return -1;
    *used = PROTO_HEADER_SIZE + (size_t)h.len;
    if (avail - PROTO_HEADER_SIZE < h.len)
        return 0;
    if (proto_decode(&h, buf + PROTO_HEADER_SIZE, version, m, err) < 0)
        return -1;
    return 1;
}

int proto_list_job(const proto_list_reply *r, size_t *cursor,
                   proto_job_info *out)
{
    codec c;

    if (!r->records.ptr || *cursor >= r->records.len)
        return 0;
    memset(&c, 0, sizeof c);
    memset(out, 0, sizeof *out);
    c.in = r->records.ptr;
    c.in_len = r->records.len;
    c.pos = *cursor;
    c.version = r->version ? r->version : PROTO_VERSION;
    c.msg_name = "LIST_REPLY";
    visit_job_info(&c, out);
    if (c.failed)
        return 0;
    *cursor = c.pos;
    return 1;
}

/* The next record of a decoded USAGE_REPLY of the kind jobs says, into u
 * or j: 1, or 0 at the end (or when the reply holds the other kind). */
static int usage_next(const proto_usage_reply *r, size_t *cursor, int jobs,
                      proto_usage_user *u, proto_usage_job *j)
{
    codec c;

    if (!r->records.ptr || *cursor >= r->records.len ||
        jobs != ((r->flags & PROTO_USAGE_JOBS) != 0))
        return 0;
    memset(&c, 0, sizeof c);
    c.in = r->records.ptr;
    c.in_len = r->records.len;
    c.pos = *cursor;
    c.version = r->version ? r->version : PROTO_VERSION;
    c.msg_name = "USAGE_REPLY";
    if (jobs) {
        memset(j, 0, sizeof *j);
        visit_usage_job(&c, j);
    } else {
        memset(u, 0, sizeof *u);
        visit_usage_user(&c, u, r->half_life_s);
    }
    if (c.failed)
        return 0;
    *cursor = c.pos;
    return 1;
}

int proto_usage_next_user(const proto_usage_reply *r, size_t *cursor,
                          proto_usage_user *out)
{
    proto_usage_job unused;
    return usage_next(r, cursor, 0, out, &unused);
}

int proto_usage_next_job(const proto_usage_reply *r, size_t *cursor,
                         proto_usage_job *out)
{
    proto_usage_user unused;
    return usage_next(r, cursor, 1, &unused, out);
}

int proto_encode(proto_buf *b, const proto_msg *m, proto_err *err)
{
    uint16_t version = m->version ? m->version : PROTO_VERSION;
    const struct type_info *t = type_in(m->type, version);
    size_t start = proto_buf_size(b), len;
    uint8_t hdr[PROTO_HEADER_SIZE];
    proto_header h;
    proto_msg copy;
    codec c;

    if (!t) {
        unknown_type(m->type, version, err);
        return -1;
    }
    h.type = m->type;
    h.flags = 0;
    h.len = 0;
    h.tag = m->tag;
    proto_header_write(hdr, &h);

    memset(&c, 0, sizeof c);
    c.writing = 1;
    c.out = b;
    c.err = err;
    c.version = version;
    c.msg_name = t->name;
    copy = *m;          /* the visitor takes a mutable message */
    give(&c, hdr, sizeof hdr);
    visit(&c, &copy);
    len = proto_buf_size(b) - start - PROTO_HEADER_SIZE;
    if (!c.failed && len > t->max_len)
        fail(&c, PROTO_E_TOO_LARGE, "payload of %zu bytes exceeds the limit "
             "of %" PRIu32, len, t->max_len);
    if (c.failed) {
        b->len = b->off + start;       /* drop the partial frame */
        return -1;
    }
    put_le(b->data + b->off + start + 8, len, 4);
    return 0;
}

/* --- tiles ----------------------------------------------------------- */

uint32_t proto_tiles_across(uint32_t size, uint32_t tile)
{
    return tile ? (uint32_t)(((uint64_t)size + tile - 1) / tile) : 0;
}

size_t proto_bitmap_bytes(uint32_t ntiles)
{
    return ((size_t)ntiles + 7) / 8;
}

const char *proto_label_problem(const char *s)
{
    size_t n = strlen(s), at;
    if (n > PROTO_MAX_LABEL)
        return "is longer than 256 bytes";
    return str_problem((const uint8_t *)s, n, STR_LINE, &at);
}

int proto_bitmap_get(const uint8_t *bm, size_t len, uint32_t i)
{
    if (!bm || i / 8 >= len)
        return 0;
    return (bm[i / 8] >> (i % 8)) & 1;
}

void proto_bitmap_set(uint8_t *bm, size_t len, uint32_t i)
{
    assert(i / 8 < len);
    if (i / 8 < len)
        bm[i / 8] |= (uint8_t)(1u << (i % 8));
}

int proto_attach_check(const proto_attach *a, uint32_t ntiles, proto_err *err)
{
    size_t want = proto_bitmap_bytes(ntiles), i;

    if (a->have.len == 0)
        return 0;
    if (a->have.len != want) {
        proto_err_set(err, PROTO_E_BAD_REQUEST, "ATTACH: tile bitmap of %"
                      PRIu32 " bytes, job %" PRIu64 " has %" PRIu32
                      " tiles and needs %zu", a->have.len, a->job_id, ntiles,
                      want);
        return -1;
    }
    for (i = ntiles; i < want * 8; i++)
        if (proto_bitmap_get(a->have.ptr, a->have.len, (uint32_t)i)) {
            proto_err_set(err, PROTO_E_BAD_REQUEST, "ATTACH: tile bitmap sets "
                          "bit %zu, past the last tile %" PRIu32, i,
                          ntiles - 1);
            return -1;
        }
    return 0;
}

int proto_tile_check(const proto_image_info *ii, const proto_tile *t,
                     proto_err *err)
{
    uint64_t w, h, raw;

    if (t->job_id != ii->job_id) {
        proto_err_set(err, PROTO_E_BAD_REQUEST, "TILE: job %" PRIu64
                      " on the stream of job %" PRIu64, t->job_id, ii->job_id);
        return -1;
    }
    if (t->tx >= ii->tiles_x || t->ty >= ii->tiles_y) {
        proto_err_set(err, PROTO_E_BAD_REQUEST, "TILE: tile (%" PRIu32 ", %"
                      PRIu32 ") outside the %" PRIu32 " x %" PRIu32 " grid",
                      t->tx, t->ty, ii->tiles_x, ii->tiles_y);
        return -1;
    }
    /* Edge tiles are cut at the image border. */
    w = ii->width - (uint64_t)t->tx * ii->tile_w;
    h = ii->height - (uint64_t)t->ty * ii->tile_h;
    if (w > ii->tile_w)
        w = ii->tile_w;
    if (h > ii->tile_h)
        h = ii->tile_h;
    raw = w * h * PROTO_CHANNELS * (ii->pixel_type == PROTO_PIXEL_HALF ? 2 : 4);
    if (t->chunk.len > raw) {
        proto_err_set(err, PROTO_E_BAD_REQUEST, "TILE: chunk of %" PRIu32
                      " bytes for tile (%" PRIu32 ", %" PRIu32 ") whose raw "
                      "pixels take %" PRIu64, t->chunk.len, t->tx, t->ty, raw);
        return -1;
    }
    return 0;
}
