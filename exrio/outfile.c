/*
 * outfile.c -- an output file's way to the user's path: renamed over a
 * regular file or a new name, copied into anything else (outfile.h).
 *
 * Owns only the placement; what is written is the caller's (exrio_writer).
 * Renaming over /dev/null as root would turn the machine's /dev/null into
 * a regular file, which is why nothing that is not a regular file is ever
 * replaced.
 */
#include <errno.h>
#include <fcntl.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>
#include <unistd.h>

#include "exrio/outfile.h"

int outfile_plan(outfile *o, const char *path, char *err, size_t errlen)
{
    struct stat st;
    int fd;

    memset(o, 0, sizeof *o);
    if (strlen(path) >= sizeof o->path) {
        snprintf(err, errlen, "%.64s...: the path is too long", path);
        return -1;
    }
    snprintf(o->path, sizeof o->path, "%s", path);
    if (!strcmp(path, "-")) {
        o->copy = 1;
    } else if (stat(path, &st) == 0) {
        if (S_ISDIR(st.st_mode)) {
            snprintf(err, errlen, "%s: is a directory", path);
            return -1;
        }
        o->copy = !S_ISREG(st.st_mode);
    }
    if (o->copy) {
        const char *dir = getenv("TMPDIR");
        if (!dir || !*dir)
            dir = "/tmp";
        snprintf(o->tmp, sizeof o->tmp, "%s/tessera-out.XXXXXX", dir);
        fd = mkstemp(o->tmp);
        if (fd < 0) {
            snprintf(err, errlen, "%s: cannot create a temporary file in %s: %s",
                     path, dir, strerror(errno));
            return -1;
        }
    } else {
        /* fail before any work when the folder takes no file */
        snprintf(o->tmp, sizeof o->tmp, "%s.tmp.%ld", path, (long)getpid());
        fd = open(o->tmp, O_WRONLY | O_CREAT | O_EXCL | O_CLOEXEC, 0644);
        if (fd < 0) {
            snprintf(err, errlen, "%s: cannot create %s: %s", path, o->tmp,
                     strerror(errno));
            return -1;
        }
    }
    close(fd);
    unlink(o->tmp);
    return 0;
}

/* Writes all n bytes of buf to fd, through short writes and EINTR. */
static int write_all(int fd, const char *buf, size_t n)
{
    while (n > 0) {
        ssize_t w = write(fd, buf, n);
        if (w < 0 && errno == EINTR)
            continue;
        if (w <= 0)
            return -1;
        buf += w;
        n -= (size_t)w;
    }
    return 0;
}

static int copy_into(const outfile *o, char *err, size_t errlen)
{
    char buf[65536];
    int in = open(o->tmp, O_RDONLY | O_CLOEXEC), out, rc = 0;

    if (in < 0) {
        snprintf(err, errlen, "%s: %s", o->tmp, strerror(errno));
        return -1;
    }
    if (!strcmp(o->path, "-"))
        out = STDOUT_FILENO;
    else
        out = open(o->path, O_WRONLY | O_NOCTTY | O_CLOEXEC);  /* never O_CREAT */
    if (out < 0) {
        snprintf(err, errlen, "%s: %s", o->path, strerror(errno));
        close(in);
        return -1;
    }
    for (;;) {
        ssize_t r = read(in, buf, sizeof buf);
        if (r < 0 && errno == EINTR)
            continue;
        if (r < 0) {
            snprintf(err, errlen, "%s: %s", o->tmp, strerror(errno));
            rc = -1;
            break;
        }
        if (r == 0)
            break;
        if (write_all(out, buf, (size_t)r) < 0) {
            snprintf(err, errlen, "%s: %s", o->path, strerror(errno));
            rc = -1;
            break;
        }
    }
    close(in);
    if (out != STDOUT_FILENO && close(out) < 0 && rc == 0) {
        snprintf(err, errlen, "%s: %s", o->path, strerror(errno));
        rc = -1;
    }
    return rc;
}

int outfile_commit(outfile *o, char *err, size_t errlen)
{
    int rc;

    if (o->copy) {
        rc = copy_into(o, err, errlen);
    } else {
        rc = rename(o->tmp, o->path);
        if (rc < 0)
            snprintf(err, errlen, "cannot rename %s to %s: %s", o->tmp, o->path,
                     strerror(errno));
    }
    if (o->copy || rc < 0)
        unlink(o->tmp);
    return rc;
}
