/*
 * config_fuzz.c -- a libFuzzer target for tesserad's config file parser
 * (daemon/config.c): config_parse, which reads a buffer with the very code
 * config_load reads a file with.
 *
 * The input is a config file. A refusal must name the file. An accepted
 * file must survive the round trip --print-config promises: what
 * config_dump writes parses again, to the same settings (compared as the
 * dumps' text).
 *
 * Corpus: tests/fuzz/config/ (the example systemd/tesserad.conf and small
 * variants; inputs that found a bug go to regress/). `make fuzz
 * FUZZ_TARGETS=config` runs it, with the keys of tools/fuzz/config.dict;
 * build/tests/fuzz_config FILE|DIR replays inputs without clang.
 */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "daemon/config.h"
#include "tools/fuzz/fuzz.h"

/* config_dump of c into a malloc'd string; *len its length. */
static char *dump(const config *c, size_t *len)
{
    char *text = NULL;
    FILE *f = open_memstream(&text, len);

    FUZZ_ASSERT(f != NULL);
    config_dump(c, f);
    FUZZ_ASSERT(fclose(f) == 0 && text != NULL);
    return text;
}

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size)
{
    static config c, again;     /* a config holds PATH_MAX and more */
    char err[1024];
    char *text, *text2;
    size_t len, len2;

    config_defaults(&c);
    if (config_parse(&c, (const char *)data, size, "fuzz.conf", err,
                     sizeof err) < 0) {
        FUZZ_ASSERT(strncmp(err, "fuzz.conf", 9) == 0 && err[9] == ':');
        return 0;
    }
    text = dump(&c, &len);
    config_defaults(&again);
    if (config_parse(&again, text, len, "dump.conf", err, sizeof err) < 0) {
        fprintf(stderr, "the dump does not parse: %s\n", err);
        FUZZ_ASSERT(!"config_dump's output parses");
    }
    text2 = dump(&again, &len2);
    FUZZ_ASSERT(len == len2 && memcmp(text, text2, len) == 0);
    free(text);
    free(text2);
    return 0;
}

#ifdef FUZZ_MAIN
int fuzz_seeds(const char *dir)
{
    return 0;       /* the corpus is config files */
}
#endif
