/*
 * log.h -- the daemon's logging: one line per event on stderr, with a level
 * prefix journald understands ("<3>" ... "<7>") when running under systemd,
 * a timestamp otherwise. Thread-safe (one write(2) per line).
 */
#ifndef TESSERA_LOG_H
#define TESSERA_LOG_H

#include <stdint.h>

enum log_level { LOG_LEVEL_ERROR, LOG_LEVEL_WARN, LOG_LEVEL_INFO, LOG_LEVEL_DEBUG };

/* Sets the threshold and the prefix style (journal: 1 for sd-daemon
 * "<N>" prefixes, 0 for timestamps). */
void log_init(enum log_level level, int journal);
void log_set_level(enum log_level level);
enum log_level log_get_level(void);
/* "error", "warn", "info", "debug" -> level, or -1. */
int log_level_parse(const char *s);

/* log_warn appends ": strerror(errno)"; log_warnx does not. */
void log_warn(const char *fmt, ...) __attribute__((format(printf, 1, 2)));
void log_warnx(const char *fmt, ...) __attribute__((format(printf, 1, 2)));
void log_error(const char *fmt, ...) __attribute__((format(printf, 1, 2)));
void log_info(const char *fmt, ...) __attribute__((format(printf, 1, 2)));
void log_debug(const char *fmt, ...) __attribute__((format(printf, 1, 2)));
/* A state-changing action and who did it, at info: a journal entry with
 * the fields ACTION=, USER= and (job != 0) JOB= under systemd; on stderr
 * the message followed by " [ACTION=a USER=u JOB=n]". action and user are
 * words without spaces (user names are checked: ident_name_ok). */
void log_action(const char *action, const char *user, uint64_t job,
                const char *fmt, ...) __attribute__((format(printf, 4, 5)));

/* For start-up only: logs and exits with status. */
void fatalx(int status, const char *fmt, ...)
    __attribute__((format(printf, 2, 3), noreturn));

#endif
