/*
 * exrrle.c -- OpenEXR's RLE chunk compression, written for speed.
 *
 * OpenEXRCore 3.1 compresses a 64x64 half RGBA tile with RLE in ~120 us,
 * about 10% of what it takes to render that tile of a 1-spp frame. The
 * format is small enough to own: the chunk's bytes are split into their
 * even and odd halves, each byte is replaced by its difference to the one
 * before (plus 128, modulo 256), and the result is run-length coded in
 * blocks. A block is a signed count byte: c >= 0 means the next byte
 * repeats c + 1 times (runs of 3..128); c < 0 means -c literal bytes
 * follow (1..127). Any OpenEXR reader decodes it; the tests read every
 * chunk back through OpenEXRCore.
 *
 * The split and the difference are plain loops the compiler vectorises;
 * the run search compares eight bytes at a time.
 */
#include <stdint.h>
#include <string.h>

#include "render/exrrle.h"

#define MIN_RUN 3
#define MAX_RUN 128
#define MAX_LIT 127

static uint64_t load64(const uint8_t *p)
{
    uint64_t v;
    memcpy(&v, p, sizeof v);
    return v;
}

/* Bytes at the start of in[0..n) equal to in[0], at most MAX_RUN. */
static size_t run_length(const uint8_t *in, size_t n)
{
    size_t lim = n < MAX_RUN ? n : MAX_RUN, r = 1;
    uint64_t b = 0x0101010101010101ull * in[0];

    while (r + 8 <= lim) {
        uint64_t x = load64(in + r) ^ b;
        if (x)
            return r + (size_t)(__builtin_ctzll(x) >> 3);
        r += 8;
    }
    while (r < lim && in[r] == in[0])
        r++;
    return r;
}

/* Has a zero byte: the classic borrow trick; the lowest set 0x80 marks
 * the first zero byte (higher ones may be false positives). */
static uint64_t zero_bytes(uint64_t v)
{
    return (v - 0x0101010101010101ull) & ~v & 0x8080808080808080ull;
}

/* The first position p >= i where a run of MIN_RUN equal bytes starts
 * (in[p] == in[p+1] == in[p+2]), or n if there is none. */
static size_t next_run(const uint8_t *in, size_t i, size_t n)
{
    size_t p = i;

    while (p + 10 <= n) {
        uint64_t a = load64(in + p), b = load64(in + p + 1), c = load64(in + p + 2);
        uint64_t z = zero_bytes((a ^ b) | (b ^ c));
        if (z)
            return p + (size_t)(__builtin_ctzll(z) >> 3);
        p += 8;
    }
    for (; p + 2 < n; p++)
        if (in[p] == in[p + 1] && in[p] == in[p + 2])
            return p;
    return n;
}

/* Run-length codes in[0..n) into out; returns the bytes written. Each
 * stretch up to the next run goes out as literal blocks, each run as run
 * blocks, so every byte is looked at about once. */
static size_t rle_blocks(const uint8_t *in, size_t n, uint8_t *out)
{
    size_t i = 0, o = 0;

    while (i < n) {
        size_t j = next_run(in, i, n);
        while (i < j) {
            size_t l = j - i < MAX_LIT ? j - i : MAX_LIT;
            out[o++] = (uint8_t)(int8_t)(-(int)l);
            /* eight at a time: both buffers have EXR_RLE_SLACK to spare */
            for (size_t k = 0; k < l; k += 8)
                memcpy(out + o + k, in + i + k, 8);
            o += l;
            i += l;
        }
        if (j < n) {
            size_t r = run_length(in + j, n - j);
            out[o++] = (uint8_t)(r - 1);
            out[o++] = in[j];
            i = j + r;
        }
    }
    return o;
}

size_t exr_rle_bound(size_t n)
{
    return n + n / MAX_LIT + 2 + EXR_RLE_SLACK;
}

size_t exr_rle_compress(const uint8_t *restrict in, size_t n,
                        uint8_t *restrict scratch, uint8_t *restrict out)
{
    size_t half = (n + 1) / 2;
    uint8_t *split = scratch, *diff = scratch + n;

    if (n == 0)
        return 0;
    /* even bytes first, then odd bytes */
    for (size_t i = 0; i < n / 2; i++) {
        split[i] = in[2 * i];
        split[half + i] = in[2 * i + 1];
    }
    if (n & 1)
        split[half - 1] = in[n - 1];
    /* each byte as its difference to the previous one, offset by 128 */
    diff[0] = split[0];
    for (size_t i = 1; i < n; i++)
        diff[i] = (uint8_t)(split[i] - split[i - 1] + 128u);
    return rle_blocks(diff, n, out);
}
