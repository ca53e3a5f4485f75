/*
 * backoff.c -- exponential back-off with jitter, bounded by a budget.
 *
 * Used where the client asks a server again: a BUSY refusal (net.c's
 * busy waiting) and a broken connection (net_open_retry). It only counts
 * time and sleeps; what to say and what to try again is the caller's.
 * The jitter comes from a small generator seeded once from the kernel.
 */
#include <errno.h>
#include <time.h>
#include <unistd.h>

#include "client/backoff.h"

static uint64_t rng;        /* xorshift64 state; 0: not seeded yet */

static uint64_t next_random(void)
{
    if (rng == 0) {
        client_err ignored;
        if (client_random_token(&rng, &ignored) < 0)
            rng = ((uint64_t)getpid() << 32) ^ (uint64_t)client_now_ms() ^ 1;
    }
    rng ^= rng << 13;
    rng ^= rng >> 7;
    rng ^= rng << 17;
    return rng;
}

void backoff_start(backoff *b, int64_t budget_ms)
{
    b->end = client_now_ms() + (budget_ms > 0 ? budget_ms : 0);
    b->pause = BACKOFF_FIRST_MS;
}

int64_t backoff_next(backoff *b)
{
    int64_t left = b->end - client_now_ms();
    int64_t half = b->pause / 2;
    int64_t ms = b->pause - half + (int64_t)(next_random() % (uint64_t)(half + 1));

    if (left <= 0)
        return 0;
    b->pause = b->pause * 2 > BACKOFF_MAX_MS ? BACKOFF_MAX_MS : b->pause * 2;
    return ms < left ? ms : left;
}

int backoff_sleep(int64_t ms, client_err *e)
{
    struct timespec ts = {.tv_sec = ms / 1000, .tv_nsec = (ms % 1000) * 1000000};

    while (nanosleep(&ts, &ts) < 0 && errno == EINTR)
        if (client_interrupted())
            return client_err_interrupted(e);
    return 0;
}
