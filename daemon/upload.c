/*
 * upload.c -- a submission on a connection: SUBMIT checked and answered
 * with READY, the DATA frames written into an upload file of the spool,
 * SUBMIT_END handing the whole to intake (jobs.c). With FILES (protocol
 * version 2, Unix socket) the attachments come as open files instead,
 * checked here and copied by intake (PROTOCOL.md 5.3). Runs on the event
 * loop's thread (server.c).
 */
#define _GNU_SOURCE     /* O_PATH */
#include <errno.h>
#include <fcntl.h>
#include <inttypes.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>
#include <unistd.h>

#include "daemon/access.h"
#include "daemon/conn.h"
#include "daemon/log.h"
#include "daemon/stream.h"
#include "daemon/upload.h"
#include "exrio/exrio.h"

static spool *up_sp;            /* where uploads go */

void upload_init(spool *sp)
{
    up_sp = sp;
}

void upload_reset(conn *c)
{
    if (c->upload_fd >= 0) {
        close(c->upload_fd);
        c->upload_fd = -1;
    }
    if (c->pending) {
        spool_upload_drop(up_sp, c->pending->upload_path);
        jobs_submission_free(c->pending);
        c->pending = NULL;
    }
    c->state = C_READY;
}

int upload_on_fuse(int fd)
{
    char path[64], line[4096];
    long mnt = -1;

    snprintf(path, sizeof path, "/proc/self/fdinfo/%d", fd);
    FILE *f = fopen(path, "re");
    if (!f)
        return -1;
    while (fgets(line, sizeof line, f))
        if (sscanf(line, "mnt_id: %ld", &mnt) == 1)
            break;
    fclose(f);
    if (mnt < 0 || !(f = fopen("/proc/self/mountinfo", "re")))
        return -1;
    /* "ID PARENT MAJ:MIN ROOT POINT OPTIONS [TAGS...] - TYPE SOURCE ..." */
    int fuse = -1;
    while (fuse < 0 && fgets(line, sizeof line, f)) {
        char *sep = strstr(line, " - ");
        if (strtol(line, NULL, 10) == mnt && sep)
            fuse = !strncmp(sep + 3, "fuse", 4);
    }
    fclose(f);
    return fuse;
}

/* What is wrong with passing files[0..n) for sb's attachments, in msg
 * (empty when nothing is). FUSE is asked first and without a call into the
 * file system: its server is some user's process, whose answers (to fstat
 * too) may never come, and this is the event loop. */
static void check_files(const conn *c, const proto_submit *sb,
                        const int *files, uint32_t n, char *msg, size_t len)
{
    msg[0] = '\0';
    if (!c->is_unix || c->version < 2) {
        snprintf(msg, len, "SUBMIT: flag FILES needs protocol version 2 on "
                 "the Unix socket");
        return;
    }
    if (sb->nattachments == 0) {
        snprintf(msg, len, "SUBMIT: flag FILES without attachments");
        return;
    }
    if (n != sb->nattachments) {
        snprintf(msg, len, "SUBMIT: flag FILES with %u attachments, but %u "
                 "file descriptors came with it", sb->nattachments, n);
        return;
    }
    for (uint32_t i = 0; i < n; i++) {
        const proto_attachment *a = &sb->attachments[i];
        const char *why = NULL;
        struct stat st;
        int fuse = upload_on_fuse(files[i]);
        int fl = fcntl(files[i], F_GETFL);
        if (fuse != 0)
            why = fuse > 0 ? "the file is on a FUSE file system; send it as DATA"
                           : "cannot tell the file's file system; send it as DATA";
        else if (fl < 0 || (fl & O_PATH) || (fl & O_ACCMODE) == O_WRONLY)
            why = "the file descriptor is not open for reading";
        else if (fstat(files[i], &st) < 0 || !S_ISREG(st.st_mode))
            why = "the file descriptor is not a regular file";
        else if ((uint64_t)st.st_size != a->size) {
            snprintf(msg, len, "SUBMIT: attachment %.*s: the file has %lld "
                     "bytes, the manifest says %" PRIu64, (int)a->name.len,
                     a->name.ptr, (long long)st.st_size, a->size);
            return;
        }
        if (why) {
            snprintf(msg, len, "SUBMIT: attachment %.*s: %s", (int)a->name.len,
                     a->name.ptr, why);
            return;
        }
    }
}

void upload_submit(conn *c, const proto_msg *m, int tile)
{
    const proto_submit *sb = &m->u.submit;
    char err[PROTO_MAX_MESSAGE];
    /* the descriptors that came with this frame are its files, or wrong */
    int files[PROTO_MAX_ATTACHMENTS];
    uint32_t nfiles = c->nframe_fds;
    int want = (sb->flags & PROTO_SUBMIT_FILES) != 0;

    memcpy(files, c->frame_fds, nfiles * sizeof *files);
    c->nframe_fds = 0;
    err[0] = '\0';
    if (sb->pixel_type != PROTO_PIXEL_HALF && sb->pixel_type != PROTO_PIXEL_FLOAT)
        snprintf(err, sizeof err, "SUBMIT: pixel type must be 1 (half) or 2 "
                 "(float)");
    else if (!want && nfiles)
        snprintf(err, sizeof err, "SUBMIT: file descriptors came with it, but "
                 "it does not have the flag FILES");
    if (err[0]) {
        conn_close_fds(files, nfiles);
        conn_send_error(c, m->tag, 0, PROTO_E_BAD_REQUEST, err);
        return;
    }
    uint64_t total = sb->scene_size;
    for (uint32_t i = 0; i < sb->nattachments; i++)
        total += sb->attachments[i].size;
    if (total > PROTO_MAX_SCENE_BYTES + PROTO_MAX_UPLOAD_BYTES) {
        conn_close_fds(files, nfiles);
        conn_send_error(c, m->tag, 0, PROTO_E_TOO_LARGE, "SUBMIT: upload too large");
        return;
    }
    uint64_t same = jobs_find_token(c->who.user, sb->client_token);
    if (same) {
        /* the job exists already: no upload, whatever the files are now;
         * stream it if asked */
        proto_msg r = {.type = PROTO_ACCEPTED, .tag = m->tag};
        jobs_snapshot snap;
        r.u.accepted.job_id = same;
        r.u.accepted.flags = PROTO_ACCEPTED_EXISTING;
        if (jobs_snapshot_get(same, &snap) == 0)
            r.u.accepted.queue_pos = snap.info.queue_pos;
        conn_send(c, &r);
        conn_close_fds(files, nfiles);
        if (sb->flags & (PROTO_STREAM_TILES | PROTO_STREAM_PROGRESS))
            stream_open(c, m->tag, same, sb->flags, NULL);
        return;
    }
    proto_err qerr;
    if (access_priority(&c->who, sb->priority, &qerr) < 0 ||
        jobs_may_queue(c->who.user, &qerr) < 0) {
        conn_close_fds(files, nfiles);
        conn_send_err(c, m->tag, 0, &qerr);
        return;
    }
    if (want)
        check_files(c, sb, files, nfiles, err, sizeof err);
    if (err[0]) {
        conn_close_fds(files, nfiles);
        conn_send_error(c, m->tag, 0, PROTO_E_BAD_REQUEST, err);
        return;
    }
    jobs_submission *js = calloc(1, sizeof *js);
    if (!js) {
        conn_close_fds(files, nfiles);
        conn_send_error(c, m->tag, 0, PROTO_E_INTERNAL, "out of memory");
        return;
    }
    js->nfiles = nfiles;
    memcpy(js->files, files, nfiles * sizeof *files);
    spool_meta *mt = &js->meta;
    mt->priority = sb->priority;
    snprintf(mt->label, sizeof mt->label, "%.*s", (int)sb->label.len, sb->label.ptr);
    snprintf(mt->scene_name, sizeof mt->scene_name, "%.*s",
             (int)sb->scene_name.len, sb->scene_name.ptr);
    if (!mt->scene_name[0])
        snprintf(mt->scene_name, sizeof mt->scene_name, "scene.json");
    snprintf(mt->owner, sizeof mt->owner, "%s", c->who.user);
    mt->owner_uid = c->who.uid;
    snprintf(mt->origin, sizeof mt->origin, "%s", c->owner);
    mt->owner_auth = c->who.auth;
    mt->client_token = sb->client_token;
    mt->ov_width = (int32_t)sb->width;
    mt->ov_height = (int32_t)sb->height;
    mt->ov_spp = (int32_t)sb->spp;
    mt->ov_depth = sb->depth;
    mt->info.tile_w = sb->tile_w ? (int)sb->tile_w : tile;
    mt->info.tile_h = sb->tile_h ? (int)sb->tile_h : tile;
    mt->info.pixel_type = sb->pixel_type;
    mt->info.compression = sb->compression;
    /* sizes come from the scene later; check the rest now */
    exrio_info probe = mt->info;
    probe.width = probe.height = 1;
    if (exrio_info_check(&probe, err, sizeof err) < 0) {
        jobs_submission_free(js);
        conn_send_error(c, m->tag, 0, PROTO_E_BAD_REQUEST, err);
        return;
    }
    mt->scene_size = sb->scene_size;
    mt->nattach = sb->nattachments;
    for (uint32_t i = 0; i < sb->nattachments; i++) {
        snprintf(mt->attach_name[i], sizeof mt->attach_name[i], "%.*s",
                 (int)sb->attachments[i].name.len, sb->attachments[i].name.ptr);
        mt->attach_size[i] = sb->attachments[i].size;
    }
    js->conn_id = c->id;
    js->tag = m->tag;
    js->stream_flags = sb->flags;
    /* room on disk for the upload, promised until intake is done with it
     * (then the image's worst case is promised instead) */
    if (jobs_disk_room(total, err, sizeof err) < 0) {
        jobs_submission_free(js);
        conn_send_error(c, m->tag, 0, PROTO_E_BUSY, err);
        return;
    }
    spool_reserve_upload(up_sp, total);
    js->reserved = total;
    c->upload_fd = spool_upload_create(up_sp, total, js->upload_path,
                                       sizeof js->upload_path, err, sizeof err);
    if (c->upload_fd < 0) {
        jobs_submission_free(js);
        log_warnx("upload: %s", err);
        conn_send_error(c, m->tag, 0, PROTO_E_INTERNAL, "the spool cannot take uploads");
        return;
    }
    c->pending = js;
    c->upload_tag = m->tag;
    /* with FILES only the scene travels; the file is made whole by intake */
    c->upload_total = nfiles ? sb->scene_size : total;
    c->upload_size = total;
    c->upload_got = 0;
    c->upload_start_ms = jobs_now_ms();
    c->state = C_UPLOAD;
    proto_msg r = {.type = PROTO_READY, .tag = m->tag};
    r.u.ready.upload_bytes = c->upload_total;
    conn_send(c, &r);
}

void upload_data(conn *c, const proto_msg *m)
{
    const proto_data *d = &m->u.data;
    if (d->offset != c->upload_got || d->bytes.len > c->upload_total - c->upload_got) {
        char msg[160];
        snprintf(msg, sizeof msg, "DATA: offset %" PRIu64 " with %u bytes, "
                 "expected offset %" PRIu64 " and at most %" PRIu64 " bytes",
                 d->offset, d->bytes.len, c->upload_got,
                 c->upload_total - c->upload_got);
        upload_reset(c);
        conn_fatal(c, m->tag, PROTO_E_BAD_REQUEST, msg);
        return;
    }
    const uint8_t *p = d->bytes.ptr;
    size_t n = d->bytes.len;
    while (n > 0) {
        ssize_t w = write(c->upload_fd, p, n);
        if (w < 0 && errno == EINTR)
            continue;
        if (w <= 0) {
            log_warn("upload to the spool");
            upload_reset(c);
            conn_fatal(c, m->tag, PROTO_E_INTERNAL, "the spool cannot take "
                       "the upload (disk full?)");
            return;
        }
        p += w;
        n -= (size_t)w;
    }
    c->upload_got += d->bytes.len;
}

void upload_end(conn *c, const proto_msg *m)
{
    if (c->upload_got != c->upload_total) {
        char msg[160];
        snprintf(msg, sizeof msg, "SUBMIT_END after %" PRIu64 " of %" PRIu64
                 " announced bytes", c->upload_got, c->upload_total);
        upload_reset(c);
        conn_fatal(c, m->tag, PROTO_E_BAD_REQUEST, msg);
        return;
    }
    int rc = spool_upload_end(c->upload_fd, c->upload_size);
    c->upload_fd = -1;
    if (rc < 0) {
        log_warn("upload to the spool");
        upload_reset(c);
        conn_fatal(c, m->tag, PROTO_E_INTERNAL, "the spool cannot take "
                   "the upload (disk full?)");
        return;
    }
    log_debug("%s: upload of %" PRIu64 " bytes took %" PRId64 " ms", c->peer,
              c->upload_total, jobs_now_ms() - c->upload_start_ms);
    jobs_submission *js = c->pending;
    c->pending = NULL;
    c->state = C_READY;
    c->awaiting++;
    jobs_submit(js);
}
