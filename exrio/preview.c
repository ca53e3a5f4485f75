/*
 * preview.c -- 8-bit sRGB PNG previews of linear float RGBA images.
 *
 * Owns the display transform of a preview: exposure 0, each colour clamped
 * to [0,1] (no shoulder, no dithering), then the exact sRGB transfer curve,
 * rounded to the nearest 8-bit code; alpha is dropped. Uses libpng's
 * simplified write API. Knows nothing of EXR (exrio.c) or of how images are
 * made. Declared in exrio.h, the library's one public header.
 */
#include "exrio/exrio.h"

#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include <png.h>

#include "render/limits.h"

/* The sRGB encoding of a linear value in [0,1]. */
static double srgb_encode(double v)
{
    return v <= 0.0031308 ? 12.92 * v : 1.055 * pow(v, 1.0 / 2.4) - 0.055;
}

/* The linear value whose sRGB encoding is s (the inverse of srgb_encode). */
static double srgb_decode(double s)
{
    return s <= 0.04045 ? s / 12.92 : pow((s + 0.055) / 1.055, 2.4);
}

/*
 * Fills up[k] (k = 0..254) with the smallest linear value that encodes to
 * code k+1 or above: the value whose encoding is exactly (k + 0.5) / 255.
 * Since the curve is monotonic, the code of v is the number of entries
 * <= v, which is what rounding srgb_encode(v) * 255 gives, at 8 comparisons
 * a channel instead of a pow().
 */
static void make_thresholds(float up[255])
{
    for (int k = 0; k < 255; k++) {
        double t = srgb_decode((k + 0.5) / 255.0);

        /* Nudge t so that float rounding cannot move a boundary value to
         * the wrong side of the exact curve. */
        float f = (float)t;
        while (f > 0.0f && srgb_encode(f) * 255.0 >= k + 0.5)
            f = nextafterf(f, 0.0f);
        while (srgb_encode(f) * 255.0 < k + 0.5)
            f = nextafterf(f, 1.0f);
        up[k] = f;
    }
}

static unsigned char to_code(const float up[255], float v)
{
    int lo = 0, n = 255;

    if (!(v > 0.0f))   /* also NaN */
        return 0;
    if (v >= 1.0f)
        return 255;
    /* lo = number of thresholds <= v, by binary search over up[0..254] */
    while (n > 0) {
        int half = n / 2;

        if (up[lo + half] <= v) {
            lo += half + 1;
            n -= half + 1;
        } else {
            n = half;
        }
    }
    return (unsigned char)lo;
}

int preview_write_png(const char *path, int width, int height,
                      const float *rgba, char *err, size_t errlen)
{
    float up[255];
    unsigned char *rgb = NULL;
    png_image img;
    size_t n;

    if (width < 1 || width > RT_MAX_RESOLUTION || height < 1 ||
        height > RT_MAX_RESOLUTION) {
        if (err && errlen)
            snprintf(err, errlen, "%s: image size %dx%d out of range 1..%d",
                     path, width, height, RT_MAX_RESOLUTION);
        return -1;
    }
    n = (size_t)width * (size_t)height;
    rgb = malloc(n * 3);
    if (!rgb) {
        if (err && errlen)
            snprintf(err, errlen, "%s: out of memory for a %dx%d preview",
                     path, width, height);
        goto fail;
    }
    make_thresholds(up);
    for (size_t i = 0; i < n; i++)
        for (int c = 0; c < 3; c++)
            rgb[3 * i + (size_t)c] = to_code(up, rgba[4 * i + (size_t)c]);

    memset(&img, 0, sizeof img);
    img.version = PNG_IMAGE_VERSION;
    img.width = (png_uint_32)width;
    img.height = (png_uint_32)height;
    img.format = PNG_FORMAT_RGB;
    /* libpng removes a partly written file on failure. */
    if (!png_image_write_to_file(&img, path, 0, rgb, 0, NULL)) {
        if (err && errlen)
            snprintf(err, errlen, "%s: cannot write PNG: %s", path, img.message);
        png_image_free(&img);
        goto fail;
    }
    png_image_free(&img);
    free(rgb);
    return 0;

fail:
    free(rgb);
    return -1;
}
