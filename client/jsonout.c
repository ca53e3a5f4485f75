/*
 * jsonout.c -- one JSON object per line on stdout, for --json.
 *
 * Writes straight to stdout, member by member, so nothing is ever
 * truncated; jsonout_end flushes so that a script reading the pipe sees
 * each event as it happens. Strings from the server are valid UTF-8 (the
 * codec checks); strings from the command line or the file system may not
 * be, and their invalid bytes become U+FFFD so the line always parses.
 * Not thread-safe (the client has one thread).
 */
#include <inttypes.h>
#include <stdio.h>
#include <string.h>

#include "client/client.h"

static int first;

static void put_string(const char *str, size_t len)
{
    const unsigned char *s = (const unsigned char *)str;
    size_t i = 0;

    putchar('"');
    while (i < len) {
        unsigned char ch = s[i];
        if (ch == '"' || ch == '\\') {
            putchar('\\');
            putchar(ch);
            i++;
        } else if (ch == '\n') {
            fputs("\\n", stdout);
            i++;
        } else if (ch == '\t') {
            fputs("\\t", stdout);
            i++;
        } else if (ch < 0x20 || ch == 0x7f) {
            printf("\\u%04x", ch);
            i++;
        } else {
            size_t n = client_utf8_seq(s + i, len - i);
            if (n == 0) {
                fputs("\\ufffd", stdout);
                i++;
            } else {
                fwrite(s + i, 1, n, stdout);
                i += n;
            }
        }
    }
    putchar('"');
}

static void key(const char *k)
{
    if (!first)
        putchar(',');
    first = 0;
    put_string(k, strlen(k));
    putchar(':');
}

void jsonout_begin(const char *event)
{
    putchar('{');
    first = 1;
    if (event)
        jsonout_cstr("event", event);
}

void jsonout_u64(const char *k, uint64_t v)
{
    key(k);
    printf("%" PRIu64, v);
}

void jsonout_i64(const char *k, int64_t v)
{
    key(k);
    printf("%" PRId64, v);
}

void jsonout_bool(const char *k, int v)
{
    key(k);
    fputs(v ? "true" : "false", stdout);
}

void jsonout_str(const char *k, const char *s, size_t len)
{
    key(k);
    put_string(s, len);
}

void jsonout_cstr(const char *k, const char *s)
{
    jsonout_str(k, s, strlen(s));
}

void jsonout_end(void)
{
    fputs("}\n", stdout);
    fflush(stdout);
}
