/*
 * upload.h -- a submission arriving on a connection (upload.c): SUBMIT,
 * DATA and SUBMIT_END. Internal to daemon/; event loop thread only.
 */
#ifndef TESSERA_UPLOAD_H
#define TESSERA_UPLOAD_H

#include "daemon/conn.h"

/* The spool that uploads go into. */
void upload_init(spool *sp);

/* SUBMIT (tile: the server's default tile side), DATA and SUBMIT_END. */
void upload_submit(conn *c, const proto_msg *m, int tile);
void upload_data(conn *c, const proto_msg *m);
void upload_end(conn *c, const proto_msg *m);

/* Drops c's upload in progress, if any; c is READY again. */
void upload_reset(conn *c);

/* Whether fd's file lives on FUSE, asked without calling into its file
 * system (whose server is some user's process): from the mount id in
 * /proc/self/fdinfo and the type in /proc/self/mountinfo. -1 when it
 * cannot be told. */
int upload_on_fuse(int fd);

#endif
