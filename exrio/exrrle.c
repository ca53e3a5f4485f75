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
 * A rendered tile codes into a few thousand short blocks (runs of 3..8,
 * literals of 1..15 bytes), so the work is in finding block ends, not in
 * moving bytes. One vector pass marks, for every position, whether the
 * byte equals the next one and whether a run of three starts there (two
 * bit sets, 64 positions a word); the coder then finds each block's end
 * with one count-trailing-zeros instead of comparing bytes. Split and
 * difference are a single loop the compiler vectorises. The output is the
 * greedy coding OpenEXR's own coder produces.
 */
#include <stdint.h>
#include <string.h>
#if defined(__SSE2__)
#include <emmintrin.h>
#endif

#include "exrio/exrrle.h"

#define MIN_RUN 3
#define MAX_RUN 128
#define MAX_LIT 127

/* Words of a bit set over n positions, with one spare word of zeros
 * that stops every scan. */
static size_t words_of(size_t n) { return (n + 63) / 64 + 1; }

size_t exr_rle_bound(size_t n)
{
    return n + n / MAX_LIT + 2 + EXR_RLE_SLACK;
}

size_t exr_rle_scratch(size_t n)
{
    return n + EXR_RLE_SLACK + 2 * sizeof(uint64_t) * words_of(n) + 8;
}

/* eq bit p: d[p] == d[p+1] (p + 1 < n); run bit p: d[p..p+2] equal. */
static void masks(const uint8_t *d, size_t n, uint64_t *eq, uint64_t *run)
{
    size_t nw = words_of(n), w = 0;
#if defined(__SSE2__)
    size_t full = n >= 65 ? (n - 65) / 64 + 1 : 0;
    for (; w < full; w++) {
        const uint8_t *p = d + 64 * w;
        uint64_t m = 0;
        for (int k = 0; k < 4; k++) {
            __m128i a = _mm_loadu_si128((const __m128i *)(const void *)(p + 16 * k));
            __m128i b = _mm_loadu_si128((const __m128i *)(const void *)(p + 16 * k + 1));
            m |= (uint64_t)(unsigned)_mm_movemask_epi8(_mm_cmpeq_epi8(a, b)) << (16 * k);
        }
        eq[w] = m;
    }
#endif
    for (; w < nw; w++) {
        uint64_t m = 0;
        for (size_t b = 0; b < 64; b++) {
            size_t p = 64 * w + b;
            if (p + 1 < n && d[p] == d[p + 1])
                m |= 1ull << b;
        }
        eq[w] = m;
    }
    for (w = 0; w + 1 < nw; w++)
        run[w] = eq[w] & (eq[w] >> 1 | eq[w + 1] << 63);
    run[nw - 1] = 0;
}

/* First p in [i, n) with bit p set in m, else n. */
static size_t next_set(const uint64_t *m, size_t i, size_t n)
{
    size_t w = i / 64;
    uint64_t b = m[w] & (~0ull << (i % 64));
    while (!b) {
        if (64 * ++w >= n)
            return n;
        b = m[w];
    }
    size_t p = 64 * w + (size_t)__builtin_ctzll(b);
    return p < n ? p : n;
}

/* First p >= i with bit p clear in m (m ends in clear bits), or a
 * position >= lim when there is none before it: a run block stops at
 * MAX_RUN, so a long constant stretch is not scanned to its end for
 * every block of it. */
static size_t next_clear(const uint64_t *m, size_t i, size_t lim)
{
    size_t w = i / 64;
    uint64_t b = ~m[w] & (~0ull << (i % 64));
    while (!b && 64 * (w + 1) < lim)
        b = ~m[++w];
    return b ? 64 * w + (size_t)__builtin_ctzll(b) : 64 * (w + 1);
}

size_t exr_rle_compress(const uint8_t *restrict in, size_t n,
                        uint8_t *restrict scratch, uint8_t *restrict out)
{
    size_t half = (n + 1) / 2, i, o = 0;
    uint8_t *d = scratch;
    uint64_t *eq, *run;
    uintptr_t a = (uintptr_t)(scratch + n + EXR_RLE_SLACK);

    if (n == 0)
        return 0;
    eq = (uint64_t *)(void *)((a + 7) & ~(uintptr_t)7);
    run = eq + words_of(n);
    /* split into even then odd bytes and take differences, in one pass:
     * d[k] = s[k] - s[k-1] + 128 of the split sequence s */
    d[0] = in[0];
    for (i = 1; i < n / 2; i++)
        d[i] = (uint8_t)(in[2 * i] - in[2 * i - 2] + 128u);
    if ((n & 1) && n > 1)
        d[half - 1] = (uint8_t)(in[n - 1] - in[n - 3] + 128u);
    if (n > 1)
        d[half] = (uint8_t)(in[1] - in[2 * (half - 1)] + 128u);
    for (i = 1; i < n / 2; i++)
        d[half + i] = (uint8_t)(in[2 * i + 1] - in[2 * i - 1] + 128u);
    masks(d, n, eq, run);

    for (i = 0; i < n;) {
        size_t j = next_set(run, i, n);
        while (i < j) {
            size_t l = j - i < MAX_LIT ? j - i : MAX_LIT;
            out[o] = (uint8_t)(int8_t)(-(int)l);
            /* sixteen at a time: both buffers have EXR_RLE_SLACK to spare */
            for (size_t k = 0; k < l; k += 16)
                memcpy(out + o + 1 + k, d + i + k, 16);
            o += l + 1;
            i += l;
        }
        if (j < n) {
            size_t r = next_clear(eq, j, j + MAX_RUN) - j + 1;
            if (r > MAX_RUN)
                r = MAX_RUN;
            out[o++] = (uint8_t)(r - 1);
            out[o++] = d[j];
            i = j + r;
        }
    }
    return o;
}
