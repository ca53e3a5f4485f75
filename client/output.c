/*
 * output.c -- the EXR file a stream fills: a temporary file next to the
 * final path, written with exrio_writer from the chunks exactly as the
 * server sent them, renamed into place only once complete.
 *
 * Where the file forms and how it reaches the final path is outfile.c's: a
 * temporary file renamed over a regular file, or copied into a device or
 * FIFO (never replacing it), "-" being standard output.
 *
 * The header comes from IMAGE_INFO alone (exrio builds it the way the
 * server's encoder did, so the chunk bytes stay valid). A bitmap records
 * every tile written: it refuses a second copy of a tile and it is the
 * ATTACH.have of a resume. Whatever happens, no half-written file is left
 * at the final path, and output_free removes the temporary one.
 */
#include <errno.h>
#include <fcntl.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>
#include <unistd.h>

#include "client/output.h"
#include "exrio/exrio.h"
#include "exrio/outfile.h"

struct output {
    char *path;             /* final */
    outfile of;             /* the temporary file and how it gets there */
    exrio_writer *w;
    exrio_info info;
    uint32_t tiles_x, ntiles, written;
    uint8_t *have;
    size_t have_len;
    char *preview;          /* PNG to write after the commit, or NULL */
};

int output_set_preview(output *o, const char *png, client_err *e)
{
    free(o->preview);
    o->preview = strdup(png);
    if (!o->preview) {
        client_err_set(e, EX_OSERR, "out of memory");
        return -1;
    }
    return 0;
}

/* The finished temporary file, read back through OpenEXRCore, as an sRGB
 * PNG (before it moves: a FIFO or a device cannot be read back). */
static int write_preview(output *o, client_err *e)
{
    char err[512];
    exrio_info info;
    float *px = NULL;
    int rc = exrio_read(o->of.tmp, &info, &px, err, sizeof err);
    if (rc == 0)
        rc = preview_write_png(o->preview, info.width, info.height, px, err,
                               sizeof err);
    free(px);
    if (rc < 0)
        client_err_set(e, EX_CANTCREAT, "preview: %s", err);
    return rc;
}

output *output_new(const char *path, client_err *e)
{
    output *o = calloc(1, sizeof *o);
    char err[512];

    if (!o || !(o->path = strdup(path))) {
        client_err_set(e, EX_OSERR, "out of memory");
        goto fail;
    }
    if (outfile_plan(&o->of, path, err, sizeof err) < 0) {
        client_err_set(e, EX_CANTCREAT, "%s", err);
        goto fail;
    }
    return o;
fail:
    if (o) {
        free(o->path);
        free(o);
    }
    return NULL;
}

int output_begin(output *o, const proto_image_info *ii, client_err *e)
{
    char err[512];

    o->info.width = (int)ii->width;
    o->info.height = (int)ii->height;
    o->info.tile_w = (int)ii->tile_w;
    o->info.tile_h = (int)ii->tile_h;
    o->info.pixel_type = ii->pixel_type;
    o->info.compression = ii->compression;
    o->tiles_x = ii->tiles_x;
    o->ntiles = ii->tiles_x * ii->tiles_y;     /* <= PROTO_MAX_TILES, checked */
    o->have_len = proto_bitmap_bytes(o->ntiles);
    o->have = calloc(1, o->have_len ? o->have_len : 1);
    if (!o->have) {
        client_err_set(e, EX_OSERR, "out of memory");
        return -1;
    }
    o->w = exrio_writer_open(o->of.tmp, &o->info, err, sizeof err);
    if (!o->w) {
        /* exrio_info_check failing means the server's IMAGE_INFO is one
         * the protocol allows but no EXR writer can declare */
        client_err_set(e, EX_CANTCREAT, "%s: %s", o->path, err);
        return -1;
    }
    return 0;
}

int output_started(const output *o)
{
    return o->w != NULL;
}

int output_put(output *o, uint32_t tx, uint32_t ty, const uint8_t *chunk,
               size_t len, client_err *e)
{
    char err[512];
    uint32_t i = ty * o->tiles_x + tx;          /* checked against the grid */

    if (proto_bitmap_get(o->have, o->have_len, i)) {
        client_err_set(e, EX_PROTOCOL, "protocol error: the server sent tile "
                       "(%u, %u) twice", (unsigned)tx, (unsigned)ty);
        return -1;
    }
    if (exrio_writer_put(o->w, (int)tx, (int)ty, chunk, len, err, sizeof err) < 0) {
        client_err_set(e, EX_CANTCREAT, "%s", err);
        return -1;
    }
    proto_bitmap_set(o->have, o->have_len, i);
    o->written++;
    return 0;
}

const uint8_t *output_have(const output *o, size_t *len)
{
    *len = o->have_len;
    return o->have;
}

uint32_t output_tiles_written(const output *o)
{
    return o->written;
}

int output_commit(output *o, client_err *e)
{
    char err[512];
    exrio_writer *w = o->w;

    o->w = NULL;
    if (o->written != o->ntiles) {
        exrio_writer_abort(w);
        client_err_set(e, EX_PROTOCOL, "protocol error: the job is done but "
                       "%u of %u tiles arrived", (unsigned)o->written,
                       (unsigned)o->ntiles);
        return -1;
    }
    if (exrio_writer_finish(w, err, sizeof err) < 0) {
        client_err_set(e, EX_CANTCREAT, "%s", err);
        return -1;
    }
    client_err pe = {0};
    int prc = o->preview ? write_preview(o, &pe) : 0;
    if (outfile_commit(&o->of, err, sizeof err) < 0) {
        client_err_set(e, EX_CANTCREAT, "%s", err);
        return -1;
    }
    if (prc < 0)
        *e = pe;
    return prc;
}

const char *output_path(const output *o)
{
    return o->path;
}

void output_free(output *o)
{
    if (!o)
        return;
    exrio_writer_abort(o->w);       /* removes the temporary file */
    free(o->have);
    free(o->preview);
    free(o->path);
    free(o);
}
