/*
 * jsonloc.c -- where a value stands in JSON text, for error messages.
 *
 * Jansson keeps no positions of what it parsed. When the scene parser
 * rejects a value, it knows the value's JSON path; this file walks the
 * text (already known to be valid JSON) along that path, decoding keys as
 * JSON does (escapes, \u surrogate pairs), and turns the position into a
 * line and column. It knows nothing of scenes.
 */
#include <stddef.h>

#include "jsonloc.h"

const char *jsonloc_skip_space(const char *s, const char *e)
{
    while (s < e && (*s == ' ' || *s == '\t' || *s == '\n' || *s == '\r'))
        s++;
    return s;
}

/* s at the opening quote; returns just past the closing one. */
static const char *loc_string_end(const char *s, const char *e)
{
    for (s++; s < e; s++) {
        if (*s == '\\') {
            if (++s >= e)
                break;
        } else if (*s == '"') {
            return s + 1;
        }
    }
    return e;
}

/* s at the first character of any value; returns just past it. */
static const char *loc_value_end(const char *s, const char *e)
{
    int depth = 0;

    if (s >= e)
        return e;
    if (*s == '"')
        return loc_string_end(s, e);
    if (*s != '{' && *s != '[') {
        while (s < e && *s != ',' && *s != ']' && *s != '}' && *s != ' ' &&
               *s != '\t' && *s != '\n' && *s != '\r')
            s++;
        return s;
    }
    for (; s < e; s++) {
        if (*s == '"') {
            s = loc_string_end(s, e) - 1;
        } else if (*s == '{' || *s == '[') {
            depth++;
        } else if (*s == '}' || *s == ']') {
            if (--depth == 0)
                return s + 1;
        }
    }
    return e;
}

static int loc_hex4(const char *s, const char *e, unsigned *v)
{
    int i;

    *v = 0;
    if (e - s < 4)
        return -1;
    for (i = 0; i < 4; i++) {
        char c = s[i];
        unsigned d = c >= '0' && c <= '9' ? (unsigned)(c - '0')
                   : c >= 'a' && c <= 'f' ? (unsigned)(c - 'a' + 10)
                   : c >= 'A' && c <= 'F' ? (unsigned)(c - 'A' + 10) : 16u;
        if (d > 15)
            return -1;
        *v = *v << 4 | d;
    }
    return 0;
}

static size_t loc_utf8(unsigned u, unsigned char *b)
{
    if (u < 0x80) {
        b[0] = (unsigned char)u;
        return 1;
    }
    if (u < 0x800) {
        b[0] = (unsigned char)(0xC0 | u >> 6);
        b[1] = (unsigned char)(0x80 | (u & 0x3F));
        return 2;
    }
    if (u < 0x10000) {
        b[0] = (unsigned char)(0xE0 | u >> 12);
        b[1] = (unsigned char)(0x80 | (u >> 6 & 0x3F));
        b[2] = (unsigned char)(0x80 | (u & 0x3F));
        return 3;
    }
    b[0] = (unsigned char)(0xF0 | u >> 18);
    b[1] = (unsigned char)(0x80 | (u >> 12 & 0x3F));
    b[2] = (unsigned char)(0x80 | (u >> 6 & 0x3F));
    b[3] = (unsigned char)(0x80 | (u & 0x3F));
    return 4;
}

/* Whether the JSON string at s (opening quote) decodes to key. */
static int loc_key_is(const char *s, const char *e, const char *key)
{
    const unsigned char *k = (const unsigned char *)key;

    for (s++; s < e && *s != '"';) {
        unsigned char b[4];
        size_t n = 1, i;
        unsigned u, lo;

        if (*s != '\\') {
            b[0] = (unsigned char)*s++;
        } else {
            if (++s >= e)
                return 0;
            switch (*s++) {
            case 'b': b[0] = '\b'; break;
            case 'f': b[0] = '\f'; break;
            case 'n': b[0] = '\n'; break;
            case 'r': b[0] = '\r'; break;
            case 't': b[0] = '\t'; break;
            case 'u':
                if (loc_hex4(s, e, &u) < 0)
                    return 0;
                s += 4;
                if (u >= 0xD800 && u < 0xDC00 && e - s >= 6 && s[0] == '\\' &&
                    s[1] == 'u' && loc_hex4(s + 2, e, &lo) == 0 &&
                    lo >= 0xDC00 && lo < 0xE000) {
                    u = 0x10000 + ((u - 0xD800) << 10) + (lo - 0xDC00);
                    s += 6;
                }
                n = loc_utf8(u, b);
                break;
            default:
                b[0] = (unsigned char)s[-1];    /* \" \\ \/ */
                break;
            }
        }
        for (i = 0; i < n; i++)
            if (*k++ != b[i])
                return 0;
    }
    return *k == '\0';
}

const char *jsonloc_find(const char *text, size_t len,
                         const jsonloc_step *path, int depth, int at_key)
{
    const char *e = text + len, *s = jsonloc_skip_space(text, e);
    const char *found = s;
    int i;

    for (i = 0; i < depth && s < e; i++) {
        const jsonloc_step *g = &path[i];

        if (g->key) {
            const char *keypos = NULL;
            if (*s != '{')
                break;
            for (s = jsonloc_skip_space(s + 1, e); s < e && *s == '"';) {
                const char *k = s;
                int match = loc_key_is(s, e, g->key);
                s = jsonloc_skip_space(loc_string_end(s, e), e);
                if (s < e && *s == ':')
                    s = jsonloc_skip_space(s + 1, e);
                if (match) {
                    keypos = k;
                    break;
                }
                s = jsonloc_skip_space(loc_value_end(s, e), e);
                if (s < e && *s == ',')
                    s = jsonloc_skip_space(s + 1, e);
            }
            if (!keypos)
                break;
            if (at_key && i == depth - 1)
                return keypos;
        } else {
            size_t n;
            if (*s != '[')
                break;
            s = jsonloc_skip_space(s + 1, e);
            for (n = 0; n < g->index && s < e && *s != ']'; n++) {
                s = jsonloc_skip_space(loc_value_end(s, e), e);
                if (s < e && *s == ',')
                    s = jsonloc_skip_space(s + 1, e);
            }
            if (s >= e || *s == ']')
                break;
        }
        found = s;
    }
    return found;
}

void jsonloc_linecol(const char *text, const char *pos, int *line, int *col)
{
    const char *s;

    *line = 1;
    *col = 1;
    for (s = text; s < pos; s++) {
        if (*s == '\n') {
            ++*line;
            *col = 1;
        } else if (((unsigned char)*s & 0xC0) != 0x80) {
            ++*col;
        }
    }
}

size_t jsonloc_count_values(const char *text, size_t len, size_t stop)
{
    size_t n = 0;
    const char *s = text, *e = text + len;
    while (s < e && n <= stop) {
        char c = *s;
        if (c == '"') {                 /* a string or a key */
            n++;
            for (s++; s < e && *s != '"'; s++)
                if (*s == '\\' && s + 1 < e)
                    s++;
            s++;
        } else if (c == '[' || c == '{') {
            n++;
            s++;
        } else if (c == '-' || (c >= '0' && c <= '9') || c == 't' || c == 'f' ||
                   c == 'n') {
            n++;                        /* a number or a literal, to its end */
            while (s < e && *s != ',' && *s != ']' && *s != '}' && *s != ':' &&
                   *s != ' ' && *s != '\n' && *s != '\t' && *s != '\r' &&
                   *s != '"' && *s != '[' && *s != '{')
                s++;
        } else {
            s++;
        }
    }
    return n;
}
