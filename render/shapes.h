/*
 * shapes.h -- geometry for the scene parser (internal to render/).
 *
 * shapes.c owns two things: tessellating the primitives of the scene format
 * (plane, box, disc, cylinder, cone, sphere) into triangle meshes in their
 * local frame, and moving a mesh into world space with an affine transform.
 * It knows nothing of JSON, files or limits on the scene as a whole: the
 * caller counts first (shapes_count), checks the limits, then builds.
 */
#ifndef RT_SHAPES_H
#define RT_SHAPES_H

#include <stdint.h>

#include "scene.h"

enum shapes_kind {
    SHAPES_PLANE,       /* size[0] x size[1] in the XY plane, normal +Z */
    SHAPES_BOX,         /* size[0..2], centred at the origin */
    SHAPES_DISC,        /* radius, inner_radius, in the XY plane, normal +Z */
    SHAPES_CYLINDER,    /* radius, zmin..zmax around Z, phimax, caps */
    SHAPES_CONE,        /* radius at z = 0, apex at z = height, phimax, caps */
    SHAPES_SPHERE       /* radius at the origin, cut to zmin..zmax, phimax */
};

/*
 * A primitive in its local frame. The caller has validated it: sizes and
 * radii > 0, 0 <= inner_radius < radius, zmin < zmax (for a sphere within
 * -radius..radius), 0 < phimax <= 360 degrees, 3 <= segments.
 */
typedef struct shapes_spec {
    enum shapes_kind kind;
    float size[3];
    float radius, inner_radius;
    float zmin, zmax;
    float height;
    float phimax;           /* degrees; 360 is a closed turn */
    int caps;               /* cylinder: both ends; cone: the base */
    int segments;           /* steps around a full turn */
} shapes_spec;

/*
 * An affine transform x' = m x + t, with nm the inverse transpose of m (for
 * normals) and det its determinant (nonzero; negative for a mirroring one).
 */
typedef struct shapes_xf {
    double m[3][3];
    double t[3];
    double nm[3][3];
    double det;
} shapes_xf;

/* Stores the vertex and triangle counts that shapes_build will produce. */
void shapes_count(const shapes_spec *s, uint64_t *nverts, uint64_t *ntris);

/*
 * Tessellates s into *m (overwritten) in the local frame: triangles are
 * counter-clockwise seen from outside; curved surfaces get unit vertex
 * normals, purely planar shapes none (face normals). *m owns new memory
 * (free with shapes_mesh_free). Returns 0, or -1 when out of memory.
 */
int shapes_build(const shapes_spec *s, rt_mesh *m);

/*
 * Allocates *m for nverts vertices (plus the padding float Embree reads
 * past the last one, set to 0) and ntris triangles, with a normal array
 * when `normals` is set. The caller checked both counts against the
 * limits. Returns 0, or -1 when out of memory (then *m is zeroed).
 */
int shapes_mesh_alloc(rt_mesh *m, uint64_t nverts, uint64_t ntris,
                      int normals);

/* Frees the arrays of *m and zeroes it; a zeroed mesh is a no-op. */
void shapes_mesh_free(rt_mesh *m);

/*
 * Moves *m into world space in place: positions by x, normals by x->nm
 * (renormalised), and for a mirroring x (det < 0) every triangle's winding
 * is reversed so it stays counter-clockwise seen from outside. Returns 0,
 * or -1 when a transformed position is not finite or leaves
 * +-RT_MAX_COORD (m is then partly transformed; the caller frees it).
 */
int shapes_transform(rt_mesh *m, const shapes_xf *x);

#endif
