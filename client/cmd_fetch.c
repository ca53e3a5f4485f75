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

#include "client/cmd.h"
#include "client/output.h"
#include "client/stream.h"
#include "client/ui.h"

int cmd_fetch(const client_opts *o, const net_addr *a)
{
    client_err e;
    output *out = NULL;
    uint64_t job = 0;
    int rc = -1;

    client_parse_job(o->args[0], &job);     /* main checked it */
    if ((out = output_new(o->output, &e)) &&
        (!o->preview || output_set_preview(out, o->preview, &e) == 0))
        rc = stream_follow(job, PROTO_STREAM_TILES | PROTO_STREAM_PROGRESS, out,
                           a, &e);
    output_free(out);
    return rc < 0 ? ui_fail(&e, job) : rc;
}
