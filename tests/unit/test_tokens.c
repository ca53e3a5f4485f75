/*
 * test_tokens.c -- the token users file and token checks (daemon/tokens.c):
 * tokens look as documented and differ, the file round-trips with mode
 * 0600 and no token in it, bad lines are refused with file:line, a file
 * others may write is refused, a token is found only while its hash is
 * there (the daemon reads the file again when it changes: revoke without
 * a reload), and user names follow their rule.
 */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>
#include <time.h>
#include <unistd.h>

#include "daemon/log.h"
#include "daemon/tokens.h"
#include "tests/test.h"

static char dir[256], path[320];

static int write_text(const char *p, const char *text, mode_t mode)
{
    FILE *f = fopen(p, "w");
    if (!f)
        return -1;
    fputs(text, f);
    fclose(f);
    return chmod(p, mode);
}

TEST(tokens_look_right)
{
    char a[TOKENS_TEXT_LEN + 1], b[TOKENS_TEXT_LEN + 1], err[128];
    CHECK(tokens_generate(a, err, sizeof err) == 0);
    CHECK(tokens_generate(b, err, sizeof err) == 0);
    CHECK(strlen(a) == TOKENS_TEXT_LEN);
    CHECK(strncmp(a, TOKENS_PREFIX, strlen(TOKENS_PREFIX)) == 0);
    CHECK(strspn(a + 4, "ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789-_")
          == TOKENS_TEXT_LEN - 4);
    CHECK(strcmp(a, b) != 0);
    uint8_t h[TOKENS_HASH_BYTES];
    /* SHA-256("abc") */
    static const uint8_t abc[TOKENS_HASH_BYTES] = {
        0xba, 0x78, 0x16, 0xbf, 0x8f, 0x01, 0xcf, 0xea, 0x41, 0x41, 0x40, 0xde, 0x5d, 0xae,
        0x22, 0x23, 0xb0, 0x03, 0x61, 0xa3, 0x96, 0x17, 0x7a, 0x9c, 0xb4, 0x10, 0xff, 0x61,
        0xf2, 0x00, 0x15, 0xad};
    tokens_hash("abc", 3, h);
    CHECK(memcmp(h, abc, sizeof h) == 0);
}

TEST(names)
{
    CHECK(tokens_name_ok("alice"));
    CHECK(tokens_name_ok("Bob.smith-2"));
    CHECK(!tokens_name_ok("2alice"));
    CHECK(!tokens_name_ok("-x"));
    CHECK(!tokens_name_ok("al ice"));
    CHECK(!tokens_name_ok(""));
    CHECK(!tokens_name_ok("anonymous"));
}

TEST(file_round_trip)
{
    tokens_file f, g;
    char err[1024], tok[TOKENS_TEXT_LEN + 1];
    uint8_t h[TOKENS_HASH_BYTES];
    memset(&f, 0, sizeof f);
    memset(&g, 0, sizeof g);
    CHECK(tokens_generate(tok, err, sizeof err) == 0);
    tokens_hash(tok, strlen(tok), h);
    CHECK(tokens_put(&f, "alice", 0, h, 1797652488) == 0);
    CHECK(tokens_put(&f, "root", 1, h, 1797652489) == 0);
    CHECK(tokens_write(path, &f, err, sizeof err) == 0);
    struct stat st;
    CHECK(stat(path, &st) == 0 && (st.st_mode & 0777) == 0600);
    FILE *fp = fopen(path, "r");
    char text[2048] = "";
    size_t n = fp ? fread(text, 1, sizeof text - 1, fp) : 0;
    text[n] = '\0';
    if (fp)
        fclose(fp);
    CHECK(strstr(text, tok) == NULL);
    CHECK_STR_CONTAINS(text, "alice user ");
    CHECK_STR_CONTAINS(text, "root admin ");
    CHECK_STR_CONTAINS(text, "2026-12-19T03:54:48Z");
    int missing = 1;
    CHECK(tokens_read(path, &g, &missing, err, sizeof err) == 0 && !missing);
    CHECK(g.n == 2 && !strcmp(g.users[1].name, "root") && g.users[1].admin);
    CHECK(g.users[0].created == 1797652488 && memcmp(g.users[0].hash, h, sizeof h) == 0);
    tokens_remove(&g, 0);
    CHECK(g.n == 1 && tokens_find(&g, "alice") < 0 && tokens_find(&g, "root") == 0);
    tokens_free(&f);
    tokens_free(&g);
    char none[400];
    snprintf(none, sizeof none, "%s/none", dir);
    CHECK(tokens_read(none, &g, &missing, err, sizeof err) == 0 && missing && g.n == 0);
}

TEST(bad_files)
{
    static const struct { const char *text; const char *err; } cases[] = {
        {"# c\nalice user abc 2026-12-19T03:54:48Z\n", ":2: the hash is not 64 hex digits"},
        {"alice owner 00 x\n", ":1: role 'owner' is neither user nor admin"},
        {"alice user\n", ":1: expected 'NAME ROLE SHA256 CREATED'"},
        {"9lives user 0000000000000000000000000000000000000000000000000000000000000000 "
         "2026-12-19T03:54:48Z\n", ":1: '9lives' is not a token user name"},
        {"a user 0000000000000000000000000000000000000000000000000000000000000000 "
         "yesterday\n", ":1: created 'yesterday' is not a UTC time"},
        {"a user 0000000000000000000000000000000000000000000000000000000000000000 "
         "2026-12-19T03:54:48Z\na admin 0000000000000000000000000000000000000000000000000000000000000000 "
         "2026-12-19T03:54:48Z\n", ":2: a is listed twice"},
    };
    char err[1024];
    tokens_file f;
    memset(&f, 0, sizeof f);
    for (size_t i = 0; i < sizeof cases / sizeof cases[0]; i++) {
        CHECK(write_text(path, cases[i].text, 0600) == 0);
        err[0] = '\0';
        CHECK(tokens_read(path, &f, NULL, err, sizeof err) < 0);
        CHECK_STR_CONTAINS(err, cases[i].err);
        CHECK(f.n == 0);
    }
    CHECK(write_text(path, "# nothing\n", 0620) == 0);
    CHECK(tokens_read(path, &f, NULL, err, sizeof err) < 0);
    CHECK_STR_CONTAINS(err, "writable by group or others (mode 0620)");
}

TEST(check_follows_the_file)
{
    tokens_file f;
    char err[1024], name[PROTO_MAX_USER + 1], a[TOKENS_TEXT_LEN + 1], b[TOKENS_TEXT_LEN + 1];
    uint8_t h[TOKENS_HASH_BYTES];
    int admin = -1;
    memset(&f, 0, sizeof f);
    CHECK(tokens_generate(a, err, sizeof err) == 0);
    CHECK(tokens_generate(b, err, sizeof err) == 0);
    tokens_hash(a, strlen(a), h);
    CHECK(tokens_put(&f, "alice", 0, h, time(NULL)) == 0);
    tokens_hash(b, strlen(b), h);
    CHECK(tokens_put(&f, "bob", 1, h, time(NULL)) == 0);
    CHECK(tokens_write(path, &f, err, sizeof err) == 0);
    tokens_configure(path);
    CHECK(tokens_check((const uint8_t *)a, strlen(a), name, &admin, err, sizeof err) == 1);
    CHECK(!strcmp(name, "alice") && admin == 0);
    CHECK(tokens_check((const uint8_t *)b, strlen(b), name, &admin, err, sizeof err) == 1);
    CHECK(!strcmp(name, "bob") && admin == 1);
    CHECK(tokens_check((const uint8_t *)a, strlen(a) - 1, name, &admin, err, sizeof err) == 0);
    /* revoke alice: a rewrite (a new inode), seen at the next check */
    tokens_remove(&f, 0);
    CHECK(tokens_write(path, &f, err, sizeof err) == 0);
    CHECK(tokens_check((const uint8_t *)a, strlen(a), name, &admin, err, sizeof err) == 0);
    CHECK(tokens_check((const uint8_t *)b, strlen(b), name, &admin, err, sizeof err) == 1);
    /* a broken file refuses every token, and says why */
    CHECK(write_text(path, "garbage\n", 0600) == 0);
    CHECK(tokens_check((const uint8_t *)b, strlen(b), name, &admin, err, sizeof err) < 0);
    CHECK_STR_CONTAINS(err, ":1: expected 'NAME ROLE SHA256 CREATED'");
    /* gone: nobody */
    unlink(path);
    CHECK(tokens_check((const uint8_t *)b, strlen(b), name, &admin, err, sizeof err) == 0);
    tokens_free(&f);
}

int main(void)
{
    snprintf(dir, sizeof dir, "/tmp/tessera-tokens-test.XXXXXX");
    if (!mkdtemp(dir))
        return 2;
    snprintf(path, sizeof path, "%s/users", dir);
    log_init(LOG_LEVEL_ERROR, 0);
    RUN(tokens_look_right);
    RUN(names);
    RUN(file_round_trip);
    RUN(bad_files);
    RUN(check_follows_the_file);
    char cmd[400];
    snprintf(cmd, sizeof cmd, "rm -rf '%s'", dir);
    if (system(cmd) != 0)
        fprintf(stderr, "could not remove %s\n", dir);
    return test_summary("test_tokens");
}
