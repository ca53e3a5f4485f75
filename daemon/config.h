/*
 * config.h -- tesserad's settings: one table of keys drives the config
 * file parser, the command-line flags and the --help text (config.c).
 */
#ifndef TESSERA_CONFIG_H
#define TESSERA_CONFIG_H

#include <limits.h>
#include <stddef.h>
#include <stdint.h>
#include <stdio.h>

#include "proto/limits.h"
#include "render/limits.h"

/* [user NAME] sections: per-user values of the per-user keys (quotas and
 * the fair-share weight); -1 where the section does not set one, and the
 * top-level value applies (quota.c). */
#define CONFIG_MAX_USERS 256
typedef struct config_user {
    char name[PROTO_MAX_USER + 1];
    int fairshare_weight;
    int max_jobs_per_user;
    int max_running_per_user;
    int max_connections_per_user;
    int max_spool_per_user_mib;
    int64_t max_job_samples;
} config_user;

typedef struct config {
    char listen[256];           /* HOST:PORT for TCP, "" for none */
    char socket_path[108];      /* Unix socket path, "" for none */
    char spool[PATH_MAX];       /* spool folder */
    int threads;                /* render workers; 0 = one per core */
    int retention;              /* seconds finished jobs stay fetchable */
    char job_visibility[16];    /* "private", "summary" or "open" */
    char admin_group[64];       /* Unix group of admins, "" for root only */
    int max_connections;
    int max_connections_per_user;
    int connection_reserve;     /* of max_connections, for owners of jobs */
    int output_budget_mib;      /* pending output of all connections */
    int max_jobs;               /* queued + running, whole daemon */
    int max_jobs_per_user;      /* queued + running + blocked, one user */
    int max_running_per_user;   /* running at once, one user; 0: any */
    int max_spool_per_user_mib; /* one user's uploads and images; 0: any */
    int64_t max_job_samples;    /* width x height x spp of one job */
    int fairshare_weight;       /* a user's share (docs/SCHEDULING.md) */
    int fairshare_half_life;    /* seconds for past usage to count half */
    int max_job_output_mib;     /* one job's worst-case image */
    int max_job_time;           /* seconds of rendering, 0: no limit */
    int spool_min_free_mib;     /* the spool's disk keeps this much free */
    int scene_memory_mib;       /* built scenes at once; 0: half the RAM */
    int handshake_timeout;      /* seconds */
    int idle_timeout;           /* seconds */
    int log_level;              /* enum log_level */
    int tile;                   /* default tile side */
    char modbus[256];           /* Modbus TCP HOST:PORT, "" for off */
    int modbus_writes;          /* 1: coils/registers may be written */
    int modbus_max_connections;
    char embree_config[RT_MAX_EMBREE_CONFIG + 1];  /* rtcNewDevice's string */
    config_user users[CONFIG_MAX_USERS];
    int nusers;
    /* who a TCP client is (PROTOCOL.md 5.2, 9.1) */
    unsigned auth;              /* CONFIG_AUTH_* bits: methods TCP accepts */
    char tls_cert[PATH_MAX];    /* PEM chain; with tls_key, TCP is TLS */
    char tls_key[PATH_MAX];     /* PEM private key */
    char users_file[PATH_MAX];  /* token users (tokens.c) */
    char munge_socket[108];     /* munged's socket; "": libmunge's default */
} config;

/* The `auth` key's methods, accepted on TCP (the Unix socket always knows
 * its peer). */
#define CONFIG_AUTH_NONE    1u  /* anonymous: loopback listeners only */
#define CONFIG_AUTH_MUNGE   2u
#define CONFIG_AUTH_TOKEN   4u  /* a bearer token, over TLS only */

/* Fills c with the built-in defaults. */
void config_defaults(config *c);

/* Sets key (underscore or dash spelling) to the text value, checking its
 * type and bounds. Returns 0, or -1 with err saying what was wrong. */
int config_set(config *c, const char *key, const char *value,
               char *err, size_t errlen);

/* Checks what no single key can: auth's none needs a listen address on
 * loopback (or none at all), tls_cert and tls_key come together. Returns
 * 0, or -1 with err saying what (config_load runs it for a file, with the
 * file and line; main.c once more after the command line). */
int config_check(const config *c, char *err, size_t errlen);

/* Whether a listen setting (HOST:PORT) names a loopback address: 127/8,
 * ::1, or "localhost"; names are not resolved. */
int config_listen_is_loopback(const char *listen);

/* "munge, token" for the CONFIG_AUTH_* bits (messages, --print-config). */
void config_auth_text(unsigned auth, char *buf, size_t n);

/* Reads "key = value" lines (# comments, blank lines) from path into c;
 * after a "[user NAME]" line, the per-user keys set NAME's values (and no
 * other key may follow).
 * Errors name the file and line: "tesserad.conf:7: unknown key 'thread'".
 * Returns 0 or -1. */
int config_load(config *c, const char *path, char *err, size_t errlen);

/* config_load on len bytes of text in memory (not NUL-terminated; the
 * caller keeps it); errors call it name as they would call the file. */
int config_parse(config *c, const char *text, size_t len, const char *name,
                 char *err, size_t errlen);

/* Number of keys and the i-th key's name and help (for --help, and to
 * build the command-line options). */
int config_nkeys(void);
const char *config_key_name(int i);
const char *config_key_help(int i);
const char *config_key_arg(int i);

/* Writes every setting as a config file would hold it (for --print-config
 * and for logs). */
void config_dump(const config *c, FILE *f);

#endif
