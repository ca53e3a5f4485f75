/*
 * exrcheck.c -- a test tool: inspects and compares EXR files through
 * exrio_read (OpenEXRCore), so shell tests can assert on pixels.
 *
 *   exrcheck info FILE          prints "W H TILE_W TILE_H TYPE COMPRESSION"
 *   exrcheck same A B           exit 0 when both hold bit-identical pixels
 *   exrcheck pixel FILE X Y     prints "R G B A" of one pixel (%.9g)
 *   exrcheck stats FILE         prints mean R G B and the non-finite count
 */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "exrio/exrio.h"

static float *load(const char *path, exrio_info *info)
{
    char err[512];
    float *px = NULL;
    if (exrio_read(path, info, &px, err, sizeof err) < 0) {
        fprintf(stderr, "exrcheck: %s\n", err);
        exit(2);
    }
    return px;
}

int main(int argc, char **argv)
{
    exrio_info a, b;
    if (argc == 3 && !strcmp(argv[1], "info")) {
        float *p = load(argv[2], &a);
        printf("%d %d %d %d %s %s\n", a.width, a.height, a.tile_w, a.tile_h,
               a.pixel_type == EXRIO_HALF ? "half" : "float",
               exrio_compression_name(a.compression));
        free(p);
        return 0;
    }
    if (argc == 4 && !strcmp(argv[1], "same")) {
        float *p = load(argv[2], &a), *q = load(argv[3], &b);
        int rc = 0;
        if (a.width != b.width || a.height != b.height) {
            fprintf(stderr, "exrcheck: sizes differ: %dx%d vs %dx%d\n",
                    a.width, a.height, b.width, b.height);
            rc = 1;
        } else {
            size_t n = (size_t)a.width * (size_t)a.height * 4, diff = 0, first = 0;
            size_t big = 0;
            double maxd = 0;
            for (size_t i = 0; i < n; i++) {
                if (memcmp(&p[i], &q[i], sizeof(float)) == 0)
                    continue;
                if (diff++ == 0)
                    first = i;
                double d = fabs((double)p[i] - (double)q[i]);
                maxd = d > maxd ? d : maxd;
                big += d > 1e-3;
            }
            if (diff) {
                size_t pix = first / 4;
                fprintf(stderr, "exrcheck: %zu values differ, first at pixel "
                        "(%zu,%zu) channel %zu: %.9g vs %.9g; largest "
                        "difference %.3g, %zu over 1e-3\n", diff,
                        pix % (size_t)a.width, pix / (size_t)a.width, first % 4,
                        p[first], q[first], maxd, big);
                rc = 1;
            }
        }
        free(p);
        free(q);
        return rc;
    }
    if (argc == 5 && !strcmp(argv[1], "pixel")) {
        float *p = load(argv[2], &a);
        int x = atoi(argv[3]), y = atoi(argv[4]);
        if (x < 0 || y < 0 || x >= a.width || y >= a.height) {
            fprintf(stderr, "exrcheck: pixel (%d,%d) outside %dx%d\n", x, y,
                    a.width, a.height);
            return 2;
        }
        const float *v = p + 4 * ((size_t)y * (size_t)a.width + (size_t)x);
        printf("%.9g %.9g %.9g %.9g\n", v[0], v[1], v[2], v[3]);
        free(p);
        return 0;
    }
    if (argc == 3 && !strcmp(argv[1], "stats")) {
        float *p = load(argv[2], &a);
        double sum[3] = {0, 0, 0};
        size_t n = (size_t)a.width * (size_t)a.height, bad = 0;
        for (size_t i = 0; i < n; i++)
            for (int c = 0; c < 4; c++) {
                float v = p[4 * i + (size_t)c];
                if (!isfinite(v))
                    bad++;
                else if (c < 3)
                    sum[c] += v;
            }
        printf("%.6g %.6g %.6g %zu\n", sum[0] / (double)n, sum[1] / (double)n,
               sum[2] / (double)n, bad);
        free(p);
        return 0;
    }
    fprintf(stderr, "usage: exrcheck info FILE | same A B | pixel FILE X Y | stats FILE\n");
    return 2;
}
