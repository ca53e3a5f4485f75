/*
 * modbus_fuzz.c -- a libFuzzer target for the Modbus TCP request framing
 * of daemon/modbus.c, on the bytes one peer sends.
 *
 * The input is a connection's byte stream. It is cut into frames as the
 * server thread cuts it (modbus_srv_frame_size on each 7-byte MBAP header;
 * a bad header ends the connection, a partial frame waits), and each whole
 * request is answered as mb_answer answers it: modbus_srv_refusal decides,
 * then modbus_srv_exception or libmodbus's modbus_reply writes the reply
 * into a socketpair, which this reads back. The stream is played twice,
 * with modbus_writes off and on. Promises checked:
 *  - the reply echoes the transaction and unit ids, its MBAP length counts
 *    its bytes, and it answers the request's function (or its exception);
 *  - a request passed to libmodbus never gets a refusal libmodbus delays
 *    (illegal function or data value: the server thread would sleep); only
 *    an address outside the map may be refused there;
 *  - libmodbus (not instrumented) reads nothing past the request: each
 *    frame is copied to the end of a page followed by an inaccessible one.
 * The job table, the listener and the poll loop are not involved: the
 * stubs below stand in for what modbus.c calls in them.
 *
 * Corpus: tests/fuzz/modbus/ (the request frames -s writes; inputs that
 * found a bug go to regress/). `make fuzz FUZZ_TARGETS=modbus` runs it;
 * build/tests/fuzz_modbus FILE|DIR replays inputs without clang.
 */
#include <string.h>
#include <sys/mman.h>
#include <sys/socket.h>

#include <modbus/modbus.h>

#include "daemon/jobs.h"
#include "daemon/listen.h"
#include "daemon/modbus.h"
#include "tools/fuzz/fuzz.h"

/* --- stand-ins for the daemon around modbus.c (never called here) ---- */

void jobs_counts_get(jobs_counts *c) { memset(c, 0, sizeof *c); }
void jobs_set_paused(int on) { (void)on; }
void jobs_set_draining(int on) { (void)on; }

int listen_tcp(const char *spec, const char *what, char *bound,
               size_t boundlen, char *err, size_t errlen)
{
    snprintf(err, errlen, "%s: no sockets in the fuzz harness", what);
    return -1;
}

/* --- the harness ---------------------------------------------------- */

#define PAGE 4096

static struct {
    int ready;
    modbus_t *ctx;
    modbus_mapping_t *map;
    int sv[2];                  /* sv[0] is the "connection", sv[1] reads */
    uint8_t *page;              /* PAGE bytes, then an inaccessible PAGE */
} H;

static void setup(void)
{
    H.ctx = modbus_new_tcp("127.0.0.1", MODBUS_TCP_DEFAULT_PORT);
    /* the server's map: 2 coils, 3 discrete inputs, 26 input registers */
    H.map = modbus_mapping_new_start_address(0, 2, 0, 3, 0, 0, 0, 26);
    FUZZ_ASSERT(H.ctx && H.map);
    FUZZ_ASSERT(modbus_set_response_timeout(H.ctx, 0, 1) == 0);
    FUZZ_ASSERT(socketpair(AF_UNIX, SOCK_STREAM, 0, H.sv) == 0);
    H.page = mmap(NULL, 2 * PAGE, PROT_READ | PROT_WRITE,
                  MAP_PRIVATE | MAP_ANONYMOUS, -1, 0);
    FUZZ_ASSERT(H.page != MAP_FAILED);
    FUZZ_ASSERT(mprotect(H.page + PAGE, PAGE, PROT_NONE) == 0);
    modbus_set_socket(H.ctx, H.sv[0]);
    H.ready = 1;
}

/* Answers req (len bytes) as mb_answer does and checks the reply. */
static void answer(const uint8_t *req, size_t len, int writes)
{
    uint8_t rsp[512];
    int exc = modbus_srv_refusal(req, len, writes), rc;
    ssize_t n;

    if (exc) {
        uint8_t e[MODBUS_SRV_EXCEPTION_SIZE];
        size_t elen;

        FUZZ_ASSERT(exc == MODBUS_EXCEPTION_ILLEGAL_FUNCTION ||
                    exc == MODBUS_EXCEPTION_ILLEGAL_DATA_VALUE ||
                    exc == MODBUS_EXCEPTION_GATEWAY_TARGET);
        elen = modbus_srv_exception(req, exc, e);
        FUZZ_ASSERT(elen == sizeof e);
        rc = (int)send(H.sv[0], e, elen, MSG_NOSIGNAL);
    } else {
        FUZZ_ASSERT(req[6] == 0 || req[6] == 1 || req[6] == 0xFF);
        FUZZ_ASSERT(writes || (req[7] != MODBUS_FC_WRITE_SINGLE_COIL &&
                               req[7] != MODBUS_FC_WRITE_MULTIPLE_COILS));
        rc = modbus_reply(H.ctx, req, (int)len, H.map);
    }
    FUZZ_ASSERT(rc > 0);        /* the server closes on a reply not sent */
    n = recv(H.sv[1], rsp, sizeof rsp, MSG_DONTWAIT);
    FUZZ_ASSERT(n == rc && n >= 9);
    FUZZ_ASSERT(rsp[0] == req[0] && rsp[1] == req[1]);     /* transaction */
    FUZZ_ASSERT(rsp[2] == 0 && rsp[3] == 0);                /* protocol */
    FUZZ_ASSERT(((size_t)rsp[4] << 8 | rsp[5]) == (size_t)n - 6);
    FUZZ_ASSERT(rsp[6] == req[6]);                          /* unit */
    if (exc) {
        FUZZ_ASSERT(n == 9 && rsp[7] == (req[7] | 0x80) && rsp[8] == exc);
    } else if (rsp[7] & 0x80) {
        FUZZ_ASSERT(n == 9 && rsp[7] == (req[7] | 0x80));
        FUZZ_ASSERT(rsp[8] == MODBUS_EXCEPTION_ILLEGAL_DATA_ADDRESS);
    } else {
        FUZZ_ASSERT(rsp[7] == req[7]);
    }
}

/* Plays the stream as one connection would send it. */
static void play(const uint8_t *data, size_t size, int writes)
{
    size_t off = 0;

    while (size - off >= 7) {
        const char *why = NULL;
        size_t need = modbus_srv_frame_size(data + off, &why);

        if (need == 0) {            /* closed unanswered */
            FUZZ_ASSERT(why && why[0]);
            return;
        }
        FUZZ_ASSERT(need >= 8 && need <= MODBUS_SRV_MAX_FRAME);
        if (size - off < need)      /* a partial frame: waits, times out */
            return;
        memcpy(H.page + PAGE - need, data + off, need);
        answer(H.page + PAGE - need, need, writes);
        off += need;
    }
}

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size)
{
    if (!H.ready)
        setup();
    play(data, size, 0);
    play(data, size, 1);
    return 0;
}

#ifdef FUZZ_MAIN

/* One request: MBAP header (transaction tid, unit 1) + the PDU. */
static int frame(const char *dir, const char *name, uint16_t tid,
                 const uint8_t *pdu, size_t n)
{
    uint8_t b[MODBUS_SRV_MAX_FRAME];

    b[0] = (uint8_t)(tid >> 8);
    b[1] = (uint8_t)tid;
    b[2] = b[3] = 0;
    b[4] = (uint8_t)((n + 1) >> 8);
    b[5] = (uint8_t)(n + 1);
    b[6] = 1;
    memcpy(b + 7, pdu, n);
    return fuzz_write(dir, name, b, 7 + n);
}

int fuzz_seeds(const char *dir)
{
    static const uint8_t rd_coils[] = {0x01, 0, 0, 0, 2};
    static const uint8_t rd_inputs[] = {0x02, 0, 0, 0, 3};
    static const uint8_t rd_regs[] = {0x04, 0, 0, 0, 26};
    static const uint8_t rd_regs_past[] = {0x04, 0, 20, 0, 10};
    static const uint8_t wr_coil[] = {0x05, 0, 0, 0xFF, 0};
    static const uint8_t wr_coils[] = {0x0F, 0, 0, 0, 2, 1, 3};
    static const uint8_t holding[] = {0x03, 0, 0, 0, 1};
    static const uint8_t report_id[] = {0x11};
    uint8_t two[2 * 12];
    int rc = 0;

    rc |= frame(dir, "read-coils", 1, rd_coils, sizeof rd_coils);
    rc |= frame(dir, "read-discrete-inputs", 2, rd_inputs, sizeof rd_inputs);
    rc |= frame(dir, "read-input-registers", 3, rd_regs, sizeof rd_regs);
    rc |= frame(dir, "read-past-the-map", 4, rd_regs_past,
                sizeof rd_regs_past);
    rc |= frame(dir, "write-coil", 5, wr_coil, sizeof wr_coil);
    rc |= frame(dir, "write-coils", 6, wr_coils, sizeof wr_coils);
    rc |= frame(dir, "read-holding", 7, holding, sizeof holding);
    rc |= frame(dir, "report-server-id", 8, report_id, sizeof report_id);
    if (rc)
        return -1;
    /* two pipelined requests in one segment */
    memcpy(two, "\0\x09\0\0\0\x06\x01\x04\0\0\0\x02", 12);
    memcpy(two + 12, "\0\x0a\0\0\0\x06\xff\x01\0\0\0\x01", 12);
    return fuzz_write(dir, "pipelined", two, sizeof two);
}

#endif
