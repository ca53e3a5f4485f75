/*
 * request.h -- a connection's frames and the requests they carry
 * (request.c). Internal to daemon/; event loop thread only.
 */
#ifndef TESSERA_REQUEST_H
#define TESSERA_REQUEST_H

#include "daemon/conn.h"

/* The default tile side for a SUBMIT that leaves it 0 (config "tile").
 * (The connections one user may hold, max_connections_per_user, come
 * from quota.c, checked again at HELLO once a TCP client's user is
 * known.) */
void request_configure(int tile);

/* Takes every whole frame out of c's receive buffer and handles it; stops
 * early once c is closing. */
void request_input(conn *c);

#endif
