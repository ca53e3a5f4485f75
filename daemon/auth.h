/*
 * auth.h -- who a HELLO says it is (auth.c): the method and credentials
 * of a HELLO, the transport it came on and the configured policy give an
 * identity (ident.h) or an AUTH refusal whose message says what this
 * server accepts and how to use it (PROTOCOL.md 5.2, 9.1).
 *
 * Internal to daemon/; event loop thread only. Called by request.c; calls
 * ident.c, tokens.c and libmunge, and nothing of the connection.
 */
#ifndef TESSERA_AUTH_H
#define TESSERA_AUTH_H

#include <stdint.h>

#include "daemon/ident.h"
#include "proto/proto.h"

enum auth_transport {
    AUTH_UNIX,          /* the kernel names the peer (SO_PEERCRED) */
    AUTH_TCP,           /* plain TCP */
    AUTH_TLS            /* TCP with TLS */
};

/* The policy: the CONFIG_AUTH_* methods TCP accepts (config auth), the
 * munged socket ("": libmunge's default) and whether TCP has TLS. */
void auth_configure(unsigned methods, const char *munge_socket, int tls_on);

/*
 * Decides who the client of HELLO h is, on transport t, at the protocol
 * version chosen for it. On the Unix socket *who already holds the peer
 * (conn_identify) and only the method is checked; on TCP *who is filled.
 * Returns 0, or -1 with err set to a fatal AUTH whose message names what
 * this server accepts; the message never holds a credential, so it may
 * be logged.
 *
 * munge credentials are decoded by munged over its local socket. That is
 * one round trip on the event loop, well under a millisecond; libmunge
 * has no timeout to set, and a munged that does not answer holds the
 * call for about 10 s. After such a stall munge is refused at once for
 * AUTH_MUNGE_BACKOFF_S, so a wedged munged costs one stall, not one per
 * client.
 */
int auth_hello(const proto_hello *h, uint16_t version, enum auth_transport t,
               ident *who, proto_err *err);

/* Seconds munge is refused without asking after munged stalled
 * (proto/limits.h). */
#define AUTH_MUNGE_BACKOFF_S    PROTO_MUNGE_BACKOFF_S

#endif
