/*
 * backoff.h -- pauses that grow, with jitter, within a time budget
 * (backoff.c): how the client waits before asking a busy or unreachable
 * server again.
 */
#ifndef CLIENT_BACKOFF_H
#define CLIENT_BACKOFF_H

#include <stdint.h>

#include "client/client.h"

#define BACKOFF_FIRST_MS    200     /* the first pause */
#define BACKOFF_MAX_MS      5000    /* pauses double up to this */

typedef struct backoff {
    int64_t end;            /* monotonic ms when the budget is spent */
    int64_t pause;          /* the next pause before jitter */
} backoff;

/* Starts a budget of budget_ms from now (0: no pause at all). */
void backoff_start(backoff *b, int64_t budget_ms);

/*
 * The next pause to take, in ms: BACKOFF_FIRST_MS doubling up to
 * BACKOFF_MAX_MS, each drawn at random from its upper half (so clients
 * turned away together do not come back together), never past the
 * budget's end. 0 when the budget is spent.
 */
int64_t backoff_next(backoff *b);

/* Sleeps ms. Returns 0, or -1 with e set when a signal (SIGINT) ends it. */
int backoff_sleep(int64_t ms, client_err *e);

#endif
