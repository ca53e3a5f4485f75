/*
 * daemon.h -- what the daemon's files share (not used by the client).
 */
#ifndef TESSERA_DAEMON_H
#define TESSERA_DAEMON_H

#include <sysexits.h>

#include "render/exrio.h"

/* Tile side used when a job or a command does not choose one: 64x64 tiles
 * keep the per-tile scheduling and framing overhead small while a 1080p
 * frame still has ~500 tiles to spread over the workers. */
#define TESSERA_DEFAULT_TILE 64

/* Default EXR compression: RLE is lossless and costs ~0.1 ms per 64x64 half
 * tile, ~5% of the worker time of a 1-spp 1080p render of the 1M-triangle
 * scene (PIZ and ZIP cost ~25% there, for files 2-3x smaller). */
#define TESSERA_DEFAULT_COMPRESSION EXRIO_COMP_RLE

/* `tesserad render`: the one-shot renderer (oneshot.c). */
int oneshot_main(int argc, char **argv);

#endif
