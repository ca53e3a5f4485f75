/*
 * quota.h -- each user's limits and fair-share weight (docs/SCHEDULING.md):
 * the top-level values of the per-user config keys (max_jobs_per_user,
 * max_running_per_user, max_connections_per_user, max_spool_per_user,
 * max_job_samples, fairshare_weight), overridden by that user's
 * [user NAME] section. This is the one place that resolves them; the
 * config table (config.c) is the one place that names them.
 *
 * quota_configure runs on the event loop (start, reload); quota_get may be
 * called from any thread, under any of the daemon's locks (it takes only
 * its own).
 */
#ifndef TESSERA_QUOTA_H
#define TESSERA_QUOTA_H

#include <stdint.h>

#include "daemon/config.h"

typedef struct quota {
    int weight;                 /* fairshare_weight, >= 1 */
    int max_jobs;               /* queued, running or blocked at once */
    int max_running;            /* running at once; 0: no limit */
    int max_connections;
    uint64_t max_spool;         /* bytes of uploads and images; 0: none */
    int64_t max_job_samples;    /* width x height x spp of one job */
} quota;

void quota_configure(const config *c);

/* user's values; *out is the top-level ones for a user with no section. */
void quota_get(const char *user, quota *out);

/* A changes counter: it moves at each quota_configure (for caches). */
unsigned quota_generation(void);

#endif
