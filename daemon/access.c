/*
 * access.c -- the job visibility and change rules (see access.h).
 */
#include <string.h>

#include "daemon/access.h"

static struct {
    enum access_view others;    /* what users see of others' jobs */
} A = {.others = ACCESS_SUMMARY};

void access_configure(const char *job_visibility)
{
    if (!strcmp(job_visibility, "private"))
        A.others = ACCESS_NONE;
    else if (!strcmp(job_visibility, "open"))
        A.others = ACCESS_FULL;
    else
        A.others = ACCESS_SUMMARY;
}

static int owns(const ident *who, const char *owner)
{
    return who->user[0] && !strcmp(who->user, owner);
}

enum access_view access_view(const ident *who, const char *owner)
{
    if (who->admin || owns(who, owner))
        return ACCESS_FULL;
    return A.others;
}

int access_may_change(const ident *who, const char *owner)
{
    return who->admin || owns(who, owner);
}

int access_priority(const ident *who, int32_t prio, proto_err *err)
{
    if (prio <= PROTO_MAX_PRIORITY || who->admin)
        return 0;
    proto_err_set(err, PROTO_E_PERMISSION, "priorities above %d are for admins; "
                  "%s may choose %d to %d", PROTO_MAX_PRIORITY, who->user,
                  PROTO_MIN_PRIORITY, PROTO_MAX_PRIORITY);
    return -1;
}

void access_hide(proto_job_info *info)
{
    info->label = proto_str_from("");
    info->scene_name = proto_str_from("");
    info->message = proto_str_from("");
    info->flags |= PROTO_JOB_HIDDEN;
}
