/*
 * log.c -- leveled, line-at-a-time logging to stderr (see log.h), and the
 * audit trail of actions with their structured fields (log_action): native
 * journal entries under systemd, the same fields in brackets on stderr.
 */
#include <errno.h>
#include <inttypes.h>
#include <stdarg.h>
#include <stdatomic.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>
#include <time.h>
#include <unistd.h>

#include <systemd/sd-journal.h>

#include "daemon/log.h"

static atomic_int cur_level = LOG_LEVEL_INFO;
static int use_journal;

void log_init(enum log_level level, int journal)
{
    atomic_store(&cur_level, (int)level);
    use_journal = journal;
}

void log_set_level(enum log_level level) { atomic_store(&cur_level, (int)level); }
enum log_level log_get_level(void) { return (enum log_level)atomic_load(&cur_level); }

int log_level_parse(const char *s)
{
    static const char *names[] = {"error", "warn", "info", "debug"};
    for (int i = 0; i < 4; i++)
        if (!strcmp(s, names[i]))
            return i;
    return -1;
}

static void vlog(enum log_level lv, int with_errno, const char *fmt, va_list ap)
{
    static const int syslog_pri[] = {3, 4, 6, 7};
    static const char *tag[] = {"error", "warn", "info", "debug"};
    char line[2048];
    int n, saved = errno;

    if ((int)lv > atomic_load(&cur_level))
        return;
    if (use_journal) {
        n = snprintf(line, sizeof line, "<%d>", syslog_pri[lv]);
    } else {
        struct timespec ts;
        struct tm tm;
        clock_gettime(CLOCK_REALTIME, &ts);
        gmtime_r(&ts.tv_sec, &tm);
        n = snprintf(line, sizeof line, "%04d-%02d-%02dT%02d:%02d:%02d.%03ldZ %s: ",
                     tm.tm_year + 1900, tm.tm_mon + 1, tm.tm_mday, tm.tm_hour,
                     tm.tm_min, tm.tm_sec, ts.tv_nsec / 1000000, tag[lv]);
    }
    if (n < 0)
        return;
    int m = vsnprintf(line + n, sizeof line - (size_t)n, fmt, ap);
    if (m > 0)
        n = n + m < (int)sizeof line ? n + m : (int)sizeof line - 1;
    if (with_errno && n < (int)sizeof line - 1) {
        m = snprintf(line + n, sizeof line - (size_t)n, ": %s", strerror(saved));
        if (m > 0)
            n = n + m < (int)sizeof line ? n + m : (int)sizeof line - 1;
    }
    if (n >= (int)sizeof line - 1)
        n = (int)sizeof line - 2;
    line[n++] = '\n';
    ssize_t w = write(STDERR_FILENO, line, (size_t)n);
    (void)w;
    errno = saved;
}

void log_action(const char *action, const char *user, uint64_t job,
                const char *fmt, ...)
{
    char msg[1024], job_s[24] = "";
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(msg, sizeof msg, fmt, ap);
    va_end(ap);
    if (job)
        snprintf(job_s, sizeof job_s, "%" PRIu64, job);
    if (atomic_load(&cur_level) < LOG_LEVEL_INFO)
        return;
    /* the journal's own fields; if it cannot take them, the stream (where
     * journald is not running sd_journal_send drops the entry and says 0,
     * so the socket is looked for first) */
    struct stat st;
    if (use_journal && stat("/run/systemd/journal/socket", &st) == 0 &&
        S_ISSOCK(st.st_mode) &&
        sd_journal_send("MESSAGE=%s", msg, "PRIORITY=6", "ACTION=%s", action,
                        "USER=%s", user, job ? "JOB=%s" : NULL, job_s, NULL) == 0)
        return;
    if (job)
        log_info("%s [ACTION=%s USER=%s JOB=%s]", msg, action, user, job_s);
    else
        log_info("%s [ACTION=%s USER=%s]", msg, action, user);
}

#define LOG_FN(name, lv, en) \
    void name(const char *fmt, ...) \
    { va_list ap; va_start(ap, fmt); vlog(lv, en, fmt, ap); va_end(ap); }

LOG_FN(log_warn, LOG_LEVEL_WARN, 1)
LOG_FN(log_warnx, LOG_LEVEL_WARN, 0)
LOG_FN(log_error, LOG_LEVEL_ERROR, 0)
LOG_FN(log_info, LOG_LEVEL_INFO, 0)
LOG_FN(log_debug, LOG_LEVEL_DEBUG, 0)

void fatalx(int status, const char *fmt, ...)
{
    va_list ap;
    va_start(ap, fmt);
    vlog(LOG_LEVEL_ERROR, 0, fmt, ap);
    va_end(ap);
    exit(status);
}
