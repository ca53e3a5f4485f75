/*
 * server.h -- tesserad's network side: listeners, connections and the
 * epoll event loop that drives them (server.c).
 */
#ifndef TESSERA_SERVER_H
#define TESSERA_SERVER_H

#include "daemon/config.h"

/* Rebuilds the configuration (defaults, file, command line) for a reload;
 * returns 0, or -1 with err set. */
typedef int (*server_reload_fn)(config *out, char *err, size_t errlen);

/* Binds the listeners of cfg (TCP and/or Unix socket), recovers the spool,
 * starts the workers, and runs the event loop until SIGTERM or SIGINT.
 * SIGHUP calls reload and applies what can change at run time (limits,
 * log level, retention); a failed reload keeps the running configuration.
 * Returns the process exit status. */
int server_run(const config *cfg, server_reload_fn reload);

#endif
