/*
 * meshfile.h -- the binary mesh file, TSRMESH1 (meshfile.c).
 *
 * The one reader and writer of the layout that scenes/README.md ("Meshes")
 * specifies: the scene parser, tools/mkmesh and the bench/ programs all go
 * through it, so the layout and its bounds (render/limits.h) live here
 * only. It works on bytes in memory and on a FILE the caller opened; it
 * does not open, map or read files itself.
 */
#ifndef RT_MESHFILE_H
#define RT_MESHFILE_H

#include <stddef.h>
#include <stdint.h>
#include <stdio.h>

/* The header: magic, then four little-endian u32: vertex count, triangle
 * count, flags, reserved (0). Positions, normals (with MESHFILE_NORMALS)
 * and indices follow, 12 bytes a vertex or a triangle. */
#define MESHFILE_MAGIC          "TSRMESH1"
#define MESHFILE_MAGIC_BYTES    8
#define MESHFILE_HEADER_BYTES   24
#define MESHFILE_NORMALS        1u      /* flags bit 0: normals follow */

/* Room for any message meshfile_check or meshfile_decode writes. */
#define MESHFILE_ERR_MAX        160

/* What the header announces, once meshfile_check has accepted it. */
typedef struct meshfile_info {
    uint32_t nverts;
    uint32_t ntris;
    int normals;            /* 1: one normal per vertex after the positions */
} meshfile_info;

/* Bytes of a file with these counts (at most ~144 GiB: no overflow). */
uint64_t meshfile_size(uint32_t nverts, uint32_t ntris, int normals);

/*
 * Checks the header of the size bytes at b against the layout and the
 * limits (RT_MAX_MESH_BYTES, RT_MAX_VERTICES, RT_MAX_TRIANGLES) and that
 * the file is exactly as long as its counts say; reads nothing past the
 * header. Returns 0 with *info set, or -1 with a message "expected ...,
 * got ..." (no file name) in err[errlen]. b may be NULL when size is 0.
 */
int meshfile_check(const void *b, size_t size, meshfile_info *info,
                   char *err, size_t errlen);

/*
 * Decodes a file meshfile_check accepted into the caller's arrays: pos
 * and idx of 3 * nverts floats and 3 * ntris indices; nrm of 3 * nverts
 * floats when info->normals (NULL: the normals are checked but not kept).
 * Checks, in this order, that positions are finite, that normals are
 * finite and nonzero, and that every index is < nverts. Returns 0, or -1
 * with a message in err[errlen]; the arrays then hold partial data.
 */
int meshfile_decode(const void *b, const meshfile_info *info, float *pos,
                    float *nrm, uint32_t *idx, char *err, size_t errlen);

/*
 * Writes a whole file to f: the header, pos, nrm when info->normals, idx,
 * little-endian on any host. Writes nothing and fails with EINVAL when the
 * mesh is one meshfile_check or meshfile_decode would refuse. Returns 0,
 * or -1 with errno set; it neither flushes nor closes f.
 */
int meshfile_write(FILE *f, const meshfile_info *info, const float *pos,
                   const float *nrm, const uint32_t *idx);

#endif
