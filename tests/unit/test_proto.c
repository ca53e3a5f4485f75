/*
 * test_proto.c -- unit tests of the TSRP codec (proto/proto.c).
 *
 * Two halves. Round trips: every message type encodes, decodes to the same
 * fields and re-encodes to the same bytes; one frame of every type (and
 * section 4's type table) is compared with bytes written by hand from
 * PROTOCOL.md, both ways, so the spec and the code agree.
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
    PROTO_ADMIN, PROTO_ADMIN_REPLY, PROTO_USAGE, PROTO_USAGE_REPLY,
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
    j.owner = proto_str_from("alice");
    j.owner_uid = 1001;
    j.owner_auth = PROTO_OWNER_MUNGE;
    return j;
}

static proto_job_info list_jobs[3];
static proto_usage_user usage_users[2];
static proto_usage_job usage_jobs[3];

/* Two users' totals of a USAGE_REPLY, with decayed usage. */
static void sample_usage_users(void)
{
    memset(usage_users, 0, sizeof usage_users);
    usage_users[0].user = proto_str_from("alice");
    usage_users[0].uid = 1001;
    usage_users[0].jobs = 5;
    usage_users[0].done = 3;
    usage_users[0].failed = 1;
    usage_users[0].cancelled = 1;
    usage_users[0].render_ms = 3600000;
    usage_users[0].rays = 1ull << 36;
    usage_users[0].tiles = 2040;
    usage_users[0].pixel_samples = 1920ull * 1080 * 64;
    usage_users[0].bytes = 1ull << 30;
    usage_users[0].first_ms = 1700000000000ll;
    usage_users[0].last_ms = 1700000500000ll;
    usage_users[0].decayed_ms = 1800000;
    usage_users[0].share_ppm = 900000;
    usage_users[1].user = proto_str_from("bob.m-2");
    usage_users[1].uid = -1;
    usage_users[1].jobs = 1;
    usage_users[1].first_ms = 1700000100000ll;
    usage_users[1].last_ms = 1700000100000ll;
    usage_users[1].decayed_ms = 200000;
    usage_users[1].share_ppm = 100000;
}

/* Three job rows: done, cancelled, and one still running. */
static void sample_usage_jobs(void)
{
    memset(usage_jobs, 0, sizeof usage_jobs);
    for (int i = 0; i < 3; i++) {
        usage_jobs[i].job_id = 30 - (uint64_t)i;
        usage_jobs[i].owner = proto_str_from(i == 1 ? "bob" : "alice");
        usage_jobs[i].owner_uid = i == 1 ? -1 : 1001;
        usage_jobs[i].owner_auth = i == 1 ? PROTO_OWNER_TOKEN : PROTO_OWNER_UNIX;
        usage_jobs[i].submitted_ms = 1700000000000ll + i;
        usage_jobs[i].render_ms = 1000u * (uint64_t)(i + 1);
        usage_jobs[i].tiles = 6;
    }
    usage_jobs[0].started_ms = 1700000001000ll;
    usage_jobs[0].ended_ms = 1700000009000ll;
    usage_jobs[0].outcome = PROTO_JOB_DONE;
    usage_jobs[0].rays = 123456789;
    usage_jobs[0].pixel_samples = 160 * 90 * 4;
    usage_jobs[0].bytes = 54321;
    usage_jobs[1].ended_ms = 1700000002000ll;
    usage_jobs[1].outcome = PROTO_JOB_CANCELLED;
    usage_jobs[2].started_ms = 1700000003000ll;
}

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
        m->u.list.flags = PROTO_LIST_MINE;
        m->u.list.limit = 10;
        m->u.list.user = proto_str_from("bob");
        break;
    case PROTO_ADMIN:
        m->u.admin.op = PROTO_ADMIN_DRAIN;
        break;
    case PROTO_ADMIN_REPLY: {
        proto_admin_reply *a = &m->u.admin_reply;
        a->host_flags = PROTO_HOST_DRAINING;
        a->workers = 8;
        a->busy = 3;
        a->queued = 4;
        a->running = 2;
        a->uptime_ms = 123456;
        a->software = proto_str_from("tesserad 0.1.0");
        break;
    }
    case PROTO_USAGE:
        m->u.usage.flags = PROTO_USAGE_JOBS;
        m->u.usage.since_ms = 1700000000000ll;
        m->u.usage.until_ms = 1700086400000ll;
        m->u.usage.limit = 100;
        m->u.usage.user = proto_str_from("alice");
        break;
    case PROTO_USAGE_REPLY:
        sample_usage_users();
        m->u.usage_reply.flags = PROTO_USAGE_MORE;
        m->u.usage_reply.now_ms = 1700000600000ll;
        m->u.usage_reply.half_life_s = 7 * 86400;
        m->u.usage_reply.count = 2;
        m->u.usage_reply.users = usage_users;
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
        m->u.hello_ok.version = 4;
        m->u.hello_ok.software = proto_str_from("tesserad 0.1.0");
        m->u.hello_ok.user = proto_str_from("alice");
        m->u.hello_ok.uid = 1001;
        m->u.hello_ok.auth = PROTO_OWNER_UNIX;
        m->u.hello_ok.flags = PROTO_HELLO_ADMIN;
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
        m->u.status.job = sample_job(9);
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
static int decode_copy(const uint8_t *buf, size_t len, uint16_t version,
                       proto_msg *m, proto_err *err, uint8_t **copy)
{
    size_t used = 0;

    *copy = malloc(len ? len : 1);
    if (!*copy)
        abort();
    if (len)
        memcpy(*copy, buf, len);
    return proto_frame_decode(*copy, len, version, m, &used, err);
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
    rc = decode_copy(frame, PROTO_HEADER_SIZE + n, 0, m, err, copy);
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
        CHECK(decode_copy(frame, len, 0, &d, &err, &copy) == 1);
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
    CHECK(frame && decode_copy(frame, len, 0, &d, &err, &copy) == 1);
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
    CHECK(frame && decode_copy(frame, len, 0, &d, &err, &copy) == 1);
    CHECK(d.u.progress.eta_ms == -1 && d.u.progress.rays == 1ull << 40);
    CHECK(d.u.progress.tiles_done == 5 && d.u.progress.tiles_total == 16);
    free(copy);
    free(frame);

    sample(PROTO_TILE, &m);
    frame = encode_exact(&m, &len);
    CHECK(frame && decode_copy(frame, len, 0, &d, &err, &copy) == 1);
    CHECK(d.u.tile.tx == 3 && d.u.tile.ty == 2);
    CHECK(d.u.tile.chunk.len == sizeof chunk &&
          memcmp(d.u.tile.chunk.ptr, chunk, sizeof chunk) == 0);
    free(copy);
    free(frame);

    sample(PROTO_SET_PRIORITY, &m);
    frame = encode_exact(&m, &len);
    CHECK(frame && decode_copy(frame, len, 0, &d, &err, &copy) == 1);
    CHECK(d.u.set_priority.priority == PROTO_MIN_PRIORITY);
    free(copy);
    free(frame);

    sample(PROTO_ERROR, &m);
    frame = encode_exact(&m, &len);
    CHECK(frame && decode_copy(frame, len, 0, &d, &err, &copy) == 1);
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
    CHECK(frame && decode_copy(frame, len, 0, &d, &err, &copy) == 1);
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
    CHECK(frame && decode_copy(frame, len, 0, &d, &err, &copy) == 1);
    cursor = 0;
    CHECK(proto_list_job(&d.u.list_reply, &cursor, &j) == 0);
    free(copy);
    free(frame);
}

TEST(usage_reply_walk)
{
    proto_msg m, d, again;
    proto_err err;
    proto_usage_user u;
    proto_usage_job j;
    uint8_t *frame, *copy = NULL, *frame2;
    size_t len, len2, cursor = 0;
    int n = 0;

    /* job rows: walked in order, re-encoded from the view to the same bytes */
    sample_usage_jobs();
    memset(&m, 0, sizeof m);
    m.type = PROTO_USAGE_REPLY;
    m.tag = 5;
    m.u.usage_reply.flags = PROTO_USAGE_JOBS;
    m.u.usage_reply.now_ms = 1700000010000ll;
    m.u.usage_reply.count = 3;
    m.u.usage_reply.jobs = usage_jobs;
    frame = encode_exact(&m, &len);
    CHECK(frame && decode_copy(frame, len, 0, &d, &err, &copy) == 1);
    while (proto_usage_next_job(&d.u.usage_reply, &cursor, &j) == 1) {
        CHECK(j.job_id == usage_jobs[n].job_id);
        CHECK(j.outcome == usage_jobs[n].outcome);
        CHECK(j.owner_uid == usage_jobs[n].owner_uid);
        CHECK(j.owner_auth == usage_jobs[n].owner_auth);
        CHECK(j.render_ms == usage_jobs[n].render_ms);
        CHECK(str_eq(j.owner, n == 1 ? "bob" : "alice"));
        n++;
    }
    CHECK(n == 3 && cursor == d.u.usage_reply.records.len);
    again = d;
    frame2 = encode_exact(&again, &len2);
    CHECK(frame2 && len2 == len && memcmp(frame, frame2, len) == 0);
    free(frame2);
    free(copy);
    free(frame);

    /* user totals: the sample's two */
    sample(PROTO_USAGE_REPLY, &m);
    frame = encode_exact(&m, &len);
    CHECK(frame && decode_copy(frame, len, 0, &d, &err, &copy) == 1);
    cursor = 0;
    n = 0;
    CHECK(d.u.usage_reply.flags == PROTO_USAGE_MORE);
    while (proto_usage_next_user(&d.u.usage_reply, &cursor, &u) == 1) {
        CHECK(str_eq(u.user, n ? "bob.m-2" : "alice"));
        CHECK(u.uid == usage_users[n].uid && u.jobs == usage_users[n].jobs);
        CHECK(u.decayed_ms == usage_users[n].decayed_ms);
        n++;
    }
    CHECK(n == 2);
    free(copy);
    free(frame);

    /* an empty report */
    memset(&m, 0, sizeof m);
    m.type = PROTO_USAGE_REPLY;
    m.u.usage_reply.now_ms = 1;
    frame = encode_exact(&m, &len);
    CHECK(frame && len == PROTO_HEADER_SIZE + 20);
    CHECK(frame && decode_copy(frame, len, 0, &d, &err, &copy) == 1);
    cursor = 0;
    CHECK(proto_usage_next_user(&d.u.usage_reply, &cursor, &u) == 0);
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

/* --- every message type, byte by byte from PROTOCOL.md ---------------- */

/*
 * One test per message type of section 4's table (ADMIN's aside). Each frame
 * below was written by hand from the spec, not printed by the encoder: the
 * 16-byte header of section 4 (magic "TSRP", u16 type, u16 flags 0, u32
 * payload length, u32 tag), then the fields of the type's table in section
 * 7, little-endian (section 3), a str as a u16 length and its bytes, a
 * bytes field as a u32 length and its bytes. The message built with the
 * codec must encode to exactly these bytes, and the bytes must decode to
 * exactly the message: field by field, so that two swapped fields of the
 * same width are caught as well.
 */

/* Encodes m, compares with want[0..n), and decodes want into *d (first
 * filled with junk, so a field the decoder skips cannot pass by chance).
 * Returns 1 when both hold; *copy holds the views of *d, free it. */
static int spec_frame(const proto_msg *m, const uint8_t *want, size_t n,
                      proto_msg *d, uint8_t **copy)
{
    proto_err err;
    uint8_t *got;
    size_t len = 0, i;
    int ok = 1;

    got = encode_exact(m, &len);
    if (!got || len != n || memcmp(got, want, n) != 0) {
        for (i = 0; got && i < len && i < n && got[i] == want[i]; i++)
            ;
        fprintf(stderr, "  %s: encoded %zu bytes, the spec's frame has %zu; "
                "first difference at byte %zu\n", proto_type_name(m->type),
                len, n, i);
        ok = 0;
    }
    free(got);
    memset(d, 0xa5, sizeof *d);
    if (decode_copy(want, n, m->version, d, &err, copy) != 1) {
        fprintf(stderr, "  %s: the spec's frame does not decode: %s\n",
                proto_type_name(m->type), err.msg);
        return 0;
    }
    return ok && d->type == m->type && d->tag == m->tag;
}

static int bytes_eq(proto_bytes b, const uint8_t *p, size_t n)
{
    return b.len == n && (n == 0 || memcmp(b.ptr, p, n) == 0);
}

/* 7.1: versions 1..2, auth none, "tessera 0.1.0", no credentials. */
TEST(spec_hello)
{
    static const uint8_t f[] = {
        'T', 'S', 'R', 'P', 0x01, 0x00, 0x00, 0x00,     /* HELLO, flags 0 */
        0x19, 0x00, 0x00, 0x00, 0x0d, 0x0c, 0x0b, 0x0a, /* len 25, tag */
        0x01, 0x00,                                     /* min_version 1 */
        0x02, 0x00,                                     /* max_version 2 */
        0x00, 0x00,                                     /* auth_method 0 */
        0x0d, 0x00, 't', 'e', 's', 's', 'e', 'r', 'a', ' ',
        '0', '.', '1', '.', '0',                        /* software */
        0x00, 0x00, 0x00, 0x00,                         /* credentials */
    };
    proto_msg m, d;
    uint8_t *copy = NULL;

    memset(&m, 0, sizeof m);
    m.type = PROTO_HELLO;
    m.tag = 0x0a0b0c0du;
    m.u.hello.min_version = 1;
    m.u.hello.max_version = 2;
    m.u.hello.auth_method = PROTO_AUTH_NONE;
    m.u.hello.software = proto_str_from("tessera 0.1.0");
    CHECK(spec_frame(&m, f, sizeof f, &d, &copy));
    CHECK(d.u.hello.min_version == 1 && d.u.hello.max_version == 2);
    CHECK(d.u.hello.auth_method == 0);
    CHECK(str_eq(d.u.hello.software, "tessera 0.1.0"));
    CHECK(d.u.hello.credentials.len == 0);
    free(copy);
}

/* 7.2: version 2, "tesserad 0.1.0". */
TEST(spec_hello_ok)
{
    static const uint8_t f[] = {
        'T', 'S', 'R', 'P', 0x41, 0x00, 0x00, 0x00,     /* HELLO_OK */
        0x12, 0x00, 0x00, 0x00, 0x0d, 0x0c, 0x0b, 0x0a, /* len 18, tag */
        0x02, 0x00,                                     /* version 2 */
        0x0e, 0x00, 't', 'e', 's', 's', 'e', 'r', 'a', 'd', ' ',
        '0', '.', '1', '.', '0',                        /* software */
    };
    proto_msg m, d;
    uint8_t *copy = NULL;

    memset(&m, 0, sizeof m);
    m.type = PROTO_HELLO_OK;
    m.tag = 0x0a0b0c0du;
    m.u.hello_ok.version = 2;
    m.u.hello_ok.software = proto_str_from("tesserad 0.1.0");
    CHECK(spec_frame(&m, f, sizeof f, &d, &copy));
    CHECK(d.u.hello_ok.version == 2);
    CHECK(str_eq(d.u.hello_ok.software, "tesserad 0.1.0"));
    free(copy);
}

/* 7.3: job 0x0102030405060708, NO_SUCH_JOB (8), not fatal, a message with
 * a tab and a newline (allowed in text). */
TEST(spec_error)
{
    static const uint8_t f[] = {
        'T', 'S', 'R', 'P', 0x40, 0x00, 0x00, 0x00,     /* ERROR */
        0x13, 0x00, 0x00, 0x00, 0x03, 0x00, 0x00, 0x00, /* len 19, tag 3 */
        0x08, 0x07, 0x06, 0x05, 0x04, 0x03, 0x02, 0x01, /* job_id */
        0x08, 0x00,                                     /* code 8 */
        0x00,                                           /* fatal 0 */
        0x06, 0x00, 'g', 'o', 'n', 'e', '\t', '\n',     /* message */
    };
    proto_msg m, d;
    uint8_t *copy = NULL;

    memset(&m, 0, sizeof m);
    m.type = PROTO_ERROR;
    m.tag = 3;
    m.u.error.job_id = 0x0102030405060708ull;
    m.u.error.code = PROTO_E_NO_SUCH_JOB;
    m.u.error.fatal = 0;
    m.u.error.message = proto_str_from("gone\t\n");
    CHECK(spec_frame(&m, f, sizeof f, &d, &copy));
    CHECK(d.u.error.job_id == 0x0102030405060708ull);
    CHECK(d.u.error.code == PROTO_E_NO_SUCH_JOB && d.u.error.fatal == 0);
    CHECK(str_eq(d.u.error.message, "gone\t\n"));
    free(copy);
}

/* 7.4: PING with nonce 0x0123456789abcdef. */
TEST(spec_ping)
{
    static const uint8_t f[] = {
        'T', 'S', 'R', 'P', 0x02, 0x00, 0x00, 0x00,     /* PING */
        0x08, 0x00, 0x00, 0x00, 0x04, 0x03, 0x02, 0x01, /* len 8, tag */
        0xef, 0xcd, 0xab, 0x89, 0x67, 0x45, 0x23, 0x01, /* nonce */
    };
    proto_msg m, d;
    uint8_t *copy = NULL;

    memset(&m, 0, sizeof m);
    m.type = PROTO_PING;
    m.tag = 0x01020304u;
    m.u.ping.nonce = 0x0123456789abcdefull;
    CHECK(spec_frame(&m, f, sizeof f, &d, &copy));
    CHECK(d.u.ping.nonce == 0x0123456789abcdefull);
    free(copy);
}

/* 7.4: PONG returns the nonce of section 4's PING example. */
TEST(spec_pong)
{
    static const uint8_t f[] = {
        'T', 'S', 'R', 'P', 0x42, 0x00, 0x00, 0x00,     /* PONG */
        0x08, 0x00, 0x00, 0x00, 0x2a, 0x00, 0x00, 0x00, /* len 8, tag 42 */
        0x10, 0x32, 0x54, 0x76, 0x98, 0xba, 0xdc, 0xfe, /* nonce */
    };
    proto_msg m, d;
    uint8_t *copy = NULL;

    memset(&m, 0, sizeof m);
    m.type = PROTO_PONG;
    m.tag = 42;
    m.u.ping.nonce = 0xfedcba9876543210ull;
    CHECK(spec_frame(&m, f, sizeof f, &d, &copy));
    CHECK(d.u.ping.nonce == 0xfedcba9876543210ull);
    free(copy);
}

/* 7.5: the SUBMIT of section 1's example, with a second attachment in a
 * subfolder and every fixed field set to a distinct value. */
TEST(spec_submit)
{
    static const uint8_t f[] = {
        'T', 'S', 'R', 'P', 0x03, 0x00, 0x00, 0x00,     /* SUBMIT */
        0x73, 0x00, 0x00, 0x00, 0x02, 0x00, 0x00, 0x00, /* len 115, tag 2 */
        0x03, 0x00, 0x00, 0x00,                         /* flags TILES|PROGRESS */
        0xfb, 0xff, 0xff, 0xff,                         /* priority -5 */
        0x11, 0x22, 0x33, 0x44, 0x55, 0x66, 0x77, 0x88, /* client_token */
        0x80, 0x07, 0x00, 0x00,                         /* width 1920 */
        0x38, 0x04, 0x00, 0x00,                         /* height 1080 */
        0x40, 0x00, 0x00, 0x00,                         /* spp 64 */
        0xff, 0xff, 0xff, 0xff,                         /* depth -1 */
        0x40, 0x00, 0x00, 0x00,                         /* tile_w 64 */
        0x20, 0x00, 0x00, 0x00,                         /* tile_h 32 */
        0x01,                                           /* pixel_type half */
        0x04,                                           /* compression PIZ */
        0x91, 0x4e, 0x00, 0x00,                         /* scene_size 20113 */
        0x05, 0x00, 'f', 'i', 'g', ' ', '1',            /* label */
        0x09, 0x00, 'f', 'i', 'g', '1', '.', 'j', 's', 'o', 'n', /* scene_name */
        0x02, 0x00, 0x00, 0x00,                         /* attachment_count */
        0x0b, 0x00, 't', 'e', 'a', 'p', 'o', 't', '.', 't', 'm', 's', 'h',
        0x14, 0x00, 0x10, 0x00, 0x00, 0x00, 0x00, 0x00, /* size 1048596 */
        0x10, 0x00, 'm', 'e', 's', 'h', 'e', 's', '/',
        'r', 'o', 'c', 'k', '.', 't', 'm', 's', 'h',
        0x2c, 0x01, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, /* size 300 */
    };
    proto_msg m, d;
    proto_submit *s = &m.u.submit, *r = &d.u.submit;
    uint8_t *copy = NULL;

    memset(&m, 0, sizeof m);
    m.type = PROTO_SUBMIT;
    m.tag = 2;
    s->flags = PROTO_STREAM_TILES | PROTO_STREAM_PROGRESS;
    s->priority = -5;
    s->client_token = 0x8877665544332211ull;
    s->width = 1920;
    s->height = 1080;
    s->spp = 64;
    s->depth = -1;
    s->tile_w = 64;
    s->tile_h = 32;
    s->pixel_type = PROTO_PIXEL_HALF;
    s->compression = PROTO_COMPRESS_PIZ;
    s->scene_size = 20113;
    s->label = proto_str_from("fig 1");
    s->scene_name = proto_str_from("fig1.json");
    s->nattachments = 2;
    s->attachments[0].name = proto_str_from("teapot.tmsh");
    s->attachments[0].size = 1048596;
    s->attachments[1].name = proto_str_from("meshes/rock.tmsh");
    s->attachments[1].size = 300;
    CHECK(spec_frame(&m, f, sizeof f, &d, &copy));
    CHECK(r->flags == (PROTO_STREAM_TILES | PROTO_STREAM_PROGRESS));
    CHECK(r->priority == -5);
    CHECK(r->client_token == 0x8877665544332211ull);
    CHECK(r->width == 1920 && r->height == 1080 && r->spp == 64);
    CHECK(r->depth == -1);
    CHECK(r->tile_w == 64 && r->tile_h == 32);
    CHECK(r->pixel_type == PROTO_PIXEL_HALF);
    CHECK(r->compression == PROTO_COMPRESS_PIZ);
    CHECK(r->scene_size == 20113);
    CHECK(str_eq(r->label, "fig 1"));
    CHECK(str_eq(r->scene_name, "fig1.json"));
    CHECK(r->nattachments == 2);
    CHECK(str_eq(r->attachments[0].name, "teapot.tmsh"));
    CHECK(r->attachments[0].size == 1048596);
    CHECK(str_eq(r->attachments[1].name, "meshes/rock.tmsh"));
    CHECK(r->attachments[1].size == 300);
    free(copy);
}

/* 7.6: the READY of section 1's example: 20113 + 1048596 bytes. */
TEST(spec_ready)
{
    static const uint8_t f[] = {
        'T', 'S', 'R', 'P', 0x43, 0x00, 0x00, 0x00,     /* READY */
        0x08, 0x00, 0x00, 0x00, 0x02, 0x00, 0x00, 0x00, /* len 8, tag 2 */
        0xa5, 0x4e, 0x10, 0x00, 0x00, 0x00, 0x00, 0x00, /* 1068709 */
    };
    proto_msg m, d;
    uint8_t *copy = NULL;

    memset(&m, 0, sizeof m);
    m.type = PROTO_READY;
    m.tag = 2;
    m.u.ready.upload_bytes = 1068709;
    CHECK(spec_frame(&m, f, sizeof f, &d, &copy));
    CHECK(d.u.ready.upload_bytes == 1068709);
    free(copy);
}

/* 7.7: 5 opaque bytes (a NUL and high bytes among them) at offset 1 MiB. */
TEST(spec_data)
{
    static const uint8_t f[] = {
        'T', 'S', 'R', 'P', 0x04, 0x00, 0x00, 0x00,     /* DATA */
        0x11, 0x00, 0x00, 0x00, 0x02, 0x00, 0x00, 0x00, /* len 17, tag 2 */
        0x00, 0x00, 0x10, 0x00, 0x00, 0x00, 0x00, 0x00, /* offset 1048576 */
        0x05, 0x00, 0x00, 0x00, 0x7b, 0x0a, 0x00, 0xff, 0x80, /* data */
    };
    static const uint8_t bytes[] = { 0x7b, 0x0a, 0x00, 0xff, 0x80 };
    proto_msg m, d;
    uint8_t *copy = NULL;

    memset(&m, 0, sizeof m);
    m.type = PROTO_DATA;
    m.tag = 2;
    m.u.data.offset = 1048576;
    m.u.data.bytes.ptr = bytes;
    m.u.data.bytes.len = sizeof bytes;
    CHECK(spec_frame(&m, f, sizeof f, &d, &copy));
    CHECK(d.u.data.offset == 1048576);
    CHECK(bytes_eq(d.u.data.bytes, bytes, sizeof bytes));
    free(copy);
}

/* 7.8: no payload at all. */
TEST(spec_submit_end)
{
    static const uint8_t f[] = {
        'T', 'S', 'R', 'P', 0x05, 0x00, 0x00, 0x00,     /* SUBMIT_END */
        0x00, 0x00, 0x00, 0x00, 0xee, 0xff, 0xc0, 0x00, /* len 0, tag */
    };
    proto_msg m, d;
    uint8_t *copy = NULL;

    memset(&m, 0, sizeof m);
    m.type = PROTO_SUBMIT_END;
    m.tag = 0x00c0ffeeu;
    CHECK(spec_frame(&m, f, sizeof f, &d, &copy));
    free(copy);
}

/* 7.9: job 0x123456789a, EXISTING, third in the queue. */
TEST(spec_accepted)
{
    static const uint8_t f[] = {
        'T', 'S', 'R', 'P', 0x44, 0x00, 0x00, 0x00,     /* ACCEPTED */
        0x10, 0x00, 0x00, 0x00, 0x02, 0x00, 0x00, 0x00, /* len 16, tag 2 */
        0x9a, 0x78, 0x56, 0x34, 0x12, 0x00, 0x00, 0x00, /* job_id */
        0x01, 0x00, 0x00, 0x00,                         /* flags EXISTING */
        0x03, 0x00, 0x00, 0x00,                         /* queue_pos 3 */
    };
    proto_msg m, d;
    uint8_t *copy = NULL;

    memset(&m, 0, sizeof m);
    m.type = PROTO_ACCEPTED;
    m.tag = 2;
    m.u.accepted.job_id = 0x123456789aull;
    m.u.accepted.flags = PROTO_ACCEPTED_EXISTING;
    m.u.accepted.queue_pos = 3;
    CHECK(spec_frame(&m, f, sizeof f, &d, &copy));
    CHECK(d.u.accepted.job_id == 0x123456789aull);
    CHECK(d.u.accepted.flags == PROTO_ACCEPTED_EXISTING);
    CHECK(d.u.accepted.queue_pos == 3);
    free(copy);
}

/* 7.10: job 17, tiles and progress, a bitmap holding tiles 0, 2 and 8. */
TEST(spec_attach)
{
    static const uint8_t f[] = {
        'T', 'S', 'R', 'P', 0x06, 0x00, 0x00, 0x00,     /* ATTACH */
        0x12, 0x00, 0x00, 0x00, 0x05, 0x00, 0x00, 0x00, /* len 18, tag 5 */
        0x11, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, /* job_id 17 */
        0x03, 0x00, 0x00, 0x00,                         /* flags */
        0x02, 0x00, 0x00, 0x00, 0x05, 0x01,             /* have */
    };
    static const uint8_t bm[] = { 0x05, 0x01 };
    proto_msg m, d;
    uint8_t *copy = NULL;

    memset(&m, 0, sizeof m);
    m.type = PROTO_ATTACH;
    m.tag = 5;
    m.u.attach.job_id = 17;
    m.u.attach.flags = PROTO_STREAM_TILES | PROTO_STREAM_PROGRESS;
    m.u.attach.have.ptr = bm;
    m.u.attach.have.len = sizeof bm;
    CHECK(spec_frame(&m, f, sizeof f, &d, &copy));
    CHECK(d.u.attach.job_id == 17);
    CHECK(d.u.attach.flags == (PROTO_STREAM_TILES | PROTO_STREAM_PROGRESS));
    CHECK(bytes_eq(d.u.attach.have, bm, sizeof bm));
    free(copy);
}

/* 7.15: STATUS of job 2^32 + 1. */
TEST(spec_status)
{
    static const uint8_t f[] = {
        'T', 'S', 'R', 'P', 0x07, 0x00, 0x00, 0x00,     /* STATUS */
        0x08, 0x00, 0x00, 0x00, 0x03, 0x00, 0x00, 0x00, /* len 8, tag 3 */
        0x01, 0x00, 0x00, 0x00, 0x01, 0x00, 0x00, 0x00, /* job_id */
    };
    proto_msg m, d;
    uint8_t *copy = NULL;

    memset(&m, 0, sizeof m);
    m.type = PROTO_STATUS;
    m.tag = 3;
    m.u.job.job_id = 0x100000001ull;
    CHECK(spec_frame(&m, f, sizeof f, &d, &copy));
    CHECK(d.u.job.job_id == 0x100000001ull);
    free(copy);
}

/* 7.18: queued, running and cancelled jobs: 1 << 1 | 1 << 2 | 1 << 5. */
TEST(spec_list)
{
    static const uint8_t f[] = {
        'T', 'S', 'R', 'P', 0x08, 0x00, 0x00, 0x00,     /* LIST */
        0x04, 0x00, 0x00, 0x00, 0x06, 0x00, 0x00, 0x00, /* len 4, tag 6 */
        0x26, 0x00, 0x00, 0x00,                         /* state_mask */
    };
    proto_msg m, d;
    uint8_t *copy = NULL;

    memset(&m, 0, sizeof m);
    m.type = PROTO_LIST;
    m.version = 3;
    m.tag = 6;
    m.u.list.state_mask = 1u << PROTO_JOB_QUEUED | 1u << PROTO_JOB_RUNNING |
                          1u << PROTO_JOB_CANCELLED;
    CHECK(spec_frame(&m, f, sizeof f, &d, &copy));
    CHECK(d.u.list.state_mask == 0x26);
    free(copy);
}

/* 7.15: CANCEL job 42. */
TEST(spec_cancel)
{
    static const uint8_t f[] = {
        'T', 'S', 'R', 'P', 0x09, 0x00, 0x00, 0x00,     /* CANCEL */
        0x08, 0x00, 0x00, 0x00, 0x07, 0x00, 0x00, 0x00, /* len 8, tag 7 */
        0x2a, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, /* job_id 42 */
    };
    proto_msg m, d;
    uint8_t *copy = NULL;

    memset(&m, 0, sizeof m);
    m.type = PROTO_CANCEL;
    m.tag = 7;
    m.u.job.job_id = 42;
    CHECK(spec_frame(&m, f, sizeof f, &d, &copy));
    CHECK(d.u.job.job_id == 42);
    free(copy);
}

/* 7.16: job 17 to the lowest priority, -100. */
TEST(spec_set_priority)
{
    static const uint8_t f[] = {
        'T', 'S', 'R', 'P', 0x0a, 0x00, 0x00, 0x00,     /* SET_PRIORITY */
        0x0c, 0x00, 0x00, 0x00, 0x08, 0x00, 0x00, 0x00, /* len 12, tag 8 */
        0x11, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, /* job_id 17 */
        0x9c, 0xff, 0xff, 0xff,                         /* priority -100 */
    };
    proto_msg m, d;
    uint8_t *copy = NULL;

    memset(&m, 0, sizeof m);
    m.type = PROTO_SET_PRIORITY;
    m.tag = 8;
    m.u.set_priority.job_id = 17;
    m.u.set_priority.priority = -100;
    CHECK(spec_frame(&m, f, sizeof f, &d, &copy));
    CHECK(d.u.set_priority.job_id == 17 && d.u.set_priority.priority == -100);
    free(copy);
}

/* 7.11: 1920x1080 in 64x32 tiles: 30 across, ceil(1080 / 32) = 34 down. */
TEST(spec_image_info)
{
    static const uint8_t f[] = {
        'T', 'S', 'R', 'P', 0x45, 0x00, 0x00, 0x00,     /* IMAGE_INFO */
        0x2b, 0x00, 0x00, 0x00, 0x02, 0x00, 0x00, 0x00, /* len 43, tag 2 */
        0x11, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, /* job_id 17 */
        0x80, 0x07, 0x00, 0x00,                         /* width 1920 */
        0x38, 0x04, 0x00, 0x00,                         /* height 1080 */
        0x40, 0x00, 0x00, 0x00,                         /* tile_w 64 */
        0x20, 0x00, 0x00, 0x00,                         /* tile_h 32 */
        0x1e, 0x00, 0x00, 0x00,                         /* tiles_x 30 */
        0x22, 0x00, 0x00, 0x00,                         /* tiles_y 34 */
        0x10, 0x00, 0x00, 0x00,                         /* spp 16 */
        0x05, 0x00, 0x00, 0x00,                         /* depth 5 */
        0x02,                                           /* pixel_type float */
        0x03,                                           /* compression ZIP */
        0x04,                                           /* channels 4 */
    };
    proto_msg m, d;
    proto_image_info *ii = &m.u.image_info, *r = &d.u.image_info;
    uint8_t *copy = NULL;

    memset(&m, 0, sizeof m);
    m.type = PROTO_IMAGE_INFO;
    m.tag = 2;
    ii->job_id = 17;
    ii->width = 1920;
    ii->height = 1080;
    ii->tile_w = 64;
    ii->tile_h = 32;
    ii->tiles_x = 30;
    ii->tiles_y = 34;
    ii->spp = 16;
    ii->depth = 5;
    ii->pixel_type = PROTO_PIXEL_FLOAT;
    ii->compression = PROTO_COMPRESS_ZIP;
    ii->channels = PROTO_CHANNELS;
    CHECK(spec_frame(&m, f, sizeof f, &d, &copy));
    CHECK(r->job_id == 17 && r->width == 1920 && r->height == 1080);
    CHECK(r->tile_w == 64 && r->tile_h == 32);
    CHECK(r->tiles_x == 30 && r->tiles_y == 34);
    CHECK(r->spp == 16 && r->depth == 5);
    CHECK(r->pixel_type == PROTO_PIXEL_FLOAT);
    CHECK(r->compression == PROTO_COMPRESS_ZIP);
    CHECK(r->channels == 4);
    free(copy);
}

/* 7.12: tile (5, 2) of job 17, a 4-byte chunk. */
TEST(spec_tile)
{
    static const uint8_t f[] = {
        'T', 'S', 'R', 'P', 0x46, 0x00, 0x00, 0x00,     /* TILE */
        0x18, 0x00, 0x00, 0x00, 0x02, 0x00, 0x00, 0x00, /* len 24, tag 2 */
        0x11, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, /* job_id 17 */
        0x05, 0x00, 0x00, 0x00,                         /* tx 5 */
        0x02, 0x00, 0x00, 0x00,                         /* ty 2 */
        0x04, 0x00, 0x00, 0x00, 0xde, 0xad, 0xbe, 0xef, /* chunk */
    };
    static const uint8_t ck[] = { 0xde, 0xad, 0xbe, 0xef };
    proto_msg m, d;
    uint8_t *copy = NULL;

    memset(&m, 0, sizeof m);
    m.type = PROTO_TILE;
    m.tag = 2;
    m.u.tile.job_id = 17;
    m.u.tile.tx = 5;
    m.u.tile.ty = 2;
    m.u.tile.chunk.ptr = ck;
    m.u.tile.chunk.len = sizeof ck;
    CHECK(spec_frame(&m, f, sizeof f, &d, &copy));
    CHECK(d.u.tile.job_id == 17 && d.u.tile.tx == 5 && d.u.tile.ty == 2);
    CHECK(bytes_eq(d.u.tile.chunk, ck, sizeof ck));
    free(copy);
}

/* 7.13: section 1's "2/510 tiles, 1.9e6 rays, 0.4 s elapsed, 98 s left". */
TEST(spec_progress)
{
    static const uint8_t f[] = {
        'T', 'S', 'R', 'P', 0x47, 0x00, 0x00, 0x00,     /* PROGRESS */
        0x2d, 0x00, 0x00, 0x00, 0x02, 0x00, 0x00, 0x00, /* len 45, tag 2 */
        0x11, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, /* job_id 17 */
        0x02, 0x00, 0x00, 0x00,                         /* tiles_done 2 */
        0xfe, 0x01, 0x00, 0x00,                         /* tiles_total 510 */
        0xe0, 0xfd, 0x1c, 0x00, 0x00, 0x00, 0x00, 0x00, /* rays 1900000 */
        0x90, 0x01, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, /* elapsed_ms 400 */
        0xd0, 0x7e, 0x01, 0x00, 0x00, 0x00, 0x00, 0x00, /* eta_ms 98000 */
        0x00, 0x00, 0x00, 0x00,                         /* queue_pos 0 */
        0x02,                                           /* state RUNNING */
    };
    proto_msg m, d;
    proto_progress *p = &m.u.progress, *r = &d.u.progress;
    uint8_t *copy = NULL;

    memset(&m, 0, sizeof m);
    m.type = PROTO_PROGRESS;
    m.tag = 2;
    p->job_id = 17;
    p->tiles_done = 2;
    p->tiles_total = 510;
    p->rays = 1900000;
    p->elapsed_ms = 400;
    p->eta_ms = 98000;
    p->queue_pos = 0;
    p->state = PROTO_JOB_RUNNING;
    CHECK(spec_frame(&m, f, sizeof f, &d, &copy));
    CHECK(r->job_id == 17 && r->tiles_done == 2 && r->tiles_total == 510);
    CHECK(r->rays == 1900000 && r->elapsed_ms == 400 && r->eta_ms == 98000);
    CHECK(r->queue_pos == 0 && r->state == PROTO_JOB_RUNNING);
    free(copy);
}

/* 7.14: job 17 failed after 3.1e9 rays and 97.2 s. */
TEST(spec_end)
{
    static const uint8_t f[] = {
        'T', 'S', 'R', 'P', 0x48, 0x00, 0x00, 0x00,     /* END */
        0x28, 0x00, 0x00, 0x00, 0x02, 0x00, 0x00, 0x00, /* len 40, tag 2 */
        0x11, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, /* job_id 17 */
        0x00, 0x3f, 0xc6, 0xb8, 0x00, 0x00, 0x00, 0x00, /* rays 3100000000 */
        0xb0, 0x7b, 0x01, 0x00, 0x00, 0x00, 0x00, 0x00, /* elapsed_ms 97200 */
        0x04,                                           /* state FAILED */
        0x0d, 0x00, 'o', 'u', 't', ' ', 'o', 'f', ' ',
        'm', 'e', 'm', 'o', 'r', 'y',                   /* message */
    };
    proto_msg m, d;
    uint8_t *copy = NULL;

    memset(&m, 0, sizeof m);
    m.type = PROTO_END;
    m.tag = 2;
    m.u.end.job_id = 17;
    m.u.end.rays = 3100000000ull;
    m.u.end.elapsed_ms = 97200;
    m.u.end.state = PROTO_JOB_FAILED;
    m.u.end.message = proto_str_from("out of memory");
    CHECK(spec_frame(&m, f, sizeof f, &d, &copy));
    CHECK(d.u.end.job_id == 17 && d.u.end.rays == 3100000000ull);
    CHECK(d.u.end.elapsed_ms == 97200 && d.u.end.state == PROTO_JOB_FAILED);
    CHECK(str_eq(d.u.end.message, "out of memory"));
    free(copy);
}

/* Two string views with the same bytes (memcmp may not see a NULL view,
 * even of length 0: UBSan says so). */
static int view_eq(proto_str a, proto_str b)
{
    return a.len == b.len && (a.len == 0 || !memcmp(a.ptr, b.ptr, a.len));
}

/* Checks every field of a decoded job record against the expected one. */
static int job_eq(const proto_job_info *a, const proto_job_info *b)
{
    return a->job_id == b->job_id && a->priority == b->priority &&
           a->tiles_done == b->tiles_done && a->tiles_total == b->tiles_total &&
           a->width == b->width && a->height == b->height &&
           a->spp == b->spp && a->queue_pos == b->queue_pos &&
           a->rays == b->rays && a->submitted_ms == b->submitted_ms &&
           a->started_ms == b->started_ms &&
           a->finished_ms == b->finished_ms &&
           a->elapsed_ms == b->elapsed_ms && a->eta_ms == b->eta_ms &&
           a->state == b->state && view_eq(a->label, b->label) &&
           view_eq(a->scene_name, b->scene_name) &&
           view_eq(a->message, b->message) && view_eq(a->owner, b->owner) &&
           a->owner_uid == b->owner_uid && a->owner_auth == b->owner_auth &&
           a->flags == b->flags;
}

/* The 85 fixed bytes of job 17's record (job17() below, 7.19), as the
 * examples of 7.20 have them. */
#define JOB17_FIXED \
    0x11, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, /* job_id 17 */ \
    0xf9, 0xff, 0xff, 0xff, /* priority -7 */ \
    0x0c, 0x00, 0x00, 0x00, /* tiles_done 12 */ \
    0xfe, 0x01, 0x00, 0x00, /* tiles_total 510 */ \
    0x80, 0x07, 0x00, 0x00, /* width 1920 */ \
    0x38, 0x04, 0x00, 0x00, /* height 1080 */ \
    0x04, 0x00, 0x00, 0x00, /* spp 4 */ \
    0x00, 0x00, 0x00, 0x00, /* queue_pos 0 */ \
    0x14, 0x1a, 0x99, 0xbe, 0x1c, 0x00, 0x00, 0x00, /* rays 123456789012 */ \
    0x7b, 0x68, 0xe5, 0xcf, 0x8b, 0x01, 0x00, 0x00, /* submitted_ms */ \
    0xe8, 0x6b, 0xe5, 0xcf, 0x8b, 0x01, 0x00, 0x00, /* started_ms */ \
    0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, /* finished_ms 0 */ \
    0xd7, 0x11, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, /* elapsed_ms 4567 */ \
    0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, /* eta_ms -1 */ \
    0x02, /* state RUNNING */

/* The fixed fields of the job record of the examples of 7.19 and 7.20:
 * job 17, running, 12 of 510 tiles of 1920x1080 at 4 spp. */
static void job17(proto_job_info *j)
{
    j->job_id = 17;
    j->priority = -7;
    j->tiles_done = 12;
    j->tiles_total = 510;
    j->width = 1920;
    j->height = 1080;
    j->spp = 4;
    j->queue_pos = 0;
    j->rays = 123456789012ull;
    j->submitted_ms = 1700000000123ll;
    j->started_ms = 1700000001000ll;
    j->finished_ms = 0;
    j->elapsed_ms = 4567;
    j->eta_ms = -1;
    j->state = PROTO_JOB_RUNNING;
}

/* 7.19, 7.20: a running job with a UTF-8 label and an unknown eta. */
TEST(spec_status_reply)
{
    static const uint8_t f[] = {
        'T', 'S', 'R', 'P', 0x49, 0x00, 0x00, 0x00,     /* STATUS_REPLY */
        0x6f, 0x00, 0x00, 0x00, 0x03, 0x00, 0x00, 0x00, /* len 111, tag 3 */
        JOB17_FIXED
        0x0b, 0x00, 'f', 'i', 'g', ' ', '1', ' ',
        0xc3, 0xa9, 't', 0xc3, 0xa9,                    /* label "fig 1 été" */
        0x09, 0x00, 'f', 'i', 'g', '1', '.', 'j', 's', 'o', 'n', /* scene_name */
        0x00, 0x00,                                     /* message "" */
    };
    proto_msg m, d;
    proto_job_info *j = &m.u.status.job;
    uint8_t *copy = NULL;

    memset(&m, 0, sizeof m);
    m.type = PROTO_STATUS_REPLY;
    m.version = 3;
    m.tag = 3;
    job17(j);
    j->label = proto_str_from("fig 1 \xc3\xa9t\xc3\xa9");
    j->scene_name = proto_str_from("fig1.json");
    j->message = proto_str_from("");
    CHECK(spec_frame(&m, f, sizeof f, &d, &copy));
    CHECK(job_eq(&d.u.status.job, j));
    free(copy);
}

/* 7.21: two of three matching jobs: one queued, one cancelled. */
TEST(spec_list_reply)
{
    static const uint8_t f[] = {
        'T', 'S', 'R', 'P', 0x4a, 0x00, 0x00, 0x00,     /* LIST_REPLY */
        0xe0, 0x00, 0x00, 0x00, 0x06, 0x00, 0x00, 0x00, /* len 224, tag 6 */
        0x03, 0x00, 0x00, 0x00,                         /* total 3 */
        0x02, 0x00, 0x00, 0x00,                         /* count 2 */
        /* record 0: 85 fixed bytes and 12 of strings */
        0x01, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, /* job_id 1 */
        0x00, 0x00, 0x00, 0x00,                         /* priority 0 */
        0x00, 0x00, 0x00, 0x00,                         /* tiles_done 0 */
        0x04, 0x00, 0x00, 0x00,                         /* tiles_total 4 */
        0x10, 0x00, 0x00, 0x00,                         /* width 16 */
        0x08, 0x00, 0x00, 0x00,                         /* height 8 */
        0x01, 0x00, 0x00, 0x00,                         /* spp 1 */
        0x01, 0x00, 0x00, 0x00,                         /* queue_pos 1 */
        0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, /* rays 0 */
        0xe8, 0x03, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, /* submitted 1000 */
        0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, /* started 0 */
        0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, /* finished 0 */
        0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, /* elapsed 0 */
        0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, /* eta -1 */
        0x01,                                           /* state QUEUED */
        0x00, 0x00,                                     /* label "" */
        0x06, 0x00, 'a', '.', 'j', 's', 'o', 'n',       /* scene_name */
        0x00, 0x00,                                     /* message "" */
        /* record 1: 85 fixed bytes and 34 of strings */
        0x02, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, /* job_id 2 */
        0x64, 0x00, 0x00, 0x00,                         /* priority 100 */
        0x03, 0x00, 0x00, 0x00,                         /* tiles_done 3 */
        0x04, 0x00, 0x00, 0x00,                         /* tiles_total 4 */
        0x10, 0x00, 0x00, 0x00,                         /* width 16 */
        0x08, 0x00, 0x00, 0x00,                         /* height 8 */
        0x02, 0x00, 0x00, 0x00,                         /* spp 2 */
        0x00, 0x00, 0x00, 0x00,                         /* queue_pos 0 */
        0x00, 0x04, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, /* rays 1024 */
        0xd0, 0x07, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, /* submitted 2000 */
        0xc4, 0x09, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, /* started 2500 */
        0xb8, 0x0b, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, /* finished 3000 */
        0xf4, 0x01, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, /* elapsed 500 */
        0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, /* eta 0 */
        0x05,                                           /* state CANCELLED */
        0x01, 0x00, 'b',                                /* label */
        0x06, 0x00, 'b', '.', 'j', 's', 'o', 'n',       /* scene_name */
        0x15, 0x00, 'c', 'a', 'n', 'c', 'e', 'l', 'l', 'e', 'd', ' ',
        'b', 'y', ' ', 'u', 'i', 'd', ' ', '1', '0', '0', '0', /* message */
    };
    proto_job_info jobs[2], got;
    proto_msg m, d;
    uint8_t *copy = NULL;
    size_t cursor = 0;
    int n = 0;

    memset(jobs, 0, sizeof jobs);
    jobs[0].job_id = 1;
    jobs[0].tiles_total = 4;
    jobs[0].width = 16;
    jobs[0].height = 8;
    jobs[0].spp = 1;
    jobs[0].queue_pos = 1;
    jobs[0].submitted_ms = 1000;
    jobs[0].eta_ms = -1;
    jobs[0].state = PROTO_JOB_QUEUED;
    jobs[0].label = proto_str_from("");
    jobs[0].scene_name = proto_str_from("a.json");
    jobs[0].message = proto_str_from("");
    jobs[1].job_id = 2;
    jobs[1].priority = 100;
    jobs[1].tiles_done = 3;
    jobs[1].tiles_total = 4;
    jobs[1].width = 16;
    jobs[1].height = 8;
    jobs[1].spp = 2;
    jobs[1].rays = 1024;
    jobs[1].submitted_ms = 2000;
    jobs[1].started_ms = 2500;
    jobs[1].finished_ms = 3000;
    jobs[1].elapsed_ms = 500;
    jobs[1].eta_ms = 0;
    jobs[1].state = PROTO_JOB_CANCELLED;
    jobs[1].label = proto_str_from("b");
    jobs[1].scene_name = proto_str_from("b.json");
    jobs[1].message = proto_str_from("cancelled by uid 1000");
    memset(&m, 0, sizeof m);
    m.type = PROTO_LIST_REPLY;
    m.version = 3;
    m.tag = 6;
    m.u.list_reply.total = 3;
    m.u.list_reply.count = 2;
    m.u.list_reply.jobs = jobs;
    CHECK(spec_frame(&m, f, sizeof f, &d, &copy));
    CHECK(d.u.list_reply.total == 3 && d.u.list_reply.count == 2);
    CHECK(d.u.list_reply.records.len == sizeof f - PROTO_HEADER_SIZE - 8);
    while (n < 2 && proto_list_job(&d.u.list_reply, &cursor, &got) == 1) {
        CHECK(job_eq(&got, &jobs[n]));
        n++;
    }
    CHECK(n == 2);
    CHECK(proto_list_job(&d.u.list_reply, &cursor, &got) == 0);
    free(copy);
}

/* 7.2, version 4: the identity after the software string. */
TEST(spec_hello_ok_v4)
{
    static const uint8_t f[] = {
        'T', 'S', 'R', 'P', 0x41, 0x00, 0x00, 0x00,     /* HELLO_OK */
        0x23, 0x00, 0x00, 0x00, 0x01, 0x00, 0x00, 0x00, /* len 35, tag 1 */
        0x04, 0x00,                                     /* version 4 */
        0x0e, 0x00, 't', 'e', 's', 's', 'e', 'r', 'a', 'd', ' ',
        '0', '.', '1', '.', '0',                        /* software */
        0x05, 0x00, 'a', 'l', 'i', 'c', 'e',            /* user */
        0xe9, 0x03, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, /* uid 1001 */
        0x01,                                           /* auth: unix */
        0x00,                                           /* flags: not admin */
    };
    proto_msg m, d;
    uint8_t *copy = NULL;

    memset(&m, 0, sizeof m);
    m.type = PROTO_HELLO_OK;
    m.tag = 1;
    m.u.hello_ok.version = 4;
    m.u.hello_ok.software = proto_str_from("tesserad 0.1.0");
    m.u.hello_ok.user = proto_str_from("alice");
    m.u.hello_ok.uid = 1001;
    m.u.hello_ok.auth = PROTO_OWNER_UNIX;
    CHECK(spec_frame(&m, f, sizeof f, &d, &copy));
    CHECK(d.u.hello_ok.version == 4 && str_eq(d.u.hello_ok.user, "alice"));
    CHECK(d.u.hello_ok.uid == 1001 && d.u.hello_ok.auth == PROTO_OWNER_UNIX &&
          d.u.hello_ok.flags == 0);
    free(copy);
    /* a version 3 HELLO_OK has no identity: read by its own version field */
    static const uint8_t v3[] = {
        'T', 'S', 'R', 'P', 0x41, 0x00, 0x00, 0x00,
        0x04, 0x00, 0x00, 0x00, 0x01, 0x00, 0x00, 0x00, /* len 4, tag 1 */
        0x03, 0x00, 0x00, 0x00,                         /* version 3, "" */
    };
    proto_err err;
    CHECK(decode_copy(v3, sizeof v3, 0, &d, &err, &copy) == 1);
    CHECK(d.u.hello_ok.version == 3 && d.u.hello_ok.user.len == 0);
    free(copy);
}

/* 7.18, version 4: queued and running jobs of bob's, the newest 10. */
TEST(spec_list_v4)
{
    static const uint8_t f[] = {
        'T', 'S', 'R', 'P', 0x08, 0x00, 0x00, 0x00,     /* LIST */
        0x11, 0x00, 0x00, 0x00, 0x06, 0x00, 0x00, 0x00, /* len 17, tag 6 */
        0x06, 0x00, 0x00, 0x00,                         /* state_mask 1|2 */
        0x01, 0x00, 0x00, 0x00,                         /* flags: MINE */
        0x0a, 0x00, 0x00, 0x00,                         /* limit 10 */
        0x03, 0x00, 'b', 'o', 'b',                      /* user */
    };
    proto_msg m, d;
    uint8_t *copy = NULL;

    memset(&m, 0, sizeof m);
    m.type = PROTO_LIST;
    m.tag = 6;
    m.u.list.state_mask = 1u << PROTO_JOB_QUEUED | 1u << PROTO_JOB_RUNNING;
    m.u.list.flags = PROTO_LIST_MINE;
    m.u.list.limit = 10;
    m.u.list.user = proto_str_from("bob");
    CHECK(spec_frame(&m, f, sizeof f, &d, &copy));
    CHECK(d.u.list.flags == PROTO_LIST_MINE && d.u.list.limit == 10 &&
          str_eq(d.u.list.user, "bob"));
    free(copy);
    /* the same bytes at version 3: 13 bytes too many */
    proto_err err;
    CHECK(decode_copy(f, sizeof f, 3, &d, &err, &copy) == -1);
    CHECK(err.code == PROTO_E_BAD_FRAME);
    free(copy);
}

/* 7.19, 7.20, version 4: another user's job, withheld, the host paused. */
TEST(spec_status_reply_v4)
{
    static const uint8_t f[] = {
        'T', 'S', 'R', 'P', 0x49, 0x00, 0x00, 0x00,     /* STATUS_REPLY */
        0x70, 0x00, 0x00, 0x00, 0x03, 0x00, 0x00, 0x00, /* len 112, tag 3 */
        JOB17_FIXED
        0x00, 0x00, 0x00, 0x00, 0x00, 0x00,             /* label, scene, message: withheld */
        0x05, 0x00, 'a', 'l', 'i', 'c', 'e',            /* owner */
        0xe9, 0x03, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, /* owner_uid 1001 */
        0x02,                                           /* owner_auth: munge */
        0x01,                                           /* flags: HIDDEN */
        0x01, 0x00, 0x00, 0x00,                         /* host: PAUSED */
    };
    proto_msg m, d;
    proto_job_info *j = &m.u.status.job;
    uint8_t *copy = NULL;

    memset(&m, 0, sizeof m);
    m.type = PROTO_STATUS_REPLY;
    m.tag = 3;
    job17(j);
    j->label = j->scene_name = j->message = proto_str_from("");
    j->owner = proto_str_from("alice");
    j->owner_uid = 1001;
    j->owner_auth = PROTO_OWNER_MUNGE;
    j->flags = PROTO_JOB_HIDDEN;
    m.u.status.host_flags = PROTO_HOST_PAUSED;
    CHECK(spec_frame(&m, f, sizeof f, &d, &copy));
    CHECK(job_eq(&d.u.status.job, j));
    CHECK(d.u.status.host_flags == PROTO_HOST_PAUSED);
    free(copy);
}

/* 7.22, 7.23: an admin drains the host, and is told how it is. */
TEST(spec_admin)
{
    static const uint8_t a[] = {
        'T', 'S', 'R', 'P', 0x0b, 0x00, 0x00, 0x00,     /* ADMIN */
        0x01, 0x00, 0x00, 0x00, 0x09, 0x00, 0x00, 0x00, /* len 1, tag 9 */
        0x04,                                           /* op DRAIN */
    };
    static const uint8_t r[] = {
        'T', 'S', 'R', 'P', 0x4c, 0x00, 0x00, 0x00,     /* ADMIN_REPLY */
        0x47, 0x00, 0x00, 0x00, 0x09, 0x00, 0x00, 0x00, /* len 71, tag 9 */
        0x02, 0x00, 0x00, 0x00,                         /* host: DRAINING */
        0x08, 0x00, 0x00, 0x00,                         /* workers 8 */
        0x03, 0x00, 0x00, 0x00,                         /* busy 3 */
        0x04, 0x00, 0x00, 0x00,                         /* queued 4 */
        0x02, 0x00, 0x00, 0x00,                         /* running 2 */
        0x01, 0x00, 0x00, 0x00,                         /* blocked 1 */
        0x05, 0x00, 0x00, 0x00,                         /* done 5 */
        0x00, 0x00, 0x00, 0x00,                         /* failed 0 */
        0x01, 0x00, 0x00, 0x00,                         /* cancelled 1 */
        0x03, 0x00, 0x00, 0x00,                         /* connections 3 */
        0x02, 0x00, 0x00, 0x00,                         /* users 2 */
        0x40, 0xe2, 0x01, 0x00, 0x00, 0x00, 0x00, 0x00, /* uptime 123456 ms */
        0xe8, 0x03, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, /* tiles 1000 */
        0x40, 0x4b, 0x4c, 0x00, 0x00, 0x00, 0x00, 0x00, /* rays 5000000 */
        0x01, 0x00, 'd',                                /* software */
    };
    proto_msg m, d;
    uint8_t *copy = NULL;

    memset(&m, 0, sizeof m);
    m.type = PROTO_ADMIN;
    m.tag = 9;
    m.u.admin.op = PROTO_ADMIN_DRAIN;
    CHECK(spec_frame(&m, a, sizeof a, &d, &copy));
    CHECK(d.u.admin.op == PROTO_ADMIN_DRAIN);
    free(copy);
    proto_err err;
    CHECK(decode_copy(a, sizeof a, 3, &d, &err, &copy) == -1);   /* not v3's */
    CHECK(err.code == PROTO_E_UNKNOWN_TYPE);
    CHECK_STR_CONTAINS(err.msg, "ADMIN is protocol version 4's");
    free(copy);

    memset(&m, 0, sizeof m);
    m.type = PROTO_ADMIN_REPLY;
    m.tag = 9;
    proto_admin_reply *h = &m.u.admin_reply;
    h->host_flags = PROTO_HOST_DRAINING;
    h->workers = 8;
    h->busy = 3;
    h->queued = 4;
    h->running = 2;
    h->blocked = 1;
    h->done = 5;
    h->cancelled = 1;
    h->connections = 3;
    h->users = 2;
    h->uptime_ms = 123456;
    h->tiles_rendered = 1000;
    h->rays = 5000000;
    h->software = proto_str_from("d");
    CHECK(spec_frame(&m, r, sizeof r, &d, &copy));
    CHECK(d.u.admin_reply.busy == 3 && d.u.admin_reply.rays == 5000000 &&
          d.u.admin_reply.uptime_ms == 123456);
    free(copy);
    /* more busy than workers is not a host */
    h->busy = 9;
    proto_buf b;
    proto_buf_init(&b, 0);
    CHECK(proto_encode(&b, &m, &err) == -1 && err.code == PROTO_E_BAD_REQUEST);
    proto_buf_free(&b);
}

/* 7.17: job 17 is cancelled now. */
TEST(spec_ok)
{
    static const uint8_t f[] = {
        'T', 'S', 'R', 'P', 0x4b, 0x00, 0x00, 0x00,     /* OK */
        0x09, 0x00, 0x00, 0x00, 0x07, 0x00, 0x00, 0x00, /* len 9, tag 7 */
        0x11, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, /* job_id 17 */
        0x05,                                           /* state CANCELLED */
    };
    proto_msg m, d;
    uint8_t *copy = NULL;

    memset(&m, 0, sizeof m);
    m.type = PROTO_OK;
    m.tag = 7;
    m.u.ok.job_id = 17;
    m.u.ok.state = PROTO_JOB_CANCELLED;
    CHECK(spec_frame(&m, f, sizeof f, &d, &copy));
    CHECK(d.u.ok.job_id == 17 && d.u.ok.state == PROTO_JOB_CANCELLED);
    free(copy);
}

/* 7.24's example: alice's jobs since 2025-12-01 00:00 UTC, the newest 20. */
TEST(spec_usage)
{
    static const uint8_t f[] = {
        'T', 'S', 'R', 'P', 0x0c, 0x00, 0x00, 0x00,     /* USAGE */
        0x1f, 0x00, 0x00, 0x00, 0x09, 0x00, 0x00, 0x00, /* len 31, tag 9 */
        0x01, 0x00, 0x00, 0x00,                         /* flags JOBS */
        0x00, 0x84, 0x35, 0xd7, 0x9a, 0x01, 0x00, 0x00, /* since_ms */
        0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, /* until_ms 0 */
        0x14, 0x00, 0x00, 0x00,                         /* limit 20 */
        0x05, 0x00, 'a', 'l', 'i', 'c', 'e',            /* user */
    };
    proto_msg m, d;
    uint8_t *copy = NULL;
    proto_err err;

    memset(&m, 0, sizeof m);
    m.type = PROTO_USAGE;
    m.tag = 9;
    m.u.usage.flags = PROTO_USAGE_JOBS;
    m.u.usage.since_ms = 1764547200000ll;
    m.u.usage.limit = 20;
    m.u.usage.user = proto_str_from("alice");
    CHECK(spec_frame(&m, f, sizeof f, &d, &copy));
    CHECK(d.u.usage.flags == PROTO_USAGE_JOBS);
    CHECK(d.u.usage.since_ms == 1764547200000ll && d.u.usage.until_ms == 0);
    CHECK(d.u.usage.limit == 20 && str_eq(d.u.usage.user, "alice"));
    free(copy);

    /* a version 3 connection does not know the type (section 4) */
    CHECK(decode_copy(f, sizeof f, 3, &d, &err, &copy) == -1);
    CHECK(err.code == PROTO_E_UNKNOWN_TYPE && err.fatal);
    CHECK_STR_CONTAINS(err.msg, "USAGE is protocol version 4's");
    free(copy);
}

/* 7.25's example: alice's totals with a one-week half-life. */
TEST(spec_usage_reply)
{
    static const uint8_t f[] = {
        'T', 'S', 'R', 'P', 0x4d, 0x00, 0x00, 0x00,     /* USAGE_REPLY */
        0x77, 0x00, 0x00, 0x00, 0x09, 0x00, 0x00, 0x00, /* len 119, tag 9 */
        0x00, 0x00, 0x00, 0x00,                         /* flags: totals */
        0x00, 0xb2, 0x32, 0xf2, 0x9a, 0x01, 0x00, 0x00, /* now_ms */
        0x80, 0x3a, 0x09, 0x00,                         /* half_life_s */
        0x01, 0x00, 0x00, 0x00,                         /* count 1 */
        0x03, 0x00, 0x00, 0x00,                         /* jobs 3 */
        0x02, 0x00, 0x00, 0x00,                         /* done 2 */
        0x01, 0x00, 0x00, 0x00,                         /* failed 1 */
        0x00, 0x00, 0x00, 0x00,                         /* cancelled 0 */
        0x00, 0xdd, 0x6d, 0x00, 0x00, 0x00, 0x00, 0x00, /* render_ms */
        0x00, 0xf2, 0x05, 0x2a, 0x01, 0x00, 0x00, 0x00, /* rays */
        0xfa, 0x05, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, /* tiles 1530 */
        0x00, 0xb0, 0x7b, 0x01, 0x00, 0x00, 0x00, 0x00, /* pixel_samples */
        0x00, 0x00, 0xe0, 0x01, 0x00, 0x00, 0x00, 0x00, /* bytes 30 MiB */
        0x00, 0xb2, 0xc8, 0xd9, 0x9a, 0x01, 0x00, 0x00, /* first_ms */
        0xc0, 0x6f, 0x23, 0xf2, 0x9a, 0x01, 0x00, 0x00, /* last_ms */
        0x40, 0x4b, 0x4c, 0x00, 0x00, 0x00, 0x00, 0x00, /* decayed_ms */
        0x90, 0xd0, 0x03, 0x00,                         /* share_ppm */
        0xe9, 0x03, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, /* uid 1001 */
        0x05, 0x00, 'a', 'l', 'i', 'c', 'e',            /* user */
    };
    proto_usage_user u, got;
    proto_usage_job j;
    proto_msg m, d;
    uint8_t *copy = NULL;
    size_t cursor = 0;

    memset(&u, 0, sizeof u);
    u.jobs = 3;
    u.done = 2;
    u.failed = 1;
    u.render_ms = 7200000;
    u.rays = 5000000000ull;
    u.tiles = 1530;
    u.pixel_samples = 24883200;
    u.bytes = 31457280;
    u.first_ms = 1764590400000ll;
    u.last_ms = 1764999000000ll;
    u.decayed_ms = 5000000;
    u.share_ppm = 250000;
    u.uid = 1001;
    u.user = proto_str_from("alice");
    memset(&m, 0, sizeof m);
    m.type = PROTO_USAGE_REPLY;
    m.tag = 9;
    m.u.usage_reply.now_ms = 1765000000000ll;
    m.u.usage_reply.half_life_s = 604800;
    m.u.usage_reply.count = 1;
    m.u.usage_reply.users = &u;
    CHECK(spec_frame(&m, f, sizeof f, &d, &copy));
    CHECK(d.u.usage_reply.flags == 0 && d.u.usage_reply.count == 1);
    CHECK(d.u.usage_reply.now_ms == 1765000000000ll);
    CHECK(d.u.usage_reply.half_life_s == 604800);
    CHECK(d.u.usage_reply.users == NULL && d.u.usage_reply.jobs == NULL);
    CHECK(proto_usage_next_job(&d.u.usage_reply, &cursor, &j) == 0);
    CHECK(proto_usage_next_user(&d.u.usage_reply, &cursor, &got) == 1);
    CHECK(got.jobs == 3 && got.done == 2 && got.failed == 1 && got.cancelled == 0);
    CHECK(got.render_ms == 7200000 && got.rays == 5000000000ull);
    CHECK(got.tiles == 1530 && got.pixel_samples == 24883200);
    CHECK(got.bytes == 31457280);
    CHECK(got.first_ms == 1764590400000ll && got.last_ms == 1764999000000ll);
    CHECK(got.decayed_ms == 5000000 && got.share_ppm == 250000);
    CHECK(got.uid == 1001 && str_eq(got.user, "alice"));
    CHECK(proto_usage_next_user(&d.u.usage_reply, &cursor, &got) == 0);
    free(copy);
}

/* 7.25's job record: job 17 of uid 1000, done, with every field distinct. */
TEST(spec_usage_reply_jobs)
{
    static const uint8_t f[] = {
        'T', 'S', 'R', 'P', 0x4d, 0x00, 0x00, 0x00,     /* USAGE_REPLY */
        0x6b, 0x00, 0x00, 0x00, 0x0a, 0x00, 0x00, 0x00, /* len 107, tag 10 */
        0x03, 0x00, 0x00, 0x00,                         /* flags JOBS|MORE */
        0xd0, 0x07, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, /* now_ms 2000 */
        0x00, 0x00, 0x00, 0x00,                         /* half_life_s 0 */
        0x01, 0x00, 0x00, 0x00,                         /* count 1 */
        0x11, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, /* job_id 17 */
        0xe8, 0x03, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, /* submitted 1000 */
        0x4c, 0x04, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, /* started 1100 */
        0xb0, 0x04, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, /* ended 1200 */
        0x03,                                           /* outcome done */
        0xc8, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, /* render_ms 200 */
        0x00, 0x00, 0x01, 0x00, 0x00, 0x00, 0x00, 0x00, /* rays 65536 */
        0x06, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, /* tiles 6 */
        0x00, 0xe1, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, /* pixel_samples 57600 */
        0x39, 0x30, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, /* bytes 12345 */
        0xe8, 0x03, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, /* owner_uid 1000 */
        0x01,                                           /* owner_auth unix */
        0x03, 0x00, 'b', 'o', 'b',                      /* owner */
    };
    proto_usage_job j, got;
    proto_usage_user u;
    proto_msg m, d;
    uint8_t *copy = NULL;
    size_t cursor = 0;

    memset(&j, 0, sizeof j);
    j.job_id = 17;
    j.submitted_ms = 1000;
    j.started_ms = 1100;
    j.ended_ms = 1200;
    j.outcome = PROTO_JOB_DONE;
    j.render_ms = 200;
    j.rays = 65536;
    j.tiles = 6;
    j.pixel_samples = 57600;
    j.bytes = 12345;
    j.owner_uid = 1000;
    j.owner_auth = PROTO_OWNER_UNIX;
    j.owner = proto_str_from("bob");
    memset(&m, 0, sizeof m);
    m.type = PROTO_USAGE_REPLY;
    m.tag = 10;
    m.u.usage_reply.flags = PROTO_USAGE_JOBS | PROTO_USAGE_MORE;
    m.u.usage_reply.now_ms = 2000;
    m.u.usage_reply.count = 1;
    m.u.usage_reply.jobs = &j;
    CHECK(spec_frame(&m, f, sizeof f, &d, &copy));
    CHECK(d.u.usage_reply.flags == (PROTO_USAGE_JOBS | PROTO_USAGE_MORE));
    CHECK(proto_usage_next_user(&d.u.usage_reply, &cursor, &u) == 0);
    CHECK(proto_usage_next_job(&d.u.usage_reply, &cursor, &got) == 1);
    CHECK(got.job_id == 17 && got.submitted_ms == 1000 && got.started_ms == 1100);
    CHECK(got.ended_ms == 1200 && got.outcome == PROTO_JOB_DONE);
    CHECK(got.render_ms == 200 && got.rays == 65536 && got.tiles == 6);
    CHECK(got.pixel_samples == 57600 && got.bytes == 12345);
    CHECK(got.owner_uid == 1000 && got.owner_auth == PROTO_OWNER_UNIX);
    CHECK(str_eq(got.owner, "bob"));
    CHECK(proto_usage_next_job(&d.u.usage_reply, &cursor, &got) == 0);
    free(copy);
}

/* Section 4's table as the spec prints it: number, name, direction and
 * payload limit of each of the 26 types, and nothing else defined. */
TEST(spec_type_table)
{
    static const struct {
        uint16_t type;
        const char *name;
        int from_client;
        uint32_t limit;
    } t[] = {
        { 0x01, "HELLO", 1, 4096 },
        { 0x02, "PING", 1, 8 },
        { 0x03, "SUBMIT", 1, 17525 },
        { 0x04, "DATA", 1, 1048588 },
        { 0x05, "SUBMIT_END", 1, 0 },
        { 0x06, "ATTACH", 1, 524304 },
        { 0x07, "STATUS", 1, 8 },
        { 0x08, "LIST", 1, 78 },
        { 0x09, "CANCEL", 1, 8 },
        { 0x0a, "SET_PRIORITY", 1, 12 },
        { 0x0b, "ADMIN", 1, 1 },
        { 0x0c, "USAGE", 1, 90 },
        { 0x40, "ERROR", 0, 4096 },
        { 0x41, "HELLO_OK", 0, 4096 },
        { 0x42, "PONG", 0, 8 },
        { 0x43, "READY", 0, 8 },
        { 0x44, "ACCEPTED", 0, 16 },
        { 0x45, "IMAGE_INFO", 0, 43 },
        { 0x46, "TILE", 0, 16777236 },
        { 0x47, "PROGRESS", 0, 45 },
        { 0x48, "END", 0, 1051 },
        { 0x49, "STATUS_REPLY", 0, 1706 },
        { 0x4a, "LIST_REPLY", 0, 6971404 },
        { 0x4b, "OK", 0, 9 },
        { 0x4c, "ADMIN_REPLY", 0, 198 },
        { 0x4d, "USAGE_REPLY", 0, 647188 },
    };
    size_t i, n = sizeof t / sizeof t[0];
    unsigned type, defined = 0;

    CHECK(n == 26 && NTYPES == 26);
    for (i = 0; i < n; i++) {
        const char *name = proto_type_name(t[i].type);

        CHECK(name && !strcmp(name, t[i].name));
        CHECK(proto_type_from_client(t[i].type) == t[i].from_client);
        CHECK(proto_type_max_len(t[i].type) == t[i].limit);
        if (!(name && !strcmp(name, t[i].name) &&
              proto_type_max_len(t[i].type) == t[i].limit))
            fprintf(stderr, "  type 0x%02x (%s)\n", t[i].type, t[i].name);
    }
    for (type = 0; type <= 0xffff; type++)
        defined += proto_type_name((uint16_t)type) != NULL;
    CHECK(defined == 26);
    /* the version 4 types are unknown to earlier versions (section 11) */
    for (i = 0; i < n; i++)
        CHECK(proto_type_since(t[i].type) ==
              (t[i].type == 0x0b || t[i].type == 0x0c || t[i].type == 0x4c ||
               t[i].type == 0x4d ? 4 : 1));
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
        int rc = proto_frame_decode(proto_buf_pending(&buf) + off, avail, 0, &d,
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
            CHECK(proto_frame_decode(part, cut, 0, &d, &used, &err) == 0);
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

    /* LIST_REPLY (version 4: total, count, host flags) announcing 4000
     * jobs in 12 bytes. */
    put32(p, 4000);
    put32(p + 4, 4000);
    put32(p + 8, 0);
    CHECK(decode_payload(PROTO_LIST_REPLY, p, 12, &d, &err, &copy) == -1);
    CHECK(err.code == PROTO_E_BAD_FRAME);
    free(copy);
    /* ... more than the total. */
    put32(p, 1);
    put32(p + 4, 2);
    CHECK(decode_payload(PROTO_LIST_REPLY, p, 12, &d, &err, &copy) == -1);
    free(copy);
    /* ... more than a frame may list. */
    put32(p, UINT32_MAX);
    put32(p + 4, PROTO_MAX_LIST_JOBS + 1);
    CHECK(decode_payload(PROTO_LIST_REPLY, p, 12, &d, &err, &copy) == -1);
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
    m.version = 3;      /* admin priorities are version 4's */
    expect_refused(&m, PROTO_E_BAD_REQUEST, "priority 101 in version 3");
    sample(PROTO_SUBMIT, &m); m.u.submit.priority = PROTO_MAX_ADMIN_PRIORITY + 1;
    expect_refused(&m, PROTO_E_BAD_REQUEST, "priority 1001");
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

    sample(PROTO_USAGE, &m); m.u.usage.flags = 4;
    expect_refused(&m, PROTO_E_BAD_REQUEST, "USAGE flag bit 2");
    sample(PROTO_USAGE, &m); m.u.usage.until_ms = m.u.usage.since_ms;
    expect_refused(&m, PROTO_E_BAD_REQUEST, "USAGE empty window");
    sample(PROTO_USAGE, &m); m.u.usage.since_ms = -1;
    expect_refused(&m, PROTO_E_BAD_REQUEST, "USAGE since -1");
    sample(PROTO_USAGE, &m); m.u.usage.limit = PROTO_MAX_USAGE_RECORDS + 1;
    expect_refused(&m, PROTO_E_TOO_LARGE, "USAGE limit 4097");
    sample(PROTO_USAGE, &m); m.u.usage.flags |= PROTO_USAGE_ALL;
    expect_refused(&m, PROTO_E_BAD_REQUEST, "USAGE ALL and a user");
    sample(PROTO_USAGE, &m); m.u.usage.since_ms = 0;     /* open start: fine */
    {
        proto_buf b;
        proto_err err;
        proto_buf_init(&b, 0);
        CHECK(proto_encode(&b, &m, &err) == 0);
        m.u.usage.flags = PROTO_USAGE_ALL;
        m.u.usage.user = proto_str_from("");
        CHECK(proto_encode(&b, &m, &err) == 0);
        proto_buf_free(&b);
    }
    sample(PROTO_USAGE_REPLY, &m); m.u.usage_reply.half_life_s = 0;
    expect_refused(&m, PROTO_E_BAD_REQUEST, "decayed usage without a half-life");
    sample(PROTO_USAGE_REPLY, &m); usage_users[1].done = 2;
    expect_refused(&m, PROTO_E_BAD_REQUEST, "done > jobs");
    sample(PROTO_USAGE_REPLY, &m); usage_users[0].share_ppm = 1000001;
    expect_refused(&m, PROTO_E_BAD_REQUEST, "share above a million");
    sample(PROTO_USAGE_REPLY, &m); usage_users[1].user = proto_str_from("");
    expect_refused(&m, PROTO_E_BAD_REQUEST, "an empty user name");
    sample(PROTO_USAGE_REPLY, &m); usage_users[1].uid = -2;
    expect_refused(&m, PROTO_E_BAD_REQUEST, "uid -2");
    sample(PROTO_USAGE_REPLY, &m); m.u.usage_reply.flags = 4;
    expect_refused(&m, PROTO_E_BAD_REQUEST, "USAGE_REPLY flag bit 2");
    sample(PROTO_USAGE_REPLY, &m); m.u.usage_reply.count = PROTO_MAX_USAGE_RECORDS + 1;
    expect_refused(&m, PROTO_E_TOO_LARGE, "4097 records");
    sample_usage_jobs();
    memset(&m, 0, sizeof m);
    m.type = PROTO_USAGE_REPLY;
    m.u.usage_reply.flags = PROTO_USAGE_JOBS;
    m.u.usage_reply.count = 3;
    m.u.usage_reply.jobs = usage_jobs;
    usage_jobs[2].outcome = PROTO_JOB_RUNNING;
    expect_refused(&m, PROTO_E_BAD_REQUEST, "outcome running");
    sample_usage_jobs();
    usage_jobs[0].job_id = 0;
    expect_refused(&m, PROTO_E_BAD_REQUEST, "job 0");
    sample_usage_jobs();
    usage_jobs[1].owner_auth = PROTO_OWNER_AUTH_MAX + 1;
    expect_refused(&m, PROTO_E_TOO_LARGE, "owner auth 4");
    sample_usage_jobs();
    usage_jobs[1].ended_ms = -5;
    expect_refused(&m, PROTO_E_BAD_REQUEST, "ended -5");
    m.u.usage_reply.jobs = NULL;
    expect_refused(&m, PROTO_E_BAD_REQUEST, "no records with a count");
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
    rc = decode_copy(buf, len, 0, &m, &err, &copy);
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
    RUN(usage_reply_walk);
    RUN(golden_bytes);
    RUN(spec_hello);
    RUN(spec_hello_ok);
    RUN(spec_error);
    RUN(spec_ping);
    RUN(spec_pong);
    RUN(spec_submit);
    RUN(spec_ready);
    RUN(spec_data);
    RUN(spec_submit_end);
    RUN(spec_accepted);
    RUN(spec_attach);
    RUN(spec_status);
    RUN(spec_list);
    RUN(spec_cancel);
    RUN(spec_set_priority);
    RUN(spec_image_info);
    RUN(spec_tile);
    RUN(spec_progress);
    RUN(spec_end);
    RUN(spec_status_reply);
    RUN(spec_list_reply);
    RUN(spec_ok);
    RUN(spec_hello_ok_v4);
    RUN(spec_list_v4);
    RUN(spec_status_reply_v4);
    RUN(spec_admin);
    RUN(spec_usage);
    RUN(spec_usage_reply);
    RUN(spec_usage_reply_jobs);
    RUN(spec_type_table);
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
