/*
 * spool.c -- jobs and tiles on disk, so that nothing accepted is lost.
 *
 * Owns the spool folder's layout (spool.h), the atomic replacement of
 * small files (write a temporary, fsync, rename, fsync the folder), and the
 * tile log format:
 *
 *   record = header (32 bytes, little-endian) + chunk bytes
 *   header = magic "TTIL" | tile index u32 | chunk length u32 | crc32 u32 |
 *            rays u64 | reserved u64
 *
 * The CRC covers the chunk; a record whose header or CRC does not check out
 * ends the log (it can only be the last, torn by a kill). Knows nothing of
 * sockets or scheduling.
 */
#include <dirent.h>
#include <errno.h>
#include <fcntl.h>
#include <inttypes.h>
#include <jansson.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/file.h>
#include <sys/stat.h>
#include <sys/statvfs.h>
#include <unistd.h>
#include <zlib.h>

#include "daemon/log.h"
#include "daemon/spool.h"

#define TILE_MAGIC 0x4c495454u      /* "TTIL" */
#define TILE_HDR 32

/*
 * Upload files that are no longer needed wait in tmp/free-<n> to be
 * overwritten by the next uploads instead of being deleted. A new file's
 * pages must be allocated (and its blocks too) while the client waits; an
 * old one's are still there, so writing into it costs only the copy:
 * receiving 24 MB over loopback took about 11 ms into a reused file
 * against 19 ms into a new one. (PostgreSQL recycles its WAL segments for
 * the same reason.) The pool is small and emptied at start with the rest
 * of tmp/. Its files are the daemon's (0600): what one upload leaves in
 * one is overwritten or cut off before the next job can read it.
 */
#define POOL_FILES 4
#define POOL_BYTES (1024ull * 1024 * 1024)

/* Read-only descriptors of ended jobs' tile logs kept open at once. */
#define SPOOL_TILE_FDS  8

struct spool {
    char dir[PATH_MAX];
    int lock_fd;                    /* DIR/lock, flock()ed for our life */
    pthread_mutex_t id_lock;
    pthread_mutex_t pool_lock;      /* uploads and the pool */
    unsigned upload_seq, pool_seq;
    unsigned npool;
    struct { unsigned seq; uint64_t size; } pool[POOL_FILES];
    uint64_t upload_reserved;       /* bytes promised to uploads (pool_lock) */
    /* Tile logs of ended jobs hold no descriptor (spool_tiles_park); the
     * few being read now share this cache of read-only ones, the least
     * recently used closed first. */
    pthread_mutex_t fd_lock;
    struct { spool_tiles *t; int fd; uint64_t used; } fdc[SPOOL_TILE_FDS];
    uint64_t fd_clock;
};

struct spool_tiles {
    spool *sp;
    uint64_t id;
    int fd;                         /* -1 while parked */
    int parked;                     /* ended: reads go through sp->fdc */
    pthread_mutex_t lock;
    uint32_t ntiles, present;
    uint64_t end;                   /* append position */
    uint64_t *off;                  /* chunk offset per tile, 0 = absent */
    uint32_t *len;
    uint32_t *order;                /* tiles in the order they were appended */
    /* off, len and order (16 bytes a tile, 64 MiB for 4M tiles) exist
     * only once the log holds a tile: a queued job costs none of it */
    int locked;                     /* lock is initialised */
};

static int index_alloc(spool_tiles *t)
{
    t->off = calloc(t->ntiles, sizeof *t->off);
    t->len = calloc(t->ntiles, sizeof *t->len);
    t->order = calloc(t->ntiles, sizeof *t->order);
    if (t->off && t->len && t->order)
        return 0;
    free(t->off);
    free(t->len);
    free(t->order);
    t->off = NULL;
    t->len = t->order = NULL;
    return -1;
}

static void put32(uint8_t *p, uint32_t v)
{
    for (int i = 0; i < 4; i++)
        p[i] = (uint8_t)(v >> (8 * i));
}
static void put64(uint8_t *p, uint64_t v)
{
    for (int i = 0; i < 8; i++)
        p[i] = (uint8_t)(v >> (8 * i));
}
static uint32_t get32(const uint8_t *p)
{
    return (uint32_t)p[0] | (uint32_t)p[1] << 8 | (uint32_t)p[2] << 16 |
           (uint32_t)p[3] << 24;
}
static uint64_t get64(const uint8_t *p)
{
    return (uint64_t)get32(p) | (uint64_t)get32(p + 4) << 32;
}

static int fsync_dir(const char *dir)
{
    int fd = open(dir, O_RDONLY | O_DIRECTORY);
    if (fd < 0)
        return -1;
    int rc = fsync(fd);
    close(fd);
    return rc;
}

/* Writes all n bytes at the fd's position; -1 on error. */
static int write_all(int fd, const void *buf, size_t n)
{
    const uint8_t *p = buf;
    while (n > 0) {
        ssize_t w = write(fd, p, n);
        if (w < 0) {
            if (errno == EINTR)
                continue;
            return -1;
        }
        p += w;
        n -= (size_t)w;
    }
    return 0;
}

/* Replaces path with data atomically and durably. */
static int replace_file(const char *dir, const char *name, const void *data,
                        size_t n, char *err, size_t errlen)
{
    char path[PATH_MAX + 64], tmp[PATH_MAX + 80];
    snprintf(path, sizeof path, "%s/%s", dir, name);
    snprintf(tmp, sizeof tmp, "%s/.%s.tmp", dir, name);
    int fd = open(tmp, O_WRONLY | O_CREAT | O_TRUNC | O_CLOEXEC, 0600);
    if (fd < 0)
        goto fail;
    if (write_all(fd, data, n) < 0 || fsync(fd) < 0) {
        close(fd);
        goto fail;
    }
    if (close(fd) < 0 || rename(tmp, path) < 0 || fsync_dir(dir) < 0)
        goto fail;
    return 0;
fail:
    snprintf(err, errlen, "%s: %s", path, strerror(errno));
    unlink(tmp);
    return -1;
}

static int mkdir_p(const char *path)
{
    char buf[PATH_MAX + 32];
    snprintf(buf, sizeof buf, "%s", path);
    for (char *p = buf + 1; *p; p++) {
        if (*p != '/')
            continue;
        *p = '\0';
        if (mkdir(buf, 0750) < 0 && errno != EEXIST)
            return -1;
        *p = '/';
    }
    if (mkdir(buf, 0750) < 0 && errno != EEXIST)
        return -1;
    return 0;
}

/* Removes a folder and the plain files in it (the spool has no deeper
 * nesting than that). */
static int remove_tree(const char *dir)
{
    DIR *d = opendir(dir);
    if (!d)
        return errno == ENOENT ? 0 : -1;
    struct dirent *e;
    char p[PATH_MAX + 300];
    while ((e = readdir(d))) {
        if (!strcmp(e->d_name, ".") || !strcmp(e->d_name, ".."))
            continue;
        snprintf(p, sizeof p, "%s/%s", dir, e->d_name);
        if (unlink(p) < 0 && errno == EISDIR)
            remove_tree(p);
    }
    closedir(d);
    return rmdir(dir);
}

/* A job id as the spool writes it (next-id, a folder name): decimal
 * digits, then at most a newline, 1..2^62. Returns 0 for anything else. */
static uint64_t parse_id(const char *s)
{
    uint64_t v = 0;
    size_t i = 0;

    for (; s[i] >= '0' && s[i] <= '9'; i++) {
        if (v > (UINT64_C(1) << 62) / 10)
            return 0;
        v = v * 10 + (uint64_t)(s[i] - '0');
    }
    if (i == 0 || (s[i] && !(s[i] == '\n' && !s[i + 1])) || v > (UINT64_C(1) << 62))
        return 0;
    return v;
}

/*
 * Makes next-id agree with the job folders: missing, unreadable, or not
 * past the highest job id found, it continues after that id (and says
 * so), so a new job never lands on an existing one's folder. (An id of a
 * job that expired is not reused either while next-id lives: it only
 * grows.)
 */
static int reconcile_next_id(spool *sp, char *err, size_t errlen)
{
    char p[PATH_MAX + 16], buf[32] = "";
    uint64_t highest = 0, next = 0;
    DIR *d;
    struct dirent *e;

    snprintf(p, sizeof p, "%s/jobs", sp->dir);
    if ((d = opendir(p)) != NULL) {
        while ((e = readdir(d)) != NULL) {
            uint64_t id = parse_id(e->d_name);
            if (id > highest)
                highest = id;
        }
        closedir(d);
    }
    snprintf(p, sizeof p, "%s/next-id", sp->dir);
    FILE *f = fopen(p, "r");
    int have = f != NULL;
    if (f) {
        if (fgets(buf, sizeof buf, f))
            next = parse_id(buf);
        fclose(f);
    }
    if (next > highest)
        return 0;
    buf[strcspn(buf, "\n")] = '\0';
    /* a new spool (no next-id, no job) starts at 1 quietly */
    if (!have && highest > 0)
        log_warnx("spool: %s is missing; job ids continue after job %" PRIu64,
                  p, highest);
    else if (have && !next)
        log_warnx("spool: %s holds '%.20s', not a job id; job ids continue "
                  "after job %" PRIu64, p, buf, highest);
    else if (have)
        log_warnx("spool: %s says %" PRIu64 ", but job %" PRIu64 " exists; "
                  "job ids continue after it", p, next, highest);
    int n = snprintf(buf, sizeof buf, "%" PRIu64 "\n", highest + 1);
    return replace_file(sp->dir, "next-id", buf, (size_t)n, err, errlen);
}

/*
 * Takes the spool for this process: an exclusive flock on DIR/lock, held
 * until spool_close or exit, with our PID written in the file for the next
 * one to name. Two daemons on one spool would recover and render the same
 * jobs into the same tile logs, and a second one's start would empty the
 * first one's tmp/ under its uploads. Sets *busy when another process
 * holds it.
 */
static int lock_spool(spool *sp, int *busy, char *err, size_t errlen)
{
    char p[PATH_MAX + 16], pid[32];

    snprintf(p, sizeof p, "%s/lock", sp->dir);
    sp->lock_fd = open(p, O_RDWR | O_CREAT | O_CLOEXEC | O_NOFOLLOW, 0640);
    if (sp->lock_fd < 0) {
        snprintf(err, errlen, "%s: %s", p, strerror(errno));
        return -1;
    }
    if (flock(sp->lock_fd, LOCK_EX | LOCK_NB) < 0) {
        int e = errno;
        if (e == EWOULDBLOCK) {
            ssize_t n = pread(sp->lock_fd, pid, sizeof pid - 1, 0);
            pid[n > 0 ? n : 0] = '\0';
            pid[strcspn(pid, "\n")] = '\0';
            if (busy)
                *busy = 1;
            snprintf(err, errlen, "%s is in use by tesserad PID %s (it holds %s); "
                     "one spool takes one daemon", sp->dir, pid[0] ? pid : "?", p);
        } else {
            snprintf(err, errlen, "%s: cannot lock it: %s", p, strerror(e));
        }
        return -1;
    }
    int n = snprintf(pid, sizeof pid, "%ld\n", (long)getpid());
    if (ftruncate(sp->lock_fd, 0) < 0 || pwrite(sp->lock_fd, pid, (size_t)n, 0) != n) {
        snprintf(err, errlen, "%s: %s", p, strerror(errno));
        return -1;
    }
    return 0;
}

spool *spool_open(const char *dir, int *busy, char *err, size_t errlen)
{
    spool *sp = calloc(1, sizeof *sp);
    char p[PATH_MAX + 16];
    if (busy)
        *busy = 0;
    if (!sp) {
        snprintf(err, errlen, "out of memory");
        return NULL;
    }
    if (strlen(dir) >= sizeof sp->dir - 32) {
        snprintf(err, errlen, "%s: path too long", dir);
        free(sp);
        return NULL;
    }
    snprintf(sp->dir, sizeof sp->dir, "%s", dir);
    sp->lock_fd = -1;
    pthread_mutex_init(&sp->id_lock, NULL);
    pthread_mutex_init(&sp->pool_lock, NULL);
    pthread_mutex_init(&sp->fd_lock, NULL);
    snprintf(p, sizeof p, "%s/jobs", dir);
    if (mkdir_p(p) < 0) {
        snprintf(err, errlen, "%s: %s", p, strerror(errno));
        goto fail;
    }
    if (lock_spool(sp, busy, err, errlen) < 0)
        goto fail;
    snprintf(p, sizeof p, "%s/tmp", dir);
    remove_tree(p);                 /* uploads cut short by a stop */
    if (mkdir(p, 0750) < 0 && errno != EEXIST) {
        snprintf(err, errlen, "%s: %s", p, strerror(errno));
        goto fail;
    }
    if (reconcile_next_id(sp, err, errlen) < 0)
        goto fail;
    return sp;
fail:
    if (sp->lock_fd >= 0)
        close(sp->lock_fd);
    for (int k = 0; k < SPOOL_TILE_FDS; k++)
        if (sp->fdc[k].t)
            close(sp->fdc[k].fd);
    pthread_mutex_destroy(&sp->id_lock);
    pthread_mutex_destroy(&sp->pool_lock);
    pthread_mutex_destroy(&sp->fd_lock);
    free(sp);
    return NULL;
}

void spool_close(spool *sp)
{
    if (!sp)
        return;
    if (sp->lock_fd >= 0)
        close(sp->lock_fd);         /* the flock goes with it */
    for (int k = 0; k < SPOOL_TILE_FDS; k++)
        if (sp->fdc[k].t)
            close(sp->fdc[k].fd);
    pthread_mutex_destroy(&sp->id_lock);
    pthread_mutex_destroy(&sp->pool_lock);
    pthread_mutex_destroy(&sp->fd_lock);
    free(sp);
}

const char *spool_dir(const spool *sp) { return sp->dir; }

/* The id in DIR/next-id (1 when there is none yet; 0, err set, when it
 * holds no id). With id_lock. */
static uint64_t read_next_id(spool *sp, char *err, size_t errlen)
{
    char p[PATH_MAX + 16], buf[32];
    uint64_t id = 1;

    snprintf(p, sizeof p, "%s/next-id", sp->dir);
    FILE *f = fopen(p, "r");
    if (f) {
        buf[0] = '\0';
        if (fgets(buf, sizeof buf, f))
            id = parse_id(buf);
        fclose(f);
        if (id == 0)                /* spool_open made it good: tampered since */
            snprintf(err, errlen, "%s: not a job id", p);
    }
    return id;
}

uint64_t spool_next_id(spool *sp, char *err, size_t errlen)
{
    char buf[32];

    pthread_mutex_lock(&sp->id_lock);
    uint64_t id = read_next_id(sp, err, errlen);
    if (id == 0) {
        pthread_mutex_unlock(&sp->id_lock);
        return 0;
    }
    int n = snprintf(buf, sizeof buf, "%" PRIu64 "\n", id + 1);
    if (replace_file(sp->dir, "next-id", buf, (size_t)n, err, errlen) < 0)
        id = 0;
    pthread_mutex_unlock(&sp->id_lock);
    return id;
}

int spool_next_id_floor(spool *sp, uint64_t floor, char *err, size_t errlen)
{
    char buf[32];
    int rc = 0;

    pthread_mutex_lock(&sp->id_lock);
    uint64_t id = read_next_id(sp, err, errlen);
    if (id == 0)
        rc = -1;
    else if (id < floor) {
        int n = snprintf(buf, sizeof buf, "%" PRIu64 "\n", floor);
        rc = replace_file(sp->dir, "next-id", buf, (size_t)n, err, errlen);
    }
    pthread_mutex_unlock(&sp->id_lock);
    return rc;
}

/* The pooled file that best takes size bytes: the smallest at least as
 * large, else the largest. pool_lock held; -1 when the pool is empty. */
static int pool_pick(const spool *sp, uint64_t size)
{
    int fit = -1, big = -1;
    for (unsigned i = 0; i < sp->npool; i++) {
        uint64_t s = sp->pool[i].size;
        if (s >= size && (fit < 0 || s < sp->pool[fit].size))
            fit = (int)i;
        if (big < 0 || s > sp->pool[big].size)
            big = (int)i;
    }
    return fit >= 0 ? fit : big;
}

int spool_upload_create(spool *sp, uint64_t size, char *path, size_t len,
                        char *err, size_t errlen)
{
    char old[PATH_MAX + 48];
    int fd = -1;

    pthread_mutex_lock(&sp->pool_lock);
    unsigned k = ++sp->upload_seq;
    snprintf(path, len, "%s/tmp/upload-%ld-%u", sp->dir, (long)getpid(), k);
    int i = pool_pick(sp, size);
    if (i >= 0) {
        snprintf(old, sizeof old, "%s/tmp/free-%u", sp->dir, sp->pool[i].seq);
        sp->pool[i] = sp->pool[--sp->npool];
        /* no O_TRUNC: its pages are the point; spool_upload_end cuts it */
        if (rename(old, path) == 0)
            fd = open(path, O_WRONLY | O_CLOEXEC);
        if (fd < 0)
            unlink(old);
    }
    pthread_mutex_unlock(&sp->pool_lock);
    if (fd < 0)
        fd = open(path, O_WRONLY | O_CREAT | O_TRUNC | O_CLOEXEC, 0600);
    if (fd < 0)
        snprintf(err, errlen, "%s: %s", path, strerror(errno));
    return fd;
}

uint64_t spool_free_bytes(spool *sp)
{
    struct statvfs vs;
    if (statvfs(sp->dir, &vs) < 0)
        return UINT64_MAX;          /* cannot tell: the writes will */
    return (uint64_t)vs.f_bavail * (uint64_t)vs.f_frsize;
}

void spool_reserve_upload(spool *sp, uint64_t bytes)
{
    pthread_mutex_lock(&sp->pool_lock);
    sp->upload_reserved += bytes;
    pthread_mutex_unlock(&sp->pool_lock);
}

void spool_release_upload(spool *sp, uint64_t bytes)
{
    pthread_mutex_lock(&sp->pool_lock);
    sp->upload_reserved -= bytes < sp->upload_reserved ? bytes : sp->upload_reserved;
    pthread_mutex_unlock(&sp->pool_lock);
}

uint64_t spool_upload_reserved(spool *sp)
{
    pthread_mutex_lock(&sp->pool_lock);
    uint64_t n = sp->upload_reserved;
    pthread_mutex_unlock(&sp->pool_lock);
    return n;
}

int spool_upload_end(int fd, uint64_t size)
{
    int rc = ftruncate(fd, (off_t)size);
    if (close(fd) < 0)
        rc = -1;
    return rc;
}

void spool_upload_drop(spool *sp, const char *path)
{
    char dst[PATH_MAX + 48];
    struct stat st;

    pthread_mutex_lock(&sp->pool_lock);
    uint64_t pooled = 0;
    for (unsigned i = 0; i < sp->npool; i++)
        pooled += sp->pool[i].size;
    if (sp->npool < POOL_FILES && stat(path, &st) == 0 && S_ISREG(st.st_mode) &&
        st.st_size > 0 && pooled + (uint64_t)st.st_size <= POOL_BYTES) {
        unsigned k = ++sp->pool_seq;
        snprintf(dst, sizeof dst, "%s/tmp/free-%u", sp->dir, k);
        if (rename(path, dst) == 0) {
            sp->pool[sp->npool].seq = k;
            sp->pool[sp->npool].size = (uint64_t)st.st_size;
            sp->npool++;
            pthread_mutex_unlock(&sp->pool_lock);
            return;
        }
    }
    pthread_mutex_unlock(&sp->pool_lock);
    unlink(path);
}

void spool_upload_path(const spool *sp, uint64_t id, char *path, size_t len)
{
    snprintf(path, len, "%s/jobs/%" PRIu64 "/upload", sp->dir, id);
}

static char *meta_json(const spool_meta *m)
{
    json_t *o = json_object(), *att = json_array();
    for (uint32_t i = 0; i < m->nattach; i++)
        json_array_append_new(att, json_pack("{s:s, s:I}", "name", m->attach_name[i],
                                             "size", (json_int_t)m->attach_size[i]));
    json_object_set_new(o, "id", json_integer((json_int_t)m->id));
    json_object_set_new(o, "state", json_string(proto_state_name(m->state)));
    json_object_set_new(o, "priority", json_integer(m->priority));
    json_object_set_new(o, "label", json_string(m->label));
    json_object_set_new(o, "scene_name", json_string(m->scene_name));
    json_object_set_new(o, "owner", json_string(m->owner));
    json_object_set_new(o, "owner_uid", json_integer(m->owner_uid));
    json_object_set_new(o, "origin", json_string(m->origin));
    json_object_set_new(o, "owner_auth", json_integer(m->owner_auth));
    json_object_set_new(o, "client_token", json_integer((json_int_t)m->client_token));
    json_object_set_new(o, "submitted_ms", json_integer(m->submitted_ms));
    json_object_set_new(o, "started_ms", json_integer(m->started_ms));
    json_object_set_new(o, "finished_ms", json_integer(m->finished_ms));
    json_object_set_new(o, "elapsed_ms", json_integer((json_int_t)m->elapsed_ms));
    json_object_set_new(o, "render_ms", json_integer((json_int_t)m->render_ms));
    json_object_set_new(o, "width", json_integer(m->info.width));
    json_object_set_new(o, "height", json_integer(m->info.height));
    json_object_set_new(o, "tile_w", json_integer(m->info.tile_w));
    json_object_set_new(o, "tile_h", json_integer(m->info.tile_h));
    json_object_set_new(o, "pixel_type", json_integer(m->info.pixel_type));
    json_object_set_new(o, "compression", json_integer(m->info.compression));
    json_object_set_new(o, "ov_width", json_integer(m->ov_width));
    json_object_set_new(o, "ov_height", json_integer(m->ov_height));
    json_object_set_new(o, "ov_spp", json_integer(m->ov_spp));
    json_object_set_new(o, "ov_depth", json_integer(m->ov_depth));
    json_object_set_new(o, "spp", json_integer(m->spp));
    json_object_set_new(o, "depth", json_integer(m->depth));
    json_object_set_new(o, "message", json_string(m->message));
    json_object_set_new(o, "embree_isa", json_string(m->isa));
    json_object_set_new(o, "scene_memory", json_integer((json_int_t)m->scene_memory));
    json_object_set_new(o, "scene_size", json_integer(m->scene_size));
    json_object_set_new(o, "attachments", att);
    char *s = json_dumps(o, JSON_INDENT(1) | JSON_SORT_KEYS);
    json_decref(o);
    return s;
}

static int state_from_name(const char *s)
{
    for (int st = PROTO_JOB_QUEUED; st <= PROTO_JOB_STATE_MAX; st++)
        if (!strcmp(s, proto_state_name((uint8_t)st)))
            return st;
    return -1;
}

static int copy_str(char *dst, size_t cap, json_t *v)
{
    const char *s = json_string_value(v);
    if (!s || strlen(s) >= cap)
        return -1;
    memcpy(dst, s, strlen(s) + 1);
    return 0;
}

/* Parses meta.json text; -1 if anything is missing or out of range. */
static int meta_parse(const char *text, size_t n, spool_meta *m)
{
    json_error_t je;
    json_t *o = json_loadb(text, n, 0, &je);
    int rc = -1;
    if (!json_is_object(o))
        goto out;
    memset(m, 0, sizeof *m);
#define GETI(k) json_integer_value(json_object_get(o, k))
    m->id = (uint64_t)GETI("id");
    int st = state_from_name(json_string_value(json_object_get(o, "state")) ?
                             json_string_value(json_object_get(o, "state")) : "");
    if (st < 0 || m->id == 0)
        goto out;
    m->state = (uint8_t)st;
    m->priority = (int32_t)GETI("priority");
    if (copy_str(m->label, sizeof m->label, json_object_get(o, "label")) < 0 ||
        copy_str(m->scene_name, sizeof m->scene_name, json_object_get(o, "scene_name")) < 0 ||
        copy_str(m->owner, sizeof m->owner, json_object_get(o, "owner")) < 0 ||
        (json_object_get(o, "origin") &&
         copy_str(m->origin, sizeof m->origin, json_object_get(o, "origin")) < 0) ||
        copy_str(m->message, sizeof m->message, json_object_get(o, "message")) < 0)
        goto out;
    if (json_object_get(o, "embree_isa") &&
        copy_str(m->isa, sizeof m->isa, json_object_get(o, "embree_isa")) < 0)
        goto out;
    m->owner_uid = json_object_get(o, "owner_uid") ? GETI("owner_uid") : -1;
    m->owner_auth = (uint8_t)GETI("owner_auth");
    if (m->owner_uid < -1 || m->owner_uid > UINT32_MAX ||
        GETI("owner_auth") < 0 || GETI("owner_auth") > PROTO_OWNER_AUTH_MAX)
        goto out;
    m->client_token = (uint64_t)GETI("client_token");
    m->submitted_ms = GETI("submitted_ms");
    m->started_ms = GETI("started_ms");
    m->finished_ms = GETI("finished_ms");
    m->elapsed_ms = (uint64_t)GETI("elapsed_ms");
    m->render_ms = GETI("render_ms") > 0 ? (uint64_t)GETI("render_ms") : 0;
    m->info.width = (int)GETI("width");
    m->info.height = (int)GETI("height");
    m->info.tile_w = (int)GETI("tile_w");
    m->info.tile_h = (int)GETI("tile_h");
    m->info.pixel_type = (int)GETI("pixel_type");
    m->info.compression = (int)GETI("compression");
    m->ov_width = (int32_t)GETI("ov_width");
    m->ov_height = (int32_t)GETI("ov_height");
    m->ov_spp = (int32_t)GETI("ov_spp");
    m->ov_depth = (int32_t)GETI("ov_depth");
    m->spp = (uint32_t)GETI("spp");
    m->depth = (uint32_t)GETI("depth");
    m->scene_size = (uint32_t)GETI("scene_size");
    m->scene_memory = (uint64_t)GETI("scene_memory");    /* 0 if absent */
#undef GETI
    char e[128];
    if (exrio_info_check(&m->info, e, sizeof e) < 0)
        goto out;
    json_t *att = json_object_get(o, "attachments");
    if (!json_is_array(att) || json_array_size(att) > PROTO_MAX_ATTACHMENTS)
        goto out;
    m->nattach = (uint32_t)json_array_size(att);
    for (uint32_t i = 0; i < m->nattach; i++) {
        json_t *a = json_array_get(att, i);
        if (copy_str(m->attach_name[i], sizeof m->attach_name[i],
                     json_object_get(a, "name")) < 0)
            goto out;
        m->attach_size[i] = (uint64_t)json_integer_value(json_object_get(a, "size"));
    }
    rc = 0;
out:
    json_decref(o);
    return rc;
}

int spool_write_meta(spool *sp, const spool_meta *m, char *err, size_t errlen)
{
    char dir[PATH_MAX + 32];
    char *s = meta_json(m);
    if (!s) {
        snprintf(err, errlen, "out of memory");
        return -1;
    }
    snprintf(dir, sizeof dir, "%s/jobs/%" PRIu64, sp->dir, m->id);
    int rc = replace_file(dir, "meta.json", s, strlen(s), err, errlen);
    free(s);
    return rc;
}

int spool_commit_job(spool *sp, const spool_meta *m, const char *upload_path,
                     char *err, size_t errlen)
{
    char tmpdir[PATH_MAX + 64], final[PATH_MAX + 64], p[PATH_MAX + 96];
    char jobs[PATH_MAX + 16];
    char *s = NULL;

    snprintf(jobs, sizeof jobs, "%s/jobs", sp->dir);
    snprintf(tmpdir, sizeof tmpdir, "%s/tmp/job-%" PRIu64, sp->dir, m->id);
    snprintf(final, sizeof final, "%s/%" PRIu64, jobs, m->id);
    if (mkdir(tmpdir, 0750) < 0) {
        snprintf(err, errlen, "%s: %s", tmpdir, strerror(errno));
        return -1;
    }
    int fd = open(upload_path, O_RDONLY | O_CLOEXEC);
    if (fd < 0 || fsync(fd) < 0) {
        snprintf(err, errlen, "%s: %s", upload_path, strerror(errno));
        if (fd >= 0)
            close(fd);
        goto fail;
    }
    close(fd);
    snprintf(p, sizeof p, "%s/upload", tmpdir);
    if (rename(upload_path, p) < 0) {
        snprintf(err, errlen, "%s: %s", p, strerror(errno));
        goto fail;
    }
    s = meta_json(m);
    if (!s) {
        snprintf(err, errlen, "out of memory");
        goto fail_moved;
    }
    if (replace_file(tmpdir, "meta.json", s, strlen(s), err, errlen) < 0)
        goto fail_moved;
    if (rename(tmpdir, final) < 0 || fsync_dir(jobs) < 0) {
        snprintf(err, errlen, "%s: %s", final, strerror(errno));
        goto fail_moved;
    }
    free(s);
    return 0;
fail_moved:
    rename(p, upload_path);         /* hand the upload back to the caller */
fail:
    free(s);
    remove_tree(tmpdir);
    return -1;
}

int spool_scan(spool *sp, void (*fn)(void *ctx, const spool_meta *m),
               void *ctx, char *err, size_t errlen)
{
    char jobs[PATH_MAX + 16], p[PATH_MAX + 300];
    snprintf(jobs, sizeof jobs, "%s/jobs", sp->dir);
    DIR *d = opendir(jobs);
    if (!d) {
        snprintf(err, errlen, "%s: %s", jobs, strerror(errno));
        return -1;
    }
    spool_meta *m = malloc(sizeof *m);
    if (!m) {
        closedir(d);
        snprintf(err, errlen, "out of memory");
        return -1;
    }
    struct dirent *e;
    while ((e = readdir(d))) {
        if (e->d_name[0] == '.')
            continue;
        snprintf(p, sizeof p, "%s/%s/meta.json", jobs, e->d_name);
        FILE *f = fopen(p, "r");
        if (!f) {
            log_warn("spool: %s", p);
            continue;
        }
        char buf[64 * 1024];
        size_t n = fread(buf, 1, sizeof buf, f);
        fclose(f);
        if (n == sizeof buf || meta_parse(buf, n, m) < 0 ||
            strtoull(e->d_name, NULL, 10) != m->id) {
            log_warnx("spool: %s: unreadable job metadata, left alone", p);
            continue;
        }
        fn(ctx, m);
    }
    closedir(d);
    free(m);
    return 0;
}

int spool_remove_job(spool *sp, uint64_t id)
{
    char dir[PATH_MAX + 32], trash[PATH_MAX + 48];
    snprintf(dir, sizeof dir, "%s/jobs/%" PRIu64, sp->dir, id);
    snprintf(trash, sizeof trash, "%s/tmp/gone-%" PRIu64, sp->dir, id);
    /* out of jobs/ in one step, so a stop midway leaves no half job */
    if (rename(dir, trash) < 0)
        return -1;
    return remove_tree(trash);
}

int spool_tiles_discard(spool *sp, uint64_t id, char *err, size_t errlen)
{
    char p[PATH_MAX + 48];
    snprintf(p, sizeof p, "%s/jobs/%" PRIu64 "/tiles", sp->dir, id);
    if (truncate(p, 0) < 0 && errno != ENOENT) {
        snprintf(err, errlen, "%s: %s", p, strerror(errno));
        return -1;
    }
    return 0;
}

spool_tiles *spool_tiles_open(spool *sp, uint64_t id, uint32_t ntiles,
                              uint64_t *rays, char *err, size_t errlen)
{
    char p[PATH_MAX + 48];
    spool_tiles *t = calloc(1, sizeof *t);
    uint8_t hdr[TILE_HDR];
    uint8_t *buf = NULL;
    size_t bufcap = 0;

    *rays = 0;
    snprintf(p, sizeof p, "%s/jobs/%" PRIu64 "/tiles", sp->dir, id);
    if (!t)
        goto oom;
    t->fd = -1;
    t->sp = sp;
    t->id = id;
    t->ntiles = ntiles;
    pthread_mutex_init(&t->lock, NULL);
    t->locked = 1;
    t->fd = open(p, O_RDWR | O_CREAT | O_CLOEXEC, 0600);
    if (t->fd < 0) {
        snprintf(err, errlen, "%s: %s", p, strerror(errno));
        goto fail;
    }
    uint64_t pos = 0;
    for (;;) {
        ssize_t r = pread(t->fd, hdr, TILE_HDR, (off_t)pos);
        if (r != TILE_HDR)
            break;
        if (!t->off && index_alloc(t) < 0)
            goto oom;
        uint32_t i = get32(hdr + 4), len = get32(hdr + 8), crc = get32(hdr + 12);
        if (get32(hdr) != TILE_MAGIC || i >= ntiles || len == 0 ||
            len > PROTO_MAX_TILE_BYTES)
            break;
        if (len > bufcap) {
            uint8_t *nb = realloc(buf, len);
            if (!nb)
                goto oom;
            buf = nb;
            bufcap = len;
        }
        if (pread(t->fd, buf, len, (off_t)(pos + TILE_HDR)) != (ssize_t)len ||
            (uint32_t)crc32(0L, buf, len) != crc)
            break;
        if (!t->off[i]) {
            t->off[i] = pos + TILE_HDR;
            t->len[i] = len;
            t->order[t->present] = i;
            t->present++;
            *rays += get64(hdr + 16);
        }
        pos += TILE_HDR + len;
    }
    struct stat st;
    if (fstat(t->fd, &st) == 0 && (uint64_t)st.st_size > pos) {
        log_warnx("spool: job %" PRIu64 ": cutting %llu bytes of a torn tile "
                  "record", id, (unsigned long long)((uint64_t)st.st_size - pos));
        if (ftruncate(t->fd, (off_t)pos) < 0) {
            snprintf(err, errlen, "%s: %s", p, strerror(errno));
            goto fail;
        }
    }
    t->end = pos;
    free(buf);
    return t;
oom:
    snprintf(err, errlen, "out of memory");
fail:
    free(buf);
    spool_tiles_close(t);
    return NULL;
}

/* Drops t's descriptor from the cache, if it has one there. */
static void fdc_forget(spool_tiles *t)
{
    spool *sp = t->sp;
    pthread_mutex_lock(&sp->fd_lock);
    for (int k = 0; k < SPOOL_TILE_FDS; k++)
        if (sp->fdc[k].t == t) {
            close(sp->fdc[k].fd);
            sp->fdc[k].t = NULL;
        }
    pthread_mutex_unlock(&sp->fd_lock);
}

/* A read-only descriptor of parked t from the cache, opened (and the least
 * recently used one closed) if it has none: -1 with errno on failure. The
 * descriptor stays valid until the cache's next miss, so the caller holds
 * sp->fd_lock while using it. */
static int fdc_get(spool_tiles *t)
{
    spool *sp = t->sp;
    int victim = 0;
    for (int k = 0; k < SPOOL_TILE_FDS; k++) {
        if (sp->fdc[k].t == t) {
            sp->fdc[k].used = ++sp->fd_clock;
            return sp->fdc[k].fd;
        }
        if (!sp->fdc[k].t || (sp->fdc[victim].t &&
                              sp->fdc[k].used < sp->fdc[victim].used))
            victim = k;
    }
    char p[PATH_MAX + 48];
    snprintf(p, sizeof p, "%s/jobs/%" PRIu64 "/tiles", sp->dir, t->id);
    int fd = open(p, O_RDONLY | O_CLOEXEC);
    if (fd < 0)
        return -1;
    if (sp->fdc[victim].t)
        close(sp->fdc[victim].fd);
    sp->fdc[victim].t = t;
    sp->fdc[victim].fd = fd;
    sp->fdc[victim].used = ++sp->fd_clock;
    return fd;
}

void spool_tiles_park(spool_tiles *t)
{
    pthread_mutex_lock(&t->lock);
    if (t->fd >= 0) {
        close(t->fd);
        t->fd = -1;
    }
    t->parked = 1;
    pthread_mutex_unlock(&t->lock);
}

int spool_tiles_parked(spool_tiles *t)
{
    pthread_mutex_lock(&t->lock);
    int p = t->parked;
    pthread_mutex_unlock(&t->lock);
    return p;
}

void spool_tiles_close(spool_tiles *t)
{
    if (!t)
        return;
    if (t->parked)
        fdc_forget(t);
    if (t->fd >= 0)
        close(t->fd);
    if (t->locked)
        pthread_mutex_destroy(&t->lock);
    free(t->off);
    free(t->len);
    free(t->order);
    free(t);
}

uint32_t spool_tiles_count(spool_tiles *t)
{
    pthread_mutex_lock(&t->lock);
    uint32_t n = t->present;
    pthread_mutex_unlock(&t->lock);
    return n;
}

uint64_t spool_tiles_bytes(spool_tiles *t)
{
    pthread_mutex_lock(&t->lock);
    uint64_t n = t->end;
    pthread_mutex_unlock(&t->lock);
    return n;
}

uint64_t spool_tiles_worst(uint32_t ntiles, uint64_t image_bytes)
{
    return image_bytes + (uint64_t)ntiles * TILE_HDR;
}

int spool_tiles_nth(spool_tiles *t, uint32_t k, uint32_t *tile)
{
    pthread_mutex_lock(&t->lock);
    int there = k < t->present;
    if (there)
        *tile = t->order[k];
    pthread_mutex_unlock(&t->lock);
    return there;
}

int spool_tiles_has(spool_tiles *t, uint32_t i)
{
    return spool_tiles_len(t, i) != 0;
}

uint32_t spool_tiles_len(spool_tiles *t, uint32_t i)
{
    if (i >= t->ntiles)
        return 0;
    pthread_mutex_lock(&t->lock);
    uint32_t n = t->len ? t->len[i] : 0;
    pthread_mutex_unlock(&t->lock);
    return n;
}

int spool_tiles_append(spool_tiles *t, uint32_t i, uint64_t rays,
                       const uint8_t *chunk, uint32_t len, char *err,
                       size_t errlen)
{
    uint8_t hdr[TILE_HDR] = {0};
    put32(hdr, TILE_MAGIC);
    put32(hdr + 4, i);
    put32(hdr + 8, len);
    put32(hdr + 12, (uint32_t)crc32(0L, chunk, len));
    put64(hdr + 16, rays);

    pthread_mutex_lock(&t->lock);
    if (!t->off && i < t->ntiles && index_alloc(t) < 0) {
        snprintf(err, errlen, "tile log: out of memory");
        pthread_mutex_unlock(&t->lock);
        return -1;
    }
    if (i >= t->ntiles || t->len[i]) {
        pthread_mutex_unlock(&t->lock);
        return 0;
    }
    if (t->fd < 0) {                /* parked, and rendering again */
        char p[PATH_MAX + 48];
        snprintf(p, sizeof p, "%s/jobs/%" PRIu64 "/tiles", t->sp->dir, t->id);
        t->fd = open(p, O_RDWR | O_CLOEXEC);
        if (t->fd < 0) {
            snprintf(err, errlen, "tile log: %s", strerror(errno));
            pthread_mutex_unlock(&t->lock);
            return -1;
        }
        t->parked = 0;
        fdc_forget(t);
    }
    uint64_t at = t->end;
    struct iovec_like { const void *p; size_t n; } parts[2] = {{hdr, TILE_HDR}, {chunk, len}};
    uint64_t pos = at;
    for (int k = 0; k < 2; k++) {
        const uint8_t *p = parts[k].p;
        size_t n = parts[k].n;
        while (n > 0) {
            ssize_t w = pwrite(t->fd, p, n, (off_t)pos);
            if (w < 0 && errno == EINTR)
                continue;
            if (w <= 0) {
                int full = w < 0 && (errno == ENOSPC || errno == EDQUOT);
                snprintf(err, errlen, "tile log: %s", w < 0 ? strerror(errno) :
                         "nothing written");
                /* drop the partial record so the next append replaces it */
                if (ftruncate(t->fd, (off_t)at) < 0)
                    log_warn("tile log: truncate");
                pthread_mutex_unlock(&t->lock);
                return full ? SPOOL_FULL : -1;
            }
            p += w;
            n -= (size_t)w;
            pos += (uint64_t)w;
        }
    }
    t->end = pos;
    t->off[i] = at + TILE_HDR;
    t->len[i] = len;
    t->order[t->present] = i;
    t->present++;
    pthread_mutex_unlock(&t->lock);
    return 0;
}

static int64_t pread_all(int fd, uint8_t *buf, uint32_t len, uint64_t off)
{
    size_t got = 0;
    while (got < len) {
        ssize_t r = pread(fd, buf + got, len - got, (off_t)(off + got));
        if (r < 0 && errno == EINTR)
            continue;
        if (r <= 0)
            return -1;
        got += (size_t)r;
    }
    return (int64_t)len;
}

int64_t spool_tiles_read(spool_tiles *t, uint32_t i, uint8_t *buf, size_t cap)
{
    if (i >= t->ntiles)
        return -1;
    pthread_mutex_lock(&t->lock);
    uint64_t off = t->off ? t->off[i] : 0;
    uint32_t len = t->len ? t->len[i] : 0;
    int64_t n = -1;
    if (off && len <= cap) {
        if (!t->parked) {
            /* appends go on under the lock; a read of a written record
             * needs none, but the descriptor must stay while it runs */
            n = pread_all(t->fd, buf, len, off);
        } else {
            pthread_mutex_lock(&t->sp->fd_lock);
            int fd = fdc_get(t);
            if (fd >= 0)
                n = pread_all(fd, buf, len, off);
            pthread_mutex_unlock(&t->sp->fd_lock);
        }
    }
    pthread_mutex_unlock(&t->lock);
    return n;
}

int spool_tiles_sync(spool_tiles *t)
{
    /* on a descriptor of its own: a park may close t's meanwhile, and the
     * lock is not held through a slow flush (the event loop reads tiles) */
    pthread_mutex_lock(&t->lock);
    int parked = t->fd < 0;
    int fd = parked ? -1 : fcntl(t->fd, F_DUPFD_CLOEXEC, 0);
    pthread_mutex_unlock(&t->lock);
    if (parked)
        return 0;                   /* closed after its last sync */
    if (fd < 0)
        return -1;
    int rc = fdatasync(fd);
    close(fd);
    return rc;
}
