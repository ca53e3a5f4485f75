/*
 * main.c -- the plain-program mode of the fuzz harnesses (see fuzz.h).
 *
 *   NAME FILE|DIR...   runs the target once on each file, and on every
 *                      file under each DIR (recursively, in name order);
 *                      prints "NAME: N passed, 0 failed" for tests/run.sh
 *   NAME -s DIR        writes the harness's built-in seeds into DIR
 *
 * A broken promise aborts inside the target, so a summary line means every
 * input passed. Each input is handed over in a buffer of exactly its size,
 * so that a sanitizer build (make SAN=1) sees a read past its end. This is
 * how make check replays the corpora in tests/fuzz/ without clang.
 */
#include <dirent.h>
#include <errno.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>

#include "tools/fuzz/fuzz.h"

static int nrun;

int fuzz_write(const char *dir, const char *name, const void *data,
               size_t len)
{
    char path[4096];
    FILE *f;
    int rc = 0;

    snprintf(path, sizeof path, "%s/%s", dir, name);
    if (!(f = fopen(path, "wb"))) {
        perror(path);
        return -1;
    }
    if (fwrite(data, 1, len, f) != len)
        rc = -1;
    if (fclose(f) != 0)
        rc = -1;
    if (rc < 0)
        perror(path);
    return rc;
}

static int run_file(const char *path)
{
    FILE *f = fopen(path, "rb");
    uint8_t *buf = NULL, *exact;
    size_t len = 0, cap = 0, n;

    if (!f) {
        perror(path);
        return -1;
    }
    for (;;) {
        if (cap - len < 65536) {
            uint8_t *nb = realloc(buf, cap + 65536);

            if (!nb) {
                fprintf(stderr, "%s: out of memory\n", path);
                fclose(f);
                free(buf);
                return -1;
            }
            buf = nb;
            cap += 65536;
        }
        n = fread(buf + len, 1, cap - len, f);
        if (n == 0)
            break;
        len += n;
    }
    if (ferror(f)) {
        perror(path);
        fclose(f);
        free(buf);
        return -1;
    }
    fclose(f);
    if (!(exact = malloc(len ? len : 1))) {
        free(buf);
        return -1;
    }
    memcpy(exact, buf, len);
    free(buf);
    LLVMFuzzerTestOneInput(exact, len);
    free(exact);
    nrun++;
    return 0;
}

static int cmp_names(const void *a, const void *b)
{
    return strcmp(*(char *const *)a, *(char *const *)b);
}

static int run_path(const char *path);

static int run_dir(const char *path)
{
    DIR *d = opendir(path);
    struct dirent *de;
    char **names = NULL;
    size_t n = 0, cap = 0, i;
    int rc = 0;

    if (!d) {
        perror(path);
        return -1;
    }
    while ((de = readdir(d)) != NULL) {
        if (de->d_name[0] == '.')       /* ., .., and hidden files */
            continue;
        if (n == cap) {
            char **nn = realloc(names, (cap = cap ? 2 * cap : 64) * sizeof *nn);

            if (!nn) {
                rc = -1;
                break;
            }
            names = nn;
        }
        if (!(names[n] = strdup(de->d_name))) {
            rc = -1;
            break;
        }
        n++;
    }
    closedir(d);
    if (rc == 0)
        qsort(names, n, sizeof *names, cmp_names);
    for (i = 0; i < n; i++) {
        char sub[4096];

        snprintf(sub, sizeof sub, "%s/%s", path, names[i]);
        if (rc == 0 && run_path(sub) < 0)
            rc = -1;
        free(names[i]);
    }
    free(names);
    if (rc < 0)
        fprintf(stderr, "%s: cannot read the whole folder\n", path);
    return rc;
}

static int run_path(const char *path)
{
    struct stat st;

    if (stat(path, &st) < 0) {
        perror(path);
        return -1;
    }
    return S_ISDIR(st.st_mode) ? run_dir(path) : run_file(path);
}

int main(int argc, char **argv)
{
    const char *name = strrchr(argv[0], '/') ? strrchr(argv[0], '/') + 1
                                             : argv[0];
    int i, rc = 0;

    if (argc == 3 && strcmp(argv[1], "-s") == 0)
        return fuzz_seeds(argv[2]) < 0 ? 1 : 0;
    if (argc < 2) {
        fprintf(stderr, "usage: %s FILE|DIR...  |  %s -s DIR\n", name, name);
        return 2;
    }
    for (i = 1; i < argc; i++)
        if (run_path(argv[i]) < 0)
            rc = 1;
    printf("%s: %d passed, %d failed\n", name, nrun, rc);
    return rc;
}
