/*
 * exrio.h -- Tessera's image I/O: tiled OpenEXR files and PNG previews.
 *
 * The renderer hands out float RGBA tiles (w*h*4 floats, row-major, linear,
 * alpha included). An EXR file made from them is tiled, single part, single
 * level, channels R,G,B,A of one pixel type, line order RANDOM_Y so tiles may
 * be written in whatever order they finish.
 *
 * Encoding and writing are split so that they can happen in different
 * processes: a worker turns a tile into compressed chunk bytes with an
 * exrio_encoder (no file involved), the bytes travel over the network, and
 * the client stores them untouched with an exrio_writer that declared the
 * same exrio_info. Both sides build the header from exrio_info alone, so
 * equal infos give identical headers.
 *
 * This library (exrio/) links OpenEXRCore and libpng, never Embree; it
 * knows nothing of scenes or sockets. Its one dependency inside Tessera is
 * render/limits.h, for the image and tile bounds it checks (RT_MAX_RESOLUTION,
 * RT_MIN_TILE, RT_MAX_TILE): constants only, and one way -- nothing in
 * render/ includes exrio/. Every function that can fail returns 0 / -1 (or
 * NULL) and writes a message that names the file and tile into err (errlen
 * bytes, may be 0 when err is NULL).
 */
#ifndef EXRIO_H
#define EXRIO_H

#include <stddef.h>
#include <stdint.h>

/* Pixel types: the same values as OpenEXR's exr_pixel_type_t. */
#define EXRIO_HALF  1
#define EXRIO_FLOAT 2

/* Compressions: the same values as OpenEXR's exr_compression_t, so they can
 * go on the wire as they are. DWAA (8) and DWAB (9) exist in the format but
 * OpenEXRCore 3.1.5 can neither write nor read them. */
#define EXRIO_COMP_NONE  0
#define EXRIO_COMP_RLE   1
#define EXRIO_COMP_ZIPS  2
#define EXRIO_COMP_ZIP   3
#define EXRIO_COMP_PIZ   4
#define EXRIO_COMP_PXR24 5
#define EXRIO_COMP_B44   6
#define EXRIO_COMP_B44A  7

/* What both ends must agree on to produce the same file. */
typedef struct exrio_info {
    int width, height;   /* data window (0,0)-(width-1,height-1), display the same */
    int tile_w, tile_h;  /* tile size; 0 only in what exrio_read fills for scanline files */
    int pixel_type;      /* EXRIO_HALF or EXRIO_FLOAT */
    int compression;     /* EXRIO_COMP_* */
} exrio_info;

/*
 * Checks an info that is to be encoded or written: sides within
 * 1..RT_MAX_RESOLUTION, tile sides within RT_MIN_TILE..RT_MAX_TILE, a known
 * pixel type and a writable compression. Returns 0, or -1 with a message
 * such as "tile_w 4 out of range 8..1024".
 */
int exrio_info_check(const exrio_info *info, char *err, size_t errlen);

/* "none", "rle", "zips", "zip", "piz", "pxr24", "b44", "b44a" (any case)
 * -> EXRIO_COMP_*, or -1 for an unknown or unwritable name. */
int exrio_compression_parse(const char *name);

/* EXRIO_COMP_* -> its lower-case name; "dwaa"/"dwab" for 8/9 (readable in
 * messages); "unknown" for anything else. Never NULL. */
const char *exrio_compression_name(int compression);

/* Tiles across and down (the last ones may be clipped). */
int exrio_tiles_x(const exrio_info *info);
int exrio_tiles_y(const exrio_info *info);

/* The pixel rectangle of tile (tx,ty), clipped at the right and bottom edges.
 * tx, ty must be in range (asserted). */
void exrio_tile_rect(const exrio_info *info, int tx, int ty,
                     int *x0, int *y0, int *w, int *h);

/* Bytes of tile (tx,ty) when stored uncompressed; an encoded chunk is never
 * larger, and exrio_writer_put refuses one that is. */
size_t exrio_tile_raw_bytes(const exrio_info *info, int tx, int ty);

/* The largest file (and the most tile bytes in a spool) an image of info
 * can take: every chunk stored raw, plus chunk heads, the offset table and
 * the header. */
uint64_t exrio_worst_bytes(const exrio_info *info);

/*
 * Turns tiles into the chunk bytes an EXR file stores. Owns an OpenEXR
 * context whose output is discarded, so encoding touches no file. Use one
 * encoder per thread: an encoder is not thread-safe itself, but any number
 * of encoders may run at once.
 */
typedef struct exrio_encoder exrio_encoder;

/* info is copied and checked (exrio_info_check). Returns NULL on failure
 * with err set. Free with exrio_encoder_free. */
exrio_encoder *exrio_encoder_new(const exrio_info *info, char *err, size_t errlen);

/*
 * Encodes tile (tx,ty) from rgba: exactly that tile's clipped size
 * (exrio_tile_rect), w*h*4 floats, row-major. On success *out points at
 * *outlen bytes inside the encoder, valid until its next call or its free.
 * A chunk that compression would not make smaller is stored raw, which is
 * how every EXR reader tells a raw chunk from a compressed one.
 */
int exrio_encode_tile(exrio_encoder *enc, int tx, int ty, const float *rgba,
                      const uint8_t **out, size_t *outlen,
                      char *err, size_t errlen);

/* Frees the encoder and its buffers. NULL is a no-op. */
void exrio_encoder_free(exrio_encoder *enc);

/*
 * Half chunks are packed with F16C where the CPU has it (AVX and F16C,
 * chosen at run time) and with a scalar converter elsewhere; both give the
 * same bytes. The environment variable TESSERA_EXRIO_NARROW=1 (read at the
 * first encode) or exrio_set_narrow(1) forces the scalar path, so the
 * narrow path can be run, and compared, on a CPU that has the wide one.
 * exrio_half_path names the one in use: "f16c" or "scalar".
 */
void exrio_set_narrow(int on);
const char *exrio_half_path(void);

/*
 * Stores encoded chunks in a file, in any order. The caller serialises calls
 * on one writer.
 */
typedef struct exrio_writer exrio_writer;

/* Creates (or truncates) path and writes the header for info (checked).
 * Returns NULL on failure with err set. The writer owns the open file until
 * exrio_writer_finish or exrio_writer_abort. */
exrio_writer *exrio_writer_open(const char *path, const exrio_info *info,
                                char *err, size_t errlen);

/*
 * Appends the chunk bytes of tile (tx,ty), as exrio_encode_tile produced
 * them for an identical info. Each tile exactly once: an out-of-range tile,
 * a tile written twice, an empty chunk or one larger than the raw tile is
 * refused ("out.exr: tile (3,4) written twice") and leaves the writer as it
 * was, so the caller may go on or abort.
 */
int exrio_writer_put(exrio_writer *w, int tx, int ty, const uint8_t *chunk,
                     size_t len, char *err, size_t errlen);

/*
 * Requires every tile to have been put, writes the chunk offset table and
 * closes the file. Always consumes the writer: on failure (a missing tile,
 * an I/O error) the file is removed, -1 returned and err says why.
 */
int exrio_writer_finish(exrio_writer *w, char *err, size_t errlen);

/* Closes and frees the writer and removes its file. NULL is a no-op. */
void exrio_writer_abort(exrio_writer *w);

/*
 * Reads a whole EXR file, tiled or scanline (part 0, level 0), into float
 * RGBA. Channels are mapped by name ("R", "G", "B", "A"); a missing colour
 * channel reads as 0 and a missing "A" as 1; other channels are ignored; at
 * least one of the four must exist. Fills info from the file: width and
 * height of the data window (whose origin may be anywhere), tile size (0 for
 * scanline files), pixel type (FLOAT if any used channel is float, else
 * HALF) and compression. On success *rgba is malloc'd width*height*4 floats
 * owned by the caller. Refuses images larger than RT_MAX_RESOLUTION a side,
 * deep data, subsampled or UINT colour channels, DWAA/DWAB. A chunk as large
 * as its raw data is read as raw, as the format says (OpenEXRCore 3.1.5's
 * own B44 decoder garbles those; other Core 3.1.5 readers may too).
 */
int exrio_read(const char *path, exrio_info *info, float **rgba,
               char *err, size_t errlen);

/*
 * Writes an 8-bit sRGB PNG (RGB, alpha dropped) of a width*height float
 * RGBA image: each colour is clamped to [0,1] (NaN -> 0), then the exact
 * sRGB transfer curve is applied and the result rounded. Overwrites path.
 */
int preview_write_png(const char *path, int width, int height,
                      const float *rgba, char *err, size_t errlen);

#endif
