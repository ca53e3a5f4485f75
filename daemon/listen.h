/*
 * listen.h -- binding the daemon's TCP listeners (the job port, Modbus).
 */
#ifndef TESSERA_LISTEN_H
#define TESSERA_LISTEN_H

#include <stddef.h>

/*
 * Binds and listens on HOST:PORT ("[::1]:7411" for IPv6; port 0 picks a
 * free one), non-blocking and close-on-exec. `what` names the setting in
 * messages ("listen", "modbus"). When bound is not NULL the address
 * actually bound is written there. Returns the fd, or -1 with err set.
 */
int listen_tcp(const char *spec, const char *what, char *bound, size_t boundlen,
               char *err, size_t errlen);

/* Whether the listening socket fd is bound to a loopback address (so that
 * anonymous clients can only be on this host). 0 for any other, or when
 * the address cannot be read. */
int listen_is_loopback(int fd);

#endif
