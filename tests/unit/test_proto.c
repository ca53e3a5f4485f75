/*
 * test_proto.c -- unit tests of the TSRP codec (proto/proto.c).
 *
 * Two halves. Round trips: every message type encodes, decodes to the same
 * fields and re-encodes to the same bytes; a few frames are compared with
 * bytes written by hand from PROTOCOL.md, so the spec and the code agree.
 * Abuse: truncation at every length, lying length fields, bad magic, unknown
 * types, strings and counts that overrun the payload, bad values, and a few
 * thousand pseudo-random and mutated frames. None may crash (run it under
 * ASan and UBSan) and each must fail with a code and a message. Payloads
 * are always copied into exactly-sized heap blocks so that ASan sees any
 * read past the end.
 */
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

#include "proto/proto.h"
#include "tests/test.h"

/* --- helpers --------------------------------------------------------- */

static uint64_t rng_state = 0x9e3779b97f4a7c15ull;

static uint64_t rng(void)
{
    /* xorshift64*: deterministic, so a failure reproduces. */
    rng_state ^= rng_state >> 12;
    rng_state ^= rng_state << 25;
    rng_state ^= rng_state >> 27;
    return rng_state * 0x2545f4914f6cdd1dull;
}

static const uint16_t all_types[] = {
    PROTO_HELLO, PROTO_PING, PROTO_SUBMIT, PROTO_DATA, PROTO_SUBMIT_END,
    PROTO_ATTACH, PROTO_STATUS, PROTO_LIST, PROTO_CANCEL, PROTO_SET_PRIORITY,
    PROTO_ERROR, PROTO_HELLO_OK, PROTO_PONG, PROTO_READY, PROTO_ACCEPTED,
    PROTO_IMAGE_INFO, PROTO_TILE, PROTO_PROGRESS, PROTO_END,
    PROTO_STATUS_REPLY, PROTO_LIST_REPLY, PROTO_OK,
};
#define NTYPES (sizeof all_types / sizeof all_types[0])

static const uint8_t creds[] = { 1, 2, 3, 0, 255 };
static const uint8_t chunk[] = { 0x78, 0x9c, 0, 1, 2, 3, 4, 5, 6, 7, 0xff };
static const uint8_t have[] = { 0x05, 0x01 };       /* tiles 0, 2 and 8 */

static proto_job_info sample_job(uint64_t id)
{
    proto_job_info j;

    memset(&j, 0, sizeof j);
    j.job_id = id;
    j.priority = -7;
    j.tiles_done = 12;
    j.tiles_total = 40;
    j.width = 640;
    j.height = 360;
    j.spp = 16;
    j.queue_pos = 0;
    j.rays = 123456789012ull;
    j.submitted_ms = 1700000000123ll;
    j.started_ms = 1700000001000ll;
    j.finished_ms = 0;
    j.elapsed_ms = 4567;
    j.eta_ms = -1;
    j.state = PROTO_JOB_RUNNING;
    j.label = proto_str_from("fig 1 \xc3\xa9t\xc3\xa9");    /* UTF-8 */
    j.scene_name = proto_str_from("fig1.json");
    j.message = proto_str_from("");
    return j;
}

static proto_job_info list_jobs[3];

/* A representative, valid message of each type. */
static void sample(uint16_t type, proto_msg *m)
{
    memset(m, 0, sizeof *m);
    m->type = type;
    m->tag = 0x01020304u + type;
    switch (type) {
    case PROTO_HELLO:
        m->u.hello.min_version = 1;
        m->u.hello.max_version = 3;
        m->u.hello.auth_method = PROTO_AUTH_NONE;
        m->u.hello.software = proto_str_from("tessera 0.1.0");
        m->u.hello.credentials.ptr = creds;
        m->u.hello.credentials.len = sizeof creds;
        break;
    case PROTO_PING:
    case PROTO_PONG:
        m->u.ping.nonce = 0xfedcba9876543210ull;
        break;
    case PROTO_SUBMIT: {
        proto_submit *s = &m->u.submit;

        s->flags = PROTO_STREAM_TILES | PROTO_STREAM_PROGRESS;
        s->priority = 42;
        s->client_token = 0x1122334455667788ull;
        s->width = 1920;
        s->height = 1080;
        s->spp = 64;
        s->depth = -1;
        s->tile_w = 64;
        s->tile_h = 32;
        s->pixel_type = PROTO_PIXEL_HALF;
        s->compression = PROTO_COMPRESS_PIZ;
        s->scene_size = 12345;
        s->label = proto_str_from("teapot test");
        s->scene_name = proto_str_from("teapot.json");
        s->nattachments = 2;
        s->attachments[0].name = proto_str_from("teapot.tmsh");
        s->attachments[0].size = 1000000;
        s->attachments[1].name = proto_str_from("floor.tmsh");
        s->attachments[1].size = 3;
        break;
    }
    case PROTO_DATA:
        m->u.data.offset = 4096;
        m->u.data.bytes.ptr = chunk;
        m->u.data.bytes.len = sizeof chunk;
        break;
    case PROTO_SUBMIT_END:
        break;
    case PROTO_ATTACH:
        m->u.attach.job_id = 77;
        m->u.attach.flags = PROTO_STREAM_TILES;
        m->u.attach.have.ptr = have;
        m->u.attach.have.len = sizeof have;
        break;
    case PROTO_STATUS:
    case PROTO_CANCEL:
        m->u.job.job_id = 0x100000001ull;
        break;
    case PROTO_LIST:
        m->u.list.state_mask = (1u << PROTO_JOB_QUEUED) | (1u << PROTO_JOB_RUNNING);
        break;
    case PROTO_SET_PRIORITY:
        m->u.set_priority.job_id = 5;
        m->u.set_priority.priority = PROTO_MIN_PRIORITY;
        break;
    case PROTO_ERROR:
        m->u.error.job_id = 0;
        m->u.error.code = PROTO_E_BAD_SCENE;
        m->u.error.fatal = 0;
        m->u.error.message = proto_str_from(
            "fig1.json:41:17: objects[3].radius: expected a number > 0, got -1");
        break;
    case PROTO_HELLO_OK:
        m->u.hello_ok.version = 1;
        m->u.hello_ok.software = proto_str_from("tesserad 0.1.0");
        break;
    case PROTO_READY:
        m->u.ready.upload_bytes = 1012348;
        break;
    case PROTO_ACCEPTED:
        m->u.accepted.job_id = 9;
        m->u.accepted.flags = PROTO_ACCEPTED_EXISTING;
        m->u.accepted.queue_pos = 3;
        break;
    case PROTO_IMAGE_INFO: {
        proto_image_info *ii = &m->u.image_info;

        ii->job_id = 9;
        ii->width = 100;
        ii->height = 50;
        ii->tile_w = 32;
        ii->tile_h = 16;
        ii->tiles_x = 4;
        ii->tiles_y = 4;
        ii->spp = 8;
        ii->depth = 4;
        ii->pixel_type = PROTO_PIXEL_FLOAT;
        ii->compression = PROTO_COMPRESS_ZIP;
        ii->channels = PROTO_CHANNELS;
        break;
    }
    case PROTO_TILE:
        m->u.tile.job_id = 9;
        m->u.tile.tx = 3;
        m->u.tile.ty = 2;
        m->u.tile.chunk.ptr = chunk;
        m->u.tile.chunk.len = sizeof chunk;
        break;
    case PROTO_PROGRESS: {
        proto_progress *p = &m->u.progress;

        p->job_id = 9;
        p->tiles_done = 5;
        p->tiles_total = 16;
        p->rays = 1ull << 40;
        p->elapsed_ms = 1500;
        p->eta_ms = 3300;
        p->queue_pos = 0;
        p->state = PROTO_JOB_RUNNING;
        break;
    }
    case PROTO_END:
        m->u.end.job_id = 9;
        m->u.end.rays = 99;
        m->u.end.elapsed_ms = 2000;
        m->u.end.state = PROTO_JOB_FAILED;
        m->u.end.message = proto_str_from("out of memory\n\tin BVH build");
        break;
    case PROTO_STATUS_REPLY:
        m->u.status = sample_job(9);
        break;
    case PROTO_LIST_REPLY:
        list_jobs[0] = sample_job(1);
        list_jobs[1] = sample_job(2);
        list_jobs[1].state = PROTO_JOB_FAILED;
        list_jobs[1].message = proto_str_from("objects[0]: unknown key \"radus\"");
        list_jobs[2] = sample_job(3);
        list_jobs[2].label = proto_str_from("");
        m->u.list_reply.total = 5;
        m->u.list_reply.count = 3;
        m->u.list_reply.jobs = list_jobs;
        break;
    case PROTO_OK:
        m->u.ok.job_id = 9;
        m->u.ok.state = PROTO_JOB_CANCELLED;
        break;
    }
}

/* Encodes m into a fresh heap block of exactly the frame's size. */
static uint8_t *encode_exact(const proto_msg *m, size_t *len)
{
    proto_buf b;
    proto_err err;
    uint8_t *out = NULL;

    proto_buf_init(&b, 0);
    if (proto_encode(&b, m, &err) == 0) {
        *len = proto_buf_size(&b);
        out = malloc(*len);
        if (out)
            memcpy(out, proto_buf_pending(&b), *len);
    } else {
        fprintf(stderr, "encode failed: %s\n", err.msg);
    }
    proto_buf_free(&b);
    return out;
}

/* Decodes a frame held in buf[0..len) from an exactly-sized copy. Returns
 * proto_frame_decode's result; *copy must be freed by the caller (the
 * decoded views point into it). */
static int decode_copy(const uint8_t *buf, size_t len, proto_msg *m,
                       proto_err *err, uint8_t **copy)
{
    size_t used = 0;

    *copy = malloc(len ? len : 1);
    if (!*copy)
        abort();
    if (len)
        memcpy(*copy, buf, len);
    return proto_frame_decode(*copy, len, m, &used, err);
}

/* Decodes payload p[0..n) as a frame of the given type, with a header that
 * tells the truth about n. */
static int decode_payload(uint16_t type, const uint8_t *p, size_t n,
                          proto_msg *m, proto_err *err, uint8_t **copy)
{
    proto_header h = { type, 0, (uint32_t)n, 0 };
    uint8_t *frame = malloc(PROTO_HEADER_SIZE + n);
    int rc;

    if (!frame)
        abort();
    proto_header_write(frame, &h);
    if (n)
        memcpy(frame + PROTO_HEADER_SIZE, p, n);
    rc = decode_copy(frame, PROTO_HEADER_SIZE + n, m, err, copy);
    free(frame);
    return rc;
}

static int str_eq(proto_str s, const char *c)
{
    return s.len == strlen(c) && memcmp(s.ptr, c, s.len) == 0;
}

static void put16(uint8_t *p, uint16_t v) { p[0] = (uint8_t)v; p[1] = (uint8_t)(v >> 8); }
static void put32(uint8_t *p, uint32_t v) { put16(p, (uint16_t)v); put16(p + 2, (uint16_t)(v >> 16)); }
static void put64(uint8_t *p, uint64_t v) { put32(p, (uint32_t)v); put32(p + 4, (uint32_t)(v >> 32)); }

/* --- round trips ----------------------------------------------------- */

TEST(roundtrip_every_type)
{
    size_t i;

    for (i = 0; i < NTYPES; i++) {
        proto_msg m, d;
        proto_err err;
        uint8_t *frame, *copy, *again;
        size_t len, len2;

        sample(all_types[i], &m);
        frame = encode_exact(&m, &len);
        CHECK(frame != NULL);
        if (!frame)
            continue;
        CHECK(decode_copy(frame, len, &d, &err, &copy) == 1);
        CHECK(d.type == m.type && d.tag == m.tag);
        /* Re-encoding the decoded message gives the same bytes. */
        again = encode_exact(&d, &len2);
        CHECK(again && len2 == len && memcmp(again, frame, len) == 0);
        if (!(again && len2 == len && memcmp(again, frame, len) == 0))
            fprintf(stderr, "  type %s\n", proto_type_name(m.type));
        free(again);
        free(copy);
        free(frame);
    }
}

TEST(roundtrip_fields)
{
    proto_msg m, d;
    proto_err err;
    uint8_t *frame, *copy = NULL;
    size_t len;

    sample(PROTO_SUBMIT, &m);
    frame = encode_exact(&m, &len);
    CHECK(frame && decode_copy(frame, len, &d, &err, &copy) == 1);
    CHECK(d.u.submit.priority == 42 && d.u.submit.depth == -1);
    CHECK(d.u.submit.client_token == 0x1122334455667788ull);
    CHECK(d.u.submit.tile_w == 64 && d.u.submit.tile_h == 32);
    CHECK(d.u.submit.pixel_type == PROTO_PIXEL_HALF);
    CHECK(d.u.submit.compression == PROTO_COMPRESS_PIZ);
    CHECK(d.u.submit.nattachments == 2);
    CHECK(str_eq(d.u.submit.attachments[1].name, "floor.tmsh"));
    CHECK(d.u.submit.attachments[0].size == 1000000);
    CHECK(str_eq(d.u.submit.label, "teapot test"));
    /* Views point into the decoded buffer, not at the encoder's strings. */
    CHECK((const uint8_t *)d.u.submit.label.ptr > copy &&
          (const uint8_t *)d.u.submit.label.ptr < copy + len);
    free(copy);
    free(frame);

    sample(PROTO_PROGRESS, &m);
    m.u.progress.eta_ms = -1;
    frame = encode_exact(&m, &len);
    CHECK(frame && decode_copy(frame, len, &d, &err, &copy) == 1);
    CHECK(d.u.progress.eta_ms == -1 && d.u.progress.rays == 1ull << 40);
    CHECK(d.u.progress.tiles_done == 5 && d.u.progress.tiles_total == 16);
    free(copy);
    free(frame);

    sample(PROTO_TILE, &m);
    frame = encode_exact(&m, &len);
    CHECK(frame && decode_copy(frame, len, &d, &err, &copy) == 1);
    CHECK(d.u.tile.tx == 3 && d.u.tile.ty == 2);
    CHECK(d.u.tile.chunk.len == sizeof chunk &&
          memcmp(d.u.tile.chunk.ptr, chunk, sizeof chunk) == 0);
    free(copy);
    free(frame);

    sample(PROTO_SET_PRIORITY, &m);
    frame = encode_exact(&m, &len);
    CHECK(frame && decode_copy(frame, len, &d, &err, &copy) == 1);
    CHECK(d.u.set_priority.priority == PROTO_MIN_PRIORITY);
    free(copy);
    free(frame);

    sample(PROTO_ERROR, &m);
    frame = encode_exact(&m, &len);
    CHECK(frame && decode_copy(frame, len, &d, &err, &copy) == 1);
    CHECK(d.u.error.code == PROTO_E_BAD_SCENE && d.u.error.fatal == 0);
    CHECK(d.u.error.message.len > 10 &&
          memcmp(d.u.error.message.ptr, "fig1.json:41:17", 15) == 0);
    free(copy);
    free(frame);
}

TEST(list_reply_walk)
{
    proto_msg m, d;
    proto_err err;
    proto_job_info j;
    uint8_t *frame, *copy = NULL;
    size_t len, cursor = 0;
    int n = 0;

    sample(PROTO_LIST_REPLY, &m);
    frame = encode_exact(&m, &len);
    CHECK(frame && decode_copy(frame, len, &d, &err, &copy) == 1);
    CHECK(d.u.list_reply.total == 5 && d.u.list_reply.count == 3);
    CHECK(d.u.list_reply.jobs == NULL);
    while (proto_list_job(&d.u.list_reply, &cursor, &j) == 1) {
        CHECK(j.job_id == (uint64_t)(n + 1));
        if (n == 1) {
            CHECK(j.state == PROTO_JOB_FAILED);
            CHECK(str_eq(j.message, "objects[0]: unknown key \"radus\""));
        }
        if (n == 2)
            CHECK(j.label.len == 0);
        n++;
    }
    CHECK(n == 3);
    CHECK(cursor == d.u.list_reply.records.len);
    free(copy);
    free(frame);

    /* An empty list. */
    m.u.list_reply.total = 0;
    m.u.list_reply.count = 0;
    m.u.list_reply.jobs = NULL;
    frame = encode_exact(&m, &len);
    CHECK(frame && decode_copy(frame, len, &d, &err, &copy) == 1);
    cursor = 0;
    CHECK(proto_list_job(&d.u.list_reply, &cursor, &j) == 0);
    free(copy);
    free(frame);
}

/* Bytes written by hand from PROTOCOL.md: if these fail, the spec and the
 * code disagree, and a client written from the spec would not work. */
TEST(golden_bytes)
{
    static const uint8_t ping[] = {
        'T', 'S', 'R', 'P', 0x02, 0x00, 0x00, 0x00,     /* PING, flags */
        0x08, 0x00, 0x00, 0x00, 0x2a, 0x00, 0x00, 0x00, /* len 8, tag 42 */
        0x10, 0x32, 0x54, 0x76, 0x98, 0xba, 0xdc, 0xfe, /* nonce */
    };
    static const uint8_t hello[] = {
        'T', 'S', 'R', 'P', 0x01, 0x00, 0x00, 0x00,
        0x11, 0x00, 0x00, 0x00, 0x01, 0x00, 0x00, 0x00, /* len 17, tag 1 */
        0x01, 0x00, 0x01, 0x00, 0x00, 0x00,             /* v1..1, auth 0 */
        0x05, 0x00, 't', 'e', 's', 't', '1',            /* software */
        0x00, 0x00, 0x00, 0x00,                         /* credentials */
    };
    static const uint8_t tile[] = {
        'T', 'S', 'R', 'P', 0x46, 0x00, 0x00, 0x00,
        0x17, 0x00, 0x00, 0x00, 0x07, 0x00, 0x00, 0x00, /* len 23, tag 7 */
        0x09, 0, 0, 0, 0, 0, 0, 0,                      /* job 9 */
        0x03, 0, 0, 0, 0x02, 0, 0, 0,                   /* tile (3, 2) */
        0x03, 0, 0, 0, 0xaa, 0xbb, 0xcc,                /* chunk */
    };
    static const uint8_t ccc[] = { 0xaa, 0xbb, 0xcc };
    proto_msg m;
    uint8_t *frame;
    size_t len;

    memset(&m, 0, sizeof m);
    m.type = PROTO_PING;
    m.tag = 42;
    m.u.ping.nonce = 0xfedcba9876543210ull;
    frame = encode_exact(&m, &len);
    CHECK(frame && len == sizeof ping && memcmp(frame, ping, len) == 0);
    free(frame);

    memset(&m, 0, sizeof m);
    m.type = PROTO_HELLO;
    m.tag = 1;
    m.u.hello.min_version = m.u.hello.max_version = 1;
    m.u.hello.software = proto_str_from("test1");
    frame = encode_exact(&m, &len);
    CHECK(frame && len == sizeof hello && memcmp(frame, hello, len) == 0);
    free(frame);

    memset(&m, 0, sizeof m);
    m.type = PROTO_TILE;
    m.tag = 7;
    m.u.tile.job_id = 9;
    m.u.tile.tx = 3;
    m.u.tile.ty = 2;
    m.u.tile.chunk.ptr = ccc;
    m.u.tile.chunk.len = 3;
    frame = encode_exact(&m, &len);
    CHECK(frame && len == sizeof tile && memcmp(frame, tile, len) == 0);
    free(frame);
}

TEST(frame_stream)
{
    /* Two frames back to back, fed one byte at a time. */
    proto_msg a, b, d;
    proto_err err;
    proto_buf buf;
    size_t avail, used, off = 0;
    int got = 0;

    sample(PROTO_PROGRESS, &a);
    sample(PROTO_END, &b);
    proto_buf_init(&buf, 0);
    CHECK(proto_encode(&buf, &a, &err) == 0);
    CHECK(proto_encode(&buf, &b, &err) == 0);
    for (avail = 0; off + avail <= proto_buf_size(&buf); avail++) {
        int rc = proto_frame_decode(proto_buf_pending(&buf) + off, avail, &d,
                                    &used, &err);

        CHECK(rc >= 0);
        if (rc == 0) {
            CHECK(used > avail);
        } else if (rc == 1) {
            CHECK(d.type == (got == 0 ? PROTO_PROGRESS : PROTO_END));
            got++;
            off += used;
            avail = 0;
        }
    }
    CHECK(got == 2);
    proto_buf_free(&buf);
}

/* --- the output buffer ----------------------------------------------- */

TEST(buf_queue)
{
    proto_buf b;
    uint8_t big[10000];
    size_t i;

    for (i = 0; i < sizeof big; i++)
        big[i] = (uint8_t)i;
    proto_buf_init(&b, 15000);
    CHECK(proto_buf_size(&b) == 0);
    CHECK(proto_buf_append(&b, big, sizeof big) == 0);
    CHECK(proto_buf_append(&b, big, sizeof big) == -1);    /* over limit */
    CHECK(proto_buf_size(&b) == sizeof big);
    proto_buf_consume(&b, 6000);
    CHECK(proto_buf_size(&b) == 4000);
    CHECK(proto_buf_pending(&b)[0] == (uint8_t)6000);
    CHECK(proto_buf_append(&b, big, sizeof big) == 0);     /* compacts */
    CHECK(proto_buf_size(&b) == 14000);
    CHECK(proto_buf_pending(&b)[0] == (uint8_t)6000);
    CHECK(proto_buf_pending(&b)[4000] == 0);
    proto_buf_consume(&b, 14000);
    CHECK(proto_buf_size(&b) == 0);
    proto_buf_free(&b);
    proto_buf_free(NULL);
}

TEST(encode_failure_leaves_buffer)
{
    proto_buf b;
    proto_msg m;
    proto_err err;
    static uint8_t pixels[8192];

    proto_buf_init(&b, 4096);
    sample(PROTO_PING, &m);
    CHECK(proto_encode(&b, &m, &err) == 0);
    CHECK(proto_buf_size(&b) == 24);
    /* A tile that does not fit the limit. */
    sample(PROTO_TILE, &m);
    m.u.tile.chunk.ptr = pixels;
    m.u.tile.chunk.len = sizeof pixels;
    CHECK(proto_encode(&b, &m, &err) == -1);
    CHECK(err.code == PROTO_E_INTERNAL);
    CHECK(proto_buf_size(&b) == 24);
    /* An invalid message is refused by the encoder too. */
    sample(PROTO_SUBMIT, &m);
    m.u.submit.pixel_type = 3;
    CHECK(proto_encode(&b, &m, &err) == -1);
    CHECK(err.code == PROTO_E_BAD_REQUEST);
    CHECK_STR_CONTAINS(err.msg, "pixel type");
    CHECK(proto_buf_size(&b) == 24);
    m.type = 0x7777;
    CHECK(proto_encode(&b, &m, &err) == -1);
    CHECK(err.code == PROTO_E_UNKNOWN_TYPE);
    CHECK(proto_buf_size(&b) == 24);
    proto_buf_free(&b);
}

/* --- header abuse ---------------------------------------------------- */

TEST(header_checks)
{
    uint8_t hb[PROTO_HEADER_SIZE];
    proto_header h = { PROTO_PING, 0, 8, 5 }, out;
    proto_err err;
    size_t i;
    unsigned t;

    proto_header_write(hb, &h);
    CHECK(proto_header_parse(hb, &out, &err) == 0);
    CHECK(out.type == PROTO_PING && out.len == 8 && out.tag == 5);

    hb[0] = 'X';
    CHECK(proto_header_parse(hb, &out, &err) == -1);
    CHECK(err.code == PROTO_E_BAD_FRAME && err.fatal);
    CHECK_STR_CONTAINS(err.msg, "magic");

    memcpy(hb, "GET / HT", 8);      /* someone speaking HTTP */
    CHECK(proto_header_parse(hb, &out, &err) == -1);
    CHECK(err.code == PROTO_E_BAD_FRAME);

    h.flags = 1;
    proto_header_write(hb, &h);
    CHECK(proto_header_parse(hb, &out, &err) == -1);
    CHECK(err.code == PROTO_E_BAD_FRAME);
    CHECK_STR_CONTAINS(err.msg, "flags");
    h.flags = 0;

    /* Every undefined type is refused. */
    for (t = 0; t <= 0xffff; t++) {
        h.type = (uint16_t)t;
        h.len = 0;
        proto_header_write(hb, &h);
        if (proto_type_name((uint16_t)t)) {
            CHECK(proto_header_parse(hb, &out, &err) == 0);
        } else if (proto_header_parse(hb, &out, &err) != -1 ||
                   err.code != PROTO_E_UNKNOWN_TYPE) {
            CHECK(!"unknown type accepted");
            break;
        }
    }

    /* Lengths just past each type's limit, and the largest u32. */
    for (i = 0; i < NTYPES; i++) {
        h.type = all_types[i];
        h.len = proto_type_max_len(h.type);
        proto_header_write(hb, &h);
        CHECK(proto_header_parse(hb, &out, &err) == 0);
        CHECK(h.len <= PROTO_MAX_FRAME);
        h.len++;
        proto_header_write(hb, &h);
        CHECK(proto_header_parse(hb, &out, &err) == -1);
        CHECK(err.code == PROTO_E_TOO_LARGE && err.fatal);
        h.len = UINT32_MAX;
        proto_header_write(hb, &h);
        CHECK(proto_header_parse(hb, &out, &err) == -1);
        CHECK(err.code == PROTO_E_TOO_LARGE);
    }
    /* Unauthenticated peers cannot announce big frames. */
    CHECK(proto_type_max_len(PROTO_HELLO) <= 4096);
    CHECK(proto_type_from_client(PROTO_SUBMIT) == 1);
    CHECK(proto_type_from_client(PROTO_TILE) == 0);
    CHECK(proto_type_from_client(0x3f) == 0);
}

/* --- payload abuse --------------------------------------------------- */

TEST(truncation_everywhere)
{
    size_t i, cut;

    for (i = 0; i < NTYPES; i++) {
        proto_msg m, d;
        proto_err err;
        uint8_t *frame, *copy;
        size_t len, used;

        sample(all_types[i], &m);
        frame = encode_exact(&m, &len);
        if (!frame) {
            CHECK(frame != NULL);
            continue;
        }
        /* A partial frame is "not yet", never an error or a read past. */
        for (cut = 0; cut < len; cut++) {
            uint8_t *part = malloc(cut ? cut : 1);

            memcpy(part, frame, cut);
            CHECK(proto_frame_decode(part, cut, &d, &used, &err) == 0);
            free(part);
        }
        /* A header that admits a shorter payload: every such cut fails. */
        for (cut = 0; cut < len - PROTO_HEADER_SIZE; cut++) {
            int rc = decode_payload(m.type, frame + PROTO_HEADER_SIZE, cut,
                                    &d, &err, &copy);

            CHECK(rc == -1);
            if (rc == -1)
                CHECK(err.code != PROTO_E_NONE && err.msg[0] != '\0');
            else
                fprintf(stderr, "  %s accepted at %zu of %zu bytes\n",
                        proto_type_name(m.type), cut, len - PROTO_HEADER_SIZE);
            free(copy);
        }
        free(frame);
    }
}

TEST(trailing_bytes)
{
    size_t i;

    for (i = 0; i < NTYPES; i++) {
        proto_msg m, d;
        proto_err err;
        uint8_t *frame, *copy, *longer;
        size_t len, n;
        int rc;

        sample(all_types[i], &m);
        frame = encode_exact(&m, &len);
        if (!frame)
            continue;
        n = len - PROTO_HEADER_SIZE;
        longer = calloc(1, n + 3);
        memcpy(longer, frame + PROTO_HEADER_SIZE, n);
        rc = decode_payload(m.type, longer, n + 3, &d, &err, &copy);
        if (m.type == PROTO_HELLO || m.type == PROTO_HELLO_OK ||
            m.type == PROTO_ERROR || m.type == PROTO_SUBMIT_END) {
            /* Extensible; SUBMIT_END's limit is 0, so it never gets here. */
            if (m.type == PROTO_SUBMIT_END)
                CHECK(rc == -1 && err.code == PROTO_E_TOO_LARGE);
            else
                CHECK(rc == 1);
        } else if (n + 3 > proto_type_max_len(m.type)) {
            /* Fixed-size messages: the header check already refuses. */
            CHECK(rc == -1 && err.code == PROTO_E_TOO_LARGE);
        } else {
            CHECK(rc == -1);
            if (rc == -1) {
                CHECK(err.code == PROTO_E_BAD_FRAME);
                CHECK_STR_CONTAINS(err.msg, "unexpected bytes");
            }
        }
        free(copy);
        free(longer);
        free(frame);
    }
}

TEST(string_overruns)
{
    uint8_t p[64];
    proto_msg d;
    proto_err err;
    uint8_t *copy;

    /* HELLO whose software string claims 100 bytes but has 5. */
    memset(p, 0, sizeof p);
    put16(p, 1);
    put16(p + 2, 1);
    put16(p + 6, 100);
    memcpy(p + 8, "abcde", 5);
    CHECK(decode_payload(PROTO_HELLO, p, 13, &d, &err, &copy) == -1);
    CHECK(err.code == PROTO_E_BAD_FRAME);
    CHECK_STR_CONTAINS(err.msg, "HELLO: software: truncated");
    free(copy);

    /* Software string over its limit: refused before the bytes matter. */
    put16(p + 6, PROTO_MAX_SOFTWARE + 1);
    CHECK(decode_payload(PROTO_HELLO, p, 13, &d, &err, &copy) == -1);
    CHECK(err.code == PROTO_E_TOO_LARGE);
    free(copy);

    /* Credentials blob claiming 4 GiB. */
    put16(p + 6, 0);
    put32(p + 8, UINT32_MAX);
    CHECK(decode_payload(PROTO_HELLO, p, 12, &d, &err, &copy) == -1);
    CHECK(err.code == PROTO_E_TOO_LARGE);
    CHECK_STR_CONTAINS(err.msg, "credentials");
    free(copy);

    /* TILE whose chunk claims more than the payload holds. */
    memset(p, 0, sizeof p);
    put64(p, 9);
    put32(p + 16, 1000);
    CHECK(decode_payload(PROTO_TILE, p, 30, &d, &err, &copy) == -1);
    CHECK(err.code == PROTO_E_BAD_FRAME);
    CHECK_STR_CONTAINS(err.msg, "chunk");
    free(copy);
}

/* A SUBMIT payload up to (not including) the attachment count. */
static size_t submit_prefix(uint8_t *p, const char *label)
{
    size_t n = 0, l = strlen(label);

    memset(p, 0, 46);
    put32(p + 28, (uint32_t)-1);        /* depth -1 */
    p[40] = PROTO_PIXEL_HALF;
    put32(p + 42, 100);                 /* scene size */
    n = 46;
    put16(p + n, (uint16_t)l);
    memcpy(p + n + 2, label, l);
    n += 2 + l;
    put16(p + n, 0);                    /* scene name "" */
    return n + 2;
}

TEST(count_overruns)
{
    uint8_t p[512];
    proto_msg d;
    proto_err err;
    uint8_t *copy;
    size_t n;

    n = submit_prefix(p, "x");
    put32(p + n, 0);
    CHECK(decode_payload(PROTO_SUBMIT, p, n + 4, &d, &err, &copy) == 1);
    free(copy);

    put32(p + n, 50);   /* 50 attachments, no bytes for them */
    CHECK(decode_payload(PROTO_SUBMIT, p, n + 4, &d, &err, &copy) == -1);
    CHECK(err.code == PROTO_E_BAD_FRAME);
    CHECK_STR_CONTAINS(err.msg, "attachment count");
    free(copy);

    put32(p + n, 100000);
    CHECK(decode_payload(PROTO_SUBMIT, p, n + 4, &d, &err, &copy) == -1);
    CHECK(err.code == PROTO_E_TOO_LARGE);
    free(copy);

    put32(p + n, UINT32_MAX);
    CHECK(decode_payload(PROTO_SUBMIT, p, n + 4, &d, &err, &copy) == -1);
    CHECK(err.code == PROTO_E_TOO_LARGE);
    free(copy);

    /* LIST_REPLY announcing 4000 jobs in 8 bytes. */
    put32(p, 4000);
    put32(p + 4, 4000);
    CHECK(decode_payload(PROTO_LIST_REPLY, p, 8, &d, &err, &copy) == -1);
    CHECK(err.code == PROTO_E_BAD_FRAME);
    free(copy);
    /* ... more than the total. */
    put32(p, 1);
    put32(p + 4, 2);
    CHECK(decode_payload(PROTO_LIST_REPLY, p, 8, &d, &err, &copy) == -1);
    free(copy);
    /* ... more than a frame may list. */
    put32(p, UINT32_MAX);
    put32(p + 4, PROTO_MAX_LIST_JOBS + 1);
    CHECK(decode_payload(PROTO_LIST_REPLY, p, 8, &d, &err, &copy) == -1);
    CHECK(err.code == PROTO_E_TOO_LARGE);
    free(copy);
}

/* Expects the encoder to refuse m with the given code. The decoder runs
 * the same checks; decoder_rejects_bad_values feeds it such bytes. */
static void expect_refused(const proto_msg *m, uint16_t code, const char *what)
{
    proto_buf b;
    proto_err err;

    proto_buf_init(&b, 0);
    if (proto_encode(&b, m, &err) == 0) {
        fprintf(stderr, "  encoder accepted: %s\n", what);
        CHECK(!"encoder accepted a bad message");
    } else {
        CHECK(err.code == code);
        CHECK(err.msg[0] != '\0');
    }
    proto_buf_free(&b);
}

TEST(value_checks)
{
    proto_msg m;

    sample(PROTO_SUBMIT, &m); m.u.submit.tile_w = 4;
    expect_refused(&m, PROTO_E_BAD_REQUEST, "tile 4");
    sample(PROTO_SUBMIT, &m); m.u.submit.tile_h = RT_MAX_TILE + 1;
    expect_refused(&m, PROTO_E_BAD_REQUEST, "tile 1025");
    sample(PROTO_SUBMIT, &m); m.u.submit.depth = -2;
    expect_refused(&m, PROTO_E_BAD_REQUEST, "depth -2");
    sample(PROTO_SUBMIT, &m); m.u.submit.compression = 8;
    expect_refused(&m, PROTO_E_BAD_REQUEST, "compression 8 (DWAA)");
    sample(PROTO_SUBMIT, &m); m.u.submit.width = RT_MAX_RESOLUTION + 1;
    expect_refused(&m, PROTO_E_BAD_REQUEST, "width");
    sample(PROTO_SUBMIT, &m); m.u.submit.priority = PROTO_MAX_PRIORITY + 1;
    expect_refused(&m, PROTO_E_BAD_REQUEST, "priority");
    sample(PROTO_SUBMIT, &m); m.u.submit.flags = 0x80;
    expect_refused(&m, PROTO_E_BAD_REQUEST, "flags");
    sample(PROTO_SUBMIT, &m); m.u.submit.scene_size = 0;
    expect_refused(&m, PROTO_E_BAD_REQUEST, "empty scene");
    sample(PROTO_SUBMIT, &m); m.u.submit.scene_size = PROTO_MAX_SCENE_BYTES + 1;
    expect_refused(&m, PROTO_E_TOO_LARGE, "scene size");
    sample(PROTO_SUBMIT, &m); m.u.submit.nattachments = PROTO_MAX_ATTACHMENTS + 1;
    expect_refused(&m, PROTO_E_TOO_LARGE, "attachment count");
    sample(PROTO_SUBMIT, &m);
    m.u.submit.attachments[0].size = PROTO_MAX_ATTACHMENT_BYTES + 1;
    expect_refused(&m, PROTO_E_TOO_LARGE, "attachment size");
    sample(PROTO_SUBMIT, &m);
    m.u.submit.attachments[1].name = proto_str_from("teapot.tmsh");
    expect_refused(&m, PROTO_E_BAD_REQUEST, "duplicate name");
    sample(PROTO_SUBMIT, &m);
    m.u.submit.attachments[1].name = proto_str_from("../etc/passwd");
    expect_refused(&m, PROTO_E_BAD_REQUEST, "dot-dot component");
    sample(PROTO_SUBMIT, &m);
    m.u.submit.attachments[1].name = proto_str_from("..");
    expect_refused(&m, PROTO_E_BAD_REQUEST, "dot-dot");
    sample(PROTO_SUBMIT, &m);
    m.u.submit.attachments[1].name = proto_str_from("");
    expect_refused(&m, PROTO_E_BAD_REQUEST, "empty name");
    sample(PROTO_SUBMIT, &m);
    m.u.submit.label = proto_str_from("bell\a");
    expect_refused(&m, PROTO_E_BAD_REQUEST, "control character");
    /* display controls, from the code points PROTOCOL.md section 3 lists,
     * UTF-8 encoded by hand; their neighbours pass */
    static const char *const shown_wrong[] = {
        "a\xc2\x80z", "a\xc2\x9b[2Jz", "a\xc2\x9fz",         /* C1 */
        "a\xd8\x9cz",                                         /* U+061C */
        "a\xe2\x80\x8ez", "a\xe2\x80\x8fz",                     /* U+200E/F */
        "a\xe2\x80\xa8z", "a\xe2\x80\xa9z",                     /* U+2028/9 */
        "a\xe2\x80\xaaz", "gnp.\xe2\x80\xae" "exe",                 /* U+202A, U+202E */
        "a\xe2\x81\xa6z", "a\xe2\x81\xa9z",                     /* U+2066, U+2069 */
    };
    for (size_t i = 0; i < sizeof shown_wrong / sizeof shown_wrong[0]; i++) {
        sample(PROTO_SUBMIT, &m);
        m.u.submit.label = proto_str_from(shown_wrong[i]);
        expect_refused(&m, PROTO_E_BAD_REQUEST, shown_wrong[i]);
    }
    static const char *const shown_right[] = {
        "caf\xc3\xa9", "a\xc2\xa0z",                   /* U+00E9, U+00A0 (after C1) */
        "a\xd8\x9bz", "a\xe2\x80\x8dz",                 /* U+061B, U+200D (ZWJ) */
        "a\xe2\x80\xafz", "a\xe2\x81\xa5z", "a\xe2\x81\xaaz", /* U+202F, U+2065, U+206A */
    };
    for (size_t i = 0; i < sizeof shown_right / sizeof shown_right[0]; i++) {
        proto_buf b;
        proto_err err;
        sample(PROTO_SUBMIT, &m);
        m.u.submit.label = proto_str_from(shown_right[i]);
        proto_buf_init(&b, 0);
        if (proto_encode(&b, &m, &err) != 0)
            fprintf(stderr, "  refused %s: %s\n", shown_right[i], err.msg);
        CHECK(proto_encode(&b, &m, &err) == 0);
        proto_buf_free(&b);
    }
    sample(PROTO_SUBMIT, &m);
    m.u.submit.label = proto_str_from("bad \xc0\xaf utf8");     /* overlong */
    expect_refused(&m, PROTO_E_BAD_REQUEST, "overlong UTF-8");
    sample(PROTO_SUBMIT, &m);
    m.u.submit.label = proto_str_from("\xed\xa0\x80");          /* surrogate */
    expect_refused(&m, PROTO_E_BAD_REQUEST, "surrogate");
    sample(PROTO_SUBMIT, &m);
    m.u.submit.label.len = PROTO_MAX_LABEL + 1;
    {
        static char longlabel[PROTO_MAX_LABEL + 1];

        memset(longlabel, 'a', sizeof longlabel);
        m.u.submit.label.ptr = longlabel;
        expect_refused(&m, PROTO_E_TOO_LARGE, "label length");
    }
    sample(PROTO_IMAGE_INFO, &m); m.u.image_info.tiles_x = 5;
    expect_refused(&m, PROTO_E_BAD_REQUEST, "tiles_x mismatch");
    sample(PROTO_IMAGE_INFO, &m); m.u.image_info.channels = 3;
    expect_refused(&m, PROTO_E_BAD_REQUEST, "channels");
    sample(PROTO_PROGRESS, &m); m.u.progress.tiles_done = 17;
    expect_refused(&m, PROTO_E_BAD_REQUEST, "done > total");
    sample(PROTO_END, &m); m.u.end.state = PROTO_JOB_RUNNING;
    expect_refused(&m, PROTO_E_BAD_REQUEST, "END running");
    sample(PROTO_STATUS, &m); m.u.job.job_id = 0;
    expect_refused(&m, PROTO_E_BAD_REQUEST, "job 0");
    sample(PROTO_LIST, &m); m.u.list.state_mask = 1;
    expect_refused(&m, PROTO_E_BAD_REQUEST, "state bit 0");
    sample(PROTO_HELLO, &m); m.u.hello.min_version = 2; m.u.hello.max_version = 1;
    expect_refused(&m, PROTO_E_BAD_REQUEST, "min > max");
    sample(PROTO_DATA, &m); m.u.data.bytes.len = 0;
    expect_refused(&m, PROTO_E_BAD_REQUEST, "empty DATA");
    sample(PROTO_TILE, &m); m.u.tile.chunk.len = 0;
    expect_refused(&m, PROTO_E_BAD_REQUEST, "empty TILE");
    sample(PROTO_ERROR, &m); m.u.error.fatal = 2;
    expect_refused(&m, PROTO_E_BAD_REQUEST, "fatal 2");
}

TEST(decoder_rejects_bad_values)
{
    /* The decoder applies the same checks to bytes from the wire. */
    uint8_t p[512];
    proto_msg d;
    proto_err err;
    uint8_t *copy;
    size_t n;

    n = submit_prefix(p, "ok");
    put32(p + n, 0);
    p[40] = 9;                                      /* pixel type 9 */
    CHECK(decode_payload(PROTO_SUBMIT, p, n + 4, &d, &err, &copy) == -1);
    CHECK(err.code == PROTO_E_BAD_REQUEST && !err.fatal);
    CHECK_STR_CONTAINS(err.msg, "SUBMIT: pixel type: 9");
    free(copy);

    n = submit_prefix(p, "x");
    p[48] = 0;                                      /* label "\0" */
    put32(p + n, 0);
    CHECK(decode_payload(PROTO_SUBMIT, p, n + 4, &d, &err, &copy) == -1);
    CHECK(err.code == PROTO_E_BAD_FRAME);
    CHECK_STR_CONTAINS(err.msg, "NUL");
    free(copy);

    /* Attachment named "/a/b": an absolute path. */
    n = submit_prefix(p, "x");
    put32(p + n, 1);
    put16(p + n + 4, 4);
    memcpy(p + n + 6, "/a/b", 4);
    put64(p + n + 10, 10);
    CHECK(decode_payload(PROTO_SUBMIT, p, n + 18, &d, &err, &copy) == -1);
    CHECK_STR_CONTAINS(err.msg, "attachments[0].name");
    free(copy);

    /* DATA whose offset would pass the largest upload. */
    put64(p, UINT64_MAX - 1);
    put32(p + 8, 2);
    p[12] = p[13] = 1;
    CHECK(decode_payload(PROTO_DATA, p, 14, &d, &err, &copy) == -1);
    CHECK(err.code == PROTO_E_BAD_REQUEST);
    free(copy);

    /* An ERROR with a code from a later version is still readable. */
    memset(p, 0, 16);
    put16(p + 8, 999);
    CHECK(decode_payload(PROTO_ERROR, p, 13, &d, &err, &copy) == 1);
    CHECK(d.u.error.code == 999);
    CHECK(strcmp(proto_error_name(999), "UNKNOWN_ERROR") == 0);
    free(copy);
}

/* --- garbage --------------------------------------------------------- */

/* Decodes a buffer that may hold anything. Whatever decodes must be a
 * message the encoder accepts (the two share every check), and, unless the
 * type is extensible, re-encode to the very same bytes. */
static void garbage_one(const uint8_t *buf, size_t len, int *ok, int *bad)
{
    proto_msg m;
    proto_err err;
    uint8_t *copy, *again;
    size_t len2;
    int rc;

    memset(&err, 0, sizeof err);
    rc = decode_copy(buf, len, &m, &err, &copy);
    if (rc == -1) {
        (*bad)++;
        if (err.code == PROTO_E_NONE || err.msg[0] == '\0')
            CHECK(!"error without code or message");
    } else if (rc == 1) {
        (*ok)++;
        again = encode_exact(&m, &len2);
        CHECK(again != NULL);
        if (again && m.type != PROTO_HELLO && m.type != PROTO_HELLO_OK &&
            m.type != PROTO_ERROR)
            CHECK(len2 == len && memcmp(again, copy, len) == 0);
        free(again);
    }
    free(copy);
}

TEST(random_garbage)
{
    uint8_t buf[512];
    int i, ok = 0, bad = 0;
    size_t k;

    for (i = 0; i < 5000; i++) {
        size_t len = (size_t)(rng() % sizeof buf);
        proto_header h;

        for (k = 0; k < len; k++)
            buf[k] = (uint8_t)rng();
        /* Most random buffers die at the magic; give half of them a valid
         * header so that the payload decoders see the garbage. */
        if ((i & 1) && len >= PROTO_HEADER_SIZE) {
            h.type = all_types[rng() % NTYPES];
            h.flags = 0;
            h.len = (uint32_t)(len - PROTO_HEADER_SIZE);
            h.tag = (uint32_t)rng();
            proto_header_write(buf, &h);
        }
        garbage_one(buf, len, &ok, &bad);
    }
    CHECK(bad > 2000);
}

TEST(mutated_frames)
{
    int round, ok = 0, bad = 0;
    size_t i;

    for (i = 0; i < NTYPES; i++) {
        proto_msg m;
        uint8_t *frame;
        size_t len;

        sample(all_types[i], &m);
        frame = encode_exact(&m, &len);
        if (!frame)
            continue;
        for (round = 0; round < 400; round++) {
            uint8_t *mut = malloc(len);
            int flips = 1 + (int)(rng() % 4), f;

            memcpy(mut, frame, len);
            for (f = 0; f < flips; f++) {
                /* Spare the header half the time: payload fields matter. */
                size_t lo = (round & 1) ? PROTO_HEADER_SIZE : 0;
                size_t at = lo + (size_t)(rng() % (len - lo ? len - lo : 1));

                if (at < len)
                    mut[at] = (uint8_t)(rng() & 1 ? rng() : mut[at] ^ (1u << (rng() % 8)));
            }
            garbage_one(mut, len, &ok, &bad);
            free(mut);
        }
        free(frame);
    }
    CHECK(ok > 0 && bad > 0);
}

/* --- tiles ----------------------------------------------------------- */

TEST(tiles_and_bitmaps)
{
    proto_msg ii, t;
    proto_attach a;
    proto_err err;
    uint8_t bm[2] = { 0, 0 };

    CHECK(proto_tiles_across(100, 32) == 4);
    CHECK(proto_tiles_across(96, 32) == 3);
    CHECK(proto_tiles_across(1, 1024) == 1);
    CHECK(proto_bitmap_bytes(16) == 2 && proto_bitmap_bytes(17) == 3);

    proto_bitmap_set(bm, sizeof bm, 0);
    proto_bitmap_set(bm, sizeof bm, 9);
    CHECK(bm[0] == 0x01 && bm[1] == 0x02);
    CHECK(proto_bitmap_get(bm, sizeof bm, 9) == 1);
    CHECK(proto_bitmap_get(bm, sizeof bm, 8) == 0);
    CHECK(proto_bitmap_get(bm, sizeof bm, 1000) == 0);

    memset(&a, 0, sizeof a);
    a.job_id = 1;
    CHECK(proto_attach_check(&a, 16, &err) == 0);       /* empty: all tiles */
    a.have.ptr = bm;
    a.have.len = 2;
    CHECK(proto_attach_check(&a, 16, &err) == 0);
    CHECK(proto_attach_check(&a, 10, &err) == 0);
    CHECK(proto_attach_check(&a, 9, &err) == -1);       /* bit 9 past end */
    CHECK(proto_attach_check(&a, 17, &err) == -1);      /* needs 3 bytes */
    CHECK(err.code == PROTO_E_BAD_REQUEST);

    sample(PROTO_IMAGE_INFO, &ii);      /* 100 x 50, tiles 32 x 16 */
    sample(PROTO_TILE, &t);
    t.u.tile.tx = 3;                    /* the 4-pixel-wide edge column */
    t.u.tile.ty = 3;                    /* the 2-pixel-high edge row */
    t.u.tile.chunk.len = 4 * 2 * 4 * 4;
    CHECK(proto_tile_check(&ii.u.image_info, &t.u.tile, &err) == 0);
    t.u.tile.chunk.len++;
    CHECK(proto_tile_check(&ii.u.image_info, &t.u.tile, &err) == -1);
    t.u.tile.chunk.len = 10;
    t.u.tile.tx = 4;
    CHECK(proto_tile_check(&ii.u.image_info, &t.u.tile, &err) == -1);
    t.u.tile.tx = 0;
    t.u.tile.job_id = 8;
    CHECK(proto_tile_check(&ii.u.image_info, &t.u.tile, &err) == -1);
}

/* --- names ----------------------------------------------------------- */

/* Decodes a SUBMIT whose only attachment is called name (len bytes) and
 * whose scene is called scene; returns what proto_decode returned. */
static int decode_names(const char *name, size_t len, const char *scene,
                        proto_msg *d, proto_err *err)
{
    static uint8_t p[1024];
    size_t n = 46, sl = strlen(scene);
    uint8_t *copy;
    int rc;

    memset(p, 0, 46);
    put32(p + 28, (uint32_t)-1);        /* depth -1 */
    p[40] = PROTO_PIXEL_HALF;
    put32(p + 42, 100);                 /* scene size */
    put16(p + n, 0);                    /* label "" */
    n += 2;
    put16(p + n, (uint16_t)sl);
    memcpy(p + n + 2, scene, sl);
    n += 2 + sl;
    put32(p + n, 1);
    put16(p + n + 4, (uint16_t)len);
    memcpy(p + n + 6, name, len);
    put64(p + n + 6 + len, 10);
    rc = decode_payload(PROTO_SUBMIT, p, n + 14 + len, d, err, &copy);
    free(copy);     /* d's views are not used after this */
    return rc == 1 ? 0 : -1;
}

/* Encodes the sample SUBMIT with attachments[1] called name and the scene
 * called scene; returns what proto_encode returned. */
static int encode_names(const char *name, const char *scene, proto_err *err)
{
    proto_msg m;
    proto_buf b;
    int rc;

    sample(PROTO_SUBMIT, &m);
    m.u.submit.attachments[1].name = proto_str_from(name);
    m.u.submit.scene_name = proto_str_from(scene);
    proto_buf_init(&b, 0);
    rc = proto_encode(&b, &m, err);
    proto_buf_free(&b);
    return rc;
}

/* Attachment names are relative paths (PROTOCOL.md section 3): a scene may
 * keep its meshes in subfolders, but no name may climb out of the job's
 * folder or spell one file two ways. The scene name stays a plain name. */
TEST(attachment_names)
{
    static const char *const good[] = {
        "rock.tmsh", "meshes/rock.tmsh", "a/b/c/d.tmsh", ".hidden.tmsh",
        "..a", "a..", "meshes/..rock", "x/.y/z", "a b/c d.tmsh",
        "\xc3\xa9t\xc3\xa9/maillage.tmsh",        /* UTF-8 */
    };
    static const struct { const char *name, *why; } bad[] = {
        { "", "empty" },
        { "/abs.tmsh", "relative" },
        { "/", "relative" },
        { "a//b.tmsh", "empty path component" },
        { "meshes/", "empty path component" },
        { ".", "\".\" or \"..\" path component" },
        { "..", "\".\" or \"..\" path component" },
        { "./rock.tmsh", "\".\" or \"..\" path component" },
        { "meshes/./rock.tmsh", "\".\" or \"..\" path component" },
        { "../rock.tmsh", "\".\" or \"..\" path component" },
        { "meshes/../../rock.tmsh", "\".\" or \"..\" path component" },
        { "meshes/..", "\".\" or \"..\" path component" },
        { "meshes\\rock.tmsh", "backslash" },
        { "mesh\trock", "control character" },
        { "mesh\xc0\xafrock", "UTF-8" },
    };
    static char longest[PROTO_MAX_NAME + 2];
    proto_msg d;
    proto_err err;
    size_t i;

    for (i = 0; i < sizeof good / sizeof good[0]; i++) {
        if (decode_names(good[i], strlen(good[i]), "s.json", &d, &err) < 0 ||
            encode_names(good[i], "s.json", &err) < 0) {
            fprintf(stderr, "  refused \"%s\": %s\n", good[i], err.msg);
            CHECK(!"a good attachment name was refused");
        }
    }
    CHECK(decode_names("meshes/rock.tmsh", 16, "", &d, &err) == 0);
    CHECK(d.u.submit.nattachments == 1);

    for (i = 0; i < sizeof bad / sizeof bad[0]; i++) {
        /* From the wire: the payload is malformed, fatal (section 6). */
        memset(&err, 0, sizeof err);
        if (decode_names(bad[i].name, strlen(bad[i].name), "s.json", &d,
                         &err) == 0) {
            fprintf(stderr, "  decoder accepted \"%s\"\n", bad[i].name);
            CHECK(!"a bad attachment name was accepted");
            continue;
        }
        CHECK(err.code == PROTO_E_BAD_FRAME && err.fatal);
        CHECK_STR_CONTAINS(err.msg, "SUBMIT: attachments[0].name ");
        CHECK_STR_CONTAINS(err.msg, bad[i].why);
        /* From the caller: a bad message, refused before it is sent. */
        memset(&err, 0, sizeof err);
        CHECK(encode_names(bad[i].name, "s.json", &err) == -1);
        CHECK(err.code == PROTO_E_BAD_REQUEST);
        CHECK_STR_CONTAINS(err.msg, "attachments[1].name");
    }

    /* The offset names the component at fault. */
    CHECK(decode_names("a/b//c", 6, "s.json", &d, &err) == -1);
    CHECK_STR_CONTAINS(err.msg, "(at byte 4)");
    CHECK(decode_names("a/b/..", 6, "s.json", &d, &err) == -1);
    CHECK_STR_CONTAINS(err.msg, "(at byte 4)");

    /* 255 bytes is the limit, slashes included. */
    memset(longest, 'a', sizeof longest);
    longest[1] = '/';
    CHECK(decode_names(longest, PROTO_MAX_NAME, "s.json", &d, &err) == 0);
    CHECK(decode_names(longest, PROTO_MAX_NAME + 1, "s.json", &d, &err) == -1);
    CHECK(err.code == PROTO_E_TOO_LARGE);

    /* The scene name keeps the plain-name rule: empty is fine, a path is
     * not (it is only used in messages, and old readers of job records
     * refuse a slash in it). */
    CHECK(decode_names("m.tmsh", 6, "", &d, &err) == 0);
    CHECK(decode_names("m.tmsh", 6, "..fig 1.json", &d, &err) == 0);
    CHECK(encode_names("m.tmsh", "", &err) == 0);
    CHECK(decode_names("m.tmsh", 6, "scenes/fig1.json", &d, &err) == -1);
    CHECK(err.code == PROTO_E_BAD_FRAME);
    CHECK_STR_CONTAINS(err.msg, "SUBMIT: scene name contains a path separator");
    CHECK(encode_names("m.tmsh", "scenes/fig1.json", &err) == -1);
    CHECK(err.code == PROTO_E_BAD_REQUEST);
    CHECK(decode_names("m.tmsh", 6, "..", &d, &err) == -1);
    CHECK_STR_CONTAINS(err.msg, "scene name must not be");
    CHECK(decode_names("m.tmsh", 6, "fig\\1.json", &d, &err) == -1);
    CHECK_STR_CONTAINS(err.msg, "scene name contains a backslash");
}

TEST(names_and_errors)
{
    proto_err err;
    size_t i;

    for (i = 0; i < NTYPES; i++)
        CHECK(proto_type_name(all_types[i]) != NULL);
    CHECK(proto_type_name(0) == NULL);
    CHECK(strcmp(proto_error_name(PROTO_E_BAD_SCENE), "BAD_SCENE") == 0);
    CHECK(strcmp(proto_state_name(PROTO_JOB_CANCELLED), "cancelled") == 0);
    CHECK(strcmp(proto_state_name(0), "unknown") == 0);

    proto_err_set(&err, PROTO_E_VERSION, "speaks %d..%d", 1, 1);
    CHECK(err.fatal == 1);
    proto_err_set(&err, PROTO_E_NO_SUCH_JOB, "job %d", 5);
    CHECK(err.fatal == 0 && strcmp(err.msg, "job 5") == 0);
    proto_err_set(NULL, PROTO_E_INTERNAL, "ignored");

    /* A message too long for an ERROR frame is cut, not overflowed. */
    {
        static char huge[4 * PROTO_MAX_MESSAGE];

        memset(huge, 'x', sizeof huge - 1);
        proto_err_set(&err, PROTO_E_BAD_SCENE, "%s", huge);
        CHECK(strlen(err.msg) == PROTO_MAX_MESSAGE - 1);
    }
}

int main(void)
{
    RUN(roundtrip_every_type);
    RUN(roundtrip_fields);
    RUN(list_reply_walk);
    RUN(golden_bytes);
    RUN(frame_stream);
    RUN(buf_queue);
    RUN(encode_failure_leaves_buffer);
    RUN(header_checks);
    RUN(truncation_everywhere);
    RUN(trailing_bytes);
    RUN(string_overruns);
    RUN(count_overruns);
    RUN(value_checks);
    RUN(decoder_rejects_bad_values);
    RUN(random_garbage);
    RUN(mutated_frames);
    RUN(tiles_and_bitmaps);
    RUN(attachment_names);
    RUN(names_and_errors);
    return test_summary("test_proto");
}
