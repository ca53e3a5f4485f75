/*
 * stream.c -- following one job's stream to its END: IMAGE_INFO, then
 * TILE and PROGRESS frames in any mix, then END (PROTOCOL.md 5.4).
 *
 * Every frame is checked against the stream before it is used: the tag of
 * the request that opened the stream, the job id, IMAGE_INFO first and
 * once per connection (and identical after a reconnect, so the file being
 * written keeps a valid header), each TILE through proto_tile_check before
 * it reaches the writer. When the connection breaks (or the daemon says
 * SHUTDOWN, or stops answering: net.c's keep-alive) the stream reconnects
 * with a back-off for --reconnect and ATTACHes again with the bitmap of
 * the tiles already written, keeping the EXR writer open, so the file
 * ends up with every tile exactly once.
 *
 * It owns neither the connection nor the output; the commands do.
 */
#include <inttypes.h>
#include <stdio.h>
#include <string.h>

#include "client/net.h"
#include "client/output.h"
#include "client/stream.h"
#include "client/ui.h"
#include "exrio/exrio.h"

#define RECV_SLICE_MS   250     /* wake up this often for the ETA display */

void stream_init(stream_ctx *s, uint64_t job, uint32_t flags, uint32_t tag,
                 output *out)
{
    memset(s, 0, sizeof *s);
    s->job_id = job;
    s->flags = flags;
    s->tag = tag;
    s->out = (flags & PROTO_STREAM_TILES) ? out : NULL;
}

int stream_attach(stream_ctx *s, net_conn *c, client_err *e)
{
    proto_msg m;

    memset(&m, 0, sizeof m);
    m.type = PROTO_ATTACH;
    m.tag = net_tag(c);
    m.u.attach.job_id = s->job_id;
    m.u.attach.flags = s->flags;
    if (s->out && output_started(s->out) && output_tiles_written(s->out) > 0) {
        size_t len;
        m.u.attach.have.ptr = output_have(s->out, &len);
        m.u.attach.have.len = (uint32_t)len;
    }
    s->tag = m.tag;
    s->info_here = 0;
    return net_send(c, &m, e);
}

static int bad(client_err *e, const proto_msg *m, const char *why)
{
    client_err_set(e, EX_PROTOCOL, "protocol error: %s %s (tag %u)", why,
                   proto_type_name(m->type), (unsigned)m->tag);
    return -1;
}

static int same_info(const proto_image_info *a, const proto_image_info *b)
{
    return a->job_id == b->job_id && a->width == b->width &&
           a->height == b->height && a->tile_w == b->tile_w &&
           a->tile_h == b->tile_h && a->tiles_x == b->tiles_x &&
           a->tiles_y == b->tiles_y && a->pixel_type == b->pixel_type &&
           a->compression == b->compression && a->channels == b->channels;
}

static void json_info(const proto_image_info *ii)
{
    ui_json_begin("info");
    ui_json_u64("job", ii->job_id);
    ui_json_u64("width", ii->width);
    ui_json_u64("height", ii->height);
    ui_json_u64("tile_w", ii->tile_w);
    ui_json_u64("tile_h", ii->tile_h);
    ui_json_u64("tiles_total", (uint64_t)ii->tiles_x * ii->tiles_y);
    ui_json_u64("spp", ii->spp);
    ui_json_u64("depth", ii->depth);
    ui_json_cstr("pixel_type", ii->pixel_type == PROTO_PIXEL_HALF ? "half" : "float");
    ui_json_cstr("compression", exrio_compression_name(ii->compression));
    ui_json_end();
}

static int on_info(stream_ctx *s, const proto_msg *m, client_err *e)
{
    const proto_image_info *ii = &m->u.image_info;

    if (s->info_here)
        return bad(e, m, "a second");
    if (ii->job_id != s->job_id) {
        client_err_set(e, EX_PROTOCOL, "protocol error: IMAGE_INFO of job %"
                       PRIu64 " on the stream of job %" PRIu64, ii->job_id,
                       s->job_id);
        return -1;
    }
    if (s->have_info) {
        if (!same_info(&s->info, ii)) {
            client_err_set(e, EX_PROTOCOL, "protocol error: job %" PRIu64
                           "'s IMAGE_INFO changed after reconnecting", s->job_id);
            return -1;
        }
    } else {
        s->info = *ii;
        s->have_info = 1;
        if (s->out && output_begin(s->out, ii, e) < 0)
            return -1;
        if (ui_json_mode())
            json_info(ii);
    }
    s->info_here = 1;
    return 0;
}

static int on_tile(stream_ctx *s, const proto_msg *m, client_err *e)
{
    proto_err perr;

    if (!s->out)
        return bad(e, m, "tiles were not asked for, got");
    if (proto_tile_check(&s->info, &m->u.tile, &perr) < 0) {
        client_err_set(e, EX_PROTOCOL, "protocol error: %s", perr.msg);
        return -1;
    }
    if (output_put(s->out, m->u.tile.tx, m->u.tile.ty, m->u.tile.chunk.ptr,
                   m->u.tile.chunk.len, e) < 0)
        return -1;
    ui_progress_tile(output_tiles_written(s->out), s->info.tiles_x * s->info.tiles_y);
    return 0;
}

static int on_progress(stream_ctx *s, const proto_msg *m, client_err *e)
{
    const proto_progress *p = &m->u.progress;

    if (!(s->flags & PROTO_STREAM_PROGRESS))
        return bad(e, m, "progress was not asked for, got");
    if (p->job_id != s->job_id ||
        p->tiles_total != s->info.tiles_x * s->info.tiles_y)
        return bad(e, m, "job or tile count differ from IMAGE_INFO in");
    ui_progress_update(p, s->out ? output_tiles_written(s->out) : UINT32_MAX);
    return 0;
}

static int on_end(stream_ctx *s, const proto_msg *m, client_err *e)
{
    const proto_end *en = &m->u.end;

    if (en->job_id != s->job_id)
        return bad(e, m, "another job's");
    if (en->state != PROTO_JOB_DONE && en->state != PROTO_JOB_FAILED &&
        en->state != PROTO_JOB_CANCELLED)
        return bad(e, m, "a non-final state in");
    s->ended = 1;
    s->end_state = en->state;
    s->end_rays = en->rays;
    s->end_elapsed_ms = en->elapsed_ms;
    snprintf(s->end_message, sizeof s->end_message, "%.*s",
             (int)en->message.len, en->message.ptr);
    return 0;
}

/* One received frame. Returns 0, or -1 with e set (e->lost when the
 * server dropped us in a way a reconnect may cure). */
static int on_frame(stream_ctx *s, const proto_msg *m, client_err *e)
{
    if (m->type == PROTO_ERROR && (m->tag == s->tag || m->tag == 0)) {
        client_err_server(e, &m->u.error);
        return -1;
    }
    if (m->tag != s->tag)
        return bad(e, m, "a frame for no open request:");
    if (m->type != PROTO_IMAGE_INFO && !s->info_here)
        return bad(e, m, "IMAGE_INFO must come first, got");
    switch (m->type) {
    case PROTO_IMAGE_INFO:  return on_info(s, m, e);
    case PROTO_TILE:        return on_tile(s, m, e);
    case PROTO_PROGRESS:    return on_progress(s, m, e);
    case PROTO_END:         return on_end(s, m, e);
    default:                return bad(e, m, "unexpected");
    }
}

int stream_run(stream_ctx *s, net_conn **c, const net_addr *a, client_err *e)
{
    int64_t lost_since = -1;        /* first loss with no frame since */
    net_busy busy;                  /* waiting for the stream to open */
    proto_msg m;

    memset(&busy, 0, sizeof busy);

    while (!s->ended) {
        int r = net_recv(*c, &m, RECV_SLICE_MS, e);
        int64_t now = client_now_ms();
        if (r == 0) {
            /* a quiet server is net.c's: it pings, and gives up on one
             * that does not answer (a lost connection, below) */
            ui_progress_tick();
            continue;
        }
        if (r < 0 && !e->lost)
            return -1;
        if (r > 0) {
            lost_since = -1;
            if (on_frame(s, &m, e) == 0) {
                busy.started = 0;
                continue;
            }
            if (e->code == PROTO_E_BUSY && !e->lost) {
                /* the stream could not be opened for now (streams per
                 * connection): ATTACH again after a pause */
                if (net_busy_wait(&busy, a, e) < 0)
                    return -1;
                if (stream_attach(s, *c, e) < 0 && !e->lost)
                    return -1;
                continue;
            }
            if (!e->lost)
                return -1;
        }
        if (lost_since < 0)
            lost_since = now;
        int64_t budget = a->reconnect_ms - (now - lost_since);
        if (budget <= 0) {
            if (a->reconnect_ms > 0)
                client_err_append(e, " (gave up after %lld s)",
                                  (long long)(a->reconnect_ms / 1000));
            e->status = EX_TEMPFAIL;
            return -1;
        }
        ui_warn("%s; reconnecting", e->msg);
        net_close(*c);
        *c = net_open_retry(a, budget, e);
        if (!*c)
            return -1;
        if (stream_attach(s, *c, e) < 0 && !e->lost)
            return -1;
        /* a failed send shows up as a closed connection on the next receive */
    }
    return 0;
}

int stream_result(stream_ctx *s, client_err *e)
{
    const char *state = proto_state_name(s->end_state);

    if (s->end_state == PROTO_JOB_DONE && s->out && output_commit(s->out, e) < 0) {
        ui_progress_suspend();
        return -1;
    }
    if (s->end_state == PROTO_JOB_DONE && s->have_info)
        /* the last PROGRESS may have been paced away: done is 100% */
        ui_progress_tile(s->info.tiles_x * s->info.tiles_y,
                         s->info.tiles_x * s->info.tiles_y);
    ui_progress_finish();
    if (ui_json_mode()) {
        ui_json_begin(state);
        ui_json_u64("job", s->job_id);
        ui_json_u64("rays", s->end_rays);
        ui_json_u64("elapsed_ms", s->end_elapsed_ms);
        if (s->out)
            ui_json_u64("tiles_received", output_tiles_written(s->out));
        if (s->end_state == PROTO_JOB_DONE && s->out)
            ui_json_cstr("output", output_path(s->out));
        if (s->end_message[0])
            ui_json_cstr("message", s->end_message);
        ui_json_end();
    }
    switch (s->end_state) {
    case PROTO_JOB_DONE:
        if (s->out)
            ui_note("job %" PRIu64 " done: %.3g rays in %.1f s; wrote %s",
                    s->job_id, (double)s->end_rays,
                    (double)s->end_elapsed_ms / 1000.0, output_path(s->out));
        else
            ui_note("job %" PRIu64 " done: %.3g rays in %.1f s", s->job_id,
                    (double)s->end_rays, (double)s->end_elapsed_ms / 1000.0);
        return 0;
    case PROTO_JOB_FAILED:
        ui_error("job %" PRIu64 " failed%s%s%s", s->job_id,
                 s->end_message[0] ? " (" : "", s->end_message,
                 s->end_message[0] ? ")" : "");
        return CLIENT_EX_FAILED;
    default:
        ui_error("job %" PRIu64 " was cancelled%s%s%s", s->job_id,
                 s->end_message[0] ? " (" : "", s->end_message,
                 s->end_message[0] ? ")" : "");
        return CLIENT_EX_CANCELLED;
    }
}

int stream_follow(uint64_t job, uint32_t flags, output *out, const net_addr *a,
                  client_err *e)
{
    stream_ctx st;
    net_conn *c = net_open(a, e);
    int rc = -1;

    if (!c)
        return -1;
    ui_progress_start(job);
    stream_init(&st, job, flags, 0, out);
    if ((stream_attach(&st, c, e) == 0 || e->lost) && stream_run(&st, &c, a, e) == 0)
        rc = stream_result(&st, e);
    net_close(c);
    return rc;
}
