/*
 * cmd_fetch.c -- `tessera fetch JOB -o OUT.exr`: get a job's image,
 * whether it is still rendering (the remaining tiles arrive as they
 * finish) or long done, also after the daemon restarted.
 *
 * ATTACH with TILES|PROGRESS and an empty bitmap: the server sends every
 * finished tile, then the rest as they come, then END. The file is
 * written to a temporary name and renamed only after END(done) with every
 * tile (output.c); a broken connection is resumed by stream.c with the
 * bitmap of the tiles already written.
 */
#include <string.h>

#include "client/client.h"

int cmd_fetch(const client_opts *o, const net_addr *a)
{
    stream_ctx st;
    client_err e;
    net_conn *c = NULL;
    output *out = NULL;
    uint64_t job = 0;
    int rc;

    client_parse_job(o->args[0], &job);     /* main checked it */
    if (!(out = output_new(o->output, &e)))
        goto fail;
    if (o->preview && output_set_preview(out, o->preview, &e) < 0)
        goto fail;
    if (!(c = net_open(a, &e)))
        goto fail;
    progress_start(job);
    stream_init(&st, job, PROTO_STREAM_TILES | PROTO_STREAM_PROGRESS, 0, out);
    if (stream_attach(&st, c, &e) < 0 && !e.lost)
        goto fail;
    if (stream_run(&st, &c, a, &e) < 0)
        goto fail;
    rc = stream_result(&st, &e);
    if (rc < 0)
        goto fail;
    output_free(out);
    net_close(c);
    return rc;
fail:
    output_free(out);
    net_close(c);
    return client_fail(&e, job);
}
