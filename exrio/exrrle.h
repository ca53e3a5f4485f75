/*
 * exrrle.h -- OpenEXR RLE chunk compression (exrrle.c), used by exrio.c.
 */
#ifndef EXRIO_EXRRLE_H
#define EXRIO_EXRRLE_H

#include <stddef.h>
#include <stdint.h>

/* Bytes past their ends that exr_rle_compress may touch in scratch and out. */
#define EXR_RLE_SLACK 16

/* The size out must have for n input bytes (the most written, plus slack). */
size_t exr_rle_bound(size_t n);

/* The size scratch must have for n input bytes. */
size_t exr_rle_scratch(size_t n);

/*
 * Compresses the n bytes of a packed chunk in the OpenEXR RLE format into
 * out (exr_rle_bound(n) bytes), using scratch (exr_rle_scratch(n) bytes).
 * Returns the compressed size; a result >= n means the chunk should be
 * stored raw.
 */
size_t exr_rle_compress(const uint8_t *restrict in, size_t n,
                        uint8_t *restrict scratch, uint8_t *restrict out);

#endif
