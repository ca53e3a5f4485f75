/*
 * quota.c -- per-user limits resolved from the config (see quota.h).
 */
#include <pthread.h>
#include <stdatomic.h>
#include <string.h>

#include "daemon/quota.h"

static struct {
    pthread_mutex_t lock;
    quota defaults;
    config_user users[CONFIG_MAX_USERS];
    int nusers;
    atomic_uint gen;
} Q = {.lock = PTHREAD_MUTEX_INITIALIZER,
       .defaults = {.weight = 100, .max_jobs = 64, .max_connections = 32}};

void quota_configure(const config *c)
{
    pthread_mutex_lock(&Q.lock);
    Q.defaults.weight = c->fairshare_weight;
    Q.defaults.max_jobs = c->max_jobs_per_user;
    Q.defaults.max_running = c->max_running_per_user;
    Q.defaults.max_connections = c->max_connections_per_user;
    Q.defaults.max_spool = (uint64_t)c->max_spool_per_user_mib << 20;
    Q.defaults.max_job_samples = c->max_job_samples;
    memcpy(Q.users, c->users, sizeof Q.users);
    Q.nusers = c->nusers;
    atomic_fetch_add(&Q.gen, 1);
    pthread_mutex_unlock(&Q.lock);
}

void quota_get(const char *user, quota *out)
{
    pthread_mutex_lock(&Q.lock);
    *out = Q.defaults;
    for (int i = 0; i < Q.nusers; i++) {
        const config_user *u = &Q.users[i];
        if (strcmp(u->name, user))
            continue;
        if (u->fairshare_weight >= 0)
            out->weight = u->fairshare_weight;
        if (u->max_jobs_per_user >= 0)
            out->max_jobs = u->max_jobs_per_user;
        if (u->max_running_per_user >= 0)
            out->max_running = u->max_running_per_user;
        if (u->max_connections_per_user >= 0)
            out->max_connections = u->max_connections_per_user;
        if (u->max_spool_per_user_mib >= 0)
            out->max_spool = (uint64_t)u->max_spool_per_user_mib << 20;
        if (u->max_job_samples >= 0)
            out->max_job_samples = u->max_job_samples;
        break;
    }
    pthread_mutex_unlock(&Q.lock);
}

unsigned quota_generation(void)
{
    return atomic_load(&Q.gen);
}
