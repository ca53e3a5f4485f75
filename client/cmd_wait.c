/*
 * cmd_wait.c -- `tessera wait JOB`: block until a job ends; the exit
 * status says how it ended (0 done, 1 failed, 2 cancelled).
 *
 * ATTACH with PROGRESS only (no tiles): the stream is IMAGE_INFO, PROGRESS
 * at least every 30 s (which also tells a live daemon from a dead link)
 * and END. stream.c reconnects when the connection breaks, for example
 * across a daemon restart.
 */
#include <string.h>

#include "client/client.h"

int cmd_wait(const client_opts *o, const net_addr *a)
{
    stream_ctx st;
    client_err e;
    net_conn *c;
    uint64_t job = 0;
    int rc;

    client_parse_job(o->args[0], &job);     /* main checked it */
    if (!(c = net_open(a, &e)))
        return client_fail(&e, job);
    progress_start(job);
    stream_init(&st, job, PROTO_STREAM_PROGRESS, 0, NULL);
    if (stream_attach(&st, c, &e) < 0 && !e.lost)
        goto fail;
    if (stream_run(&st, &c, a, &e) < 0)
        goto fail;
    rc = stream_result(&st, &e);
    if (rc < 0)
        goto fail;
    net_close(c);
    return rc;
fail:
    net_close(c);
    return client_fail(&e, job);
}
