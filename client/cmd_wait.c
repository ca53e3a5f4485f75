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

#include "client/cmd.h"
#include "client/stream.h"
#include "client/ui.h"

int cmd_wait(const client_opts *o, const net_addr *a)
{
    client_err e;
    uint64_t job = 0;

    client_parse_job(o->args[0], &job);     /* main checked it */
    int rc = stream_follow(job, PROTO_STREAM_PROGRESS, NULL, a, &e);
    return rc < 0 ? ui_fail(&e, job) : rc;
}
