/*
 * limits.h -- every bound the renderer puts on a scene, in one place.
 *
 * A scene may come from an untrusted peer (the daemon accepts them over the
 * network), so each of these is checked while parsing, before anything of
 * that size is allocated. Each limit says why it has the value it has.
 */
#ifndef RT_LIMITS_H
#define RT_LIMITS_H

/* Scene JSON text: 64 MiB holds ~1M inline triangles; larger meshes belong
 * in binary attachments. */
#define RT_MAX_SCENE_BYTES      (64u * 1024u * 1024u)

/* Values in the scene JSON (numbers, strings, keys, arrays, objects),
 * counted in the text before it is parsed: each becomes a node of ~40-70
 * bytes in the parser's tree, so 64 MiB of inline numbers would take 2 GiB
 * to check. 2M values (~100 MiB) hold ~300k inline triangles; larger meshes
 * belong in binary mesh files. */
#define RT_MAX_JSON_VALUES      (2u * 1000u * 1000u)

/* One binary mesh attachment: 16M triangles with normals is ~600 MiB of
 * float data; 1 GiB leaves room and still fits a lab host's memory. */
#define RT_MAX_MESH_BYTES       (1024ull * 1024u * 1024u)

/* Triangles over the whole scene, after tessellation: 16M triangles keep the
 * Embree BVH (~100 bytes per triangle) under ~2 GiB. */
#define RT_MAX_TRIANGLES        (16u * 1024u * 1024u)

/* Vertices over the whole scene (same reasoning as triangles). */
#define RT_MAX_VERTICES         (16u * 1024u * 1024u)

/* Image side: 16K is past any display or print use; the float RGBA frame is
 * then 4 GiB at most (16384^2 * 16 bytes), which the one-shot can hold. */
#define RT_MAX_RESOLUTION       16384

/* Samples per pixel: a Whitted tracer converges long before 4096. */
#define RT_MAX_SPP              4096

/* Recursion depth: each level may spawn two rays, so 2^depth rays per
 * sample at worst; 16 is already past any visible contribution. */
#define RT_MAX_DEPTH            16

/* Objects, lights and materials: a hand-written or exported scene of a few
 * thousand entries is plenty; the per-hit light loop is linear in lights. */
#define RT_MAX_OBJECTS          65536
#define RT_MAX_LIGHTS           1024
#define RT_MAX_MATERIALS        65536

/* Tessellation segments for curved primitives (cone, cylinder, disc,
 * partial sphere): 4096 around is far below a pixel at 16K. */
#define RT_MAX_SEGMENTS         4096

/* Coordinates, radii, energies and colors: anything larger in magnitude is a
 * unit mistake and would overflow float products in shading. */
#define RT_MAX_COORD            1e7f
#define RT_MAX_ENERGY           1e9f

/* Specular hardness (Blinn-Phong exponent). */
#define RT_MAX_HARDNESS         1e6f

/* Index of refraction: real materials lie within [1, 4]; allow some slack. */
#define RT_MIN_IOR              0.01f
#define RT_MAX_IOR              10.0f

/* Horizontal field of view in degrees (fov, or lens with sensor_width):
 * below 0.01 the image plane underflows float precision, at 180 its
 * tangent is infinite. */
#define RT_MIN_FOV              0.01
#define RT_MAX_FOV              179.0

/* Tile side for tile rendering and EXR tiles. */
#define RT_MIN_TILE             8
#define RT_MAX_TILE             1024

/* Embree device configuration (--embree-config): a handful of KEY=VALUE
 * settings fit in a few dozen bytes. */
#define RT_MAX_EMBREE_CONFIG    255

/* Attachment name length (binary meshes referenced from the scene). */
#define RT_MAX_NAME             255

#endif
