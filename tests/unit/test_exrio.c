/*
 * test_exrio.c -- unit tests of exrio/exrio.c and exrio/preview.c.
 *
 * Everything a user of the files would notice: pixels that come back as they
 * went in (exactly for lossless compressions, within a bound for lossy ones),
 * tiles accepted in any order and at clipped edges, chunks encoded in one
 * process and stored by another, files that OpenEXR's own exrheader accepts,
 * the errors for missing and duplicate tiles, and PNG previews with the sRGB
 * curve. Files go to a mkdtemp directory that is removed at the end.
 */
#include "tests/test.h"

#include "exrio/exrio.h"
#include "exrio/exrrle.h"

#include <dirent.h>
#include <errno.h>
#include <pthread.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>
#include <sys/types.h>
#include <sys/wait.h>
#include <unistd.h>

#include <openexr.h>
#include <png.h>

static char tmpdir[64];

static const char *tmp_path(const char *name)
{
    static char buf[4][256];
    static int next;
    char *p = buf[next++ % 4];

    snprintf(p, sizeof buf[0], "%s/%s", tmpdir, name);
    return p;
}

static void remove_tmpdir(void)
{
    DIR *d = opendir(tmpdir);
    struct dirent *e;

    if (!d)
        return;
    while ((e = readdir(d)) != NULL) {
        if (strcmp(e->d_name, ".") && strcmp(e->d_name, ".."))
            unlink(tmp_path(e->d_name));
    }
    closedir(d);
    rmdir(tmpdir);
}

static int file_exists(const char *path)
{
    struct stat st;

    return stat(path, &st) == 0;
}

/* ---- test images ------------------------------------------------------- */

static uint32_t rng_next(uint32_t *s)
{
    *s ^= *s << 13;
    *s ^= *s >> 17;
    *s ^= *s << 5;
    return *s;
}

static float rng_unit(uint32_t *s)
{
    return (float)(rng_next(s) >> 8) / 16777216.0f;
}

enum { IMG_SMOOTH, IMG_NOISY };

/* A w*h RGBA image. SMOOTH: gradients with a little noise, values 0..~2,
 * alpha in 0..1 (a rendered image). NOISY: random mantissas and signs over
 * exponents 2^-8..2^8, so no compressor can shrink float data. */
static float *make_image(int w, int h, int kind, uint32_t seed)
{
    float *p = malloc((size_t)w * (size_t)h * 4 * sizeof(float));
    uint32_t s = seed | 1;

    for (int y = 0; y < h; y++) {
        for (int x = 0; x < w; x++) {
            float *q = p + ((size_t)y * (size_t)w + (size_t)x) * 4;

            for (int c = 0; c < 4; c++) {
                if (kind == IMG_SMOOTH) {
                    float base = 0.5f + 0.4f * sinf((float)x / (7.0f + (float)c)) *
                                 cosf((float)y / (5.0f + (float)c));

                    q[c] = (c == 3 ? 0.5f : 2.0f) * base + 0.01f * rng_unit(&s);
                } else {
                    uint32_t bits = (rng_next(&s) & 0x807fffffu) |
                                    ((uint32_t)(119 + rng_next(&s) % 16) << 23);
                    memcpy(&q[c], &bits, 4);
                }
            }
        }
    }
    return p;
}

/* float -> nearest half (ties to even) -> float, for values well inside the
 * half range (as make_image's SMOOTH ones are). */
static float half_round(float f)
{
    uint32_t bits;
    float a = fabsf(f);

    if (a < 6.103515625e-05f)   /* half subnormal: steps of 2^-24 */
        return nearbyintf(f * 16777216.0f) / 16777216.0f;
    memcpy(&bits, &f, 4);
    bits += 0xfffu + ((bits >> 13) & 1u);
    bits &= ~0x1fffu;
    memcpy(&f, &bits, 4);
    return f;
}

/* The tile (tx,ty) of image img (info's size), copied out row-major. */
static float *cut_tile(const exrio_info *info, const float *img, int tx, int ty)
{
    int x0, y0, w, h;
    float *t;

    exrio_tile_rect(info, tx, ty, &x0, &y0, &w, &h);
    t = malloc((size_t)w * (size_t)h * 4 * sizeof(float));
    for (int y = 0; y < h; y++)
        memcpy(t + (size_t)y * (size_t)w * 4,
               img + ((size_t)(y0 + y) * (size_t)info->width + (size_t)x0) * 4,
               (size_t)w * 4 * sizeof(float));
    return t;
}

/* Tile indices of info in a shuffled order; caller frees. */
static int *shuffled_tiles(const exrio_info *info, uint32_t seed)
{
    int n = exrio_tiles_x(info) * exrio_tiles_y(info);
    int *order = malloc((size_t)n * sizeof(int));
    uint32_t s = seed | 1;

    for (int i = 0; i < n; i++)
        order[i] = i;
    for (int i = n - 1; i > 0; i--) {
        int j = (int)(rng_next(&s) % (uint32_t)(i + 1)), t = order[i];

        order[i] = order[j];
        order[j] = t;
    }
    return order;
}

/*
 * Encodes img tile by tile in shuffled order and writes it to path.
 * *raw_chunks (may be NULL) counts chunks stored at their raw size.
 * Returns 0 or -1 (with a message on stderr).
 */
static int write_image(const char *path, const exrio_info *info, const float *img,
                       uint32_t seed, int *raw_chunks)
{
    char err[256];
    exrio_encoder *enc = exrio_encoder_new(info, err, sizeof err);
    exrio_writer *w = enc ? exrio_writer_open(path, info, err, sizeof err) : NULL;
    int n = exrio_tiles_x(info) * exrio_tiles_y(info);
    int *order = shuffled_tiles(info, seed);
    int rc = -1;

    if (raw_chunks)
        *raw_chunks = 0;
    if (!w)
        goto done;
    for (int i = 0; i < n; i++) {
        int tx = order[i] % exrio_tiles_x(info), ty = order[i] / exrio_tiles_x(info);
        float *tile = cut_tile(info, img, tx, ty);
        const uint8_t *chunk;
        size_t len;
        int bad = exrio_encode_tile(enc, tx, ty, tile, &chunk, &len, err, sizeof err) < 0 ||
                  exrio_writer_put(w, tx, ty, chunk, len, err, sizeof err) < 0;

        free(tile);
        if (bad)
            goto done;
        if (raw_chunks && len == exrio_tile_raw_bytes(info, tx, ty))
            (*raw_chunks)++;
    }
    rc = exrio_writer_finish(w, err, sizeof err);
    w = NULL;
done:
    if (rc < 0)
        fprintf(stderr, "write_image %s: %s\n", path, err);
    exrio_writer_abort(w);
    exrio_encoder_free(enc);
    free(order);
    return rc;
}

/* Largest error between what was written and what was read, for the
 * expected rounding of info's pixel type; counts NaN as infinite. */
static double max_error(const exrio_info *info, const float *in, const float *out)
{
    size_t n = (size_t)info->width * (size_t)info->height * 4;
    double worst = 0;

    for (size_t i = 0; i < n; i++) {
        float want = info->pixel_type == EXRIO_HALF ? half_round(in[i]) : in[i];
        double d = fabs((double)want - (double)out[i]);

        if (d != d)
            return INFINITY;
        if (d > worst)
            worst = d;
    }
    return worst;
}

/* ---- info, names, geometry --------------------------------------------- */

TEST(test_info_check)
{
    exrio_info ok = { 100, 37, 32, 32, EXRIO_HALF, EXRIO_COMP_ZIP };
    exrio_info bad;
    char err[200];

    CHECK(exrio_info_check(&ok, err, sizeof err) == 0);
    bad = ok; bad.width = 0;
    CHECK(exrio_info_check(&bad, err, sizeof err) == -1);
    CHECK_STR_CONTAINS(err, "image size 0x37");
    bad = ok; bad.height = 16385;
    CHECK(exrio_info_check(&bad, err, sizeof err) == -1);
    bad = ok; bad.width = 16384; bad.height = 16384;
    CHECK(exrio_info_check(&bad, err, sizeof err) == 0);
    bad = ok; bad.tile_w = 7;
    CHECK(exrio_info_check(&bad, err, sizeof err) == -1);
    CHECK_STR_CONTAINS(err, "tile_w 7");
    bad = ok; bad.tile_h = 1025;
    CHECK(exrio_info_check(&bad, err, sizeof err) == -1);
    CHECK_STR_CONTAINS(err, "tile_h 1025");
    bad = ok; bad.pixel_type = 0;
    CHECK(exrio_info_check(&bad, err, sizeof err) == -1);
    bad = ok; bad.pixel_type = 3;
    CHECK(exrio_info_check(&bad, err, sizeof err) == -1);
    bad = ok; bad.compression = 8;
    CHECK(exrio_info_check(&bad, err, sizeof err) == -1);
    CHECK_STR_CONTAINS(err, "dwaa");
    bad = ok; bad.compression = 9;
    CHECK(exrio_info_check(&bad, err, sizeof err) == -1);
    CHECK_STR_CONTAINS(err, "dwab");
    bad = ok; bad.compression = 10;
    CHECK(exrio_info_check(&bad, err, sizeof err) == -1);
    bad = ok; bad.compression = -1;
    CHECK(exrio_info_check(&bad, err, sizeof err) == -1);

    /* objects refuse what the check refuses */
    bad = ok; bad.tile_w = 4;
    CHECK(exrio_encoder_new(&bad, err, sizeof err) == NULL);
    CHECK(exrio_writer_open(tmp_path("bad.exr"), &bad, err, sizeof err) == NULL);
    CHECK_STR_CONTAINS(err, "bad.exr");
    CHECK(!file_exists(tmp_path("bad.exr")));
}

TEST(test_compression_names)
{
    static const char *names[] = { "none", "rle", "zips", "zip", "piz", "pxr24", "b44", "b44a" };

    for (int c = 0; c < 8; c++) {
        CHECK(exrio_compression_parse(names[c]) == c);
        CHECK(strcmp(exrio_compression_name(c), names[c]) == 0);
    }
    /* the wire values are OpenEXR's */
    CHECK(EXRIO_COMP_PIZ == EXR_COMPRESSION_PIZ);
    CHECK(EXRIO_COMP_B44A == EXR_COMPRESSION_B44A);
    CHECK(EXRIO_FLOAT == EXR_PIXEL_FLOAT && EXRIO_HALF == EXR_PIXEL_HALF);
    CHECK(exrio_compression_parse("PIZ") == EXRIO_COMP_PIZ);
    CHECK(exrio_compression_parse("dwaa") == -1);
    CHECK(exrio_compression_parse("zip1") == -1);
    CHECK(exrio_compression_parse("") == -1);
    CHECK(exrio_compression_parse(NULL) == -1);
    CHECK(strcmp(exrio_compression_name(99), "unknown") == 0);
    CHECK(strcmp(exrio_compression_name(-1), "unknown") == 0);
}

TEST(test_tile_rect)
{
    exrio_info info = { 100, 37, 32, 32, EXRIO_HALF, EXRIO_COMP_NONE };
    int x0, y0, w, h;

    CHECK(exrio_tiles_x(&info) == 4);
    CHECK(exrio_tiles_y(&info) == 2);
    exrio_tile_rect(&info, 0, 0, &x0, &y0, &w, &h);
    CHECK(x0 == 0 && y0 == 0 && w == 32 && h == 32);
    exrio_tile_rect(&info, 3, 1, &x0, &y0, &w, &h);
    CHECK(x0 == 96 && y0 == 32 && w == 4 && h == 5);
    CHECK(exrio_tile_raw_bytes(&info, 3, 1) == 4 * 5 * 4 * 2);
    info.pixel_type = EXRIO_FLOAT;
    CHECK(exrio_tile_raw_bytes(&info, 2, 0) == 32 * 32 * 4 * 4);
    info.width = 64;
    CHECK(exrio_tiles_x(&info) == 2);
}

/* ---- round trips ------------------------------------------------------- */

/* Every writable compression and pixel type, tiles in random order, edges
 * clipped (100x37 with 32x32 tiles; 33x9 with 16x8 has 1-pixel edges). */
TEST(test_roundtrip_all)
{
    static const int sizes[][4] = { { 100, 37, 32, 32 }, { 33, 9, 16, 8 } };

    for (int s = 0; s < 2; s++) {
        for (int comp = EXRIO_COMP_NONE; comp <= EXRIO_COMP_B44A; comp++) {
            for (int pt = EXRIO_HALF; pt <= EXRIO_FLOAT; pt++) {
                exrio_info info = { sizes[s][0], sizes[s][1], sizes[s][2], sizes[s][3], pt, comp };
                exrio_info got;
                float *img, *back = NULL;
                char err[256];
                double tol, e;

                img = make_image(info.width, info.height, IMG_SMOOTH, (uint32_t)(comp * 7 + pt + s));
                CHECK(write_image(tmp_path("rt.exr"), &info, img, (uint32_t)comp + 1, NULL) == 0);
                CHECK(exrio_read(tmp_path("rt.exr"), &got, &back, err, sizeof err) == 0);
                if (!back) {
                    fprintf(stderr, "  %dx%d %s %s: %s\n", info.width, info.height,
                            exrio_compression_name(comp), pt == EXRIO_HALF ? "half" : "float",
                            err);
                    free(img);
                    continue;
                }
                CHECK(got.width == info.width && got.height == info.height);
                CHECK(got.tile_w == info.tile_w && got.tile_h == info.tile_h);
                CHECK(got.pixel_type == pt);
                CHECK(got.compression == comp);

                tol = 0;   /* lossless: exact after the pixel type's rounding */
                if (comp == EXRIO_COMP_PXR24 && pt == EXRIO_FLOAT)
                    tol = 2.0 * ldexp(1.0, -15);   /* 15 mantissa bits kept, values < 2 */
                /* B44 packs 4x4 blocks of half data (seen: 0.008 here); float
                 * data it stores raw, exactly (3.1.5's own decoder garbles
                 * those chunks; exrio_read must not) */
                if ((comp == EXRIO_COMP_B44 || comp == EXRIO_COMP_B44A) && pt == EXRIO_HALF)
                    tol = 0.02;
                e = max_error(&info, img, back);
                if (e > tol)
                    fprintf(stderr, "  %dx%d %s %s: max error %g > %g\n", info.width,
                            info.height, exrio_compression_name(comp),
                            pt == EXRIO_HALF ? "half" : "float", e, tol);
                CHECK(e <= tol);
                free(img);
                free(back);
            }
        }
    }
    unlink(tmp_path("rt.exr"));
}

/* Compares a read-back image with what was written, bit for bit after the
 * pixel type's rounding; returns how many values differ. */
static size_t count_differences(const exrio_info *info, const float *in, const float *out)
{
    size_t n = (size_t)info->width * (size_t)info->height * 4, bad = 0;

    for (size_t i = 0; i < n; i++) {
        float want = info->pixel_type == EXRIO_HALF ? half_round(in[i]) : in[i];

        bad += memcmp(&want, &out[i], sizeof want) != 0;
    }
    return bad;
}

/*
 * ZIP, ZIPS and PXR24 in 3.1.5 store a chunk whose compressed size happens to
 * equal the raw size as it is, and every reader then takes the compressed
 * bytes for raw ones. Noise that deflate can barely shrink gets there: each
 * 16x16 tile below holds the same incompressible noise with a growing run of
 * zero bytes in front, so some tile's compressed size crosses the raw size
 * exactly (on this zlib: 91 zero bytes for float, 148-159 for half). All of
 * them must come back bit for bit.
 */
TEST(test_zip_raw_guard)
{
    static const int cases[][2] = {
        { EXRIO_COMP_ZIPS, EXRIO_FLOAT }, { EXRIO_COMP_ZIP, EXRIO_FLOAT },
        { EXRIO_COMP_ZIPS, EXRIO_HALF }, { EXRIO_COMP_ZIP, EXRIO_HALF },
        { EXRIO_COMP_PXR24, EXRIO_HALF },
    };
    enum { T = 16, FIRST_ZEROS = 40, NTILES = 180 };

    for (size_t k = 0; k < sizeof cases / sizeof cases[0]; k++) {
        exrio_info info = { T, T * NTILES, T, T, cases[k][1], cases[k][0] };
        float *noise = make_image(T, T, IMG_NOISY, 777);
        float *img = malloc((size_t)T * T * NTILES * 4 * sizeof(float)), *back = NULL;
        exrio_info got;
        char err[256];
        int raw = 0;

        for (int t = 0; t < NTILES; t++) {
            float *tile = img + (size_t)t * T * T * 4;

            memcpy(tile, noise, (size_t)T * T * 4 * sizeof(float));
            memset(tile, 0, (size_t)(FIRST_ZEROS + t));
        }
        CHECK(write_image(tmp_path("noisy.exr"), &info, img, 5, &raw) == 0);
        CHECK(raw > 0);
        CHECK(exrio_read(tmp_path("noisy.exr"), &got, &back, err, sizeof err) == 0);
        if (back) {
            size_t bad = count_differences(&info, img, back);

            if (bad)
                fprintf(stderr, "  borderline %s %s: %zu values differ\n",
                        exrio_compression_name(info.compression),
                        info.pixel_type == EXRIO_HALF ? "half" : "float", bad);
            CHECK(bad == 0);
        }
        free(noise);
        free(img);
        free(back);
    }

    /* Noise nothing can shrink at all goes raw for every compression. */
    for (int comp = EXRIO_COMP_RLE; comp <= EXRIO_COMP_PIZ; comp++) {
        exrio_info info = { 100, 37, 32, 32, EXRIO_FLOAT, comp };
        float *img = make_image(info.width, info.height, IMG_NOISY, 99), *back = NULL;
        exrio_info got;
        char err[256];
        int raw = 0;

        CHECK(write_image(tmp_path("noisy.exr"), &info, img, 5, &raw) == 0);
        CHECK(raw == exrio_tiles_x(&info) * exrio_tiles_y(&info));
        CHECK(exrio_read(tmp_path("noisy.exr"), &got, &back, err, sizeof err) == 0);
        CHECK(back && count_differences(&info, img, back) == 0);
        free(img);
        free(back);
    }
    unlink(tmp_path("noisy.exr"));
}

/* ---- encode here, write there ------------------------------------------ */

/* Reads exactly n bytes from fd; 0 or -1. */
static int read_full(int fd, void *buf, size_t n)
{
    uint8_t *p = buf;

    while (n > 0) {
        ssize_t r = read(fd, p, n);

        if (r < 0 && errno == EINTR)
            continue;
        if (r <= 0)
            return -1;
        p += r;
        n -= (size_t)r;
    }
    return 0;
}

static int write_full(int fd, const void *buf, size_t n)
{
    const uint8_t *p = buf;

    while (n > 0) {
        ssize_t r = write(fd, p, n);

        if (r < 0 && errno == EINTR)
            continue;
        if (r <= 0)
            return -1;
        p += r;
        n -= (size_t)r;
    }
    return 0;
}

/* Child: encodes every tile in shuffled order and sends (tx, ty, len, bytes)
 * records down fd, the way a daemon worker would. */
static void encode_child(int fd, const exrio_info *info, const float *img)
{
    char err[256];
    exrio_encoder *enc = exrio_encoder_new(info, err, sizeof err);
    int n = exrio_tiles_x(info) * exrio_tiles_y(info);
    int *order = shuffled_tiles(info, 77);
    int status = 1;

    if (!enc)
        _exit(1);
    for (int i = 0; i < n; i++) {
        int32_t hdr[3];
        float *tile;
        const uint8_t *chunk;
        size_t len;

        hdr[0] = order[i] % exrio_tiles_x(info);
        hdr[1] = order[i] / exrio_tiles_x(info);
        tile = cut_tile(info, img, hdr[0], hdr[1]);
        if (exrio_encode_tile(enc, hdr[0], hdr[1], tile, &chunk, &len, err, sizeof err) < 0)
            goto out;
        free(tile);
        hdr[2] = (int32_t)len;
        if (write_full(fd, hdr, sizeof hdr) < 0 || write_full(fd, chunk, len) < 0)
            goto out;
    }
    status = 0;
out:
    exrio_encoder_free(enc);
    free(order);
    _exit(status);
}

static uint8_t *slurp(const char *path, size_t *len)
{
    FILE *f = fopen(path, "rb");
    uint8_t *buf = NULL;
    long n;

    if (!f)
        return NULL;
    if (fseek(f, 0, SEEK_END) == 0 && (n = ftell(f)) > 0 && fseek(f, 0, SEEK_SET) == 0) {
        buf = malloc((size_t)n);
        if (buf && fread(buf, 1, (size_t)n, f) != (size_t)n) {
            free(buf);
            buf = NULL;
        }
        *len = (size_t)n;
    }
    fclose(f);
    return buf;
}

TEST(test_two_processes)
{
    exrio_info info = { 130, 70, 32, 16, EXRIO_HALF, EXRIO_COMP_PIZ };
    float *img = make_image(info.width, info.height, IMG_SMOOTH, 4242), *back = NULL;
    int n = exrio_tiles_x(&info) * exrio_tiles_y(&info);
    uint8_t *chunk = malloc(exrio_tile_raw_bytes(&info, 0, 0));
    const char *path = tmp_path("client.exr");
    exrio_writer *w;
    exrio_info got;
    char err[256];
    int fds[2], status = -1;
    pid_t pid;

    CHECK(pipe(fds) == 0);
    pid = fork();
    CHECK(pid >= 0);
    if (pid == 0) {
        close(fds[0]);
        encode_child(fds[1], &info, img);
    }
    close(fds[1]);

    /* the client: no encoder, only the info and the bytes */
    w = exrio_writer_open(path, &info, err, sizeof err);
    CHECK(w != NULL);
    for (int i = 0; w && i < n; i++) {
        int32_t hdr[3];

        if (read_full(fds[0], hdr, sizeof hdr) < 0 || hdr[2] < 1 ||
            (size_t)hdr[2] > exrio_tile_raw_bytes(&info, 0, 0) ||
            read_full(fds[0], chunk, (size_t)hdr[2]) < 0) {
            CHECK(!"short read from the encoder process");
            break;
        }
        CHECK(exrio_writer_put(w, hdr[0], hdr[1], chunk, (size_t)hdr[2], err, sizeof err) == 0);
    }
    close(fds[0]);
    CHECK(waitpid(pid, &status, 0) == pid && WIFEXITED(status) && WEXITSTATUS(status) == 0);
    CHECK(w && exrio_writer_finish(w, err, sizeof err) == 0);

    CHECK(exrio_read(path, &got, &back, err, sizeof err) == 0);
    CHECK(back && max_error(&info, img, back) == 0);

    /* Same tile order in one process: the very same bytes. */
    {
        int *order = shuffled_tiles(&info, 77);
        exrio_encoder *enc = exrio_encoder_new(&info, err, sizeof err);
        exrio_writer *w2 = exrio_writer_open(tmp_path("direct.exr"), &info, err, sizeof err);
        uint8_t *a, *b;
        size_t alen = 0, blen = 0;

        CHECK(enc && w2);
        for (int i = 0; enc && w2 && i < n; i++) {
            int tx = order[i] % exrio_tiles_x(&info), ty = order[i] / exrio_tiles_x(&info);
            float *tile = cut_tile(&info, img, tx, ty);
            const uint8_t *c;
            size_t len;

            CHECK(exrio_encode_tile(enc, tx, ty, tile, &c, &len, err, sizeof err) == 0);
            CHECK(exrio_writer_put(w2, tx, ty, c, len, err, sizeof err) == 0);
            free(tile);
        }
        CHECK(w2 && exrio_writer_finish(w2, err, sizeof err) == 0);
        a = slurp(path, &alen);
        b = slurp(tmp_path("direct.exr"), &blen);
        CHECK(a && b && alen == blen && memcmp(a, b, alen) == 0);
        free(a);
        free(b);
        free(order);
        exrio_encoder_free(enc);
    }
    unlink(tmp_path("direct.exr"));
    unlink(path);
    free(chunk);
    free(img);
    free(back);
}

/* Encoders on several threads at once give what one thread gives. */
typedef struct enc_job {
    const exrio_info *info;
    const float *img;
    uint8_t *out;      /* raw-size slot per tile */
    size_t *lens;
    int first, step;
    int failed;
} enc_job;

static void *encode_thread(void *arg)
{
    enc_job *j = arg;
    char err[256];
    exrio_encoder *enc = exrio_encoder_new(j->info, err, sizeof err);
    int n = exrio_tiles_x(j->info) * exrio_tiles_y(j->info);
    size_t slot = exrio_tile_raw_bytes(j->info, 0, 0);

    if (!enc) {
        j->failed = 1;
        return NULL;
    }
    for (int rep = 0; rep < 3; rep++) {
        for (int i = j->first; i < n; i += j->step) {
            int tx = i % exrio_tiles_x(j->info), ty = i / exrio_tiles_x(j->info);
            float *tile = cut_tile(j->info, j->img, tx, ty);
            const uint8_t *c;
            size_t len;

            if (exrio_encode_tile(enc, tx, ty, tile, &c, &len, err, sizeof err) < 0)
                j->failed = 1;
            else {
                memcpy(j->out + (size_t)i * slot, c, len);
                j->lens[i] = len;
            }
            free(tile);
        }
    }
    exrio_encoder_free(enc);
    return NULL;
}

TEST(test_encoder_threads)
{
    exrio_info info = { 256, 128, 32, 32, EXRIO_HALF, EXRIO_COMP_ZIP };
    float *img = make_image(info.width, info.height, IMG_SMOOTH, 31);
    int n = exrio_tiles_x(&info) * exrio_tiles_y(&info);
    size_t slot = exrio_tile_raw_bytes(&info, 0, 0);
    uint8_t *serial = calloc((size_t)n, slot), *par = calloc((size_t)n, slot);
    size_t *slen = calloc((size_t)n, sizeof(size_t)), *plen = calloc((size_t)n, sizeof(size_t));
    enc_job one = { &info, img, serial, slen, 0, 1, 0 };
    enc_job jobs[4];
    pthread_t th[4];

    encode_thread(&one);
    CHECK(!one.failed);
    for (int t = 0; t < 4; t++) {
        enc_job j = { &info, img, par, plen, t, 4, 0 };

        jobs[t] = j;
        CHECK(pthread_create(&th[t], NULL, encode_thread, &jobs[t]) == 0);
    }
    for (int t = 0; t < 4; t++) {
        pthread_join(th[t], NULL);
        CHECK(!jobs[t].failed);
    }
    CHECK(memcmp(slen, plen, (size_t)n * sizeof(size_t)) == 0);
    CHECK(memcmp(serial, par, (size_t)n * slot) == 0);
    free(serial);
    free(par);
    free(slen);
    free(plen);
    free(img);
}

/* ---- writer errors ----------------------------------------------------- */

/* Opens a writer for info at path and puts every tile but skip_tx,skip_ty
 * (-1 for none); returns the writer. */
static exrio_writer *partial_file(const char *path, const exrio_info *info,
                                  const float *img, int skip_tx, int skip_ty)
{
    char err[256];
    exrio_encoder *enc = exrio_encoder_new(info, err, sizeof err);
    exrio_writer *w = exrio_writer_open(path, info, err, sizeof err);

    for (int ty = 0; enc && w && ty < exrio_tiles_y(info); ty++) {
        for (int tx = 0; tx < exrio_tiles_x(info); tx++) {
            float *tile;
            const uint8_t *c;
            size_t len;

            if (tx == skip_tx && ty == skip_ty)
                continue;
            tile = cut_tile(info, img, tx, ty);
            if (exrio_encode_tile(enc, tx, ty, tile, &c, &len, err, sizeof err) < 0 ||
                exrio_writer_put(w, tx, ty, c, len, err, sizeof err) < 0)
                fprintf(stderr, "partial_file: %s\n", err);
            free(tile);
        }
    }
    exrio_encoder_free(enc);
    return w;
}

TEST(test_missing_tile)
{
    exrio_info info = { 100, 37, 32, 32, EXRIO_HALF, EXRIO_COMP_ZIP };
    float *img = make_image(info.width, info.height, IMG_SMOOTH, 3);
    const char *path = tmp_path("missing.exr");
    exrio_writer *w = partial_file(path, &info, img, 2, 1);
    char err[256] = "";

    CHECK(w != NULL);
    CHECK(exrio_writer_finish(w, err, sizeof err) == -1);
    CHECK_STR_CONTAINS(err, "missing.exr");
    CHECK_STR_CONTAINS(err, "1 of 8 tiles missing");
    CHECK_STR_CONTAINS(err, "(2,1)");
    CHECK(!file_exists(path));
    free(img);
}

TEST(test_bad_puts)
{
    exrio_info info = { 100, 37, 32, 32, EXRIO_HALF, EXRIO_COMP_RLE };
    float *img = make_image(info.width, info.height, IMG_SMOOTH, 8);
    const char *path = tmp_path("dup.exr");
    exrio_writer *w = partial_file(path, &info, img, 3, 0);
    exrio_encoder *enc = exrio_encoder_new(&info, NULL, 0);
    float *tile = cut_tile(&info, img, 1, 1), *back = NULL;
    uint8_t *big = calloc(1, exrio_tile_raw_bytes(&info, 3, 0) + 1);
    const uint8_t *c;
    size_t len;
    exrio_info got;
    char err[256] = "";

    CHECK(w && enc && big);
    CHECK(exrio_encode_tile(enc, 1, 1, tile, &c, &len, err, sizeof err) == 0);
    CHECK(exrio_writer_put(w, 1, 1, c, len, err, sizeof err) == -1);
    CHECK_STR_CONTAINS(err, "dup.exr: tile (1,1) written twice");
    CHECK(exrio_writer_put(w, 4, 0, c, len, err, sizeof err) == -1);
    CHECK_STR_CONTAINS(err, "tile (4,0) outside");
    CHECK(exrio_writer_put(w, 0, -1, c, len, err, sizeof err) == -1);
    CHECK(exrio_writer_put(w, 3, 0, big, exrio_tile_raw_bytes(&info, 3, 0) + 1,
                           err, sizeof err) == -1);
    CHECK_STR_CONTAINS(err, "tile (3,0): chunk of");
    CHECK(exrio_writer_put(w, 3, 0, c, 0, err, sizeof err) == -1);
    CHECK(exrio_encode_tile(enc, 0, 2, tile, &c, &len, err, sizeof err) == -1);
    CHECK_STR_CONTAINS(err, "tile (0,2) outside");
    free(tile);

    /* the refusals changed nothing: the file completes and reads back */
    tile = cut_tile(&info, img, 3, 0);
    CHECK(exrio_encode_tile(enc, 3, 0, tile, &c, &len, err, sizeof err) == 0);
    CHECK(exrio_writer_put(w, 3, 0, c, len, err, sizeof err) == 0);
    CHECK(exrio_writer_finish(w, err, sizeof err) == 0);
    CHECK(exrio_read(path, &got, &back, err, sizeof err) == 0);
    CHECK(back && max_error(&info, img, back) == 0);
    unlink(path);
    free(back);
    free(tile);
    free(big);
    free(img);
    exrio_encoder_free(enc);
}

TEST(test_abort_and_truncate)
{
    exrio_info small = { 16, 16, 16, 16, EXRIO_HALF, EXRIO_COMP_NONE };
    exrio_info info = { 100, 37, 32, 32, EXRIO_FLOAT, EXRIO_COMP_NONE };
    float *img = make_image(info.width, info.height, IMG_SMOOTH, 12), *back = NULL;
    const char *path = tmp_path("abort.exr");
    exrio_writer *w = partial_file(path, &info, img, -1, -1);
    exrio_info got;
    char err[256];
    struct stat st;
    off_t big;

    CHECK(w != NULL);
    exrio_writer_abort(w);
    CHECK(!file_exists(path));
    exrio_writer_abort(NULL);
    exrio_encoder_free(NULL);

    /* a new, smaller file replaces an old, bigger one completely */
    CHECK(write_image(path, &info, img, 1, NULL) == 0);
    CHECK(stat(path, &st) == 0);
    big = st.st_size;
    CHECK(write_image(path, &small, img, 1, NULL) == 0);
    CHECK(stat(path, &st) == 0 && st.st_size < big / 10);
    CHECK(exrio_read(path, &got, &back, err, sizeof err) == 0);
    CHECK(got.width == 16 && got.height == 16);

    /* creating in a missing directory fails with the path */
    CHECK(exrio_writer_open(tmp_path("no/such.exr"), &info, err, sizeof err) == NULL);
    CHECK_STR_CONTAINS(err, "no/such.exr");
    unlink(path);
    free(back);
    free(img);
}

/* ---- reading ----------------------------------------------------------- */

/* Writes a scanline file with the Core API directly: channels B, G, R only
 * (no alpha), ZIP (16 lines a chunk), data window origin (10,20). */
static int write_scanline_rgb(const char *path, int w, int h, const float *img)
{
    exr_context_t ctx = NULL;
    exr_attr_box2i_t dw;
    exr_attr_v2f_t swc = { { { 0.0f, 0.0f } } };
    exr_encode_pipeline_t pipe;
    float *planes = malloc((size_t)w * 16 * 3 * sizeof(float));
    int part, ok = 0, per, ready = 0;

    memset(&pipe, 0, sizeof pipe);
    dw.min.x = 10;
    dw.min.y = 20;
    dw.max.x = 10 + w - 1;
    dw.max.y = 20 + h - 1;
    if (exr_start_write(&ctx, path, EXR_WRITE_FILE_DIRECTLY, NULL) != EXR_ERR_SUCCESS ||
        exr_add_part(ctx, NULL, EXR_STORAGE_SCANLINE, &part) != EXR_ERR_SUCCESS ||
        exr_initialize_required_attr(ctx, part, &dw, &dw, 1.0f, &swc, 1.0f,
                                     EXR_LINEORDER_INCREASING_Y,
                                     EXR_COMPRESSION_ZIP) != EXR_ERR_SUCCESS ||
        exr_add_channel(ctx, part, "B", EXR_PIXEL_HALF, EXR_PERCEPTUALLY_LOGARITHMIC, 1, 1) ||
        exr_add_channel(ctx, part, "G", EXR_PIXEL_HALF, EXR_PERCEPTUALLY_LOGARITHMIC, 1, 1) ||
        exr_add_channel(ctx, part, "R", EXR_PIXEL_HALF, EXR_PERCEPTUALLY_LOGARITHMIC, 1, 1) ||
        exr_write_header(ctx) != EXR_ERR_SUCCESS ||
        exr_get_scanlines_per_chunk(ctx, part, &per) != EXR_ERR_SUCCESS || per != 16)
        goto done;
    for (int y0 = 0; y0 < h; y0 += 16) {
        exr_chunk_info_t ci;
        int lines = h - y0 < 16 ? h - y0 : 16;

        if (exr_write_scanline_chunk_info(ctx, part, 20 + y0, &ci) != EXR_ERR_SUCCESS)
            goto done;
        if ((ready ? exr_encoding_update(ctx, part, &ci, &pipe)
                   : exr_encoding_initialize(ctx, part, &ci, &pipe)) != EXR_ERR_SUCCESS)
            goto done;
        ready = 1;
        for (int c = 0; c < 3; c++) {   /* planes: B, G, R */
            float *pl = planes + (size_t)c * (size_t)w * 16;

            for (int y = 0; y < lines; y++)
                for (int x = 0; x < w; x++)
                    pl[y * w + x] = img[((size_t)(y0 + y) * (size_t)w + (size_t)x) * 4 + (size_t)(2 - c)];
            pipe.channels[c].user_bytes_per_element = 4;
            pipe.channels[c].user_data_type = EXR_PIXEL_FLOAT;
            pipe.channels[c].user_pixel_stride = 4;
            pipe.channels[c].user_line_stride = w * 4;
            pipe.channels[c].encode_from_ptr = (const uint8_t *)pl;
        }
        if (exr_encoding_choose_default_routines(ctx, part, &pipe) != EXR_ERR_SUCCESS ||
            exr_encoding_run(ctx, part, &pipe) != EXR_ERR_SUCCESS)
            goto done;
    }
    ok = 1;
done:
    if (ready)
        exr_encoding_destroy(ctx, &pipe);
    if (ctx && exr_finish(&ctx) != EXR_ERR_SUCCESS)
        ok = 0;
    free(planes);
    return ok ? 0 : -1;
}

TEST(test_read_scanline_rgb)
{
    int w = 45, h = 37;
    float *img = make_image(w, h, IMG_SMOOTH, 55), *back = NULL;
    const char *path = tmp_path("scan.exr");
    exrio_info got;
    char err[256];

    CHECK(write_scanline_rgb(path, w, h, img) == 0);
    CHECK(exrio_read(path, &got, &back, err, sizeof err) == 0);
    if (!back) {
        fprintf(stderr, "read: %s\n", err);
        free(img);
        return;
    }
    CHECK(got.width == w && got.height == h);
    CHECK(got.tile_w == 0 && got.tile_h == 0);
    CHECK(got.pixel_type == EXRIO_HALF && got.compression == EXRIO_COMP_ZIP);
    {
        size_t bad = 0;

        for (size_t i = 0; i < (size_t)w * (size_t)h; i++) {
            for (int c = 0; c < 3; c++)
                bad += back[4 * i + (size_t)c] != half_round(img[4 * i + (size_t)c]);
            bad += back[4 * i + 3] != 1.0f;   /* missing alpha reads as 1 */
        }
        CHECK(bad == 0);
    }
    unlink(path);
    free(back);
    free(img);
}

TEST(test_read_errors)
{
    exrio_info got;
    float *back = (float *)&got;
    char err[256];
    FILE *f;

    CHECK(exrio_read(tmp_path("absent.exr"), &got, &back, err, sizeof err) == -1);
    CHECK_STR_CONTAINS(err, "absent.exr");
    CHECK(back == NULL);

    f = fopen(tmp_path("text.exr"), "w");
    CHECK(f != NULL);
    if (f) {
        fputs("this is not an EXR file\n", f);
        fclose(f);
    }
    CHECK(exrio_read(tmp_path("text.exr"), &got, &back, err, sizeof err) == -1);
    CHECK_STR_CONTAINS(err, "text.exr");
    unlink(tmp_path("text.exr"));
}

/* ---- OpenEXR's own tool ------------------------------------------------- */

TEST(test_exrheader_accepts)
{
    static const int comps[] = { EXRIO_COMP_NONE, EXRIO_COMP_ZIP, EXRIO_COMP_PIZ, EXRIO_COMP_B44A };

    if (system("command -v exrheader >/dev/null 2>&1") != 0) {
        printf("test_exrheader_accepts: skipped, exrheader not installed (Debian: openexr)\n");
        return;
    }
    for (size_t k = 0; k < sizeof comps / sizeof comps[0]; k++) {
        exrio_info info = { 100, 37, 32, 32, EXRIO_HALF, comps[k] };
        float *img = make_image(info.width, info.height, IMG_SMOOTH, 2);
        char cmd[512];

        CHECK(write_image(tmp_path("hdr.exr"), &info, img, 3, NULL) == 0);
        snprintf(cmd, sizeof cmd, "exrheader '%s' >/dev/null 2>&1", tmp_path("hdr.exr"));
        CHECK(system(cmd) == 0);
        free(img);
    }
    unlink(tmp_path("hdr.exr"));
}

/* ---- PNG previews ------------------------------------------------------- */

static int srgb_code(float v)
{
    double s;

    if (!(v > 0.0f))
        return 0;
    if (v >= 1.0f)
        return 255;
    s = v <= 0.0031308f ? 12.92 * v : 1.055 * pow(v, 1.0 / 2.4) - 0.055;
    return (int)floor(s * 255.0 + 0.5);
}

TEST(test_png_preview)
{
    enum { W = 101, H = 99 };
    static const float probes[] = { 0.0f, 1.0f, 2.0f, -1.0f, 0.5f, 0.18f, 0.0031308f };
    static const int want[] = { 0, 255, 255, 0, 188, 118, 10 };
    float *img = make_image(W, H, IMG_SMOOTH, 1);
    const char *path = tmp_path("preview.png");
    static const uint8_t sig[8] = { 0x89, 'P', 'N', 'G', '\r', '\n', 0x1a, '\n' };
    uint8_t *file, *px = NULL;
    size_t len = 0;
    png_image pi;
    char err[256];

    /* a ramp over [0,1] in the first rows, probes and a NaN in the last */
    for (int i = 0; i < 2 * W; i++)
        for (int c = 0; c < 3; c++)
            img[4 * i + c] = (float)(i * 3 + c) / (float)(6 * W - 1);
    for (int i = 0; i < 7; i++)
        img[4 * ((H - 1) * W + i)] = probes[i];
    img[4 * ((H - 1) * W + 7) + 1] = NAN;

    CHECK(preview_write_png(path, W, H, img, err, sizeof err) == 0);
    file = slurp(path, &len);
    CHECK(file && len > 8 && memcmp(file, sig, 8) == 0);
    CHECK(len > 100 && len < (size_t)W * H * 3 + 4096);
    free(file);

    memset(&pi, 0, sizeof pi);
    pi.version = PNG_IMAGE_VERSION;
    CHECK(png_image_begin_read_from_file(&pi, path) != 0);
    CHECK(pi.width == W && pi.height == H);
    pi.format = PNG_FORMAT_RGB;
    px = malloc(PNG_IMAGE_SIZE(pi));
    CHECK(px && png_image_finish_read(&pi, NULL, px, 0, NULL) != 0);
    if (px) {
        int bad = 0;

        for (int i = 0; i < W * H; i++)
            for (int c = 0; c < 3; c++)
                bad += px[3 * i + c] != srgb_code(img[4 * i + c]);
        CHECK(bad == 0);
        for (int i = 0; i < 7; i++)
            CHECK(px[3 * ((H - 1) * W + i)] == want[i]);
        CHECK(px[3 * ((H - 1) * W + 7) + 1] == 0);
    }
    free(px);

    CHECK(preview_write_png(tmp_path("no/such.png"), W, H, img, err, sizeof err) == -1);
    CHECK_STR_CONTAINS(err, "no/such.png");
    CHECK(preview_write_png(path, 0, H, img, err, sizeof err) == -1);
    unlink(path);
    free(img);
}

/*
 * The RLE writer on raw byte strings of every length from 0 to 400 (odd
 * ones too, which half and float chunks never have) and of every kind of
 * content, undone step by step as the OpenEXR format defines it: signed
 * count blocks, then the +128 differences, then the even/odd split.
 */
static size_t rle_undo(const uint8_t *in, size_t len, uint8_t *out, size_t n)
{
    uint8_t *diff = malloc(n ? n : 1), *split = malloc(n ? n : 1);
    size_t i = 0, o = 0;

    while (i < len) {
        int c = (int8_t)in[i++];
        if (c < 0) {
            for (int k = 0; k < -c && i < len && o < n; k++)
                diff[o++] = in[i++];
        } else if (i < len) {
            for (int k = 0; k <= c && o < n; k++)
                diff[o++] = in[i];
            i++;
        }
    }
    if (o == n && n > 0) {
        split[0] = diff[0];
        for (size_t k = 1; k < n; k++)
            split[k] = (uint8_t)(split[k - 1] + diff[k] - 128u);
        size_t half = (n + 1) / 2;
        for (size_t k = 0; k < n; k++)
            out[k] = k % 2 ? split[half + k / 2] : split[k / 2];
    }
    free(diff);
    free(split);
    return o;
}

static void test_rle_bytes(void)
{
    uint8_t src[400], back[400];
    uint32_t s = 11;
    int bad = 0;

    for (size_t n = 0; n <= sizeof src; n++) {
        /* buffers of exactly the sizes promised, so that the sanitizer
         * build catches a byte read or written past them */
        uint8_t *in = malloc(n ? n : 1), *scratch = malloc(exr_rle_scratch(n));
        uint8_t *out = malloc(exr_rle_bound(n));
        CHECK(in && scratch && out);
        if (!in || !scratch || !out)
            return;
        for (int kind = 0; kind < 4; kind++) {
            for (size_t i = 0; i < n; i++) {
                uint32_t r = rng_next(&s);
                src[i] = kind == 0 ? (uint8_t)r                 /* noise */
                       : kind == 1 ? 7                          /* one value */
                       : kind == 2 ? (uint8_t)(i / (1 + r % 5)) /* short runs */
                       : (uint8_t)((i / 130) & 1 ? r : 3);      /* long runs, noise */
            }
            memcpy(in, src, n);
            size_t c = exr_rle_compress(in, n, scratch, out);
            if (c > exr_rle_bound(n) - EXR_RLE_SLACK ||
                rle_undo(out, c, back, n) != n || memcmp(src, back, n) != 0) {
                if (!bad++)
                    fprintf(stderr, "  RLE of %zu bytes (kind %d) does not "
                            "decode back\n", n, kind);
            }
        }
        free(in);
        free(scratch);
        free(out);
    }
    CHECK(bad == 0);
}

/*
 * Tessera writes RLE itself (exrio/exrrle.c). Runs of every length from 1
 * to past the 128-byte block limit, literal stretches past 127 bytes, odd
 * tile sizes and constant tiles must all decode through OpenEXRCore to the
 * same halves.
 */
static void test_rle_blocks(void)
{
    const int sizes[][2] = { {64, 64}, {17, 9}, {200, 8} };

    for (size_t z = 0; z < sizeof sizes / sizeof sizes[0]; z++) {
        exrio_info info = { 451, 23, sizes[z][0], sizes[z][1], EXRIO_HALF,
                            EXRIO_COMP_RLE };
        size_t n = (size_t)info.width * (size_t)info.height * 4;
        float *img = malloc(n * sizeof(float)), *back = NULL;
        exrio_info got;
        char err[256];
        uint32_t s = 7;
        size_t i = 0;

        /* stretches of k equal values, then k noisy ones, k = 1, 2, ... */
        for (int k = 1; i < n; k = k % 300 + 1) {
            float v = half_round(0.25f + rng_unit(&s));
            for (int j = 0; j < k && i < n; j++)
                img[i++] = v;
            for (int j = 0; j < k && i < n; j++)
                img[i++] = half_round(rng_unit(&s) * 4.0f);
        }
        /* a constant band: whole tiles of one value */
        for (size_t q = 0; q < n / 3; q++)
            img[q] = 0.5f;
        CHECK(write_image(tmp_path("rle.exr"), &info, img, 3, NULL) == 0);
        CHECK(exrio_read(tmp_path("rle.exr"), &got, &back, err, sizeof err) == 0);
        CHECK(back && count_differences(&info, img, back) == 0);
        free(img);
        free(back);
    }
    unlink(tmp_path("rle.exr"));
}

/*
 * The F16C and the scalar half packers give the same chunk bytes, for
 * every kind of value: both rounding ties, the edges of the normal and
 * subnormal ranges, overflow to infinity, infinities and NaNs (quiet and
 * signalling, with payloads), signed zeros, and ordinary pixels. Whole
 * tiles go through the real encoder, once on each path.
 */
TEST(test_half_paths)
{
    static const uint32_t special[] = {
        0x00000000u, 0x80000000u, 0x3f800000u, 0xbf800000u,
        0x477fe000u, 0x477ff000u, 0x477fefffu, 0x47800000u,     /* 65504, ties to inf */
        0x38800000u, 0x387fffffu, 0x33800000u, 0x33000000u, 0x33000001u,
        0x32ffffffu, 0x37800000u, 0x37801000u, 0x37803000u,     /* subnormal ties */
        0x3f801000u, 0x3f803000u, 0x3f800fffu, 0x3f801001u,     /* normal ties */
        0x7f800000u, 0xff800000u, 0x7fc00000u, 0xffc00000u,
        0x7fa00000u, 0x7f800001u, 0x7fffffffu, 0x7fc02000u,     /* NaN payloads */
        0x00000001u, 0x007fffffu, 0x80000001u, 0x3effffffu,
    };
    exrio_info info = {.width = 37, .height = 21, .tile_w = 16, .tile_h = 16,
                       .pixel_type = EXRIO_HALF, .compression = 0};
    size_t n = (size_t)info.width * (size_t)info.height * 4;
    float *img = malloc(n * sizeof *img);
    uint32_t s = 12345;
    char err[256];

    CHECK(img != NULL);
    if (!img)
        return;
    for (size_t i = 0; i < n; i++) {
        uint32_t bits;
        s = s * 1664525u + 1013904223u;
        if (i % 3 == 0)
            bits = special[(s >> 8) % (sizeof special / sizeof special[0])];
        else
            bits = s;                   /* any float at all */
        memcpy(&img[i], &bits, sizeof bits);
    }
    int comps[] = {0, exrio_compression_parse("rle"), exrio_compression_parse("zip"),
                   exrio_compression_parse("piz")};
    for (size_t ci = 0; ci < sizeof comps / sizeof comps[0]; ci++) {
        info.compression = comps[ci];
        for (int ty = 0; ty < exrio_tiles_y(&info); ty++)
            for (int tx = 0; tx < exrio_tiles_x(&info); tx++) {
                float *tile = cut_tile(&info, img, tx, ty);
                uint8_t *bytes[2] = {NULL, NULL};
                size_t len[2] = {0, 0};
                for (int narrow = 0; narrow < 2; narrow++) {
                    exrio_set_narrow(narrow);
                    CHECK(strcmp(exrio_half_path(), narrow ? "scalar" : "f16c") == 0 ||
                          (!narrow && !__builtin_cpu_supports("f16c")));
                    exrio_encoder *enc = exrio_encoder_new(&info, err, sizeof err);
                    const uint8_t *chunk;
                    CHECK(enc && exrio_encode_tile(enc, tx, ty, tile, &chunk, &len[narrow],
                                                   err, sizeof err) == 0);
                    if (enc) {
                        bytes[narrow] = malloc(len[narrow]);
                        if (bytes[narrow])
                            memcpy(bytes[narrow], chunk, len[narrow]);
                    }
                    exrio_encoder_free(enc);
                }
                CHECK(bytes[0] && bytes[1] && len[0] == len[1] &&
                      memcmp(bytes[0], bytes[1], len[0]) == 0);
                free(bytes[0]);
                free(bytes[1]);
                free(tile);
            }
    }
    exrio_set_narrow(0);
    free(img);
}

int main(void)
{
    snprintf(tmpdir, sizeof tmpdir, "/tmp/test_exrio.XXXXXX");
    if (!mkdtemp(tmpdir)) {
        perror("mkdtemp");
        return 1;
    }
    RUN(test_info_check);
    RUN(test_compression_names);
    RUN(test_tile_rect);
    RUN(test_roundtrip_all);
    RUN(test_zip_raw_guard);
    RUN(test_rle_bytes);
    RUN(test_rle_blocks);
    RUN(test_two_processes);
    RUN(test_encoder_threads);
    RUN(test_missing_tile);
    RUN(test_bad_puts);
    RUN(test_abort_and_truncate);
    RUN(test_read_scanline_rgb);
    RUN(test_read_errors);
    RUN(test_exrheader_accepts);
    RUN(test_png_preview);
    RUN(test_half_paths);
    remove_tmpdir();
    return test_summary("test_exrio");
}
