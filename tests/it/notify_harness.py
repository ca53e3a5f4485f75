#!/usr/bin/env python3
"""notify_harness.py -- plays systemd's side of sd_notify(3) for the tests.

    notify_harness.py SOCKET LOG [--probe ADDR]

Binds the AF_UNIX datagram socket SOCKET (what NOTIFY_SOCKET names) and
appends every assignment a daemon sends to LOG, one per line:

    12.345 READY=1
    12.345 STATUS=0 queued, 0 running

(seconds since the harness started, then the assignment). With --probe,
the first READY=1 is followed at once by a connection attempt to ADDR (a
Unix socket path, or HOST:PORT), logged as "PROBE ok" or "PROBE failed:
why": READY=1 must mean that the daemon accepts connections. Runs until
killed; removes SOCKET on SIGTERM.
"""
import os
import signal
import socket
import sys
import time


def probe(addr):
    try:
        if "/" in addr:
            s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
            s.settimeout(2)
            s.connect(addr)
        else:
            host, port = addr.rsplit(":", 1)
            s = socket.create_connection((host, int(port)), timeout=2)
        s.close()
        return "PROBE ok"
    except OSError as e:
        return "PROBE failed: %s" % e


def main():
    args = sys.argv[1:]
    probe_addr = None
    if "--probe" in args:
        i = args.index("--probe")
        probe_addr = args[i + 1]
        del args[i:i + 2]
    if len(args) != 2:
        sys.stderr.write(__doc__)
        return 64
    path, log_path = args
    if os.path.exists(path):
        os.unlink(path)
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(path)

    def stop(signum, frame):
        try:
            os.unlink(path)
        except OSError:
            pass
        sys.exit(0)

    signal.signal(signal.SIGTERM, stop)
    t0 = time.monotonic()
    readied = False
    with open(log_path, "a", buffering=1) as log:
        while True:
            data = sock.recv(65536)
            now = time.monotonic() - t0
            for line in data.decode("utf-8", "replace").split("\n"):
                if not line:
                    continue
                log.write("%.3f %s\n" % (now, line))
                if line == "READY=1" and probe_addr and not readied:
                    readied = True
                    log.write("%.3f %s\n" % (now, probe(probe_addr)))


if __name__ == "__main__":
    sys.exit(main())
