/*
 * oneshot.c -- `tesserad render`: one frame, all cores, straight to a file.
 *
 * Reads a scene (and the binary meshes it names, relative to the scene
 * file), renders every tile with a pool of threads that pull tiles in a
 * chosen order, encodes each tile into its EXR chunk in the worker, and
 * writes the chunks as they finish into a temporary file that reaches the
 * output once complete (outfile.c: renamed over a regular file, copied into
 * a device or FIFO, "-" for standard output). Optionally writes a PNG
 * preview.
 *
 * The daemon's job path renders through the same rt_render_tile and
 * exrio_encode_tile, so its pixels equal these.
 */
#include <errno.h>
#include <getopt.h>
#include <limits.h>
#include <pthread.h>
#include <signal.h>
#include <stdatomic.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <fcntl.h>
#include <sys/mman.h>
#include <sys/stat.h>
#include <time.h>
#include <unistd.h>

#include "daemon/daemon.h"
#include "exrio/exrio.h"
#include "exrio/outfile.h"
#include "render/limits.h"
#include "render/render.h"

enum tile_order { ORDER_ROWS, ORDER_REVERSE, ORDER_SHUFFLE, ORDER_SPIRAL };

typedef struct oneshot {
    const rt_scene *scene;
    exrio_info info;
    int *order;             /* tile indices in the order they are handed out */
    int ntiles;
    atomic_int next;        /* next position in order[] */
    pthread_mutex_t lock;   /* guards writer, frame, stats, failure */
    exrio_writer *writer;
    float *frame;           /* full RGBA frame for the preview, or NULL */
    rt_stats stats;
    double render_s, encode_s;  /* summed over threads */
    atomic_int failed;          /* set under lock, read without */
    char err[512];
} oneshot;

static double now(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)ts.tv_sec + (double)ts.tv_nsec * 1e-9;
}

/* Reads a whole file of at most max bytes. Returns a malloc'd, NUL-ended
 * buffer (caller frees) or NULL with err filled. */
static char *slurp(const char *path, size_t max, size_t *len, char *err,
                   size_t errlen)
{
    FILE *f = fopen(path, "rb");
    char *buf = NULL;
    struct stat st;

    if (!f) {
        snprintf(err, errlen, "%s: %s", path, strerror(errno));
        return NULL;
    }
    if (fstat(fileno(f), &st) < 0 || !S_ISREG(st.st_mode)) {
        snprintf(err, errlen, "%s: not a regular file", path);
        goto fail;
    }
    if ((uint64_t)st.st_size > max) {
        snprintf(err, errlen, "%s: %lld bytes, more than the limit of %zu",
                 path, (long long)st.st_size, max);
        goto fail;
    }
    buf = malloc((size_t)st.st_size + 1);
    if (!buf) {
        snprintf(err, errlen, "%s: out of memory", path);
        goto fail;
    }
    *len = fread(buf, 1, (size_t)st.st_size, f);
    if (*len != (size_t)st.st_size || ferror(f)) {
        snprintf(err, errlen, "%s: short read", path);
        goto fail;
    }
    buf[*len] = '\0';
    fclose(f);
    return buf;
fail:
    free(buf);
    fclose(f);
    return NULL;
}

/* Attachment resolver for local files: names are paths relative to the
 * scene's folder. Files are mapped, not copied (a big mesh is read once,
 * by the parser); the mappings stay until the load ends. */
typedef struct file_resolver {
    char dir[PATH_MAX];
    void *maps[64];
    size_t sizes[64];
    int nmaps;
} file_resolver;

/* Maps path read-only; NULL with err set. Empty files are refused (the
 * mesh format has a header). */
static void *map_file(const char *path, size_t max, size_t *size, char *err,
                      size_t errlen)
{
    /* O_NONBLOCK: a FIFO would block the open; it is refused just below */
    int fd = open(path, O_RDONLY | O_CLOEXEC | O_NONBLOCK | O_NOCTTY);
    struct stat st;
    void *p = NULL;

    if (fd < 0) {
        snprintf(err, errlen, "%.400s: %s", path, strerror(errno));
        return NULL;
    }
    if (fstat(fd, &st) < 0 || !S_ISREG(st.st_mode)) {
        snprintf(err, errlen, "%.400s: not a regular file", path);
    } else if (st.st_size == 0 || (uint64_t)st.st_size > max) {
        snprintf(err, errlen, "%.400s: %lld bytes, expected 1..%zu", path,
                 (long long)st.st_size, max);
    } else {
        p = mmap(NULL, (size_t)st.st_size, PROT_READ, MAP_PRIVATE, fd, 0);
        if (p == MAP_FAILED) {
            snprintf(err, errlen, "%.400s: %s", path, strerror(errno));
            p = NULL;
        } else {
            *size = (size_t)st.st_size;
        }
    }
    close(fd);
    return p;
}

/* A mapped mesh file that someone cuts short while the parser reads it
 * raises SIGBUS. Say so and stop, rather than crash: nothing was written
 * yet. The maps live only while rt_scene_load runs. */
static void on_sigbus(int sig)
{
    static const char msg[] = "tesserad render: a mesh file shrank while it "
                              "was read; nothing written\n";
    ssize_t w = write(STDERR_FILENO, msg, sizeof msg - 1);
    (void)w;
    (void)sig;
    _exit(EX_NOINPUT);
}

static int resolve_file(void *ctx, const char *name, const void **data,
                        size_t *size, rt_error *err)
{
    file_resolver *fr = ctx;
    char path[PATH_MAX * 2];

    if (fr->nmaps == (int)(sizeof fr->maps / sizeof fr->maps[0])) {
        snprintf(err->msg, sizeof err->msg, "%s: too many mesh files", name);
        return -1;
    }
    /* the parser only hands out relative names without ".." */
    snprintf(path, sizeof path, "%s/%s", fr->dir, name);
    void *b = map_file(path, RT_MAX_MESH_BYTES, size, err->msg, sizeof err->msg);
    if (!b)
        return -1;
    fr->sizes[fr->nmaps] = *size;
    fr->maps[fr->nmaps++] = b;
    *data = b;
    return 0;
}

static void build_order(int *order, int tx, int ty, enum tile_order how)
{
    int n = tx * ty;
    for (int i = 0; i < n; i++)
        order[i] = i;
    if (how == ORDER_REVERSE) {
        for (int i = 0; i < n / 2; i++) {
            int t = order[i];
            order[i] = order[n - 1 - i];
            order[n - 1 - i] = t;
        }
    } else if (how == ORDER_SHUFFLE) {
        uint64_t st = 0x853c49e6748fea9bull;     /* fixed: reproducible */
        for (int i = n - 1; i > 0; i--) {
            st = st * 6364136223846793005ull + 1442695040888963407ull;
            int j = (int)((st >> 33) % (uint64_t)(i + 1));
            int t = order[i];
            order[i] = order[j];
            order[j] = t;
        }
    } else if (how == ORDER_SPIRAL) {
        /* centre first: the interesting part of a frame usually is there */
        double cx = (tx - 1) / 2.0, cy = (ty - 1) / 2.0;
        for (int i = 1; i < n; i++) {           /* insertion sort by distance */
            int v = order[i], j = i - 1;
            double dv = (v % tx - cx) * (v % tx - cx) + (v / tx - cy) * (v / tx - cy);
            while (j >= 0) {
                int u = order[j];
                double du = (u % tx - cx) * (u % tx - cx) + (u / tx - cy) * (u / tx - cy);
                if (du <= dv)
                    break;
                order[j + 1] = u;
                j--;
            }
            order[j + 1] = v;
        }
    }
}

static void *worker(void *arg)
{
    oneshot *os = arg;
    char err[256];
    exrio_encoder *enc = exrio_encoder_new(&os->info, err, sizeof err);
    float *buf = malloc((size_t)os->info.tile_w * (size_t)os->info.tile_h *
                        4 * sizeof(float));
    rt_stats st = {0};
    double rs = 0, es = 0;
    int tx_count = exrio_tiles_x(&os->info);

    if (!enc || !buf) {
        pthread_mutex_lock(&os->lock);
        if (!atomic_load(&os->failed)) {
            atomic_store(&os->failed, 1);
            snprintf(os->err, sizeof os->err, "%s", enc ? "out of memory" : err);
        }
        pthread_mutex_unlock(&os->lock);
        goto out;
    }
    for (;;) {
        int pos = atomic_fetch_add(&os->next, 1);
        if (pos >= os->ntiles || atomic_load(&os->failed))
            break;
        int t = os->order[pos], tx = t % tx_count, ty = t / tx_count;
        int x0, y0, w, h;
        const uint8_t *chunk;
        size_t clen;

        exrio_tile_rect(&os->info, tx, ty, &x0, &y0, &w, &h);
        double t0 = now();
        rt_render_tile(os->scene, x0, y0, w, h, buf, &st, NULL);
        double t1 = now();
        int rc = exrio_encode_tile(enc, tx, ty, buf, &chunk, &clen, err, sizeof err);
        es += now() - t1;
        rs += t1 - t0;

        pthread_mutex_lock(&os->lock);
        if (rc == 0)
            rc = exrio_writer_put(os->writer, tx, ty, chunk, clen, err, sizeof err);
        if (rc < 0 && !atomic_load(&os->failed)) {
            atomic_store(&os->failed, 1);
            snprintf(os->err, sizeof os->err, "%s", err);
        }
        if (os->frame)
            for (int y = 0; y < h; y++)
                memcpy(os->frame + 4 * ((size_t)(y0 + y) * (size_t)os->info.width + (size_t)x0),
                       buf + 4 * (size_t)y * (size_t)w, 4 * sizeof(float) * (size_t)w);
        pthread_mutex_unlock(&os->lock);
    }
out:
    pthread_mutex_lock(&os->lock);
    os->stats.camera += st.camera;
    os->stats.shadow += st.shadow;
    os->stats.reflection += st.reflection;
    os->stats.refraction += st.refraction;
    os->render_s += rs;
    os->encode_s += es;
    pthread_mutex_unlock(&os->lock);
    free(buf);
    exrio_encoder_free(enc);
    return NULL;
}

static void usage(FILE *f)
{
    fprintf(f,
"usage: tesserad render SCENE.json -o OUT.exr [options]\n"
"\n"
"Renders one frame with all cores and writes a tiled OpenEXR file.\n"
"\n"
"  -o, --output FILE      the EXR to write (required)\n"
"      --preview FILE     also write an 8-bit sRGB PNG preview\n"
"  -t, --threads N        worker threads (default: one per core)\n"
"      --spp N            samples per pixel (overrides the scene)\n"
"      --width W          image width (overrides the scene)\n"
"      --height H         image height (overrides the scene)\n"
"      --depth D          maximum recursion depth (overrides the scene)\n"
"      --tile N           tile size in pixels (default %d)\n"
"      --float            write 32-bit float channels (default: half)\n"
"      --half             write 16-bit half channels\n"
"      --compression C    none, rle, zips, zip, piz, pxr24, b44, b44a\n"
"                         (default: %s)\n"
"      --order O          tile order: rows, reverse, shuffle, spiral\n"
"                         (default: spiral; the image is the same)\n"
"      --stats-json FILE  write timings and ray counts as JSON\n"
"      --embree-config S  Embree device settings, e.g. isa=avx2 (default: the\n"
"                         widest ISA this CPU has)\n"
"  -q, --quiet            print nothing but errors\n"
"  -h, --help             this text\n"
"\n"
"Exit status: 0 done, %d usage, %d bad scene, %d cannot read input,\n"
"%d cannot write output, %d internal error.\n",
            TESSERA_DEFAULT_TILE, exrio_compression_name(TESSERA_DEFAULT_COMPRESSION),
            EX_USAGE, EX_DATAERR, EX_NOINPUT, EX_CANTCREAT, EX_SOFTWARE);
}

/* Parses a decimal integer in [lo, hi] for option `opt`; exits on error. */
static int parse_int(const char *opt, const char *s, int lo, int hi)
{
    char *end;
    errno = 0;
    long v = strtol(s, &end, 10);
    if (errno || end == s || *end || v < lo || v > hi) {
        fprintf(stderr, "tesserad render: %s: expected an integer %d..%d, got '%s'\n",
                opt, lo, hi, s);
        exit(EX_USAGE);
    }
    return (int)v;
}

int oneshot_main(int argc, char **argv)
{
    static const struct option opts[] = {
        {"output", required_argument, NULL, 'o'},
        {"preview", required_argument, NULL, 'P'},
        {"threads", required_argument, NULL, 't'},
        {"spp", required_argument, NULL, 'S'},
        {"width", required_argument, NULL, 'W'},
        {"height", required_argument, NULL, 'H'},
        {"depth", required_argument, NULL, 'D'},
        {"tile", required_argument, NULL, 'T'},
        {"float", no_argument, NULL, 'F'},
        {"half", no_argument, NULL, 'h' + 256},
        {"compression", required_argument, NULL, 'C'},
        {"order", required_argument, NULL, 'O'},
        {"stats-json", required_argument, NULL, 'J'},
        {"embree-config", required_argument, NULL, 'E'},
        {"quiet", no_argument, NULL, 'q'},
        {"help", no_argument, NULL, 'h'},
        {NULL, 0, NULL, 0},
    };
    const char *out = NULL, *preview = NULL, *stats_json = NULL;
    const char *embree_cfg = "";
    int threads = (int)sysconf(_SC_NPROCESSORS_ONLN), quiet = 0;
    int tile = TESSERA_DEFAULT_TILE, ptype = EXRIO_HALF;
    int comp = TESSERA_DEFAULT_COMPRESSION;
    enum tile_order order = ORDER_SPIRAL;
    rt_overrides ov = {0, 0, 0, -1};
    int c, rc = EX_SOFTWARE;

    if (threads < 1)
        threads = 1;
    optind = 1;
    while ((c = getopt_long(argc, argv, "o:t:qh", opts, NULL)) != -1) {
        switch (c) {
        case 'o': out = optarg; break;
        case 'P': preview = optarg; break;
        case 't': threads = parse_int("--threads", optarg, 1, 1024); break;
        case 'S': ov.spp = parse_int("--spp", optarg, 1, RT_MAX_SPP); break;
        case 'W': ov.width = parse_int("--width", optarg, 1, RT_MAX_RESOLUTION); break;
        case 'H': ov.height = parse_int("--height", optarg, 1, RT_MAX_RESOLUTION); break;
        case 'D': ov.depth = parse_int("--depth", optarg, 0, RT_MAX_DEPTH); break;
        case 'T': tile = parse_int("--tile", optarg, RT_MIN_TILE, RT_MAX_TILE); break;
        case 'F': ptype = EXRIO_FLOAT; break;
        case 'h' + 256: ptype = EXRIO_HALF; break;
        case 'C':
            comp = exrio_compression_parse(optarg);
            if (comp < 0) {
                fprintf(stderr, "tesserad render: --compression: unknown '%s' "
                        "(none, rle, zips, zip, piz, pxr24, b44, b44a)\n", optarg);
                return EX_USAGE;
            }
            break;
        case 'O':
            if (!strcmp(optarg, "rows")) order = ORDER_ROWS;
            else if (!strcmp(optarg, "reverse")) order = ORDER_REVERSE;
            else if (!strcmp(optarg, "shuffle")) order = ORDER_SHUFFLE;
            else if (!strcmp(optarg, "spiral")) order = ORDER_SPIRAL;
            else {
                fprintf(stderr, "tesserad render: --order: unknown '%s' "
                        "(rows, reverse, shuffle, spiral)\n", optarg);
                return EX_USAGE;
            }
            break;
        case 'J': stats_json = optarg; break;
        case 'E': embree_cfg = optarg; break;
        case 'q': quiet = 1; break;
        case 'h': usage(stdout); return 0;
        default: usage(stderr); return EX_USAGE;
        }
    }
    if (optind != argc - 1 || !out) {
        fprintf(stderr, "tesserad render: %s\n", optind >= argc ?
                "no scene file given" : !out ? "no output file given (-o OUT.exr)" :
                "more than one scene file given");
        usage(stderr);
        return EX_USAGE;
    }
    const char *scene_path = argv[optind];
    char err[512];
    outfile of;
    if (outfile_plan(&of, out, err, sizeof err) < 0) {
        fprintf(stderr, "tesserad render: %s\n", err);
        return EX_CANTCREAT;
    }
    rt_error rerr;
    if (rt_device_init(embree_cfg, &rerr) < 0) {
        fprintf(stderr, "tesserad render: --embree-config: %s\n", rerr.msg);
        return EX_USAGE;
    }

    double t_start = now();
    size_t len;
    char *json = slurp(scene_path, RT_MAX_SCENE_BYTES, &len, err, sizeof err);
    if (!json) {
        fprintf(stderr, "tesserad render: %s\n", err);
        return EX_NOINPUT;
    }
    file_resolver fr = {.nmaps = 0};
    snprintf(fr.dir, sizeof fr.dir, "%s", scene_path);
    char *slash = strrchr(fr.dir, '/');
    if (slash)
        *slash = '\0';
    else
        snprintf(fr.dir, sizeof fr.dir, ".");

    rt_scene *scene = NULL;
    rt_load_times lt = {0};
    struct sigaction bus = {.sa_handler = on_sigbus}, old_bus;
    sigemptyset(&bus.sa_mask);
    sigaction(SIGBUS, &bus, &old_bus);
    int lrc = rt_scene_load(json, len, scene_path, resolve_file, &fr, &ov,
                            &scene, &lt, &rerr);
    free(json);
    for (int i = 0; i < fr.nmaps; i++)
        munmap(fr.maps[i], fr.sizes[i]);
    sigaction(SIGBUS, &old_bus, NULL);
    if (lrc < 0) {
        fprintf(stderr, "tesserad render: %s\n", rerr.msg);
        return EX_DATAERR;
    }

    oneshot os = {.scene = scene};
    os.info.width = rt_scene_width(scene);
    os.info.height = rt_scene_height(scene);
    os.info.tile_w = os.info.tile_h = tile;
    os.info.pixel_type = ptype;
    os.info.compression = comp;
    os.ntiles = exrio_tiles_x(&os.info) * exrio_tiles_y(&os.info);
    os.order = malloc(sizeof(int) * (size_t)os.ntiles);
    pthread_mutex_init(&os.lock, NULL);
    atomic_init(&os.next, 0);
    atomic_init(&os.failed, 0);
    pthread_t *tids = calloc((size_t)threads, sizeof *tids);
    if (!os.order || !tids) {
        fprintf(stderr, "tesserad render: out of memory\n");
        goto done;
    }
    if (preview) {
        os.frame = malloc((size_t)os.info.width * (size_t)os.info.height * 4 * sizeof(float));
        if (!os.frame) {
            fprintf(stderr, "tesserad render: out of memory for the preview frame\n");
            goto done;
        }
    }
    build_order(os.order, exrio_tiles_x(&os.info), exrio_tiles_y(&os.info), order);
    os.writer = exrio_writer_open(of.tmp, &os.info, err, sizeof err);
    if (!os.writer) {
        fprintf(stderr, "tesserad render: %s\n", err);
        rc = EX_CANTCREAT;
        goto done;
    }

    double t_render = now();
    int started = 0;
    for (int i = 0; i < threads; i++, started++)
        if (pthread_create(&tids[i], NULL, worker, &os) != 0)
            break;
    if (started == 0) {
        fprintf(stderr, "tesserad render: cannot start a thread\n");
        exrio_writer_abort(os.writer);
        goto done;
    }
    for (int i = 0; i < started; i++)
        pthread_join(tids[i], NULL);
    double t_done = now();

    if (atomic_load(&os.failed)) {
        fprintf(stderr, "tesserad render: %s\n", os.err);
        exrio_writer_abort(os.writer);
        rc = EX_CANTCREAT;
        goto done;
    }
    if (exrio_writer_finish(os.writer, err, sizeof err) < 0) {
        fprintf(stderr, "tesserad render: %s\n", err);
        rc = EX_CANTCREAT;
        goto done;
    }
    if (outfile_commit(&of, err, sizeof err) < 0) {
        fprintf(stderr, "tesserad render: %s\n", err);
        rc = EX_CANTCREAT;
        goto done;
    }
    if (preview && preview_write_png(preview, os.info.width, os.info.height,
                                     os.frame, err, sizeof err) < 0) {
        fprintf(stderr, "tesserad render: %s\n", err);
        rc = EX_CANTCREAT;
        goto done;
    }
    double t_end = now();
    uint64_t rays = os.stats.camera + os.stats.shadow + os.stats.reflection +
                    os.stats.refraction;
    double wall = t_done - t_render;
    double enc_share = os.render_s + os.encode_s > 0 ?
                       os.encode_s / (os.render_s + os.encode_s) : 0;
    if (!quiet)
        fprintf(stderr,
                "%s: %dx%d, %d spp, depth %d, %llu triangles, %d threads, embree %s\n"
                "  parse %.3f s, build %.3f s, render %.3f s (encode %.1f%% of "
                "worker time, %s), total %.3f s\n"
                "  rays %llu (camera %llu, shadow %llu, reflection %llu, "
                "refraction %llu), %.2f Mrays/s\n",
                out, os.info.width, os.info.height, rt_scene_spp(scene),
                rt_scene_depth(scene), (unsigned long long)rt_scene_triangles(scene),
                started, rt_device_isa(), lt.parse, lt.build, wall, 100.0 * enc_share,
                exrio_compression_name(comp), t_end - t_start,
                (unsigned long long)rays, (unsigned long long)os.stats.camera,
                (unsigned long long)os.stats.shadow,
                (unsigned long long)os.stats.reflection,
                (unsigned long long)os.stats.refraction,
                wall > 0 ? (double)rays / wall * 1e-6 : 0.0);
    if (stats_json) {
        FILE *f = fopen(stats_json, "w");
        if (!f) {
            fprintf(stderr, "tesserad render: %s: %s\n", stats_json, strerror(errno));
            rc = EX_CANTCREAT;
            goto done;
        }
        fprintf(f, "{\"width\": %d, \"height\": %d, \"spp\": %d, \"depth\": %d, "
                "\"triangles\": %llu, \"threads\": %d, \"embree_isa\": \"%s\", "
                "\"parse_s\": %.6f, "
                "\"build_s\": %.6f, \"render_s\": %.6f, \"encode_share\": %.6f, "
                "\"worker_render_s\": %.6f, \"worker_encode_s\": %.6f, "
                "\"total_s\": %.6f, \"rays\": {\"camera\": %llu, \"shadow\": %llu, "
                "\"reflection\": %llu, \"refraction\": %llu}}\n",
                os.info.width, os.info.height, rt_scene_spp(scene),
                rt_scene_depth(scene), (unsigned long long)rt_scene_triangles(scene),
                started, rt_device_isa(), lt.parse, lt.build, wall, enc_share,
                os.render_s,
                os.encode_s, t_end - t_start,
                (unsigned long long)os.stats.camera,
                (unsigned long long)os.stats.shadow,
                (unsigned long long)os.stats.reflection,
                (unsigned long long)os.stats.refraction);
        if (fclose(f) != 0) {
            fprintf(stderr, "tesserad render: %s: write failed\n", stats_json);
            rc = EX_CANTCREAT;
            goto done;
        }
    }
    rc = 0;
done:
    free(tids);
    free(os.order);
    free(os.frame);
    pthread_mutex_destroy(&os.lock);
    rt_scene_free(scene);
    return rc;
}
