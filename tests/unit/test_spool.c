/*
 * test_spool.c -- the spool keeps what it promised: committed jobs come
 * back with their metadata, ids never repeat, tiles survive with their
 * bytes and ray counts, a torn last record (a kill mid-append) is cut
 * off without losing the tiles before it, and upload files no longer
 * needed are reused whole, old bytes cut off.
 */
#include <fcntl.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>
#include <unistd.h>

#include "daemon/log.h"
#include "daemon/spool.h"
#include "tests/test.h"

static char dir[256];

static void make_meta(spool_meta *m, uint64_t id)
{
    memset(m, 0, sizeof *m);
    m->id = id;
    m->state = PROTO_JOB_QUEUED;
    m->priority = -3;
    snprintf(m->label, sizeof m->label, "label with \"quotes\" and ünïcode");
    snprintf(m->scene_name, sizeof m->scene_name, "fig3.json");
    snprintf(m->owner, sizeof m->owner, "uid:1000");
    m->client_token = 0x1234567890abcdefull;
    m->submitted_ms = 1765000000123;
    m->info = (exrio_info){100, 37, 32, 32, EXRIO_HALF, EXRIO_COMP_RLE};
    m->ov_width = 100;
    m->ov_depth = -1;
    m->spp = 4;
    m->depth = 3;
    m->scene_size = 5;
    m->nattach = 1;
    snprintf(m->attach_name[0], sizeof m->attach_name[0], "mesh.tmsh");
    m->attach_size[0] = 3;
}

static int write_upload(spool *sp, char *path, size_t len)
{
    char err[256];
    int fd = spool_upload_create(sp, 8, path, len, err, sizeof err);
    if (fd < 0)
        return -1;
    int rc = write(fd, "{}\n  abc", 8) == 8 ? 0 : -1;
    if (spool_upload_end(fd, 8) < 0)
        rc = -1;
    return rc;
}

/* Commits a job with id to sp, as intake does. 0, or -1. */
static int commit_one(spool *sp, uint64_t id)
{
    char err[512], up[4096];
    spool_meta m;
    make_meta(&m, id);
    if (id == 0 || write_upload(sp, up, sizeof up) < 0)
        return -1;
    return spool_commit_job(sp, &m, up, err, sizeof err);
}

static int nseen;
static spool_meta seen;

static void on_job(void *ctx, const spool_meta *m)
{
    nseen++;
    seen = *m;
}

TEST(commit_and_scan)
{
    char err[512], up[4096];
    spool *sp = spool_open(dir, NULL, err, sizeof err);
    CHECK(sp);
    if (!sp)
        return;
    uint64_t a = spool_next_id(sp, err, sizeof err);
    uint64_t b = spool_next_id(sp, err, sizeof err);
    CHECK(a >= 1 && b == a + 1);
    spool_meta m;
    make_meta(&m, b);
    CHECK(write_upload(sp, up, sizeof up) == 0);
    CHECK(spool_commit_job(sp, &m, up, err, sizeof err) == 0);
    CHECK(access(up, F_OK) != 0);      /* moved into the job */
    spool_close(sp);

    /* a new process: the job and the id counter are still there */
    sp = spool_open(dir, NULL, err, sizeof err);
    CHECK(sp);
    if (!sp)
        return;
    nseen = 0;
    CHECK(spool_scan(sp, on_job, NULL, err, sizeof err) == 0);
    CHECK(nseen == 1);
    CHECK(seen.id == b);
    CHECK(seen.priority == -3);
    CHECK(!strcmp(seen.label, m.label));
    CHECK(seen.client_token == m.client_token);
    CHECK(seen.submitted_ms == m.submitted_ms);
    CHECK(seen.info.width == 100 && seen.info.height == 37 && seen.info.tile_w == 32);
    CHECK(seen.ov_depth == -1 && seen.spp == 4);
    CHECK(seen.nattach == 1 && seen.attach_size[0] == 3);
    CHECK(!strcmp(seen.attach_name[0], "mesh.tmsh"));
    CHECK(spool_next_id(sp, err, sizeof err) == b + 1);

    /* state changes are durable too */
    seen.state = PROTO_JOB_DONE;
    snprintf(seen.message, sizeof seen.message, "all good");
    CHECK(spool_write_meta(sp, &seen, err, sizeof err) == 0);
    nseen = 0;
    spool_scan(sp, on_job, NULL, err, sizeof err);
    CHECK(nseen == 1 && seen.state == PROTO_JOB_DONE);
    CHECK(!strcmp(seen.message, "all good"));

    CHECK(spool_remove_job(sp, b) == 0);
    nseen = 0;
    spool_scan(sp, on_job, NULL, err, sizeof err);
    CHECK(nseen == 0);
    spool_close(sp);
}

TEST(tiles_survive_and_torn_tail_is_cut)
{
    char err[512], up[4096], path[600];
    spool *sp = spool_open(dir, NULL, err, sizeof err);
    CHECK(sp);
    if (!sp)
        return;
    spool_meta m;
    make_meta(&m, spool_next_id(sp, err, sizeof err));
    CHECK(write_upload(sp, up, sizeof up) == 0);
    CHECK(spool_commit_job(sp, &m, up, err, sizeof err) == 0);

    uint64_t rays;
    spool_tiles *t = spool_tiles_open(sp, m.id, 8, &rays, err, sizeof err);
    CHECK(t && rays == 0);
    if (!t)
        return;
    uint8_t chunk[300];
    for (int i = 0; i < 300; i++)
        chunk[i] = (uint8_t)(i * 7);
    CHECK(spool_tiles_append(t, 3, 1000, chunk, 300, err, sizeof err) == 0);
    CHECK(spool_tiles_append(t, 0, 20, chunk, 10, err, sizeof err) == 0);
    CHECK(spool_tiles_append(t, 3, 5, chunk, 1, err, sizeof err) == 0); /* kept once */
    CHECK(spool_tiles_count(t) == 2);
    spool_tiles_close(t);

    /* a kill in the middle of the next record: half a header, or a whole
     * header and part of its chunk */
    snprintf(path, sizeof path, "%s/jobs/%llu/tiles", dir, (unsigned long long)m.id);
    struct stat st;
    stat(path, &st);
    off_t good = st.st_size;
    for (int variant = 0; variant < 2; variant++) {
        int fd = open(path, O_WRONLY | O_APPEND);
        uint8_t junk[64] = {'T', 'T', 'I', 'L', 5, 0, 0, 0, 200, 0, 0, 0};
        CHECK(write(fd, junk, variant ? 40 : 12) > 0);
        close(fd);
        t = spool_tiles_open(sp, m.id, 8, &rays, err, sizeof err);
        CHECK(t);
        if (!t)
            return;
        CHECK(spool_tiles_count(t) == 2);
        CHECK(rays == 1020);
        CHECK(!spool_tiles_has(t, 5));
        stat(path, &st);
        CHECK(st.st_size == good);
        uint8_t back[300];
        CHECK(spool_tiles_read(t, 3, back, sizeof back) == 300);
        CHECK(memcmp(back, chunk, 300) == 0);
        CHECK(spool_tiles_len(t, 0) == 10);
        spool_tiles_close(t);
    }

    /* a flipped byte inside a chunk: the CRC refuses it and what follows */
    int fd = open(path, O_RDWR);
    uint8_t b;
    CHECK(pread(fd, &b, 1, 32 + 100) == 1);
    b ^= 0xff;
    CHECK(pwrite(fd, &b, 1, 32 + 100) == 1);
    close(fd);
    t = spool_tiles_open(sp, m.id, 8, &rays, err, sizeof err);
    CHECK(t && spool_tiles_count(t) == 0);
    spool_tiles_close(t);
    spool_close(sp);
}

/* An upload file of size bytes (filled with c) made and ended; its inode. */
static ino_t upload_of(spool *sp, uint64_t size, int c, char *path, size_t len)
{
    char err[256], buf[4096];
    struct stat st;
    int fd = spool_upload_create(sp, size, path, len, err, sizeof err);
    CHECK(fd >= 0);
    if (fd < 0)
        return 0;
    memset(buf, c, sizeof buf);
    for (uint64_t off = 0; off < size;) {
        size_t n = size - off < sizeof buf ? (size_t)(size - off) : sizeof buf;
        CHECK(write(fd, buf, n) == (ssize_t)n);
        off += n;
    }
    CHECK(spool_upload_end(fd, size) == 0);
    CHECK(stat(path, &st) == 0 && (uint64_t)st.st_size == size);
    return st.st_ino;
}

static int tmp_files(void)
{
    char p[300];
    snprintf(p, sizeof p, "ls '%s/tmp' | wc -l", dir);
    FILE *f = popen(p, "r");
    int n = -1;
    if (f) {
        if (fscanf(f, "%d", &n) != 1)
            n = -1;
        pclose(f);
    }
    return n;
}

TEST(upload_files_are_reused)
{
    char err[512], a[600], b[600], c[600];
    spool *sp = spool_open(dir, NULL, err, sizeof err);
    CHECK(sp);
    if (!sp)
        return;
    CHECK(tmp_files() == 0);

    /* a big file dropped comes back for a smaller upload, cut to size */
    ino_t big = upload_of(sp, 10000, 'x', a, sizeof a);
    ino_t small = upload_of(sp, 100, 'y', b, sizeof b);
    spool_upload_drop(sp, a);
    spool_upload_drop(sp, b);
    CHECK(access(a, F_OK) != 0 && access(b, F_OK) != 0);
    CHECK(tmp_files() == 2);
    CHECK(upload_of(sp, 5000, 'z', c, sizeof c) == big);   /* best fit */
    FILE *f = fopen(c, "rb");
    char got[6000];
    size_t n = f ? fread(got, 1, sizeof got, f) : 0;
    if (f)
        fclose(f);
    CHECK(n == 5000 && got[0] == 'z' && got[4999] == 'z');
    /* none fits: the largest there is grows */
    CHECK(upload_of(sp, 200, 'w', a, sizeof a) == small);
    CHECK(tmp_files() == 2);
    spool_upload_drop(sp, a);
    spool_upload_drop(sp, c);

    /* the pool holds a few files; more are removed */
    char p[8][600];
    for (int i = 0; i < 8; i++)
        upload_of(sp, 64, 'a' + i, p[i], sizeof p[i]);
    CHECK(tmp_files() == 8);
    for (int i = 0; i < 8; i++)
        spool_upload_drop(sp, p[i]);
    int left = tmp_files();
    CHECK(left >= 1 && left < 8);
    spool_upload_drop(sp, "/nonexistent/upload");   /* harmless */
    spool_close(sp);

    /* emptied at the next start */
    sp = spool_open(dir, NULL, err, sizeof err);
    CHECK(sp && tmp_files() == 0);
    spool_close(sp);
}

/* Writes text (NULL: removes the file) as DIR/next-id. */
static void set_next_id(const char *text)
{
    char p[300];
    snprintf(p, sizeof p, "%s/next-id", dir);
    if (!text) {
        unlink(p);
        return;
    }
    FILE *f = fopen(p, "w");
    CHECK(f != NULL);
    if (f) {
        fputs(text, f);
        fclose(f);
    }
}

/*
 * next-id agrees with the job folders whatever happened to it: missing,
 * garbage or behind the highest job, the next id follows that job;
 * ahead of it (ids of expired jobs), it is kept, so no id comes back.
 */
TEST(next_id_reconciled)
{
    char err[512];
    spool *sp = spool_open(dir, NULL, err, sizeof err);
    CHECK(sp);
    if (!sp)
        return;
    uint64_t top = spool_next_id(sp, err, sizeof err);  /* the highest folder */
    CHECK(commit_one(sp, top) == 0);
    spool_close(sp);

    static const char *const bad[] = {NULL, "", "garbage\n", "12abc\n", "-5\n",
                                      "0\n", "1\n", "99999999999999999999999\n"};
    for (size_t i = 0; i < sizeof bad / sizeof bad[0]; i++) {
        set_next_id(bad[i]);
        sp = spool_open(dir, NULL, err, sizeof err);
        CHECK(sp);
        if (!sp)
            return;
        uint64_t id = spool_next_id(sp, err, sizeof err);
        if (id != top + 1)
            fprintf(stderr, "next-id '%s': got %llu, expected %llu\n",
                    bad[i] ? bad[i] : "(missing)", (unsigned long long)id,
                    (unsigned long long)(top + 1));
        CHECK(id == top + 1);
        /* the id is taken: a job folder for it is what makes it the top */
        CHECK(commit_one(sp, id) == 0);
        top = id;
        spool_close(sp);
    }
    /* ahead of every job (the later ones expired): kept as it is */
    char ahead[32];
    snprintf(ahead, sizeof ahead, "%llu\n", (unsigned long long)(top + 50));
    set_next_id(ahead);
    sp = spool_open(dir, NULL, err, sizeof err);
    CHECK(sp && spool_next_id(sp, err, sizeof err) == top + 50);
    spool_close(sp);
}

int main(void)
{
    snprintf(dir, sizeof dir, "/tmp/tessera-spool-test.XXXXXX");
    if (!mkdtemp(dir))
        return 2;
    log_init(LOG_LEVEL_ERROR, 0);
    RUN(commit_and_scan);
    RUN(tiles_survive_and_torn_tail_is_cut);
    RUN(upload_files_are_reused);
    RUN(next_id_reconciled);
    char cmd[300];
    snprintf(cmd, sizeof cmd, "rm -rf '%s'", dir);
    if (system(cmd) != 0)
        fprintf(stderr, "could not remove %s\n", dir);
    return test_summary("test_spool");
}
