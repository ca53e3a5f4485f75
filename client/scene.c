/*
 * scene.c -- what a submission uploads: the scene JSON and the binary mesh
 * files its mesh objects name with "file" (scenes/README.md), read
 * relative to the scene's folder and sent as attachments named exactly as
 * the scene spells them.
 *
 * Finding the names needs only a small scanner, not a JSON library: it
 * walks the document, looks at the top-level "objects" array, and in each
 * object whose "type" is "mesh" takes the string value of "file" (escapes
 * decoded). It validates nothing else. A document it cannot follow is not
 * valid JSON, so it is sent without attachments and the server's parser
 * reports the error at its exact line and column -- the scene's single
 * source of truth is the daemon's parser, not this file.
 *
 * Mesh files are opened here and kept open, so the sizes in the manifest
 * and the bytes uploaded come from the same file; they are read in
 * DATA-sized pieces, never loaded whole.
 */
#include <errno.h>
#include <fcntl.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>
#include <sys/statfs.h>
#include <linux/magic.h>
#include <unistd.h>

#include "client/scene.h"

/* Deeper than this is not worth following: the daemon's parser refuses it
 * (jansson's depth limit is 2048) before it looks at any mesh file. */
#define SCAN_MAX_DEPTH  2048

/* Decoded strings longer than this cannot be a type or a file name we can
 * send; they are skipped, not stored. */
#define SCAN_MAX_STR    (PROTO_MAX_NAME * 4)

enum scan_kind { K_ANY, K_TOP, K_OBJECTS, K_OBJECT };

typedef struct found {
    char name[PROTO_MAX_NAME + 1];
    size_t index;               /* objects[index] */
    size_t at;                  /* byte offset of the value, for messages */
} found;

typedef struct scan {
    const uint8_t *doc;
    char type_buf[16];          /* an objects[] element's "type" and "file": */
    char file_buf[SCAN_MAX_STR + 1];    /* such elements do not nest */
    size_t len, pos;
    int depth;
    int syntax;                 /* not JSON we can follow */
    found *names;
    size_t nnames, cap;
    size_t index;               /* of the objects[] element being read */
} scan;

/* A decoded string in a caller's buffer of cap + 1 bytes; a longer one
 * is skipped with too_long set. */
typedef struct sstr {
    char *buf;
    size_t cap, len;
    int too_long;
} sstr;

static int value(scan *sc, enum scan_kind kind);

static void ws(scan *sc)
{
    while (sc->pos < sc->len && (sc->doc[sc->pos] == ' ' || sc->doc[sc->pos] == '\t' ||
                                 sc->doc[sc->pos] == '\n' || sc->doc[sc->pos] == '\r'))
        sc->pos++;
}

static int syntax(scan *sc)
{
    sc->syntax = 1;
    return -1;
}

/* After a member or an element: 1 on ',' (another follows), 0 on close
 * (consumed), -1 on anything else. */
static int next_or_close(scan *sc, char close)
{
    ws(sc);
    if (sc->pos >= sc->len)
        return syntax(sc);
    if (sc->doc[sc->pos] == ',') {
        sc->pos++;
        return 1;
    }
    if (sc->doc[sc->pos] != close)
        return syntax(sc);
    sc->pos++;
    return 0;
}

static void put_utf8(sstr *out, uint32_t cp)
{
    uint8_t b[4];
    size_t n;

    if (cp < 0x80) {
        b[0] = (uint8_t)cp;
        n = 1;
    } else if (cp < 0x800) {
        b[0] = (uint8_t)(0xc0 | cp >> 6);
        b[1] = (uint8_t)(0x80 | (cp & 0x3f));
        n = 2;
    } else if (cp < 0x10000) {
        b[0] = (uint8_t)(0xe0 | cp >> 12);
        b[1] = (uint8_t)(0x80 | (cp >> 6 & 0x3f));
        b[2] = (uint8_t)(0x80 | (cp & 0x3f));
        n = 3;
    } else {
        b[0] = (uint8_t)(0xf0 | cp >> 18);
        b[1] = (uint8_t)(0x80 | (cp >> 12 & 0x3f));
        b[2] = (uint8_t)(0x80 | (cp >> 6 & 0x3f));
        b[3] = (uint8_t)(0x80 | (cp & 0x3f));
        n = 4;
    }
    if (out->len + n > out->cap) {
        out->too_long = 1;
        return;
    }
    memcpy(out->buf + out->len, b, n);
    out->len += n;
    out->buf[out->len] = '\0';
}

static int hex4(scan *sc, uint32_t *v)
{
    *v = 0;
    if (sc->len - sc->pos < 4)
        return syntax(sc);
    for (int i = 0; i < 4; i++) {
        uint8_t ch = sc->doc[sc->pos++];
        *v <<= 4;
        if (ch >= '0' && ch <= '9')
            *v |= (uint32_t)(ch - '0');
        else if (ch >= 'a' && ch <= 'f')
            *v |= (uint32_t)(ch - 'a' + 10);
        else if (ch >= 'A' && ch <= 'F')
            *v |= (uint32_t)(ch - 'A' + 10);
        else
            return syntax(sc);
    }
    return 0;
}

/* A string at pos (the opening quote), decoded into out (NULL: skip). */
static int string(scan *sc, sstr *out)
{
    char none[1];
    sstr dummy = {.buf = none, .cap = 0};

    if (!out)
        out = &dummy;
    out->len = 0;
    out->buf[0] = '\0';
    out->too_long = 0;
    sc->pos++;
    for (;;) {
        if (sc->pos >= sc->len)
            return syntax(sc);
        uint8_t ch = sc->doc[sc->pos++];
        if (ch == '"')
            return 0;
        if (ch < 0x20)
            return syntax(sc);
        if (ch != '\\') {
            if (out->len + 1 > out->cap) {
                out->too_long = 1;
            } else {
                out->buf[out->len++] = (char)ch;
                out->buf[out->len] = '\0';
            }
            continue;
        }
        if (sc->pos >= sc->len)
            return syntax(sc);
        ch = sc->doc[sc->pos++];
        uint32_t cp;
        switch (ch) {
        case '"': case '\\': case '/': cp = ch; break;
        case 'b': cp = '\b'; break;
        case 'f': cp = '\f'; break;
        case 'n': cp = '\n'; break;
        case 'r': cp = '\r'; break;
        case 't': cp = '\t'; break;
        case 'u':
            if (hex4(sc, &cp) < 0)
                return -1;
            if (cp >= 0xd800 && cp <= 0xdbff) {
                uint32_t lo;
                if (sc->len - sc->pos < 2 || sc->doc[sc->pos] != '\\' ||
                    sc->doc[sc->pos + 1] != 'u')
                    return syntax(sc);
                sc->pos += 2;
                if (hex4(sc, &lo) < 0)
                    return -1;
                if (lo < 0xdc00 || lo > 0xdfff)
                    return syntax(sc);
                cp = 0x10000 + ((cp - 0xd800) << 10) + (lo - 0xdc00);
            } else if (cp >= 0xdc00 && cp <= 0xdfff) {
                return syntax(sc);
            }
            break;
        default:
            return syntax(sc);
        }
        if (cp == 0)
            out->too_long = 1;      /* a NUL: no name we could send */
        else
            put_utf8(out, cp);
    }
}

static int literal(scan *sc, const char *word)
{
    size_t n = strlen(word);

    if (sc->len - sc->pos < n || memcmp(sc->doc + sc->pos, word, n) != 0)
        return syntax(sc);
    sc->pos += n;
    return 0;
}

static int number(scan *sc)
{
    size_t start = sc->pos;

    while (sc->pos < sc->len && strchr("0123456789+-.eE", sc->doc[sc->pos]) &&
           sc->doc[sc->pos])
        sc->pos++;
    return sc->pos > start ? 0 : syntax(sc);
}

static int add_name(scan *sc, const sstr *name, size_t at)
{
    for (size_t i = 0; i < sc->nnames; i++)
        if (!strcmp(sc->names[i].name, name->buf))
            return 0;               /* two objects may share a mesh */
    if (sc->nnames == sc->cap) {
        size_t nc = sc->cap ? sc->cap * 2 : 8;
        found *nf = realloc(sc->names, nc * sizeof *nf);
        if (!nf)
            return -1;
        sc->names = nf;
        sc->cap = nc;
    }
    found *f = &sc->names[sc->nnames++];
    memcpy(f->name, name->buf, name->len + 1);
    f->index = sc->index;
    f->at = at;
    return 0;
}

static int object(scan *sc, enum scan_kind kind)
{
    char kbuf[16];              /* long enough for the keys we look for */
    sstr key = {.buf = kbuf, .cap = sizeof kbuf - 1};
    sstr type = {.buf = sc->type_buf, .cap = sizeof sc->type_buf - 1};
    sstr file = {.buf = sc->file_buf, .cap = sizeof sc->file_buf - 1};
    int is_mesh = 0, have_file = 0;
    size_t file_at = 0;

    sc->pos++;
    ws(sc);
    if (sc->pos < sc->len && sc->doc[sc->pos] == '}') {
        sc->pos++;
        return 0;
    }
    for (;;) {
        ws(sc);
        if (sc->pos >= sc->len || sc->doc[sc->pos] != '"')
            return syntax(sc);
        if (string(sc, &key) < 0)
            return -1;
        ws(sc);
        if (sc->pos >= sc->len || sc->doc[sc->pos] != ':')
            return syntax(sc);
        sc->pos++;
        ws(sc);
        int keyed = !key.too_long;
        if (kind == K_OBJECT && keyed && sc->pos < sc->len && sc->doc[sc->pos] == '"' &&
            (!strcmp(key.buf, "type") || !strcmp(key.buf, "file"))) {
            size_t at = sc->pos;
            if (!strcmp(key.buf, "type")) {
                if (string(sc, &type) < 0)
                    return -1;
                is_mesh = !type.too_long && !strcmp(type.buf, "mesh");
            } else {
                if (string(sc, &file) < 0)
                    return -1;
                file_at = at;
                have_file = !file.too_long;
            }
        } else if (value(sc, kind == K_TOP && keyed && !strcmp(key.buf, "objects")
                              ? K_OBJECTS : K_ANY) < 0) {
            return -1;
        }
        int more = next_or_close(sc, '}');
        if (more < 0)
            return -1;
        if (!more)
            break;
    }
    if (kind == K_OBJECT && is_mesh && have_file && file.len > 0)
        return add_name(sc, &file, file_at);
    return 0;
}

static int array(scan *sc, enum scan_kind kind)
{
    size_t i = 0;

    sc->pos++;
    ws(sc);
    if (sc->pos < sc->len && sc->doc[sc->pos] == ']') {
        sc->pos++;
        return 0;
    }
    for (;; i++) {
        if (kind == K_OBJECTS)
            sc->index = i;
        if (value(sc, kind == K_OBJECTS ? K_OBJECT : K_ANY) < 0)
            return -1;
        int more = next_or_close(sc, ']');
        if (more <= 0)
            return more;
    }
}

/* Any value at pos; kind says what the document means it to be. */
static int value(scan *sc, enum scan_kind kind)
{
    int r;

    ws(sc);
    if (sc->pos >= sc->len)
        return syntax(sc);
    if (++sc->depth > SCAN_MAX_DEPTH)
        return syntax(sc);
    switch (sc->doc[sc->pos]) {
    case '{':
        r = object(sc, kind == K_OBJECTS ? K_ANY : kind);
        break;
    case '[':
        r = array(sc, kind == K_OBJECTS ? K_OBJECTS : K_ANY);
        break;
    case '"': r = string(sc, NULL); break;
    case 't': r = literal(sc, "true"); break;
    case 'f': r = literal(sc, "false"); break;
    case 'n': r = literal(sc, "null"); break;
    default:  r = number(sc); break;
    }
    sc->depth--;
    return r;
}

/* "scene.json:12:9" for byte offset at: columns in characters, from 1. */
static void where(char *b, size_t n, const char *path, const uint8_t *doc,
                  size_t at)
{
    unsigned line = 1, col = 1;

    for (size_t i = 0; i < at; i++) {
        if (doc[i] == '\n') {
            line++;
            col = 1;
        } else if ((doc[i] & 0xc0) != 0x80) {
            col++;
        }
    }
    snprintf(b, n, "%s:%u:%u", path, line, col);
}

/* 1 when s is valid UTF-8 without control bytes, 0x7f or backslashes. */
static int clean_text(const char *s)
{
    size_t n = strlen(s), i = 0;

    while (i < n) {
        size_t k = client_utf8_seq((const unsigned char *)s + i, n - i);
        if (k == 0 || (unsigned char)s[i] < 0x20 || s[i] == 0x7f || s[i] == '\\')
            return 0;
        i += k;
    }
    return 1;
}

/*
 * Whether a scene's "file" can travel as an attachment name (PROTOCOL.md
 * 3, kind "path"). 1: yes. 0: no, but the scene is invalid anyway (the
 * renderer refuses absolute names, "..", control characters, backslashes)
 * and the server's parser says so best, so it is not sent. -1: no
 * although the scene is valid; *why says why.
 */
static int name_sendable(const char *s, const char **why)
{
    size_t n = strlen(s);

    if (n == 0 || n > PROTO_MAX_NAME || s[0] == '/' || !clean_text(s))
        return 0;
    for (size_t i = 0; i + 1 < n; i++)
        if (s[i] == '.' && s[i + 1] == '.' && (i == 0 || s[i - 1] == '/') &&
            (i + 2 == n || s[i + 2] == '/'))
            return 0;
    /* the protocol's path rule: no empty and no "." components */
    for (size_t i = 0; i < n; i++) {
        int start = i == 0 || s[i - 1] == '/';
        if (start && (s[i] == '/' ||
                      (s[i] == '.' && (i + 1 == n || s[i + 1] == '/')))) {
            *why = "attachment names may not have empty or \".\" path "
                   "components; write the path plainly (\"meshes/rock.tmsh\")";
            return -1;
        }
    }
    if (s[n - 1] == '/') {
        *why = "names a folder, not a file";
        return -1;
    }
    return 1;
}

static void base_name(char *out, size_t n, const char *path)
{
    const char *b = strrchr(path, '/');

    b = b ? b + 1 : path;
    snprintf(out, n, "%s", b);
    /* a name the protocol cannot carry is left out: the server then calls
     * the scene "scene.json" in its messages */
    if (strlen(b) > PROTO_MAX_NAME || !clean_text(out) || !strcmp(out, ".") ||
        !strcmp(out, ".."))
        out[0] = '\0';
}

static int read_scene(scene_upload *s, const char *path, client_err *e)
{
    int fd = open(path, O_RDONLY | O_CLOEXEC);
    struct stat st;
    size_t cap, got = 0;

    if (fd < 0) {
        client_err_set(e, EX_NOINPUT, "%s: %s", path, strerror(errno));
        return -1;
    }
    if (fstat(fd, &st) < 0 || S_ISDIR(st.st_mode)) {
        client_err_set(e, EX_NOINPUT, "%s: %s", path,
                       S_ISDIR(st.st_mode) ? "is a directory" : strerror(errno));
        goto fail;
    }
    if (st.st_size > (off_t)PROTO_MAX_SCENE_BYTES) {
        client_err_set(e, EX_DATAERR, "%s: expected at most %u bytes of scene "
                       "JSON, got %lld", path, PROTO_MAX_SCENE_BYTES,
                       (long long)st.st_size);
        goto fail;
    }
    /* a pipe or a file that grows: read to the bound, not to st_size */
    cap = st.st_size > 0 ? (size_t)st.st_size + 1 : 65536;
    s->json = malloc(cap);
    if (!s->json) {
        client_err_set(e, EX_OSERR, "out of memory");
        goto fail;
    }
    for (;;) {
        if (got == cap) {
            if (cap > PROTO_MAX_SCENE_BYTES) {
                client_err_set(e, EX_DATAERR, "%s: expected at most %u bytes "
                               "of scene JSON, got more", path,
                               PROTO_MAX_SCENE_BYTES);
                goto fail;
            }
            size_t nc = cap * 2 > (size_t)PROTO_MAX_SCENE_BYTES + 1 ?
                        (size_t)PROTO_MAX_SCENE_BYTES + 1 : cap * 2;
            uint8_t *nb = realloc(s->json, nc);
            if (!nb) {
                client_err_set(e, EX_OSERR, "out of memory");
                goto fail;
            }
            s->json = nb;
            cap = nc;
        }
        ssize_t n = read(fd, s->json + got, cap - got);
        if (n < 0 && errno == EINTR)
            continue;
        if (n < 0) {
            client_err_set(e, EX_NOINPUT, "%s: %s", path, strerror(errno));
            goto fail;
        }
        if (n == 0)
            break;
        got += (size_t)n;
    }
    if (got == 0) {
        client_err_set(e, EX_DATAERR, "%s:1:1: expected a JSON object, got an "
                       "empty file", path);
        goto fail;
    }
    s->json_len = got;
    close(fd);
    return 0;
fail:
    close(fd);
    free(s->json);
    s->json = NULL;
    return -1;
}

static int open_attachment(scene_upload *s, const char *dir, const char *path,
                           const found *f, client_err *e)
{
    char at[4096 + 32], file[4096 + PROTO_MAX_NAME + 2];
    const char *why = NULL;
    scene_attachment *a;
    struct stat st;
    uint64_t total = 0;
    int ok = name_sendable(f->name, &why);

    if (ok == 0)
        return 0;                   /* the server reports the scene's error */
    where(at, sizeof at, path, s->json, f->at);
    if (ok < 0) {
        client_err_set(e, EX_DATAERR, "%s: objects[%zu].file: \"%s\": %s", at,
                       f->index, f->name, why);
        return -1;
    }
    if (s->natt == PROTO_MAX_ATTACHMENTS) {
        client_err_set(e, EX_DATAERR, "%s: objects[%zu].file: expected at most "
                       "%u mesh files in one scene, got more", at, f->index,
                       PROTO_MAX_ATTACHMENTS);
        return -1;
    }
    a = &s->att[s->natt];
    snprintf(file, sizeof file, "%s%s", dir, f->name);
    /* O_NONBLOCK: a FIFO named as a mesh would block the open until some
     * writer came; it is refused below like any file that is not regular */
    a->fd = open(file, O_RDONLY | O_CLOEXEC | O_NONBLOCK | O_NOCTTY);
    if (a->fd < 0) {
        client_err_set(e, EX_NOINPUT, "%s: objects[%zu].file: cannot read %s: %s",
                       at, f->index, file, strerror(errno));
        return -1;
    }
    if (fstat(a->fd, &st) < 0 || !S_ISREG(st.st_mode)) {
        client_err_set(e, EX_NOINPUT, "%s: objects[%zu].file: cannot read %s: %s",
                       at, f->index, file, S_ISREG(st.st_mode) ? strerror(errno)
                       : "not a regular file");
        goto fail;
    }
    if (fcntl(a->fd, F_SETFL, fcntl(a->fd, F_GETFL) & ~O_NONBLOCK) < 0) {
        client_err_set(e, EX_NOINPUT, "%s: objects[%zu].file: %s: %s", at, f->index,
                       file, strerror(errno));
        goto fail;
    }
    if (st.st_size == 0 || (uint64_t)st.st_size > PROTO_MAX_ATTACHMENT_BYTES) {
        client_err_set(e, EX_DATAERR, "%s: objects[%zu].file: %s: expected 1 to "
                       "%llu bytes of mesh, got %lld", at, f->index, file,
                       (unsigned long long)PROTO_MAX_ATTACHMENT_BYTES,
                       (long long)st.st_size);
        goto fail;
    }
    for (uint32_t i = 0; i < s->natt; i++)
        total += s->att[i].size;
    if (total + (uint64_t)st.st_size > PROTO_MAX_UPLOAD_BYTES) {
        client_err_set(e, EX_DATAERR, "%s: objects[%zu].file: the scene's mesh "
                       "files exceed %llu bytes together", at, f->index,
                       (unsigned long long)PROTO_MAX_UPLOAD_BYTES);
        goto fail;
    }
    snprintf(a->name, sizeof a->name, "%s", f->name);
    a->size = (uint64_t)st.st_size;
    s->natt++;
    return 0;
fail:
    close(a->fd);
    a->fd = -1;
    return -1;
}

int scene_load(scene_upload *s, const char *path, client_err *e)
{
    scan sc;
    char *dir = NULL;
    const char *slash = strrchr(path, '/');

    memset(s, 0, sizeof *s);
    memset(&sc, 0, sizeof sc);
    base_name(s->name, sizeof s->name, path);
    if (read_scene(s, path, e) < 0)
        return -1;
    sc.doc = s->json;
    sc.len = s->json_len;
    if (value(&sc, K_TOP) == 0) {
        ws(&sc);
        if (sc.pos != sc.len)
            sc.syntax = 1;
    }
    if (sc.syntax)
        sc.nnames = 0;      /* the daemon's parser says where; send it as is */
    size_t dl = slash ? (size_t)(slash - path) + 1 : 0;
    dir = malloc(dl + 1);
    if (!dir) {
        client_err_set(e, EX_OSERR, "out of memory");
        goto fail;
    }
    memcpy(dir, path, dl);
    dir[dl] = '\0';
    if (dl > 4096) {
        client_err_set(e, EX_NOINPUT, "%s: path too long", path);
        goto fail;
    }
    for (size_t i = 0; i < sc.nnames; i++)
        if (open_attachment(s, dir, path, &sc.names[i], e) < 0)
            goto fail;
    free(dir);
    free(sc.names);
    return 0;
fail:
    free(dir);
    free(sc.names);
    scene_free(s);
    return -1;
}

void scene_free(scene_upload *s)
{
    for (uint32_t i = 0; i < s->natt; i++)
        if (s->att[i].fd >= 0)
            close(s->att[i].fd);
    free(s->json);
    memset(s, 0, sizeof *s);
}

uint64_t scene_upload_size(const scene_upload *s)
{
    uint64_t n = s->json_len;

    for (uint32_t i = 0; i < s->natt; i++)
        n += s->att[i].size;
    return n;
}

int scene_passable(const scene_upload *s)
{
    for (uint32_t i = 0; i < s->natt; i++) {
        struct statfs fs;
        if (fstatfs(s->att[i].fd, &fs) < 0 || fs.f_type == FUSE_SUPER_MAGIC)
            return 0;
    }
    return 1;
}

int scene_read(const scene_upload *s, uint64_t off, uint8_t *buf, size_t n,
               client_err *e)
{
    if (off < s->json_len) {
        size_t k = s->json_len - off < n ? (size_t)(s->json_len - off) : n;
        memcpy(buf, s->json + off, k);
        buf += k;
        n -= k;
        off += k;
    }
    if (n == 0)
        return 0;
    off -= s->json_len;
    for (uint32_t i = 0; i < s->natt && n > 0; i++) {
        const scene_attachment *a = &s->att[i];
        if (off >= a->size) {
            off -= a->size;
            continue;
        }
        while (n > 0 && off < a->size) {
            size_t k = a->size - off < n ? (size_t)(a->size - off) : n;
            ssize_t r = pread(a->fd, buf, k, (off_t)off);
            if (r < 0 && errno == EINTR)
                continue;
            if (r <= 0) {
                client_err_set(e, EX_NOINPUT, "%s: %s", a->name, r < 0 ?
                               strerror(errno) : "the file shrank while uploading");
                return -1;
            }
            buf += r;
            n -= (size_t)r;
            off += (uint64_t)r;
        }
        off = 0;
    }
    if (n > 0) {
        client_err_set(e, EX_SOFTWARE, "upload read past its end");
        return -1;
    }
    return 0;
}
