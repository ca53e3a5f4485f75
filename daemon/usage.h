/*
 * usage.h -- USAGE requests (usage.c): who may see whose accounting, and
 * handing the report to the accounting thread. Internal to daemon/; event
 * loop thread only. request.c calls in; the answer comes back through
 * ledger_events_take(), which server.c sends.
 */
#ifndef TESSERA_USAGE_H
#define TESSERA_USAGE_H

#include "daemon/conn.h"

/* Fair share's half-life in seconds, for the decayed usage that reports
 * carry (PROTOCOL.md 7.25); 0 (the default): reports carry none. */
void usage_configure(double half_life_s);

/* Handles a decoded USAGE from c: PERMISSION when c's user may not see
 * what it asks, else the report is queued (or refused with BUSY or
 * INTERNAL, ledger_query). */
void usage_request(conn *c, const proto_msg *m);

#endif
