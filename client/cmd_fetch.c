/*
 * cmd_fetch.c -- `tessera fetch JOB -o OUT.exr`: get a job's image,
 * whether it is still rendering (the remaining tiles arrive as they
 * finish) or long done, also after the daemon restarted.
 *
 * ATTACH with TILES|PROGRESS and an empty bitmap: the server sends every
 * finished tile, then the rest as they come, then END. The file is
 * written to a temporary name and renamed only after END(done) with every
 * tile (output.c); a broken connection is resumed by stream.c with the
 * bitmap of the tiles already written. When it does not come back, the
 * message says the command that fetches the job later (cmd_later, which
 * `submit` uses too).
 */
#include <inttypes.h>
#include <stdio.h>
#include <string.h>

#include "client/cmd.h"
#include "client/output.h"
#include "client/stream.h"
#include "client/ui.h"

/* Appends " WORD" (shell-quoted) to buf, which holds *k of its n bytes. */
static void add_word(char *buf, size_t n, size_t *k, const char *word)
{
    char q[4096 + 16];

    client_shell_word(q, sizeof q, word);
    snprintf(buf + *k, n - *k, " %s", q);
    *k += strnlen(buf + *k, n - *k);
}

void cmd_later(char *buf, size_t n, const char *command, uint64_t job,
               const client_opts *o, const net_addr *a)
{
    char id[24];
    size_t k;

    snprintf(buf, n, "tessera");
    k = strlen(buf);
    if (a->named) {
        add_word(buf, n, &k, "--server");
        add_word(buf, n, &k, a->text);
    }
    snprintf(id, sizeof id, "%" PRIu64, job);
    add_word(buf, n, &k, command);
    add_word(buf, n, &k, id);
    if (!strcmp(command, "fetch")) {
        add_word(buf, n, &k, "-o");
        add_word(buf, n, &k, o->output ? o->output : "OUT.exr");
        if (o->preview) {
            add_word(buf, n, &k, "--preview");
            add_word(buf, n, &k, o->preview);
        }
    }
}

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
    if (rc >= 0)
        return rc;
    rc = ui_fail(&e, job);
    if (rc == EX_TEMPFAIL) {
        char later[8192];
        cmd_later(later, sizeof later, "fetch", job, o, a);
        ui_error("job %" PRIu64 " is kept on the server; `%s` gets the image "
                 "later", job, later);
    }
    return rc;
}
