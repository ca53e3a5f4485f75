/*
 * jsonloc.h -- positions of values in JSON text (jsonloc.c), for the
 * scene parser's messages. Internal to render/.
 */
#ifndef RT_JSONLOC_H
#define RT_JSONLOC_H

#include <stddef.h>

/* One step of a JSON path: an object key, or an array index (key NULL). */
typedef struct jsonloc_step {
    const char *key;
    size_t index;
} jsonloc_step;

/* s moved past JSON white space, up to e. */
const char *jsonloc_skip_space(const char *s, const char *e);

/*
 * The place in text[0..len) (valid JSON) of the value that path[0..depth)
 * names; with at_key, the key of its last step instead. Where the path
 * leaves the text (a key that is missing), the deepest container found.
 */
const char *jsonloc_find(const char *text, size_t len,
                         const jsonloc_step *path, int depth, int at_key);

/* JSON values in text[0..len) (numbers, strings, object keys, literals,
 * arrays, objects), counted without parsing, stopping once more than stop
 * are seen: the tree a parser would build is about this many nodes. Text
 * that is not JSON is counted all the same (the parser refuses it). */
size_t jsonloc_count_values(const char *text, size_t len, size_t stop);

/* 1-based line and column of pos in text, in characters as jansson
 * counts them (UTF-8 continuation bytes do not count). */
void jsonloc_linecol(const char *text, const char *pos, int *line, int *col);

#endif
