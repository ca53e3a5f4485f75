"""modbus_client.py PORT COMMAND [ARGS] -- the Modbus side of tests/it/modbus.sh.

Reads and writes go through pymodbus (an independent Modbus client, Debian's
python3-pymodbus; run with /usr/bin/python3); the abuse checks speak raw
Modbus TCP over sockets, since no well-behaved client sends such frames.
The register map is proto/MODBUS.md. Each command exits 0 when every check
held, 1 otherwise, printing one line per failure on stderr.

Commands:
  snapshot              print the decoded map as one JSON object
  match TESSERA [JOB]   the job counts equal `TESSERA --json list`; with
                        JOB, that job is the running one the map names
  refused               writes get exception 1 (illegal function), change nothing
  write COIL 0|1        write one coil (0 paused, 1 draining); must succeed
  step                  resume and pause again at once (coil 0 = 0, then 1):
                        the workers take a tile or so in between
  expect-state N        the daemon state register is N
  expect-paused         waits until no worker is busy (the tiles being
                        rendered finish), then: paused, and a job running
                        (started, tiles left) with no worker on it
  abuse                 malformed, unknown and trickled frames
  cap N                 100 connections at once: N are served, the rest closed
  slow [PID]            a client trickles a request a byte at a time, and
                        before each byte another client's read is answered;
                        a frame stalled after 3 bytes is closed no sooner than
                        5 s after its first byte. With PID, the daemon's
                        queue (held, a job waiting) is released (SIGUSR2) once
                        both are mid-frame, and it goes on until the job ends.

Timeouts here are hang guards (20 s and more), never what is measured.
"""
import json
import os
import signal
import socket
import struct
import subprocess
import sys
import time

from pymodbus.client import ModbusTcpClient

HOST = "127.0.0.1"
PORT = int(sys.argv[1])
FAILURES = []
NREGS = 26
GUARD = 20.0        # seconds: a hang guard, not a measurement


def fail(msg):
    FAILURES.append(msg)
    print("FAIL: " + msg, file=sys.stderr)


def u32(r, i):
    return r[i] << 16 | r[i + 1]


def client():
    c = ModbusTcpClient(HOST, port=PORT, timeout=GUARD)
    if not c.connect():
        raise SystemExit("cannot connect to the Modbus port %d" % PORT)
    return c


def snapshot(c):
    rr = c.read_input_registers(0, NREGS, slave=255)
    if rr.isError():
        raise SystemExit("reading the input registers: %s" % rr)
    r = rr.registers
    co = c.read_coils(0, 2, slave=1)
    di = c.read_discrete_inputs(0, 3, slave=0)
    if co.isError() or di.isError():
        raise SystemExit("reading coils / discrete inputs: %s %s" % (co, di))
    return {
        "version": r[0], "state": r[1], "workers": r[2], "busy": r[3],
        "queued": r[4], "running": r[5], "done": u32(r, 6), "failed": u32(r, 8),
        "cancelled": u32(r, 10), "tiles": u32(r, 12), "rays_per_s": u32(r, 14),
        "job": u32(r, 16), "permille": r[18], "uptime": u32(r, 19),
        "spool_permille": r[21], "spool_used_mib": u32(r, 22),
        "spool_avail_mib": u32(r, 24),
        "coil_paused": int(co.bits[0]), "coil_draining": int(co.bits[1]),
        "in_paused": int(di.bits[0]), "in_draining": int(di.bits[1]),
        "in_writes": int(di.bits[2]),
    }


STATES = ("queued", "running", "done", "failed", "cancelled")


def cmd_match(tessera, want_job=None):
    c = client()
    for _ in range(20):
        a = snapshot(c)
        out = subprocess.run([tessera, "--json", "list"], capture_output=True,
                             text=True, check=True).stdout
        jobs = [json.loads(l) for l in out.splitlines() if l.strip()]
        b = snapshot(c)
        want = {s: sum(1 for j in jobs if j["state"] == s) for s in STATES}
        if all(a[s] == b[s] == want[s] for s in STATES):
            break
        time.sleep(0.05)        # a job changed state in between: again
    else:
        fail("modbus %s, list %s" % ({s: b[s] for s in STATES}, want))
        return
    if a["version"] != 1:
        fail("map version %d" % a["version"])
    if a["uptime"] > 3600:
        fail("uptime %d" % a["uptime"])
    if not 0 < a["spool_permille"] <= 1000 or a["spool_avail_mib"] == 0:
        fail("spool use %d per mille, %d MiB free" % (a["spool_permille"],
                                                      a["spool_avail_mib"]))
    running = [j for j in jobs if j["state"] == "running"]
    if want_job is not None and [j["job"] for j in running[:1]] != [want_job]:
        fail("job %d is not the running one: %s" % (want_job, running))
    if running:
        j = running[0]
        if a["job"] != j["job"]:
            fail("running job %d, list says %d" % (a["job"], j["job"]))
        pm = 1000 * j["tiles_done"] // j["tiles_total"]
        if abs(a["permille"] - pm) > 300:
            fail("progress %d per mille, list says %d" % (a["permille"], pm))
        if a["busy"] < 1 and a["state"] != 2:
            # (paused, the running job's tiles wait and no worker is busy)
            fail("a job runs but no worker is busy")
    elif a["job"] != 0 or a["permille"] != 0:
        fail("no job runs but job %d at %d per mille" % (a["job"], a["permille"]))
    print(json.dumps(a))


def cmd_refused():
    c = client()
    b = snapshot(c)
    # writes that would change both coils (whatever they are now)
    for what, rr in (("write coil", c.write_coil(0, not b["coil_paused"], slave=1)),
                     ("write coils", c.write_coils(
                         0, [not b["coil_paused"], not b["coil_draining"]],
                         slave=1))):
        if not rr.isError() or getattr(rr, "exception_code", None) != 1:
            fail("%s: %s, expected exception 1" % (what, rr))
    s = snapshot(c)
    keys = ("coil_paused", "coil_draining", "in_paused", "in_draining", "state")
    if any(s[k] != b[k] for k in keys) or s["in_writes"]:
        fail("refused writes changed something: %s, before %s"
             % ({k: s[k] for k in keys + ("in_writes",)},
                {k: b[k] for k in keys}))


def cmd_write(coil, value):
    c = client()
    rr = c.write_coil(coil, bool(value), slave=255)
    if rr.isError():
        fail("write coil %d = %d: %s" % (coil, value, rr))
        return
    s = snapshot(c)
    key = "coil_paused" if coil == 0 else "coil_draining"
    if s[key] != value or not s["in_writes"]:
        fail("after writing coil %d = %d: %s" % (coil, value, s))


def cmd_step():
    c = client()
    for v in (0, 1):
        rr = c.write_coil(0, bool(v), slave=255)
        if rr.isError():
            fail("step: write coil 0 = %d: %s" % (v, rr))
            return


def cmd_expect_paused():
    """With one worker and a running job that has tiles left, a worker is
    busy at every snapshot unless the queue is paused: it takes the next
    tile under the same lock it gives the last one back. So busy = 0 with
    such a job is the pause taking effect, not a moment between tiles."""
    c = client()
    deadline = time.monotonic() + GUARD
    while True:
        s = snapshot(c)
        if s["busy"] == 0 or time.monotonic() > deadline:
            break
        time.sleep(0.02)
    if s["busy"] != 0:
        fail("a worker is still busy %d s after the pause: %s" % (GUARD, s))
    if s["state"] != 2 or not s["coil_paused"]:
        fail("not paused: %s" % s)
    if s["running"] < 1 or not 0 < s["permille"] < 1000:
        fail("no job part way to show the pause on: %s" % s)
    print(json.dumps(s))


def cmd_expect_state(n):
    s = snapshot(client())
    if s["state"] != n:
        fail("state %d, expected %d" % (s["state"], n))


# --- raw Modbus TCP -------------------------------------------------------

def frame(tid, fc, data=b"", unit=0xFF, proto=0, length=None):
    pdu = bytes([fc]) + data
    n = len(pdu) + 1 if length is None else length
    return struct.pack(">HHHB", tid, proto, n, unit) + pdu


def read_ir(tid, addr=0, count=NREGS, unit=0xFF):
    return frame(tid, 4, struct.pack(">HH", addr, count), unit=unit)


def connect():
    s = socket.create_connection((HOST, PORT), timeout=GUARD)
    s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
    return s


def recv_exact(s, n):
    b = b""
    while len(b) < n:
        chunk = s.recv(n - len(b))
        if not chunk:
            return None
        b += chunk
    return b


def reply(s):
    """(tid, unit, pdu, raw) of the next reply, or None when closed."""
    try:
        h = recv_exact(s, 7)
        if h is None:
            return None
        tid, proto, n, unit = struct.unpack(">HHHB", h)
        body = recv_exact(s, n - 1)
    except (ConnectionResetError, socket.timeout):
        return None
    if body is None or proto != 0:
        return None
    return tid, unit, body, h + body


def is_closed(s, within):
    s.settimeout(within)
    try:
        return s.recv(1) == b""
    except ConnectionResetError:
        return True
    except socket.timeout:
        return False


def expect_exception(name, req, fc, code, unit=None):
    # libmodbus alone would answer after its 0.5 s timeout: the fastest of
    # up to 5 tries must beat 0.25 s (a loaded machine can slow one reply,
    # not make a delayed one fast)
    dt = None
    for _ in range(5):
        s = connect()
        t0 = time.monotonic()
        s.sendall(req)
        r = reply(s)
        t = time.monotonic() - t0
        s.close()
        if r is None:
            fail("%s: no reply" % name)
            return
        dt = t if dt is None else min(dt, t)
        if dt <= 0.25:
            break
    want = bytes([fc | 0x80, code])
    if r[2] != want:
        fail("%s: reply %s, expected %s" % (name, r[2].hex(), want.hex()))
    if b"LMB" in r[3] or b"3.1" in r[3]:
        fail("%s: the reply names the library" % name)
    if unit is not None and r[1] != unit:
        fail("%s: unit %d in the reply" % (name, r[1]))
    if dt > 0.25:
        fail("%s: the exception took %.2f s at best of 5" % (name, dt))


def expect_closed(name, data):
    s = connect()
    s.sendall(data)
    if not is_closed(s, GUARD):
        fail("%s: the connection stays open" % name)
    s.close()


def expect_answer(s, tid, name):
    r = reply(s)
    if r is None:
        fail("%s: no answer" % name)
        return False
    if r[0] != tid or r[2][0] != 4 or r[2][1] != 2 * NREGS or r[2][2:4] != b"\x00\x01":
        fail("%s: bad answer %s (tid %d)" % (name, r[2][:6].hex(), r[0]))
        return False
    return True


def cmd_abuse():
    ill_fn = 1
    expect_exception("0x11 report server id", frame(1, 0x11), 0x11, ill_fn)
    expect_exception("0x2b device identification",
                     frame(2, 0x2B, b"\x0e\x01\x00"), 0x2B, ill_fn)
    expect_exception("0x03 holding registers", frame(3, 3, b"\x00\x00\x00\x01"),
                     3, ill_fn)
    expect_exception("0x07 exception status", frame(4, 7), 7, ill_fn)
    expect_exception("0x08 diagnostics", frame(5, 8, b"\x00\x00\x12\x34"), 8, ill_fn)
    expect_exception("0x16 mask write", frame(6, 0x16, b"\x00\x00\xff\xff\x00\x00"),
                     0x16, ill_fn)
    expect_exception("0x7f", frame(7, 0x7F), 0x7F, ill_fn)
    # codes with the top bit set stay as they are (libmodbus's exception
    # reply adds 0x80: 0xc6 came back as 0x46, a normal-looking reply)
    expect_exception("0x80", frame(16, 0x80), 0x80, ill_fn)
    expect_exception("0xc6", frame(17, 0xC6, b"\x04\x00\x14\x00\x0a"), 0xC6, ill_fn)
    expect_exception("read 0 registers", read_ir(8, 0, 0), 4, 3)
    expect_exception("read 126 registers", read_ir(9, 0, 126), 4, 3)
    expect_exception("read past the map", read_ir(10, 20, 10), 4, 2)
    expect_exception("read at 0xffff", read_ir(11, 0xFFFF, 1), 4, 2)
    expect_exception("read with a byte too many",
                     frame(12, 4, b"\x00\x00\x00\x01\x00"), 4, 3)
    expect_exception("read with a byte too few", frame(13, 4, b"\x00\x00\x00"), 4, 3)
    expect_exception("coils past the map", frame(14, 1, b"\x00\x00\x00\x03"), 1, 2)
    expect_exception("unit id 7", read_ir(15, unit=7), 4, 0x0B, unit=7)
    for unit in (0, 1, 0xFF):
        s = connect()
        s.sendall(read_ir(100 + unit, unit=unit))
        expect_answer(s, 100 + unit, "unit id %d" % unit)
        s.close()

    expect_closed("protocol id 1", read_ir(20)[:2] + b"\x00\x01" + read_ir(20)[4:])
    expect_closed("length 0", frame(21, 4, b"\x00\x00\x00\x01", length=0))
    expect_closed("length 1", frame(22, 4, b"\x00\x00\x00\x01", length=1))
    expect_closed("length 255", frame(23, 4, b"\x00\x00\x00\x01", length=255))
    expect_closed("length 65535", frame(24, 4, b"\x00\x00\x00\x01", length=0xFFFF))

    # a truncated frame, then the peer goes away; the next one is served
    for cut in (3, 7, 10):
        s = connect()
        s.sendall(read_ir(30)[:cut])
        s.close()
    s = connect()
    s.sendall(read_ir(31))
    expect_answer(s, 31, "after truncated frames")

    # two requests in one segment: two answers, in order
    s.sendall(read_ir(32) + read_ir(33, 0, NREGS))
    expect_answer(s, 32, "pipelined 1")
    expect_answer(s, 33, "pipelined 2")

    # a valid request, one byte every 100 ms
    for b in read_ir(34):
        s.sendall(bytes([b]))
        time.sleep(0.1)
    expect_answer(s, 34, "trickled request")
    s.close()


def cmd_cap(n):
    socks = []
    for _ in range(100):
        try:
            socks.append(connect())
        except OSError as e:
            fail("connect: %s" % e)
    # all stay open: whenever the server takes them from the backlog, the
    # first n are served and the rest closed
    served = 0
    for i, s in enumerate(socks):
        try:
            s.sendall(read_ir(i))
        except OSError:
            continue            # closed by the server already
        r = reply(s)
        if r is not None:
            served += 1
    for s in socks:
        s.close()
    if served != n:
        fail("%d of 100 connections served, expected %d" % (served, n))
    # once the server has seen the closes, n at once are served again: new
    # connections until n are open and answered (a refused one is closed
    # at once while the server still counts the old ones)
    again, refused = [], 0
    deadline = time.monotonic() + GUARD
    while len(again) < n and time.monotonic() < deadline:
        s = connect()
        try:
            s.sendall(read_ir(len(again)))
        except OSError:
            s.close()
            refused += 1
            continue
        r = reply(s)
        if r is None:
            s.close()
            refused += 1
            time.sleep(0.02)
            continue
        if r[0] != len(again) or r[2][0] != 4:
            fail("connection %d after the crowd left: bad answer %s"
                 % (len(again), r[2][:4].hex()))
        again.append(s)
    if len(again) < n:
        fail("only %d of %d connections served %d s after the crowd left "
             "(%d refused)" % (len(again), n, GUARD, refused))
    for s in again:
        s.close()


def peer_closed(s):
    """Whether the server has closed s (without waiting)."""
    s.settimeout(0)
    try:
        return s.recv(1) == b""
    except (BlockingIOError, InterruptedError):
        return False
    except ConnectionResetError:
        return True
    finally:
        s.settimeout(GUARD)


def cmd_slow(release_pid):
    """Lock-step: the trickling client sends one byte of its request, then
    the poller reads; so every read is made while another connection holds
    a partial frame, and a server that waited for that frame would never
    answer it (the hang guard would end the run). No latency is judged."""
    c = client()
    first = snapshot(c)
    if release_pid and first["queued"] + first["running"] < 1:
        fail("no job waits for the release: %s" % first)
        return
    stall = connect()
    t_stall = time.monotonic()
    stall.sendall(read_ir(1)[:3])
    trick = connect()
    tid, pos = 1, 0
    req = read_ir(tid)
    trick.sendall(req[:1])
    pos = 1
    if release_pid:
        os.kill(release_pid, signal.SIGUSR2)
    job_ended = not release_pid
    closed_after = None
    reads = answered = 0
    worst = 0.0
    deadline = time.monotonic() + 60
    while not (job_ended and closed_after is not None and reads >= 50 and
               answered >= 2):
        if time.monotonic() > deadline:
            fail("after 60 s: job ended %s, stalled frame closed %s, %d reads,"
                 " %d trickled requests answered" % (job_ended, closed_after,
                                                     reads, answered))
            break
        t0 = time.monotonic()
        rr = c.read_input_registers(0, NREGS, slave=255)
        worst = max(worst, time.monotonic() - t0)
        reads += 1
        if rr.isError():
            fail("read %d, the trickler at byte %d of %d: %s"
                 % (reads, pos, len(req), rr))
            break
        r = rr.registers
        if r[4] + r[5] == 0:            # nothing queued or running
            job_ended = True
        if closed_after is None and peer_closed(stall):
            closed_after = time.monotonic() - t_stall
        trick.sendall(req[pos:pos + 1])
        pos += 1
        if pos == len(req):
            got = reply(trick)
            if got is None or got[0] != tid or got[2][0] != 4:
                fail("trickled request %d: %s" % (tid, got and got[2][:4].hex()))
                break
            answered += 1
            tid, pos = tid + 1, 1
            req = read_ir(tid)
            trick.sendall(req[:1])
        time.sleep(0.02)        # pacing only; nothing waits on it
    trick.close()
    stall.close()
    if closed_after is not None and closed_after < 4.5:
        fail("a frame stalled after 3 bytes was closed %.1f s after its first"
             " byte, before the 5 s limit" % closed_after)
    print("%d reads (slowest %.3f s), each with a trickled frame pending; %d "
          "trickled requests answered; stalled frame closed after %.1f s"
          % (reads, worst, answered, closed_after or -1))


def main():
    cmd, args = sys.argv[2], sys.argv[3:]
    if cmd == "snapshot":
        print(json.dumps(snapshot(client())))
    elif cmd == "match":
        cmd_match(args[0], int(args[1]) if len(args) > 1 else None)
    elif cmd == "refused":
        cmd_refused()
    elif cmd == "write":
        cmd_write(int(args[0]), int(args[1]))
    elif cmd == "step":
        cmd_step()
    elif cmd == "expect-paused":
        cmd_expect_paused()
    elif cmd == "expect-state":
        cmd_expect_state(int(args[0]))
    elif cmd == "abuse":
        cmd_abuse()
    elif cmd == "cap":
        cmd_cap(int(args[0]))
    elif cmd == "slow":
        cmd_slow(int(args[0]) if args else None)
    else:
        raise SystemExit("unknown command " + cmd)
    sys.exit(1 if FAILURES else 0)


if __name__ == "__main__":
    main()
