/*
 * fuzz.h -- what the libFuzzer harnesses in tools/fuzz/ share.
 *
 * Each harness (NAME_fuzz.c) defines LLVMFuzzerTestOneInput. Built with
 * clang -fsanitize=fuzzer it is a libFuzzer target; built with -DFUZZ_MAIN
 * and linked with main.c (any compiler) it is a plain program that runs
 * the target once on every file it is given and, with -s DIR, writes the
 * harness's built-in seeds (fuzz_seeds) into DIR. A harness aborts when a
 * promise of the code under test breaks, so both modes report it.
 */
#ifndef TESSERA_FUZZ_H
#define TESSERA_FUZZ_H

#include <stddef.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size);

#ifdef FUZZ_MAIN
/* The harness's seeds into dir (nothing for those whose corpus is only
 * files). Returns 0, or -1 after saying why on stderr. */
int fuzz_seeds(const char *dir);

/* Writes len bytes as dir/name (main.c). Returns 0 or -1. */
int fuzz_write(const char *dir, const char *name, const void *data,
               size_t len);
#endif

/* Aborts with a message naming the broken promise. */
#define FUZZ_ASSERT(cond) do { \
        if (!(cond)) \
            fuzz_fail(__FILE__, __LINE__, #cond); \
    } while (0)

__attribute__((noreturn))
static inline void fuzz_fail(const char *file, int line, const char *what)
{
    fprintf(stderr, "%s:%d: broken promise: %s\n", file, line, what);
    abort();
}

/* Checks what scene_parse gave (render/scene.h): every count and index
 * consistent, every number finite and within the scene limits. Aborts
 * otherwise (desc_check.c; the scene and mesh harnesses). */
struct rt_desc;
void fuzz_check_desc(const struct rt_desc *d);

#endif
