/*
 * outfile.h -- where an output file is written while it forms, and how it
 * reaches the path the user named (outfile.c).
 *
 * A regular file, or a name that does not exist yet, is written as a
 * temporary file beside it (PATH.tmp.PID) and renamed over it once whole:
 * no reader ever sees half a file. Anything else that exists -- a device
 * such as /dev/null, a FIFO, a terminal -- is never replaced: the file is
 * written as a temporary file under $TMPDIR (or /tmp) and copied into the
 * path, from its first byte to its last, once whole; "-" means standard
 * output, the same way. A stream reader (a FIFO, a pipe) then gets the
 * whole EXR in file order: header, offset table, then the chunks.
 * The client and `tesserad render` both use this.
 */
#ifndef EXRIO_OUTFILE_H
#define EXRIO_OUTFILE_H

#include <stddef.h>

typedef struct outfile {
    char path[4096];        /* as named by the user ("-": standard output) */
    char tmp[4096 + 64];    /* where the file is written until it is whole */
    int copy;               /* 1: copy tmp into path; 0: rename tmp over it */
} outfile;

/*
 * Plans the output for path and checks that the temporary file can be
 * created (it is created and removed again), so a bad output fails before
 * any work. A directory is refused. Returns 0, or -1 with err set.
 */
int outfile_plan(outfile *o, const char *path, char *err, size_t errlen);

/*
 * Moves the whole temporary file to the path: renames it, or copies it into
 * the path (opened for writing, never created or replaced, not truncated
 * unless it is a regular file) and removes it. Returns 0, or -1 with err
 * set; the temporary file is removed either way.
 */
int outfile_commit(outfile *o, char *err, size_t errlen);

#endif
