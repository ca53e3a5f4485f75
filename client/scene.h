/*
 * scene.h -- the scene file and the mesh files it names, as one upload
 * (scene.c).
 */
#ifndef CLIENT_SCENE_H
#define CLIENT_SCENE_H

#include <stddef.h>
#include <stdint.h>

#include "client/client.h"
#include "proto/proto.h"

typedef struct scene_attachment {
    char name[PROTO_MAX_NAME + 1];  /* as the scene spells it */
    int fd;                         /* open for reading */
    uint64_t size;
} scene_attachment;

typedef struct scene_upload {
    char name[PROTO_MAX_NAME + 1];  /* the scene's file name, or "" */
    uint8_t *json;
    size_t json_len;
    uint32_t natt;
    scene_attachment att[PROTO_MAX_ATTACHMENTS];
} scene_upload;

/*
 * Reads the scene at path and opens every mesh file its mesh objects name
 * ("file"), relative to the scene's folder. Errors say where: EX_NOINPUT
 * for a file that cannot be read ("scene.json:12:9: objects[3].file:
 * cannot read "m.tmsh": No such file or directory"), EX_DATAERR for one
 * that cannot be sent (empty, too large, a name with '/'). A scene that is
 * not valid JSON is sent as it is: the server's parser reports it best.
 * On failure s holds nothing (scene_free is still allowed).
 */
int scene_load(scene_upload *s, const char *path, client_err *e);

/* Closes the files and frees the text. Safe on a zeroed struct. */
void scene_free(scene_upload *s);

/* Bytes of the whole upload: the JSON, then each attachment. */
uint64_t scene_upload_size(const scene_upload *s);

/* Whether the server may read s's attachments from its open files (a
 * SUBMIT with FILES): not when one lives on FUSE, which the server
 * refuses. */
int scene_passable(const scene_upload *s);

/* Copies n bytes of the upload from offset off into buf. Returns 0, or -1
 * with e set (EX_NOINPUT: a file shrank or could not be read). */
int scene_read(const scene_upload *s, uint64_t off, uint8_t *buf, size_t n,
               client_err *e);

#endif
