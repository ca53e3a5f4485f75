/*
 * cmd_wait.c -- `tessera wait JOB`: block until a job ends; the exit
 * status says how it ended (0 done, 1 failed, 2 cancelled).
 *
 * ATTACH with PROGRESS only (no tiles): the stream is IMAGE_INFO, PROGRESS
 * at least every 30 s and END; net.c pings a quiet server, so a stopped
 * daemon is noticed within --server-timeout. stream.c reconnects when the
 * connection breaks, for example across a daemon restart; when it does
 * not come back, the message says how to wait again later.
 */
#include <inttypes.h>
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
    if (rc >= 0)
        return rc;
    rc = ui_fail(&e, job);
    if (rc == EX_TEMPFAIL) {
        char later[8192];
        cmd_later(later, sizeof later, "wait", job, o, a);
        ui_error("job %" PRIu64 " is kept on the server; `%s` waits for it "
                 "again", job, later);
    }
    return rc;
}
