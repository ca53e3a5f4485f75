/*
 * access.h -- who may see and change which job (PROTOCOL.md 9.2, 9.3):
 * the policy alone, from a user (ident) and a job's owner. It knows no
 * connections and no jobs table; request.c and upload.c ask it.
 */
#ifndef TESSERA_ACCESS_H
#define TESSERA_ACCESS_H

#include <stdint.h>

#include "daemon/ident.h"
#include "proto/proto.h"

/* What a user is shown of a job. */
enum access_view {
    ACCESS_NONE,        /* nothing: the job is NO_SUCH_JOB to them */
    ACCESS_SUMMARY,     /* owner, state, size, progress; no label, scene,
                         * message or image */
    ACCESS_FULL         /* everything, and ATTACH */
};

/* The config's job_visibility: "private", "summary" or "open". */
void access_configure(const char *job_visibility);

/* What who sees of a job of owner. */
enum access_view access_view(const ident *who, const char *owner);

/* Whether who may CANCEL and SET_PRIORITY a job of owner: its owner, or an
 * admin. */
int access_may_change(const ident *who, const char *owner);

/* Whether who may give a job priority prio (above PROTO_MAX_PRIORITY only
 * an admin); -1 with err (PERMISSION) when not. */
int access_priority(const ident *who, int32_t prio, proto_err *err);

/* Withholds what ACCESS_SUMMARY does not show: the label, scene name and
 * message become empty and the record is flagged HIDDEN. */
void access_hide(proto_job_info *info);

#endif
