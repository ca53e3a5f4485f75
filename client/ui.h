/*
 * ui.h -- what the user sees of `tessera` besides a command's own output:
 * the output modes (--quiet, --json, --verbose), the "tessera: ..." lines
 * on stderr, the progress bar, and JSON lines on stdout (ui.c).
 *
 * The UI sits just above the client's plumbing (client.h) and calls
 * nothing else of the client: the connection, the stream and the commands
 * call it, never the other way round. Its state (the modes, the bar) is
 * its own, reached only through these functions. One thread.
 */
#ifndef CLIENT_UI_H
#define CLIENT_UI_H

#include <stdint.h>

#include "client/client.h"
#include "proto/proto.h"

/* --- modes ---------------------------------------------------------------- */

enum ui_flag {
    UI_QUIET = 1,       /* -q: nothing but errors on stderr */
    UI_JSON = 2,        /* --json: JSON lines on stdout, no notes */
    UI_VERBOSE = 4      /* -v: also what the connection does (ui_debug) */
};

/* Sets the modes (UI_* bits); main calls it once, before any output. */
void ui_init(int flags);

/* Whether --json, or --quiet, is on. */
int ui_json_mode(void);
int ui_quiet_mode(void);

/* --- messages on stderr, "tessera: ..." -------------------------------------- */

/* Each erases the progress bar first; it comes back on the next update. */

/* Information: unless quiet or json. */
void ui_note(const char *fmt, ...) __attribute__((format(printf, 1, 2)));

/* A warning (reconnecting, waiting for a busy server): unless quiet; also
 * with --json, whose stdout it leaves alone. */
void ui_warn(const char *fmt, ...) __attribute__((format(printf, 1, 2)));

/* An error or a result the user must see: always, also with --quiet. */
void ui_error(const char *fmt, ...) __attribute__((format(printf, 1, 2)));

/* What the connection does (pings, retries): only with --verbose. */
void ui_debug(const char *fmt, ...) __attribute__((format(printf, 1, 2)));

/* Reports a command's failure: e's message on stderr and, with --json, an
 * "error" event (job 0: none). Returns e->status. */
int ui_fail(const client_err *e, uint64_t job);

/* --- the progress of one watched job ------------------------------------- */

/* Picks the display: JSON "progress" events with --json, a bar when stderr
 * is a terminal and not --quiet, else nothing. */
void ui_progress_start(uint64_t job);

/* A PROGRESS frame; received = tiles written here (or UINT32_MAX when the
 * stream carries no tiles). Redraws at most 10 times a second. */
void ui_progress_update(const proto_progress *p, uint32_t received);

/* A tile arrived: redraws the bar when due. */
void ui_progress_tile(uint32_t received, uint32_t total);

/* Time passes without frames: keeps the ETA counting down. */
void ui_progress_tick(void);

/* Draws the last state and ends the bar's line. */
void ui_progress_finish(void);

/* Erases the bar so that something else can be printed on stderr. */
void ui_progress_suspend(void);

/* --- JSON lines on stdout -------------------------------------------------- */

/* Starts an object; with event non-NULL its first member is "event":
 * event. Strings that are not valid UTF-8 get U+FFFD for the bad bytes,
 * so every line parses. */
void ui_json_begin(const char *event);
void ui_json_u64(const char *key, uint64_t v);
void ui_json_i64(const char *key, int64_t v);
void ui_json_bool(const char *key, int v);
void ui_json_str(const char *key, const char *s, size_t len);
void ui_json_cstr(const char *key, const char *s);
void ui_json_null(const char *key);
/* Ends the object with a newline and flushes stdout. */
void ui_json_end(void);

#endif
