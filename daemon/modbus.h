/*
 * modbus.h -- the Modbus TCP status interface for the lab's monitoring
 * (modbus.c; register map in proto/MODBUS.md).
 *
 * It runs in its own thread with its own sockets: the render path and the
 * job protocol never wait for it, and it only reads snapshots (jobs.h).
 */
#ifndef TESSERA_MODBUS_H
#define TESSERA_MODBUS_H

#include <stddef.h>
#include <stdint.h>

#include "daemon/config.h"

/* --- limits on a Modbus peer (it is unauthenticated) ----------------- */

/* Connections at once whatever modbus_max_connections says (the config
 * table's bound): the poll set and the connection slots are this big. */
#define MODBUS_SRV_MAX_CONNECTIONS 256

/* Largest Modbus TCP frame: the 7-byte MBAP header plus a 253-byte PDU
 * (the MBAP length field, unit id + PDU, is therefore at most 254). */
#define MODBUS_SRV_MAX_FRAME    260

/* Seconds a connection may go without sending a complete request. A
 * poller asks every few seconds; one that stops asking frees its slot. */
#define MODBUS_SRV_IDLE_TIMEOUT_S 60

/* Seconds from the first byte of a request to its last. Real clients send
 * a request in one segment; this only bounds how long a trickling peer
 * holds a slot with a partial frame. */
#define MODBUS_SRV_FRAME_TIMEOUT_S 5

/* --- request framing: pure functions on a peer's bytes (no sockets, no
 * state), what the server thread runs on every request; tools/fuzz/ feeds
 * them arbitrary input */

/* Checks the 7-byte MBAP header at hdr (protocol id 0, length 2..254).
 * Returns the size of the whole frame, header included (8..260), or 0 with
 * *why saying what is wrong: the connection is then closed unanswered. */
size_t modbus_srv_frame_size(const uint8_t *hdr, const char **why);

/* What the whole request req (len bytes, as modbus_srv_frame_size sized
 * it) gets instead of modbus_reply(): 0 when libmodbus may answer it, else
 * the Modbus exception code to send. writes: whether modbus_writes is on. */
int modbus_srv_refusal(const uint8_t *req, size_t len, int writes);

/* An exception reply: the 7-byte MBAP header, the function code | 0x80
 * and the exception code. */
#define MODBUS_SRV_EXCEPTION_SIZE 9

/* Writes into rsp the exception reply with code exc to the request req
 * (at least 8 bytes): transaction and unit ids echoed, the function code
 * with its top bit set. Returns its size, MODBUS_SRV_EXCEPTION_SIZE. */
size_t modbus_srv_exception(const uint8_t *req, int exc, uint8_t *rsp);

/* Starts serving when cfg->modbus is set or listen_fd >= 0 (a socket passed
 * by systemd, already listening; then cfg->modbus is not bound). Returns 0
 * (also when Modbus is off), or -1 with err set. */
int modbus_start(const config *cfg, int listen_fd, char *err, size_t errlen);

/* Applies what a reload may change (writes enabled, connection cap). */
void modbus_reconfigure(const config *cfg);

/* Stops the thread and closes its sockets. Safe when not started. */
void modbus_stop(void);

#endif
