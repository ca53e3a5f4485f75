/*
 * exrio.c -- tiled OpenEXR encoding, chunk writing and whole-file reading,
 * on top of OpenEXRCore 3.1.5's C API.
 *
 * Owns: the header Tessera declares (built from exrio_info only, so two
 * processes with equal infos declare identical headers), the encode pipeline
 * that turns a float RGBA tile into chunk bytes, the writer that stores
 * chunks in arrival order, and the reader. Does not own: tile scheduling,
 * the wire format, previews (preview.c).
 *
 * How encoding works without a file: each encoder has its own write context
 * whose write callback discards everything. Its header is "written" once (to
 * nowhere) so the context accepts chunks; each tile then runs the library's
 * encode pipeline with the yield and write stages removed, and the
 * compressed buffer is handed to the caller. Encoders share no state, so
 * any number may run on different threads.
 *
 * OpenEXRCore 3.1.5 quirks handled here (see /work/shared/PITFALLS.md;
 * each was checked against the C++ library, which reads our files bit for
 * bit like exrio_read does):
 *  - Encoding: ZIP, ZIPS and PXR24 may return a "compressed" chunk exactly
 *    as large as the raw one, and B44/B44A always do for float channels
 *    (stored in block order); readers take such a chunk for raw data and
 *    show garbage. Any chunk that did not get smaller is replaced by the
 *    raw bytes.
 *  - Decoding: the B44/B44A decoder runs even on raw chunks (narrow edge
 *    tiles, float data), and the fast path for reverse-interleaved output
 *    swaps channels. exrio_read skips decompression of raw chunks and
 *    decodes into separate planes.
 *  - Channels are stored sorted (A, B, G, R): always map them by name.
 *  - Library errors arrive through a callback on the failing thread; the
 *    last one is kept in a thread-local buffer and quoted in our messages.
 */
#include "exrio/exrio.h"
#include "exrio/exrrle.h"

#include <assert.h>
#include <pthread.h>
#include <stdatomic.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <strings.h>
#include <unistd.h>
#include <immintrin.h>

#include <openexr.h>

#include "render/limits.h"

/* The last message OpenEXRCore reported on this thread ("" if none since
 * clear_lib_error). Errors are delivered on the thread that caused them. */
static _Thread_local char lib_error[256];

static const char *const comp_names[] = {
    "none", "rle", "zips", "zip", "piz", "pxr24", "b44", "b44a", "dwaa", "dwab"
};

/* Storage order of the channels and where each sits in an RGBA pixel. */
static const struct {
    const char *name;
    int offset;
} channels[4] = { { "A", 3 }, { "B", 2 }, { "G", 1 }, { "R", 0 } };

struct exrio_encoder {
    exrio_info info;
    exr_context_t ctx;          /* write context whose output is discarded */
    exr_encode_pipeline_t pipe;
    int pipe_ready;             /* pipe initialised (buffers kept between tiles) */
    uint8_t *rle_scratch;       /* RLE (exrrle.c): exr_rle_scratch of it */
    uint8_t *rle_out;           /* RLE: exr_rle_bound of the largest chunk */
};

struct exrio_writer {
    exrio_info info;
    exr_context_t ctx;
    char *path;
    unsigned char *done;        /* one flag per tile, row-major */
    int ntiles, nput;
};

static void seterr(char *err, size_t errlen, const char *fmt, ...)
    __attribute__((format(printf, 3, 4)));

static void seterr(char *err, size_t errlen, const char *fmt, ...)
{
    va_list ap;

    if (!err || errlen == 0)
        return;
    va_start(ap, fmt);
    vsnprintf(err, errlen, fmt, ap);
    va_end(ap);
}

static void on_lib_error(exr_const_context_t ctxt, exr_result_t code, const char *msg)
{
    snprintf(lib_error, sizeof lib_error, "%s", msg ? msg : "");
}

static void clear_lib_error(void)
{
    lib_error[0] = '\0';
}

/* What the library said about rv: its own message if it gave one, else the
 * generic text for the code. */
static const char *lib_reason(exr_result_t rv)
{
    if (lib_error[0])
        return lib_error;
    return exr_get_default_error_message(rv);
}

static int64_t discard_write(exr_const_context_t ctxt, void *userdata,
                             const void *buffer, uint64_t sz, uint64_t offset,
                             exr_stream_error_func_ptr_t error_cb)
{
    return (int64_t)sz;
}

static int channel_offset(const char *name)
{
    for (int i = 0; i < 4; i++)
        if (strcmp(name, channels[i].name) == 0)
            return channels[i].offset;
    return -1;
}

/* ---- exrio_info -------------------------------------------------------- */

int exrio_info_check(const exrio_info *info, char *err, size_t errlen)
{
    if (!info) {
        seterr(err, errlen, "no image info");
        return -1;
    }
    if (info->width < 1 || info->width > RT_MAX_RESOLUTION ||
        info->height < 1 || info->height > RT_MAX_RESOLUTION) {
        seterr(err, errlen, "image size %dx%d out of range 1..%d",
               info->width, info->height, RT_MAX_RESOLUTION);
        return -1;
    }
    if (info->tile_w < RT_MIN_TILE || info->tile_w > RT_MAX_TILE) {
        seterr(err, errlen, "tile_w %d out of range %d..%d",
               info->tile_w, RT_MIN_TILE, RT_MAX_TILE);
        return -1;
    }
    if (info->tile_h < RT_MIN_TILE || info->tile_h > RT_MAX_TILE) {
        seterr(err, errlen, "tile_h %d out of range %d..%d",
               info->tile_h, RT_MIN_TILE, RT_MAX_TILE);
        return -1;
    }
    if (info->pixel_type != EXRIO_HALF && info->pixel_type != EXRIO_FLOAT) {
        seterr(err, errlen, "pixel type %d is neither half (%d) nor float (%d)",
               info->pixel_type, EXRIO_HALF, EXRIO_FLOAT);
        return -1;
    }
    if (info->compression == EXR_COMPRESSION_DWAA ||
        info->compression == EXR_COMPRESSION_DWAB) {
        seterr(err, errlen, "compression %s is not supported by OpenEXRCore 3.1",
               exrio_compression_name(info->compression));
        return -1;
    }
    if (info->compression < EXRIO_COMP_NONE || info->compression > EXRIO_COMP_B44A) {
        seterr(err, errlen, "unknown compression %d", info->compression);
        return -1;
    }
    return 0;
}

int exrio_compression_parse(const char *name)
{
    if (!name)
        return -1;
    for (int c = EXRIO_COMP_NONE; c <= EXRIO_COMP_B44A; c++)
        if (strcasecmp(name, comp_names[c]) == 0)
            return c;
    return -1;
}

const char *exrio_compression_name(int compression)
{
    if (compression < 0 || compression >= (int)(sizeof comp_names / sizeof comp_names[0]))
        return "unknown";
    return comp_names[compression];
}

int exrio_tiles_x(const exrio_info *info)
{
    return (info->width + info->tile_w - 1) / info->tile_w;
}

int exrio_tiles_y(const exrio_info *info)
{
    return (info->height + info->tile_h - 1) / info->tile_h;
}

void exrio_tile_rect(const exrio_info *info, int tx, int ty,
                     int *x0, int *y0, int *w, int *h)
{
    assert(tx >= 0 && tx < exrio_tiles_x(info));
    assert(ty >= 0 && ty < exrio_tiles_y(info));
    *x0 = tx * info->tile_w;
    *y0 = ty * info->tile_h;
    *w = info->width - *x0 < info->tile_w ? info->width - *x0 : info->tile_w;
    *h = info->height - *y0 < info->tile_h ? info->height - *y0 : info->tile_h;
}

size_t exrio_tile_raw_bytes(const exrio_info *info, int tx, int ty)
{
    int x0, y0, w, h;

    exrio_tile_rect(info, tx, ty, &x0, &y0, &w, &h);
    return (size_t)w * (size_t)h * 4 * (info->pixel_type == EXRIO_FLOAT ? 4 : 2);
}

uint64_t exrio_worst_bytes(const exrio_info *info)
{
    uint64_t tiles = (uint64_t)exrio_tiles_x(info) * (uint64_t)exrio_tiles_y(info);
    uint64_t pixels = (uint64_t)info->width * (uint64_t)info->height;
    /* the pixels raw, each chunk's 20-byte head (tile x, y, levels, size)
     * and 8-byte offset, and the header with room to spare */
    return pixels * 4 * (info->pixel_type == EXRIO_FLOAT ? 4 : 2) +
           tiles * (20 + 8) + 64 * 1024;
}

static int tile_in_range(const exrio_info *info, int tx, int ty)
{
    return tx >= 0 && tx < exrio_tiles_x(info) && ty >= 0 && ty < exrio_tiles_y(info);
}

/* ---- the shared header ------------------------------------------------- */

/*
 * Declares Tessera's header for info on a fresh write context: one tiled
 * part, single level, RANDOM_Y, channels A,B,G,R of info's pixel type.
 * Returns 0, or -1 with err naming `where`.
 */
static int declare_header(exr_context_t ctx, const exrio_info *info,
                          const char *where, char *err, size_t errlen)
{
    exr_attr_box2i_t win;
    exr_attr_v2f_t center;
    exr_result_t rv;
    int part;

    memset(&win, 0, sizeof win);
    memset(&center, 0, sizeof center);
    win.max.x = info->width - 1;
    win.max.y = info->height - 1;

    rv = exr_add_part(ctx, NULL, EXR_STORAGE_TILED, &part);
    if (rv == EXR_ERR_SUCCESS)
        rv = exr_initialize_required_attr(ctx, part, &win, &win, 1.0f, &center,
                                          1.0f, EXR_LINEORDER_RANDOM_Y,
                                          (exr_compression_t)info->compression);
    if (rv == EXR_ERR_SUCCESS)
        rv = exr_set_tile_descriptor(ctx, part, (uint32_t)info->tile_w,
                                     (uint32_t)info->tile_h, EXR_TILE_ONE_LEVEL,
                                     EXR_TILE_ROUND_DOWN);
    for (int i = 0; i < 4 && rv == EXR_ERR_SUCCESS; i++)
        rv = exr_add_channel(ctx, part, channels[i].name,
                             (exr_pixel_type_t)info->pixel_type,
                             EXR_PERCEPTUALLY_LOGARITHMIC, 1, 1);
    if (rv == EXR_ERR_SUCCESS)
        rv = exr_write_header(ctx);
    if (rv != EXR_ERR_SUCCESS) {
        seterr(err, errlen, "%s: cannot declare the EXR header: %s", where,
               lib_reason(rv));
        return -1;
    }
    return 0;
}

static void init_context(exr_context_initializer_t *init)
{
    exr_context_initializer_t def = EXR_DEFAULT_CONTEXT_INITIALIZER;

    *init = def;
    init->error_handler_fn = on_lib_error;
}

/* ---- encoder ----------------------------------------------------------- */

exrio_encoder *exrio_encoder_new(const exrio_info *info, char *err, size_t errlen)
{
    exr_context_initializer_t init;
    exrio_encoder *enc = NULL;
    char why[200];
    exr_result_t rv;

    if (exrio_info_check(info, why, sizeof why) < 0) {
        seterr(err, errlen, "encoder: %s", why);
        return NULL;
    }
    enc = calloc(1, sizeof *enc);
    if (!enc) {
        seterr(err, errlen, "encoder: out of memory");
        return NULL;
    }
    enc->info = *info;

    clear_lib_error();
    init_context(&init);
    init.write_fn = discard_write;
    init.user_data = enc;
    rv = exr_start_write(&enc->ctx, "(encoder)", EXR_WRITE_FILE_DIRECTLY, &init);
    if (rv != EXR_ERR_SUCCESS) {
        enc->ctx = NULL;
        seterr(err, errlen, "encoder: cannot create a context: %s", lib_reason(rv));
        goto fail;
    }
    if (declare_header(enc->ctx, info, "encoder", err, errlen) < 0)
        goto fail;
    if (info->compression == EXRIO_COMP_RLE) {
        size_t raw = exrio_tile_raw_bytes(info, 0, 0);   /* the largest */
        enc->rle_scratch = malloc(exr_rle_scratch(raw));
        enc->rle_out = malloc(exr_rle_bound(raw));
        if (!enc->rle_scratch || !enc->rle_out) {
            seterr(err, errlen, "encoder: out of memory");
            goto fail;
        }
    }
    return enc;

fail:
    exrio_encoder_free(enc);
    return NULL;
}

/* --- packing float RGBA tiles into half chunks ---------------------------
 *
 * OpenEXRCore's generic packer converts one value at a time; for the
 * common case (interleaved float RGBA in, half out) converting whole rows
 * with F16C, where the CPU has it, takes the conversion from most of an
 * RLE encode to a small part of it. Both paths round to nearest, ties to
 * even, as the library does, so the bytes are the same. */

/* float -> half, round to nearest even (the scalar path). */
static uint16_t half_of(float f)
{
    uint32_t x;
    memcpy(&x, &f, sizeof x);
    uint32_t sign = (x >> 16) & 0x8000u, a = x & 0x7fffffffu;
    if (a >= 0x7f800000u)                       /* inf, NaN (kept quiet) */
        return (uint16_t)(sign | 0x7c00u |
                          (a > 0x7f800000u ? 0x200u | ((a >> 13) & 0x3ffu) : 0));
    if (a >= 0x477ff000u)                       /* rounds past 65504: inf */
        return (uint16_t)(sign | 0x7c00u);
    if (a < 0x38800000u) {                      /* half subnormal or zero */
        if (a < 0x33000000u)
            return (uint16_t)sign;
        uint32_t e = a >> 23, m = (a & 0x7fffffu) | 0x800000u;
        uint32_t shift = 126u - e;              /* 14 + (113 - e) - 1 + 1 */
        uint32_t h = m >> shift, rem = m & ((1u << shift) - 1u);
        uint32_t half = 1u << (shift - 1u);
        if (rem > half || (rem == half && (h & 1u)))
            h++;
        return (uint16_t)(sign | h);
    }
    uint32_t h = ((a - 0x38000000u) >> 13);
    uint32_t rem = a & 0x1fffu;
    if (rem > 0x1000u || (rem == 0x1000u && (h & 1u)))
        h++;
    return (uint16_t)(sign | h);
}

__attribute__((target("avx,f16c")))
static void halves_f16c(const float *src, uint16_t *dst, size_t n)
{
    size_t i = 0;
    for (; i + 8 <= n; i += 8)
        _mm_storeu_si128((__m128i *)(dst + i),
                         _mm256_cvtps_ph(_mm256_loadu_ps(src + i),
                                         _MM_FROUND_TO_NEAREST_INT));
    for (; i < n; i++)
        dst[i] = half_of(src[i]);
}

static void halves_scalar(const float *src, uint16_t *dst, size_t n)
{
    for (size_t i = 0; i < n; i++)
        dst[i] = half_of(src[i]);
}

static void (*_Atomic halves)(const float *, uint16_t *, size_t);
static pthread_once_t halves_once = PTHREAD_ONCE_INIT;

/* The converter to use: the wide one where the CPU has it, unless narrow. */
static void (*halves_for(int narrow))(const float *, uint16_t *, size_t)
{
    __builtin_cpu_init();
    return !narrow && __builtin_cpu_supports("avx") && __builtin_cpu_supports("f16c")
           ? halves_f16c : halves_scalar;
}

/* At the first encode: the wide path unless TESSERA_EXRIO_NARROW is set to
 * anything but "0", or exrio_set_narrow chose already. */
static void halves_pick(void)
{
    const char *env = getenv("TESSERA_EXRIO_NARROW");
    if (!atomic_load(&halves))
        atomic_store(&halves, halves_for(env && *env && strcmp(env, "0") != 0));
}

void exrio_set_narrow(int on)
{
    atomic_store(&halves, halves_for(on));
}

const char *exrio_half_path(void)
{
    pthread_once(&halves_once, halves_pick);
    return atomic_load(&halves) == halves_f16c ? "f16c" : "scalar";
}

/*
 * convert_and_pack for a tile bound by bind_encode_channels to half output:
 * per scanline, each channel in the file's order (A, B, G, R), w halves,
 * little-endian -- the chunk layout OpenEXR defines.
 */
static exr_result_t pack_half_rgba(exr_encode_pipeline_t *pipe)
{
    uint16_t row[4 * RT_MAX_TILE];
    int w = pipe->chunk.width;
    uint16_t *dst = (uint16_t *)pipe->packed_buffer;
    size_t off[4];                      /* file channel -> RGBA index */

    if (w > RT_MAX_TILE || pipe->channel_count != 4 || !dst)
        return EXR_ERR_INVALID_ARGUMENT;
    for (int c = 0; c < 4; c++) {
        int o = channel_offset(pipe->channels[c].channel_name);
        if (o < 0)
            return EXR_ERR_INVALID_ARGUMENT;
        off[c] = (size_t)o;
    }
    /* bind_encode_channels pointed each channel at its float in pixel 0 */
    const uint8_t *base = pipe->channels[0].encode_from_ptr -
                          off[0] * sizeof(float);
    for (int y = 0; y < pipe->chunk.height; y++) {
        const float *src = (const float *)(base + (size_t)y *
                                           (size_t)pipe->channels[0].user_line_stride);
        atomic_load_explicit(&halves, memory_order_relaxed)(src, row, 4 * (size_t)w);
        int x = 0;
        /* eight pixels at a time: a 4x8 transpose of 16-bit values by
         * unpacking (SSE2 is in every x86-64) */
        for (; x + 8 <= w; x += 8) {
            const __m128i *r = (const __m128i *)(const void *)(row + 4 * x);
            __m128i v0 = _mm_loadu_si128(r), v1 = _mm_loadu_si128(r + 1);
            __m128i v2 = _mm_loadu_si128(r + 2), v3 = _mm_loadu_si128(r + 3);
            __m128i t0 = _mm_unpacklo_epi16(v0, v1), t1 = _mm_unpackhi_epi16(v0, v1);
            __m128i t2 = _mm_unpacklo_epi16(v2, v3), t3 = _mm_unpackhi_epi16(v2, v3);
            __m128i u0 = _mm_unpacklo_epi16(t0, t1), u1 = _mm_unpackhi_epi16(t0, t1);
            __m128i u2 = _mm_unpacklo_epi16(t2, t3), u3 = _mm_unpackhi_epi16(t2, t3);
            __m128i plane[4] = {_mm_unpacklo_epi64(u0, u2), _mm_unpackhi_epi64(u0, u2),
                                _mm_unpacklo_epi64(u1, u3), _mm_unpackhi_epi64(u1, u3)};
            for (int c = 0; c < 4; c++)
                _mm_storeu_si128((__m128i *)(void *)(dst + (size_t)c * (size_t)w + (size_t)x),
                                 plane[off[c]]);
        }
        for (; x < w; x++)
            for (int c = 0; c < 4; c++)
                dst[(size_t)c * (size_t)w + (size_t)x] = row[4 * (size_t)x + off[c]];
        dst += 4 * (size_t)w;
    }
    pipe->packed_bytes = (uint64_t)((uint8_t *)dst - (uint8_t *)pipe->packed_buffer);
    return EXR_ERR_SUCCESS;
}

/* Points the pipeline's channels at the interleaved float tile. */
static int bind_encode_channels(exr_encode_pipeline_t *pipe, const float *rgba, int w)
{
    for (int c = 0; c < pipe->channel_count; c++) {
        exr_coding_channel_info_t *ch = &pipe->channels[c];
        int off = channel_offset(ch->channel_name);

        if (off < 0)
            return -1;
        ch->user_bytes_per_element = 4;
        ch->user_data_type = EXR_PIXEL_FLOAT;
        ch->user_pixel_stride = 4 * (int32_t)sizeof(float);
        ch->user_line_stride = w * 4 * (int32_t)sizeof(float);
        ch->encode_from_ptr = (const uint8_t *)(rgba + off);
    }
    return 0;
}

int exrio_encode_tile(exrio_encoder *enc, int tx, int ty, const float *rgba,
                      const uint8_t **out, size_t *outlen,
                      char *err, size_t errlen)
{
    exr_encode_pipeline_t *pipe = &enc->pipe;
    exr_chunk_info_t ci;
    exr_result_t rv;

    if (!tile_in_range(&enc->info, tx, ty)) {
        seterr(err, errlen, "encoder: tile (%d,%d) outside the %dx%d tile grid",
               tx, ty, exrio_tiles_x(&enc->info), exrio_tiles_y(&enc->info));
        return -1;
    }
    clear_lib_error();
    rv = exr_write_tile_chunk_info(enc->ctx, 0, tx, ty, 0, 0, &ci);
    if (rv == EXR_ERR_SUCCESS) {
        if (enc->pipe_ready) {
            rv = exr_encoding_update(enc->ctx, 0, &ci, pipe);
        } else {
            rv = exr_encoding_initialize(enc->ctx, 0, &ci, pipe);
            if (rv == EXR_ERR_SUCCESS)
                enc->pipe_ready = 1;
        }
    }
    if (rv != EXR_ERR_SUCCESS)
        goto lib_fail;
    if (bind_encode_channels(pipe, rgba, ci.width) < 0) {
        seterr(err, errlen, "encoder: tile (%d,%d): unexpected channel", tx, ty);
        return -1;
    }
    if (!pipe->convert_and_pack_fn) {
        rv = exr_encoding_choose_default_routines(enc->ctx, 0, pipe);
        if (rv != EXR_ERR_SUCCESS)
            goto lib_fail;
        if (enc->info.pixel_type == EXRIO_HALF) {
            pthread_once(&halves_once, halves_pick);
            pipe->convert_and_pack_fn = pack_half_rgba;
        }
        /* RLE is ours (exrrle.c, ~5x faster): the library only packs */
        if (enc->info.compression == EXRIO_COMP_RLE)
            pipe->compress_fn = NULL;
    }
    /* No ordering to wait for and nothing to write: we only want the bytes. */
    pipe->yield_until_ready_fn = NULL;
    pipe->write_fn = NULL;
    rv = exr_encoding_run(enc->ctx, 0, pipe);
    if (rv != EXR_ERR_SUCCESS)
        goto lib_fail;
    const uint8_t *cbuf = pipe->compressed_buffer;
    size_t clen = (size_t)pipe->compressed_bytes;
    if (enc->info.compression == EXRIO_COMP_RLE) {
        cbuf = enc->rle_out;
        clen = exr_rle_compress(pipe->packed_buffer, (size_t)pipe->packed_bytes,
                                enc->rle_scratch, enc->rle_out);
    }

    /* The ZIP/ZIPS/PXR24/B44-float guard, sound for every compression: a
     * chunk that is not smaller than the raw data must be the raw data. */
    if (!cbuf || clen == 0 || clen >= pipe->packed_bytes) {
        *out = pipe->packed_buffer;
        *outlen = (size_t)pipe->packed_bytes;
    } else {
        *out = cbuf;
        *outlen = clen;
    }
    return 0;

lib_fail:
    seterr(err, errlen, "encoder: tile (%d,%d): %s", tx, ty, lib_reason(rv));
    return -1;
}

void exrio_encoder_free(exrio_encoder *enc)
{
    if (!enc)
        return;
    if (enc->ctx) {
        if (enc->pipe_ready)
            exr_encoding_destroy(enc->ctx, &enc->pipe);
        exr_finish(&enc->ctx);
    }
    free(enc->rle_scratch);
    free(enc->rle_out);
    free(enc);
}

/* ---- writer ------------------------------------------------------------ */

static void writer_free(exrio_writer *w)
{
    free(w->path);
    free(w->done);
    free(w);
}

exrio_writer *exrio_writer_open(const char *path, const exrio_info *info,
                                char *err, size_t errlen)
{
    exr_context_initializer_t init;
    exrio_writer *w = NULL;
    char why[200];
    exr_result_t rv;

    if (exrio_info_check(info, why, sizeof why) < 0) {
        seterr(err, errlen, "%s: %s", path, why);
        return NULL;
    }
    w = calloc(1, sizeof *w);
    if (!w)
        goto nomem;
    w->info = *info;
    w->ntiles = exrio_tiles_x(info) * exrio_tiles_y(info);
    w->path = strdup(path);
    w->done = calloc((size_t)w->ntiles, 1);
    if (!w->path || !w->done)
        goto nomem;

    clear_lib_error();
    init_context(&init);
    rv = exr_start_write(&w->ctx, path, EXR_WRITE_FILE_DIRECTLY, &init);
    if (rv != EXR_ERR_SUCCESS) {
        w->ctx = NULL;
        seterr(err, errlen, "%s: cannot create: %s", path, lib_reason(rv));
        goto fail;
    }
    if (declare_header(w->ctx, info, path, err, errlen) < 0)
        goto fail;
    return w;

nomem:
    seterr(err, errlen, "%s: out of memory", path);
fail:
    if (w) {
        if (w->ctx) {
            exr_finish(&w->ctx);
            unlink(path);
        }
        writer_free(w);
    }
    return NULL;
}

int exrio_writer_put(exrio_writer *w, int tx, int ty, const uint8_t *chunk,
                     size_t len, char *err, size_t errlen)
{
    size_t raw;
    exr_result_t rv;

    if (!tile_in_range(&w->info, tx, ty)) {
        seterr(err, errlen, "%s: tile (%d,%d) outside the %dx%d tile grid", w->path,
               tx, ty, exrio_tiles_x(&w->info), exrio_tiles_y(&w->info));
        return -1;
    }
    if (w->done[ty * exrio_tiles_x(&w->info) + tx]) {
        seterr(err, errlen, "%s: tile (%d,%d) written twice", w->path, tx, ty);
        return -1;
    }
    raw = exrio_tile_raw_bytes(&w->info, tx, ty);
    if (!chunk || len == 0 || len > raw) {
        seterr(err, errlen, "%s: tile (%d,%d): chunk of %zu bytes, expected 1..%zu",
               w->path, tx, ty, len, raw);
        return -1;
    }
    clear_lib_error();
    rv = exr_write_tile_chunk(w->ctx, 0, tx, ty, 0, 0, chunk, len);
    if (rv != EXR_ERR_SUCCESS) {
        seterr(err, errlen, "%s: tile (%d,%d): %s", w->path, tx, ty, lib_reason(rv));
        return -1;
    }
    w->done[ty * exrio_tiles_x(&w->info) + tx] = 1;
    w->nput++;
    return 0;
}

int exrio_writer_finish(exrio_writer *w, char *err, size_t errlen)
{
    exr_result_t rv;

    if (w->nput < w->ntiles) {
        int first = 0, tx;

        while (w->done[first])
            first++;
        tx = exrio_tiles_x(&w->info);
        seterr(err, errlen, "%s: %d of %d tiles missing, first (%d,%d)", w->path,
               w->ntiles - w->nput, w->ntiles, first % tx, first / tx);
        exrio_writer_abort(w);
        return -1;
    }
    clear_lib_error();
    rv = exr_finish(&w->ctx);
    if (rv != EXR_ERR_SUCCESS) {
        seterr(err, errlen, "%s: cannot finish: %s", w->path, lib_reason(rv));
        unlink(w->path);
        writer_free(w);
        return -1;
    }
    writer_free(w);
    return 0;
}

void exrio_writer_abort(exrio_writer *w)
{
    if (!w)
        return;
    if (w->ctx)
        exr_finish(&w->ctx);
    unlink(w->path);   /* exr_finish may already have removed it */
    writer_free(w);
}

/* ---- reader ------------------------------------------------------------ */

/* The state of one exrio_read call. */
typedef struct reader {
    const char *path;
    exr_context_t ctx;
    exr_attr_box2i_t dw;
    int width, height;
    float *rgba;
    float *planes;              /* one chunk, planar: see read_chunk */
    size_t planes_cap;          /* floats allocated at planes */
    exr_decode_pipeline_t pipe;
    int pipe_ready;
} reader;

/* Checks the part's channels and finds the pixel type; fills info. */
static int read_channels(reader *r, exrio_info *info, char *err, size_t errlen)
{
    const exr_attr_chlist_t *chl;
    exr_result_t rv;
    int found = 0, any_float = 0;

    rv = exr_get_channels(r->ctx, 0, &chl);
    if (rv != EXR_ERR_SUCCESS) {
        seterr(err, errlen, "%s: no channel list: %s", r->path, lib_reason(rv));
        return -1;
    }
    for (int i = 0; i < chl->num_channels; i++) {
        const exr_attr_chlist_entry_t *e = &chl->entries[i];

        if (channel_offset(e->name.str) < 0)
            continue;
        if (e->pixel_type != EXR_PIXEL_HALF && e->pixel_type != EXR_PIXEL_FLOAT) {
            seterr(err, errlen, "%s: channel %s is not half or float", r->path,
                   e->name.str);
            return -1;
        }
        if (e->x_sampling != 1 || e->y_sampling != 1) {
            seterr(err, errlen, "%s: channel %s is subsampled (%d,%d)", r->path,
                   e->name.str, e->x_sampling, e->y_sampling);
            return -1;
        }
        found++;
        any_float |= e->pixel_type == EXR_PIXEL_FLOAT;
    }
    if (!found) {
        seterr(err, errlen, "%s: none of the channels R, G, B, A", r->path);
        return -1;
    }
    info->pixel_type = any_float ? EXRIO_FLOAT : EXRIO_HALF;
    return 0;
}

/* Decodes the chunk described by ci into r->rgba, its top-left pixel at
 * (x,y) relative to the data window (the chunk info holds tile indices for
 * tiles, absolute coordinates for scanlines). `what` names the chunk in
 * messages ("tile (3,4)", "scanline 32"). */
static int read_chunk(reader *r, const exr_chunk_info_t *ci, int64_t x, int64_t y,
                      const char *what, char *err, size_t errlen)
{
    exr_decode_pipeline_t *pipe = &r->pipe;
    exr_result_t rv;
    size_t npix, stride;

    if (x < 0 || y < 0 || ci->width < 0 || ci->height < 0 ||
        x + ci->width > r->width || y + ci->height > r->height) {
        seterr(err, errlen, "%s: %s lies outside the data window", r->path, what);
        return -1;
    }
    npix = (size_t)ci->width * (size_t)ci->height;
    stride = npix + 16;
    if (4 * stride > r->planes_cap) {
        float *p = realloc(r->planes, 4 * stride * sizeof(float));

        if (!p) {
            seterr(err, errlen, "%s: %s: out of memory", r->path, what);
            return -1;
        }
        r->planes = p;
        r->planes_cap = 4 * stride;
    }
    if (r->pipe_ready) {
        rv = exr_decoding_update(r->ctx, 0, ci, pipe);
    } else {
        rv = exr_decoding_initialize(r->ctx, 0, ci, pipe);
        if (rv == EXR_ERR_SUCCESS)
            r->pipe_ready = 1;
    }
    if (rv != EXR_ERR_SUCCESS)
        goto lib_fail;

    /* Decode into separate planes rather than straight into the RGBA
     * image: 3.1.5's fast path for reverse-interleaved output (A,B,G,R
     * pointing at +12,+8,+4,+0) writes the channels in the wrong order.
     * The planes are spaced apart so no layout looks interleaved. */
    for (int c = 0; c < pipe->channel_count; c++) {
        exr_coding_channel_info_t *ch = &pipe->channels[c];
        int off = channel_offset(ch->channel_name);

        if (off < 0) {
            ch->decode_to_ptr = NULL;
            continue;
        }
        ch->user_bytes_per_element = 4;
        ch->user_data_type = EXR_PIXEL_FLOAT;
        ch->user_pixel_stride = (int32_t)sizeof(float);
        ch->user_line_stride = ci->width * (int32_t)sizeof(float);
        ch->decode_to_ptr = (uint8_t *)(r->planes + (size_t)off * stride);
    }
    rv = exr_decoding_choose_default_routines(r->ctx, 0, pipe);
    /* A chunk as large as its raw data is raw data, whatever the file's
     * compression (that is how the format and the C++ library define it).
     * 3.1.5's B44/B44A decoder ignores this and garbles such chunks: the
     * narrow edge tiles B44 cannot shrink, and every all-float chunk. */
    if (rv == EXR_ERR_SUCCESS && ci->packed_size == ci->unpacked_size)
        pipe->decompress_fn = NULL;
    if (rv == EXR_ERR_SUCCESS)
        rv = exr_decoding_run(r->ctx, 0, pipe);
    if (rv != EXR_ERR_SUCCESS)
        goto lib_fail;

    for (int c = 0; c < pipe->channel_count; c++) {
        int off = channel_offset(pipe->channels[c].channel_name);
        const float *src;

        if (off < 0)
            continue;
        src = r->planes + (size_t)off * stride;
        for (int64_t row = 0; row < ci->height; row++) {
            float *dst = r->rgba + ((size_t)(y + row) * (size_t)r->width + (size_t)x) * 4 +
                         (size_t)off;

            for (int64_t col = 0; col < ci->width; col++)
                dst[4 * col] = *src++;
        }
    }
    return 0;

lib_fail:
    seterr(err, errlen, "%s: %s: %s", r->path, what, lib_reason(rv));
    return -1;
}

static int read_tiles(reader *r, char *err, size_t errlen)
{
    int32_t tw, th;
    exr_result_t rv;
    char what[48];

    rv = exr_get_tile_sizes(r->ctx, 0, 0, 0, &tw, &th);
    if (rv != EXR_ERR_SUCCESS || tw < 1 || th < 1) {
        seterr(err, errlen, "%s: bad tile description", r->path);
        return -1;
    }
    for (int ty = 0; ty < (r->height + th - 1) / th; ty++) {
        for (int tx = 0; tx < (r->width + tw - 1) / tw; tx++) {
            exr_chunk_info_t ci;

            snprintf(what, sizeof what, "tile (%d,%d)", tx, ty);
            rv = exr_read_tile_chunk_info(r->ctx, 0, tx, ty, 0, 0, &ci);
            if (rv != EXR_ERR_SUCCESS) {
                seterr(err, errlen, "%s: %s: %s", r->path, what, lib_reason(rv));
                return -1;
            }
            if (read_chunk(r, &ci, (int64_t)tx * tw, (int64_t)ty * th, what,
                           err, errlen) < 0)
                return -1;
        }
    }
    return 0;
}

static int read_scanlines(reader *r, char *err, size_t errlen)
{
    int32_t per_chunk;
    exr_result_t rv;
    char what[48];

    rv = exr_get_scanlines_per_chunk(r->ctx, 0, &per_chunk);
    if (rv != EXR_ERR_SUCCESS || per_chunk < 1) {
        seterr(err, errlen, "%s: bad scanline chunking", r->path);
        return -1;
    }
    for (int64_t y = r->dw.min.y; y <= r->dw.max.y; y += per_chunk) {
        exr_chunk_info_t ci;

        snprintf(what, sizeof what, "scanline %lld", (long long)y);
        rv = exr_read_scanline_chunk_info(r->ctx, 0, (int)y, &ci);
        if (rv != EXR_ERR_SUCCESS) {
            seterr(err, errlen, "%s: %s: %s", r->path, what, lib_reason(rv));
            return -1;
        }
        if (read_chunk(r, &ci, 0, y - r->dw.min.y, what, err, errlen) < 0)
            return -1;
    }
    return 0;
}

int exrio_read(const char *path, exrio_info *info, float **rgba,
               char *err, size_t errlen)
{
    exr_context_initializer_t init;
    exr_storage_t storage;
    exr_compression_t comp;
    exr_result_t rv;
    reader r;
    size_t n;

    memset(&r, 0, sizeof r);
    memset(info, 0, sizeof *info);
    *rgba = NULL;
    r.path = path;

    clear_lib_error();
    init_context(&init);
    init.max_image_width = RT_MAX_RESOLUTION;
    init.max_image_height = RT_MAX_RESOLUTION;
    rv = exr_start_read(&r.ctx, path, &init);
    if (rv != EXR_ERR_SUCCESS) {
        r.ctx = NULL;
        seterr(err, errlen, "%s: cannot open as EXR: %s", path, lib_reason(rv));
        goto fail;
    }
    if (exr_get_storage(r.ctx, 0, &storage) != EXR_ERR_SUCCESS ||
        (storage != EXR_STORAGE_SCANLINE && storage != EXR_STORAGE_TILED)) {
        seterr(err, errlen, "%s: deep or unknown storage is not supported", path);
        goto fail;
    }
    if (exr_get_data_window(r.ctx, 0, &r.dw) != EXR_ERR_SUCCESS ||
        exr_get_compression(r.ctx, 0, &comp) != EXR_ERR_SUCCESS) {
        seterr(err, errlen, "%s: missing data window or compression", path);
        goto fail;
    }
    if ((int64_t)r.dw.max.x - r.dw.min.x + 1 < 1 ||
        (int64_t)r.dw.max.x - r.dw.min.x + 1 > RT_MAX_RESOLUTION ||
        (int64_t)r.dw.max.y - r.dw.min.y + 1 < 1 ||
        (int64_t)r.dw.max.y - r.dw.min.y + 1 > RT_MAX_RESOLUTION) {
        seterr(err, errlen, "%s: data window (%d,%d)-(%d,%d) is empty or larger "
               "than %d a side", path, r.dw.min.x, r.dw.min.y, r.dw.max.x,
               r.dw.max.y, RT_MAX_RESOLUTION);
        goto fail;
    }
    if (comp == EXR_COMPRESSION_DWAA || comp == EXR_COMPRESSION_DWAB) {
        seterr(err, errlen, "%s: %s compression cannot be read by OpenEXRCore 3.1",
               path, exrio_compression_name((int)comp));
        goto fail;
    }
    r.width = r.dw.max.x - r.dw.min.x + 1;
    r.height = r.dw.max.y - r.dw.min.y + 1;
    info->width = r.width;
    info->height = r.height;
    info->compression = (int)comp;
    if (read_channels(&r, info, err, errlen) < 0)
        goto fail;
    if (storage == EXR_STORAGE_TILED) {
        uint32_t tw, th;

        if (exr_get_tile_descriptor(r.ctx, 0, &tw, &th, NULL, NULL) != EXR_ERR_SUCCESS) {
            seterr(err, errlen, "%s: tiled without a tile description", path);
            goto fail;
        }
        info->tile_w = (int)tw;
        info->tile_h = (int)th;
    }

    n = (size_t)r.width * (size_t)r.height;
    r.rgba = malloc(n * 4 * sizeof(float));
    if (!r.rgba) {
        seterr(err, errlen, "%s: out of memory for %dx%d pixels", path, r.width, r.height);
        goto fail;
    }
    for (size_t i = 0; i < n; i++) {
        r.rgba[4 * i + 0] = r.rgba[4 * i + 1] = r.rgba[4 * i + 2] = 0.0f;
        r.rgba[4 * i + 3] = 1.0f;
    }
    if ((storage == EXR_STORAGE_TILED ? read_tiles(&r, err, errlen)
                                      : read_scanlines(&r, err, errlen)) < 0)
        goto fail;

    if (r.pipe_ready)
        exr_decoding_destroy(r.ctx, &r.pipe);
    exr_finish(&r.ctx);
    free(r.planes);
    *rgba = r.rgba;
    return 0;

fail:
    if (r.ctx) {
        if (r.pipe_ready)
            exr_decoding_destroy(r.ctx, &r.pipe);
        exr_finish(&r.ctx);
    }
    free(r.planes);
    free(r.rgba);
    memset(info, 0, sizeof *info);
    return -1;
}
