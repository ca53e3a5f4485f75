/*
 * cmd_submit.c -- `tessera submit SCENE -o OUT.exr`: upload a scene and
 * its meshes, then (unless --detach) stream the image into OUT.exr.
 *
 * The submission is SUBMIT, READY, DATA..., SUBMIT_END, ACCEPTED
 * (PROTOCOL.md 5.3) with a random client token, so that when the
 * connection breaks before ACCEPTED the same SUBMIT can be sent again on
 * a new connection (with FILES, and the files passed again, where that
 * connection can pass them): the server answers ACCEPTED/EXISTING for a
 * job it already holds, or READY when the upload never completed. SUBMIT asks
 * for TILES|PROGRESS, so the stream starts right after ACCEPTED on the
 * SUBMIT's tag; stream.c follows it (and resumes it with ATTACH). A
 * SUBMIT refused with BUSY (the queue full in all) is sent again with a
 * back-off for --wait-busy; LIMIT (the user's own jobs) ends at once. The
 * scene's files belong to scene.c, the EXR to output.c.
 */
#include <inttypes.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "client/cmd.h"
#include "client/net.h"
#include "client/output.h"
#include "client/scene.h"
#include "client/stream.h"
#include "client/ui.h"

typedef struct submission {
    const scene_upload *scene;
    proto_msg msg;                  /* the SUBMIT; only FILES varies by try */
    int sent_end;                   /* SUBMIT_END went out at least once */
    uint8_t *chunk;                 /* one DATA frame's bytes */
    proto_accepted accepted;
} submission;

/* After a failed send: the server usually said why before it closed. */
static int why_closed(net_conn *c, uint32_t tag, client_err *e)
{
    client_err sent = *e;
    proto_msg r;

    if (net_await(c, tag, &r, 5000, e) < 0) {
        if (e->lost)
            *e = sent;              /* no ERROR: just a broken link */
        return -1;
    }
    client_err_set(e, EX_PROTOCOL, "%s: protocol error: unexpected %s during "
                   "the upload", net_where(c), proto_type_name(r.type));
    return -1;
}

static int upload(net_conn *c, submission *sb, uint64_t total, client_err *e)
{
    uint32_t tag = sb->msg.tag;
    proto_msg d;

    for (uint64_t off = 0; off < total;) {
        size_t n = total - off < PROTO_MAX_DATA_CHUNK ? (size_t)(total - off)
                                                      : PROTO_MAX_DATA_CHUNK;
        if (scene_read(sb->scene, off, sb->chunk, n, e) < 0)
            return -1;
        memset(&d, 0, sizeof d);
        d.type = PROTO_DATA;
        d.tag = tag;
        d.u.data.offset = off;
        d.u.data.bytes.ptr = sb->chunk;
        d.u.data.bytes.len = (uint32_t)n;
        if (net_send(c, &d, e) < 0)
            return e->lost ? why_closed(c, tag, e) : -1;
        off += n;
    }
    memset(&d, 0, sizeof d);
    d.type = PROTO_SUBMIT_END;
    d.tag = tag;
    if (net_send(c, &d, e) < 0)
        return e->lost ? why_closed(c, tag, e) : -1;
    sb->sent_end = 1;
    return 0;
}

/* One try on connection c: SUBMIT, then the upload if the server wants
 * it, then ACCEPTED. Returns 0 with sb->accepted filled. */
static int submit_once(net_conn *c, submission *sb, client_err *e)
{
    const scene_upload *sc = sb->scene;
    proto_msg r;
    int rc;

    /* on the local socket the server reads the meshes from our open
     * files: only the scene JSON travels */
    int files = sc->natt > 0 && net_can_pass_files(c) && scene_passable(sc);
    sb->msg.tag = net_tag(c);
    sb->msg.u.submit.flags &= ~PROTO_SUBMIT_FILES;
    net_keepalive(c, 0);            /* no PING until READY and the upload */
    if (files) {
        int fds[PROTO_MAX_ATTACHMENTS];
        for (uint32_t i = 0; i < sc->natt; i++)
            fds[i] = sc->att[i].fd;
        sb->msg.u.submit.flags |= PROTO_SUBMIT_FILES;
        rc = net_send_files(c, &sb->msg, fds, sc->natt, e);
    } else {
        rc = net_send(c, &sb->msg, e);
    }
    if (rc < 0)
        return e->lost ? why_closed(c, sb->msg.tag, e) : -1;
    rc = net_await(c, sb->msg.tag, &r, CLIENT_REPLY_MS, e);
    if (rc < 0 || r.type != PROTO_READY)
        net_keepalive(c, 1);        /* answered: the connection is OPEN */
    if (rc < 0)
        return -1;
    if (r.type == PROTO_READY) {
        uint64_t total = files ? sc->json_len : scene_upload_size(sc);
        if (r.u.ready.upload_bytes != total) {
            client_err_set(e, EX_PROTOCOL, "%s: protocol error: READY for %"
                           PRIu64 " bytes, the manifest says %" PRIu64,
                           net_where(c), r.u.ready.upload_bytes, total);
            return -1;
        }
        if (upload(c, sb, total, e) < 0)
            return -1;
        /* SUBMIT_END is out: the scene check may take long, and the
         * server answers PING meanwhile */
        net_keepalive(c, 1);
        if (net_await(c, sb->msg.tag, &r, CLIENT_ACCEPT_MS, e) < 0)
            return -1;
    }
    if (r.type != PROTO_ACCEPTED) {
        client_err_set(e, EX_PROTOCOL, "%s: protocol error: expected READY or "
                       "ACCEPTED in answer to SUBMIT, got %s", net_where(c),
                       proto_type_name(r.type));
        return -1;
    }
    sb->accepted = r.u.accepted;
    return 0;
}

static void build_submit(submission *sb, const client_opts *o, uint64_t token)
{
    proto_submit *s = &sb->msg.u.submit;
    const scene_upload *sc = sb->scene;

    memset(&sb->msg, 0, sizeof sb->msg);
    sb->msg.type = PROTO_SUBMIT;
    s->flags = o->detach ? 0 : PROTO_STREAM_TILES | PROTO_STREAM_PROGRESS;
    s->priority = o->priority;
    s->client_token = token;
    s->width = o->width;
    s->height = o->height;
    s->spp = o->spp;
    s->depth = o->depth;
    s->tile_w = s->tile_h = o->tile;
    s->pixel_type = o->pixel_type;
    s->compression = o->compression;
    s->scene_size = (uint32_t)sc->json_len;     /* <= PROTO_MAX_SCENE_BYTES */
    s->label = proto_str_from(o->label);
    s->scene_name = proto_str_from(sc->name);
    s->nattachments = sc->natt;
    for (uint32_t i = 0; i < sc->natt; i++) {
        s->attachments[i].name = proto_str_from(sc->att[i].name);
        s->attachments[i].size = sc->att[i].size;
    }
}

static void report_accepted(const submission *sb, const client_opts *o)
{
    const proto_accepted *a = &sb->accepted;
    int existing = (a->flags & PROTO_ACCEPTED_EXISTING) != 0;

    if (ui_json_mode()) {
        ui_json_begin("accepted");
        ui_json_u64("job", a->job_id);
        ui_json_bool("existing", existing);
        ui_json_u64("queue_pos", a->queue_pos);
        if (sb->scene->name[0])
            ui_json_cstr("scene", sb->scene->name);
        ui_json_end();
    } else if (o->detach) {
        /* the id is this command's output: printed even with --quiet */
        printf("%" PRIu64 "\n", a->job_id);
        fflush(stdout);
    } else if (a->queue_pos) {
        ui_note("job %" PRIu64 " accepted, queue position %u", a->job_id,
                (unsigned)a->queue_pos);
    } else {
        ui_note("job %" PRIu64 " accepted", a->job_id);
    }
}

int cmd_submit(const client_opts *o, const net_addr *a)
{
    scene_upload scene;
    submission sb;
    output *out = NULL;
    net_conn *c = NULL;
    stream_ctx st;
    client_err e;
    uint64_t token, job = 0;
    int64_t lost_since = -1;
    net_busy busy;
    int rc;

    memset(&busy, 0, sizeof busy);
    memset(&scene, 0, sizeof scene);
    memset(&sb, 0, sizeof sb);
    if (scene_load(&scene, o->args[0], &e) < 0)
        goto fail;
    sb.scene = &scene;
    if (!o->detach && !(out = output_new(o->output, &e)))
        goto fail;
    if (out && o->preview && output_set_preview(out, o->preview, &e) < 0)
        goto fail;
    if (client_random_token(&token, &e) < 0)
        goto fail;
    sb.chunk = malloc(PROTO_MAX_DATA_CHUNK);
    if (!sb.chunk) {
        client_err_set(&e, EX_OSERR, "out of memory");
        goto fail;
    }
    build_submit(&sb, o, token);

    if (!(c = net_open(a, &e)))
        goto fail;
    while (submit_once(c, &sb, &e) < 0) {
        if (e.code == PROTO_E_BUSY) {
            /* the queue or the intake is full for now: the same SUBMIT
             * later, on a new connection when this one was refused */
            if (net_busy_wait(&busy, a, &e) < 0)
                goto fail;
            if (e.lost) {
                net_close(c);
                if (!(c = net_open(a, &e)))
                    goto fail;
            }
            continue;
        }
        if (!e.lost)
            goto fail;
        int64_t now = client_now_ms();
        if (lost_since < 0)
            lost_since = now;
        if (now - lost_since >= a->reconnect_ms) {
            e.status = EX_TEMPFAIL;
            goto fail;
        }
        ui_warn("%s; reconnecting to submit again", e.msg);
        net_close(c);
        if (!(c = net_open_retry(a, a->reconnect_ms - (now - lost_since), &e)))
            goto fail;
    }
    job = sb.accepted.job_id;
    report_accepted(&sb, o);
    if (o->detach) {
        rc = 0;
        goto done;
    }

    ui_progress_start(job);
    /* the stream's flags are the SUBMIT's stream bits only: FILES is about
     * the upload, and ATTACH (a resume after a reconnect) refuses it */
    stream_init(&st, job, sb.msg.u.submit.flags & (PROTO_STREAM_TILES | PROTO_STREAM_PROGRESS),
                sb.msg.tag, out);
    if (stream_run(&st, &c, a, &e) < 0)
        goto fail;
    rc = stream_result(&st, &e);
    if (rc < 0)
        goto fail;
done:
    output_free(out);
    net_close(c);
    scene_free(&scene);
    free(sb.chunk);
    return rc;
fail:
    output_free(out);               /* removes the temporary file */
    net_close(c);
    scene_free(&scene);
    free(sb.chunk);
    rc = ui_fail(&e, job);
    if (job) {
        char later[8192];
        cmd_later(later, sizeof later, "fetch", job, o, a);
        ui_error("job %" PRIu64 " %s on the server; `%s` gets the image later",
                 job, rc >= 128 ? "keeps rendering" : "is still", later);
    }
    else if (rc >= 128 && sb.sent_end)
        ui_error("the job may have been created before the interruption: see "
                 "`tessera list`");
    return rc;
}
