/*
 * stream.c -- a job streamed to a connection: IMAGE_INFO, the tiles the
 * client lacks, paced PROGRESS, and END (PROTOCOL.md 5.4).
 *
 * Tiles are pulled from the spool into the connection's output only while
 * it holds less than PROTO_STREAM_LOW_WATER bytes and all connections
 * together stay within the output budget (conn_stream_room), so a slow
 * reader pins one tile or so, never a whole image, and never delays
 * anyone else.
 * Runs on the event loop's thread (server.c).
 */
#include <inttypes.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "daemon/conn.h"
#include "daemon/stream.h"
#include "daemon/log.h"

static uint8_t *tilebuf;        /* one maximal tile, for spool reads */

int stream_init(void)
{
    tilebuf = malloc(PROTO_MAX_TILE_BYTES);
    return tilebuf ? 0 : -1;
}

void stream_fini(void)
{
    free(tilebuf);
    tilebuf = NULL;
}

void stream_close(conn *c, int k)
{
    stream *s = &c->streams[k];
    jobs_release(s->j);
    free(s->sent);
    c->streams[k] = c->streams[--c->nstreams];
    memset(&c->streams[c->nstreams], 0, sizeof(stream));
}

int stream_open(conn *c, uint32_t tag, uint64_t id, uint32_t flags,
                const proto_bytes *have)
{
    for (int k = 0; k < c->nstreams; k++)
        if (c->streams[k].job_id == id) {
            conn_send_error(c, tag, id, PROTO_E_BAD_REQUEST,
                       "this connection already streams that job");
            return -1;
        }
    if (c->nstreams == PROTO_MAX_STREAMS) {
        conn_send_error(c, tag, id, PROTO_E_BUSY, "too many jobs streamed on one "
                   "connection");
        return -1;
    }
    job *j = jobs_acquire(id);
    if (!j) {
        char msg[64];
        snprintf(msg, sizeof msg, "no job %" PRIu64, id);
        conn_send_error(c, tag, id, PROTO_E_NO_SUCH_JOB, msg);
        return -1;
    }
    stream *s = &c->streams[c->nstreams];
    memset(s, 0, sizeof *s);
    s->j = j;
    s->job_id = id;
    s->flags = flags;
    s->tag = tag;
    s->ntiles = jobs_ntiles(j);
    s->sent = calloc(proto_bitmap_bytes(s->ntiles), 1);
    if (!s->sent) {
        jobs_release(j);
        conn_send_error(c, tag, id, PROTO_E_INTERNAL, "out of memory");
        return -1;
    }
    if (have && have->len) {
        proto_attach a = {.job_id = id, .flags = flags, .have = *have};
        proto_err err;
        if (proto_attach_check(&a, s->ntiles, &err) < 0) {
            free(s->sent);
            jobs_release(j);
            conn_send_err(c, tag, id, &err);
            return -1;
        }
        memcpy(s->sent, have->ptr, have->len);
        for (uint32_t i = 0; i < s->ntiles; i++)
            s->nsent += (uint32_t)proto_bitmap_get(s->sent, have->len, i);
    }
    c->nstreams++;
    return 0;
}

static void fill_progress(const conn *c, proto_msg *m, uint32_t tag,
                          const jobs_snapshot *snap)
{
    memset(m, 0, sizeof *m);
    m->type = PROTO_PROGRESS;
    m->tag = tag;
    proto_progress *p = &m->u.progress;
    p->job_id = snap->info.job_id;
    p->tiles_done = snap->info.tiles_done;
    p->tiles_total = snap->info.tiles_total;
    p->rays = snap->info.rays;
    p->elapsed_ms = snap->info.elapsed_ms;
    p->eta_ms = snap->info.eta_ms;
    p->queue_pos = snap->info.queue_pos;
    p->state = conn_state_shown(c, snap->info.state);
}

int stream_pump(conn *c, int k, int64_t now)
{
    stream *s = &c->streams[k];
    jobs_snapshot snap;
    proto_msg m;

    if (jobs_snapshot_get(s->job_id, &snap) < 0) {
        conn_send_error(c, s->tag, s->job_id, PROTO_E_NO_SUCH_JOB,
                   "the job expired while streaming");
        stream_close(c, k);
        return 1;
    }
    if (!s->info_sent) {
        memset(&m, 0, sizeof m);
        m.type = PROTO_IMAGE_INFO;
        m.tag = s->tag;
        m.u.image_info = snap.image;
        if (conn_send(c, &m) < 0)
            return 0;
        s->info_sent = 1;
        if (s->flags & PROTO_STREAM_PROGRESS) {     /* right away (5.4) */
            fill_progress(c, &m, s->tag, &snap);
            if (conn_send(c, &m) < 0)
                return 0;
            s->last_progress_ms = now;
            s->last_progress_done = snap.info.tiles_done;
            s->last_progress_state = snap.info.state;
        }
    }
    int drained = 1;    /* every finished tile is out (or queued) */
    if (s->flags & PROTO_STREAM_TILES) {
        while (s->nsent < s->ntiles) {
            if (!conn_stream_room(c)) {
                drained = 0;    /* the rest when the output has room */
                break;
            }
            /* the next tile in the log's order: each pump costs the tiles
             * it sends, not a scan of the whole image */
            size_t bl = proto_bitmap_bytes(s->ntiles);
            uint32_t i;
            if (!jobs_tile_nth(s->j, s->cursor, &i))
                break;          /* nothing new rendered yet */
            s->cursor++;
            if (proto_bitmap_get(s->sent, bl, i))
                continue;       /* the client had it (ATTACH's bitmap) */
            int64_t n = jobs_tile_read(s->j, i, tilebuf, PROTO_MAX_TILE_BYTES);
            if (n < 0) {
                log_warnx("job %" PRIu64 ": tile %u unreadable in the spool",
                          s->job_id, i);
                conn_send_error(c, s->tag, s->job_id, PROTO_E_INTERNAL,
                           "a tile could not be read from the spool");
                stream_close(c, k);
                return 1;
            }
            memset(&m, 0, sizeof m);
            m.type = PROTO_TILE;
            m.tag = s->tag;
            m.u.tile.job_id = s->job_id;
            m.u.tile.tx = i % snap.image.tiles_x;
            m.u.tile.ty = i / snap.image.tiles_x;
            m.u.tile.chunk.ptr = tilebuf;
            m.u.tile.chunk.len = (uint32_t)n;
            if (conn_send(c, &m) < 0) {
                drained = 0;
                break;
            }
            proto_bitmap_set(s->sent, bl, i);
            s->nsent++;
        }
    }
    int final = snap.info.state == PROTO_JOB_DONE ||
                snap.info.state == PROTO_JOB_FAILED ||
                snap.info.state == PROTO_JOB_CANCELLED;
    if ((s->flags & PROTO_STREAM_PROGRESS) && !final &&
        (snap.info.tiles_done != s->last_progress_done ||
         snap.info.state != s->last_progress_state ||
         now - s->last_progress_ms >= PROTO_PROGRESS_MAX_S * 1000) &&
        now - s->last_progress_ms >= PROTO_PROGRESS_MIN_MS) {
        fill_progress(c, &m, s->tag, &snap);
        if (conn_send(c, &m) == 0) {
            s->last_progress_ms = now;
            s->last_progress_done = snap.info.tiles_done;
            s->last_progress_state = snap.info.state;
        }
    }
    /* the end comes after every finished tile the client lacks: all of
     * them for DONE (PROTOCOL.md 5.4) */
    if (final && drained && (snap.info.state != PROTO_JOB_DONE ||
                             !(s->flags & PROTO_STREAM_TILES) ||
                             s->nsent == s->ntiles)) {
        /* a last PROGRESS shows the final count, unless one just went out
         * (END carries the totals anyway) */
        if ((s->flags & PROTO_STREAM_PROGRESS) &&
            now - s->last_progress_ms >= PROTO_PROGRESS_MIN_MS &&
            snap.info.tiles_done != s->last_progress_done) {
            fill_progress(c, &m, s->tag, &snap);
            conn_send(c, &m);
        }
        memset(&m, 0, sizeof m);
        m.type = PROTO_END;
        m.tag = s->tag;
        m.u.end.job_id = s->job_id;
        m.u.end.rays = snap.info.rays;
        m.u.end.elapsed_ms = snap.info.elapsed_ms;
        m.u.end.state = snap.info.state;
        m.u.end.message = proto_str_from(snap.message);
        if (conn_send(c, &m) < 0)
            return 0;
        stream_close(c, k);
        return 1;
    }
    return 0;
}
