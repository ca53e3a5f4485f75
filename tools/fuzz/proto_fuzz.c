/*
 * proto_fuzz.c -- a libFuzzer target for the TSRP decoders (proto/proto.c).
 *
 * Each input is used twice: as a byte stream of frames, the way a socket
 * delivers them, and -- its first byte picking the type -- as a bare payload,
 * so that inputs need not guess the magic to reach the payload decoders.
 * Beyond "no crash", it checks the codec's promise that anything the
 * decoder accepts the encoder accepts too, and re-encodes to the same bytes
 * (except the extensible HELLO, HELLO_OK and ERROR, whose trailing bytes
 * are dropped); a broken promise aborts, which the fuzzer reports.
 *
 * Corpus: tests/fuzz/proto/ (written by -s, see below). Run it with
 * `make fuzz` (or `make fuzz FUZZ_TARGETS=proto`), or by hand:
 *   ./build/fuzz/proto -max_len=4096 build/fuzz/corpus/proto
 * With -DFUZZ_MAIN and tools/fuzz/main.c it is a plain program
 * (build/tests/fuzz_proto) that replays files, or with -s DIR writes a few
 * valid frames into DIR as seeds.
 */
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "proto/proto.h"
#include "tools/fuzz/fuzz.h"

static const uint16_t fuzz_types[] = {
    PROTO_HELLO, PROTO_PING, PROTO_SUBMIT, PROTO_DATA, PROTO_SUBMIT_END,
    PROTO_ATTACH, PROTO_STATUS, PROTO_LIST, PROTO_CANCEL, PROTO_SET_PRIORITY,
    PROTO_ERROR, PROTO_HELLO_OK, PROTO_PONG, PROTO_READY, PROTO_ACCEPTED,
    PROTO_IMAGE_INFO, PROTO_TILE, PROTO_PROGRESS, PROTO_END,
    PROTO_STATUS_REPLY, PROTO_LIST_REPLY, PROTO_OK,
    PROTO_ADMIN, PROTO_ADMIN_REPLY, PROTO_USAGE, PROTO_USAGE_REPLY,
};

/* What the daemon and the client would do next with a decoded message:
 * re-encode it, walk its lists, run the helper checks. */
static void exercise(const proto_msg *m, const uint8_t *payload, size_t len)
{
    proto_buf b;
    proto_err err;
    int extensible = m->type == PROTO_HELLO || m->type == PROTO_HELLO_OK ||
                     m->type == PROTO_ERROR;

    proto_buf_init(&b, 0);
    if (proto_encode(&b, m, &err) != 0) {
        fprintf(stderr, "decoded %s does not re-encode: %s\n",
                proto_type_name(m->type), err.msg);
        abort();
    }
    if (!extensible &&
        (proto_buf_size(&b) != PROTO_HEADER_SIZE + len ||
         (len && memcmp(proto_buf_pending(&b) + PROTO_HEADER_SIZE, payload,
                        len) != 0))) {
        fprintf(stderr, "%s re-encodes differently\n",
                proto_type_name(m->type));
        abort();
    }
    proto_buf_free(&b);

    if (m->type == PROTO_LIST_REPLY) {
        proto_job_info j;
        size_t cursor = 0;
        uint32_t n = 0;

        while (proto_list_job(&m->u.list_reply, &cursor, &j) == 1)
            n++;
        if (n != m->u.list_reply.count)
            abort();
    } else if (m->type == PROTO_USAGE_REPLY) {
        proto_usage_user u;
        proto_usage_job j;
        size_t cursor = 0;
        uint32_t n = 0;

        while (proto_usage_next_user(&m->u.usage_reply, &cursor, &u) == 1 ||
               proto_usage_next_job(&m->u.usage_reply, &cursor, &j) == 1)
            n++;
        if (n != m->u.usage_reply.count)
            abort();
    } else if (m->type == PROTO_ATTACH) {
        (void)proto_attach_check(&m->u.attach,
                                 (uint32_t)m->u.attach.have.len * 8u, &err);
        (void)proto_attach_check(&m->u.attach, 13, &err);
    } else if (m->type == PROTO_IMAGE_INFO) {
        proto_tile t;

        memset(&t, 0, sizeof t);
        t.job_id = m->u.image_info.job_id;
        t.tx = m->u.image_info.tiles_x - 1;
        t.ty = m->u.image_info.tiles_y - 1;
        t.chunk.len = UINT32_MAX;
        if (proto_tile_check(&m->u.image_info, &t, &err) == 0)
            abort();    /* no tile's raw pixels reach 4 GiB */
    }
}

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size)
{
    proto_msg m;
    proto_err err;
    size_t off = 0, used;

    /* As a stream: decode frames until one is incomplete or bad. */
    while (off < size) {
        int rc = proto_frame_decode(data + off, size - off, PROTO_VERSION, &m,
                                    &used, &err);

        if (rc != 1) {
            if (rc < 0 && (err.code == PROTO_E_NONE || !err.msg[0]))
                abort();
            break;
        }
        exercise(&m, data + off + PROTO_HEADER_SIZE, used - PROTO_HEADER_SIZE);
        off += used;
    }

    /* As a payload of the type the first byte picks. */
    if (size >= 1) {
        proto_header h;

        h.type = fuzz_types[data[0] % (sizeof fuzz_types / sizeof fuzz_types[0])];
        h.flags = 0;
        h.len = (uint32_t)(size - 1 > UINT32_MAX ? UINT32_MAX : size - 1);
        h.tag = 0;
        /* the layouts of every version: the top bits pick one */
        uint16_t version = (uint16_t)(PROTO_VERSION_MIN +
                                      (data[0] >> 6) % PROTO_VERSION);
        if (proto_decode(&h, size > 1 ? data + 1 : NULL, version, &m, &err) == 0)
            exercise(&m, data + 1, size - 1);
        else if (err.code == PROTO_E_NONE || !err.msg[0])
            abort();
    }
    return 0;
}

#ifdef FUZZ_MAIN

static int write_seed(const char *dir, const char *name, const proto_msg *m)
{
    proto_buf b;
    proto_err err;
    int rc = -1;

    proto_buf_init(&b, 0);
    if (proto_encode(&b, m, &err) != 0) {
        fprintf(stderr, "seed %s: %s\n", name, err.msg);
        goto fail;
    }
    rc = fuzz_write(dir, name, proto_buf_pending(&b), proto_buf_size(&b));
fail:
    proto_buf_free(&b);
    return rc;
}

int fuzz_seeds(const char *dir)
{
    static const uint8_t bytes[] = { 1, 2, 3, 4, 5, 6, 7, 8 };
    proto_job_info job;
    proto_msg m;
    int rc = 0;

    memset(&m, 0, sizeof m);
    m.type = PROTO_HELLO;
    m.u.hello.min_version = m.u.hello.max_version = PROTO_VERSION;
    m.u.hello.software = proto_str_from("seed");
    rc |= write_seed(dir, "hello", &m);

    memset(&m, 0, sizeof m);
    m.type = PROTO_SUBMIT;
    m.u.submit.depth = -1;
    m.u.submit.pixel_type = PROTO_PIXEL_HALF;
    m.u.submit.scene_size = 100;
    m.u.submit.label = proto_str_from("seed");
    m.u.submit.nattachments = 1;
    m.u.submit.attachments[0].name = proto_str_from("a.tmsh");
    m.u.submit.attachments[0].size = 8;
    rc |= write_seed(dir, "submit", &m);

    memset(&m, 0, sizeof m);
    m.type = PROTO_ATTACH;
    m.u.attach.job_id = 1;
    m.u.attach.flags = PROTO_STREAM_TILES;
    m.u.attach.have.ptr = bytes;
    m.u.attach.have.len = 2;
    rc |= write_seed(dir, "attach", &m);

    memset(&m, 0, sizeof m);
    m.type = PROTO_TILE;
    m.u.tile.job_id = 1;
    m.u.tile.chunk.ptr = bytes;
    m.u.tile.chunk.len = sizeof bytes;
    rc |= write_seed(dir, "tile", &m);

    memset(&job, 0, sizeof job);
    job.job_id = 1;
    job.width = job.height = job.spp = 1;
    job.state = PROTO_JOB_DONE;
    job.label = proto_str_from("seed");
    memset(&m, 0, sizeof m);
    m.type = PROTO_LIST_REPLY;
    m.u.list_reply.total = m.u.list_reply.count = 1;
    m.u.list_reply.jobs = &job;
    rc |= write_seed(dir, "list_reply", &m);

    memset(&m, 0, sizeof m);
    m.type = PROTO_USAGE;
    m.u.usage.flags = PROTO_USAGE_JOBS;
    m.u.usage.since_ms = 1;
    m.u.usage.user = proto_str_from("seed");
    rc |= write_seed(dir, "usage", &m);

    proto_usage_job uj;
    memset(&uj, 0, sizeof uj);
    uj.job_id = 1;
    uj.ended_ms = 2;
    uj.outcome = PROTO_JOB_DONE;
    uj.owner = proto_str_from("seed");
    memset(&m, 0, sizeof m);
    m.type = PROTO_USAGE_REPLY;
    m.u.usage_reply.flags = PROTO_USAGE_JOBS;
    m.u.usage_reply.count = 1;
    m.u.usage_reply.jobs = &uj;
    rc |= write_seed(dir, "usage_reply", &m);

    memset(&m, 0, sizeof m);
    m.type = PROTO_ERROR;
    m.u.error.code = PROTO_E_BAD_SCENE;
    m.u.error.message = proto_str_from("scene.json:1:1: expected an object");
    rc |= write_seed(dir, "error", &m);
    return rc ? -1 : 0;
}

#endif
