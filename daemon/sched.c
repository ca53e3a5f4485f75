/*
 * sched.c -- the order of work (jobs_int.h): which job's tile a free
 * worker takes next (fair share across users, docs/SCHEDULING.md), the
 * queue positions shown to users, and the budget of built scenes in memory
 * (scene_memory) with the eviction of idle ones.
 * Every function runs with J.lock held unless it says otherwise.
 */
#include <errno.h>
#include <math.h>
#include <inttypes.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "daemon/jobs_int.h"
#include "daemon/log.h"
#include "daemon/quota.h"
#include "exrio/exrio.h"
#include "render/render.h"

/* What j's built scene takes, estimated at intake (a job from an older
 * spool has no estimate: a small one is assumed). */
uint64_t sched_scene_mem(const job *j)
{
    return j->m.scene_memory ? j->m.scene_memory : (1u << 20);
}

/* Built scenes in memory (or being built), and of those, the ones that
 * may be dropped now (nothing renders them: preempted, or paused). Called
 * with J.lock held. */
uint64_t sched_mem_used(uint64_t *idle)
{
    uint64_t n = 0, i = 0;
    for (job *j = J.head; j; j = j->next)
        if (j->scene || j->loading) {
            n += sched_scene_mem(j);
            if (j->scene && !j->loading && j->ninflight == 0)
                i += sched_scene_mem(j);
        }
    if (idle)
        *idle = i;
    return n;
}

/* Gives j its built scene, and the in-flight map that rendering needs:
 * 0, or -1 (nothing changed) when out of memory. Called with J.lock. */
int sched_give_scene(job *j, rt_scene *s)
{
    if (!j->inflight && !(j->inflight = calloc(j->ntiles, 1)))
        return -1;
    j->scene = s;
    return 0;
}

/* Takes j's scene (and its in-flight map) away once nothing renders it:
 * the scene to free after unlocking, or NULL. Called with J.lock. */
rt_scene *sched_take_scene(job *j)
{
    rt_scene *s = j->scene;
    j->scene = NULL;
    free(j->inflight);
    j->inflight = NULL;
    return s;
}

/* Before j's scene is built: makes room for it within the scene memory
 * budget by dropping the scenes that nothing renders now (jobs preempted
 * by a higher priority, lowest in run order first; they are queued again
 * and build theirs anew when their turn comes), into drop[] (at most
 * ndrop, freed by the caller after unlocking). Returns 0 when j fits, or
 * -1 when it cannot fit beside the scenes being rendered. With J.lock. */
int sched_make_room(job *j, rt_scene **drop, int ndrop, int *ndropped)
{
    *ndropped = 0;
    uint64_t used = sched_mem_used(NULL), need = sched_scene_mem(j);
    while (used + need > J.cfg.scene_memory && *ndropped < ndrop) {
        job *victim = NULL;
        for (job *q = J.head; q; q = q->next)
            if (q != j && q->scene && !q->loading && q->ninflight == 0 &&
                (!victim || q->m.priority < victim->m.priority ||
                 (q->m.priority == victim->m.priority && q->m.id > victim->m.id)))
                victim = q;
        if (!victim)
            break;
        log_info("job %" PRIu64 ": its scene (~%" PRIu64 " MiB) is dropped to "
                 "make room for job %" PRIu64 "'s; it is built again when its "
                 "turn comes", victim->m.id, sched_scene_mem(victim) >> 20, j->m.id);
        used -= sched_scene_mem(victim);
        drop[(*ndropped)++] = sched_take_scene(victim);
        job_stop_clock(victim);
        if (victim->m.state == PROTO_JOB_RUNNING)
            victim->m.state = PROTO_JOB_QUEUED;
        job_changed(victim);
    }
    return used + need > J.cfg.scene_memory ? -1 : 0;
}

/* --- fair share ------------------------------------------------------ */

/*
 * Every user who has had a job since the start has a record: their usage,
 * the render time of their tiles (worker milliseconds) decayed with the
 * half-life fairshare_half_life, seeded at the start from the accounting
 * database. A user's key is that usage, plus an estimate of the tiles they
 * have in flight, divided by their weight (fairshare_weight): the free
 * worker takes a tile of the user with the lowest key. docs/SCHEDULING.md
 * says why and what it does in practice. Records live until jobs_stop.
 */
typedef struct sched_user {
    char name[PROTO_MAX_USER + 1];
    double usage_ms;            /* decayed to at_s */
    double at_s;                /* jobs_mono() when usage_ms was true */
    double tile_ms;             /* recent tile time (moving average) */
    uint32_t inflight;          /* tiles being rendered */
    uint32_t running;           /* scratch of sched_pick: jobs with a scene */
    int weight, max_running;    /* from quota.c, at generation gen */
    unsigned gen;
    double key;                 /* scratch: the fair-share key now */
    struct sched_user *next;
} sched_user;

static struct {
    sched_user *users;
    double half_life_s;
} F = {.half_life_s = 86400};

void sched_configure(int half_life_s)
{
    F.half_life_s = half_life_s > 0 ? half_life_s : 86400;
}

/* name's record, created at first use; NULL when out of memory. */
static sched_user *user_of(const char *name)
{
    for (sched_user *u = F.users; u; u = u->next)
        if (!strcmp(u->name, name))
            return u;
    sched_user *u = calloc(1, sizeof *u);
    if (!u)
        return NULL;
    snprintf(u->name, sizeof u->name, "%s", name);
    u->at_s = jobs_mono();
    u->gen = quota_generation() - 1;
    u->next = F.users;
    F.users = u;
    return u;
}

/* u's usage decayed to now. */
static double usage_now(const sched_user *u, double now)
{
    return u->usage_ms * exp2(-(now - u->at_s) / F.half_life_s);
}

void sched_attach(job *j)
{
    j->user = user_of(j->m.owner);
}

void sched_seed(const char *name, double usage_ms)
{
    sched_user *u = user_of(name);
    if (u)
        u->usage_ms += usage_ms;
}

void sched_tile_begin(job *j)
{
    if (j->user)
        j->user->inflight++;
}

void sched_tile_end(job *j, double ms, int rendered)
{
    sched_user *u = j->user;
    if (!u)
        return;
    u->inflight--;
    if (!rendered)
        return;
    double now = jobs_mono();
    u->usage_ms = usage_now(u, now) + ms;
    u->at_s = now;
    u->tile_ms = u->tile_ms > 0 ? 0.8 * u->tile_ms + 0.2 * ms : ms;
}

void sched_reset(void)
{
    while (F.users) {
        sched_user *u = F.users;
        F.users = u->next;
        free(u);
    }
}

/* Every user's key now, and their weights refreshed after a reload; their
 * running counts zeroed. Whether any user has a max_running_per_user. */
static int compute_keys(void)
{
    int limited = 0;
    double now = jobs_mono();
    unsigned gen = quota_generation();
    for (sched_user *u = F.users; u; u = u->next) {
        if (u->gen != gen) {
            quota q;
            quota_get(u->name, &q);
            u->weight = q.weight > 0 ? q.weight : 1;
            u->max_running = q.max_running;
            u->gen = gen;
        }
        u->key = (usage_now(u, now) + u->inflight * u->tile_ms) / u->weight;
        u->running = 0;
        limited |= u->max_running > 0;
    }
    return limited;
}

static double key_of(const job *j)
{
    return j->user ? j->user->key : 0;
}

/* Whether a goes before b in the run order: jobs an admin raised above
 * the users' range first (by priority), then the user with the lowest
 * fair-share key, then within a user by priority, then submission order.
 * The keys must be fresh (compute_keys). */
static int goes_before(const job *a, const job *b)
{
    int ra = a->m.priority > PROTO_MAX_PRIORITY, rb = b->m.priority > PROTO_MAX_PRIORITY;
    if (ra != rb)
        return ra;
    if (ra && a->m.priority != b->m.priority)
        return a->m.priority > b->m.priority;
    if (!ra && a->user != b->user) {
        double ka = key_of(a), kb = key_of(b);
        if (ka != kb)
            return ka < kb;
    }
    if (a->m.priority != b->m.priority)
        return a->m.priority > b->m.priority;
    return a->m.id < b->m.id;
}

/* Best runnable job and what to do on it; called with J.lock held. */
enum work_kind sched_pick(job **out, uint32_t *tile)
{
    job *best = NULL;
    enum work_kind kind = WORK_NONE;
    uint32_t best_tile = 0;

    *out = NULL;
    *tile = 0;
    if (J.paused)
        return WORK_NONE;
    /* the users' running jobs are counted only when a limit needs them:
     * this runs for every tile */
    if (compute_keys())
        for (job *j = J.head; j; j = j->next)
            if (j->user && job_active(j) && (j->scene || j->loading))
                j->user->running++;
    for (job *j = J.head; j; j = j->next) {
        if (!job_active(j) || j->m.state == PROTO_JOB_BLOCKED)
            continue;
        if (J.draining && j->m.state == PROTO_JOB_QUEUED && !j->scene)
            continue;   /* draining: nothing new starts */
        if (best && !goes_before(j, best))
            continue;
        if (!j->scene) {
            if (j->loading)
                continue;
            if (j->user && j->user->max_running > 0 &&
                j->user->running >= (uint32_t)j->user->max_running)
                continue;   /* the user's running jobs are at their limit */
            best = j;
            kind = WORK_LOAD;
            continue;
        }
        while (j->cursor < j->ntiles &&
               (j->inflight[j->cursor] || spool_tiles_has(j->tiles, j->cursor)))
            j->cursor++;
        if (j->cursor >= j->ntiles)
            continue;       /* the rest is in flight */
        best = j;
        kind = WORK_TILE;
        best_tile = j->cursor;
    }
    *out = best;
    *tile = best_tile;
    return kind;
}

/* Memory-blocked jobs go on, in run order, while they fit beside the
 * scenes being rendered (idle ones can be dropped for them). */
void sched_unblock_memory(void)
{
    pthread_mutex_lock(&J.lock);
    uint64_t idle, busy = sched_mem_used(&idle);
    busy -= idle;
    for (;;) {
        job *best = NULL;
        for (job *j = J.head; j; j = j->next)
            if (j->m.state == PROTO_JOB_BLOCKED && j->blocked == BLOCK_MEMORY &&
                (!best || j->m.priority > best->m.priority ||
                 (j->m.priority == best->m.priority && j->m.id < best->m.id)))
                best = j;
        if (!best || busy + sched_scene_mem(best) > J.cfg.scene_memory)
            break;
        busy += sched_scene_mem(best);
        log_info("job %" PRIu64 ": scene memory is free again; it goes on",
                 best->m.id);
        job_unblock(best);
    }
    pthread_mutex_unlock(&J.lock);
}

/* Position in the run order among queued jobs (1 = next); 0 if not queued.
 * Called with J.lock held. */
uint32_t sched_queue_pos(const job *q)
{
    if (q->m.state != PROTO_JOB_QUEUED)
        return 0;
    compute_keys();
    uint32_t pos = 1;
    for (job *j = J.head; j; j = j->next)
        if (j != q && j->m.state == PROTO_JOB_QUEUED && goes_before(j, q))
            pos++;
    return pos;
}

/* Run order among queued jobs, for the sort in number_queue. */
static int queue_cmp(const void *a, const void *b)
{
    const job *x = *(job *const *)a, *y = *(job *const *)b;
    return goes_before(x, y) ? -1 : goes_before(y, x) ? 1 : 0;
}

/* Sets every job's qpos to its queue_pos in one sort, not one scan of the
 * table per job: a LIST of 1000 queued jobs is not a million comparisons.
 * Returns -1 (qpos unset) when out of memory. Called with J.lock held. */
int sched_number_queue(void)
{
    size_t n = 0, k = 0;
    for (job *j = J.head; j; j = j->next)
        n += j->m.state == PROTO_JOB_QUEUED;
    job **q = malloc((n ? n : 1) * sizeof *q);
    if (!q)
        return -1;
    compute_keys();
    for (job *j = J.head; j; j = j->next) {
        j->qpos = 0;
        if (j->m.state == PROTO_JOB_QUEUED)
            q[k++] = j;
    }
    qsort(q, n, sizeof *q, queue_cmp);
    for (k = 0; k < n; k++)
        q[k]->qpos = (uint32_t)k + 1;
    free(q);
    return 0;
}

/* Active jobs that go before a job of owner with this priority and id;
 * J.lock held. A new job has the highest id so far: pass UINT64_MAX. */
uint32_t sched_ahead(const char *owner, int32_t priority, uint64_t id)
{
    job probe;
    memset(&probe, 0, sizeof probe);
    probe.m.priority = priority;
    probe.m.id = id;
    probe.user = user_of(owner);
    compute_keys();
    uint32_t ahead = 0;
    for (job *q = J.head; q; q = q->next)
        if (job_active(q) && q->m.id != id && goes_before(q, &probe))
            ahead++;
    return ahead;
}
