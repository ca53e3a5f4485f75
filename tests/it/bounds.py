#!/usr/bin/env python3
"""bounds.py -- resource attacks on a live tesserad, each with a legitimate
user beside it (issue: nothing one client does can hurt the others).

Each subcommand runs one attack against the daemon at --server (whose
process is --pid), checks that a legitimate `tessera` run still succeeds
while the attack holds, and that the daemon's resident memory comes back
within --rss-slack-mb of its value before the attack once the attacker has
gone. It prints "bounds.py NAME: ok (...)" or "FAIL: ..." and exits 0 or 1.

    pings      connections that send PINGs and never read the PONGs
    readers    connections that ATTACH to a large job and never read
    intake     four 62 MB scenes of 30M inline numbers at once
    reserve    strangers fill the connection table; a job's owner still
               gets in (needs a daemon with max_connections 8,
               max_connections_per_user 4, connection_reserve 2)
"""
import argparse
import json
import os
import socket
import struct
import subprocess
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import pyclient as pc  # noqa: E402

OPT = None
RESULT = {}         # the figures, for --json (make bench)


class Fail(Exception):
    pass


def need(cond, msg):
    if not cond:
        raise Fail(msg)


def rss_kb(pid):
    with open('/proc/%d/status' % pid) as f:
        for line in f:
            if line.startswith('VmRSS:'):
                return int(line.split()[1])
    raise Fail('no VmRSS for pid %d' % pid)


def nfds(pid):
    return len(os.listdir('/proc/%d/fd' % pid))


def hello_conn(src=None, timeout=30.0, rcvbuf=None):
    """A connection that said HELLO, from source address src if given, with
    a receive buffer of rcvbuf bytes if given (set before connecting, so
    that the kernel does not grow it)."""
    kind, where = pc.parse_address(OPT.server)
    s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    if rcvbuf:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, rcvbuf)
    if src:
        s.bind((src, 0))
    s.settimeout(timeout)
    s.connect(where)
    c = pc.Conn.__new__(pc.Conn)
    c.sock = s
    c.rbuf = bytearray()
    c.send(pc.HELLO, 1, pc.hello_payload())
    return c


def reset_all(conns):
    """Closes conns with a reset, as a peer that goes without reading."""
    for c in conns:
        c.sock.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER,
                          struct.pack('ii', 1, 0))
        c.close()


def answer(c, what, timeout=30.0):
    c.settimeout(timeout)
    try:
        return c.recv_frame()
    except socket.timeout:
        raise Fail('%s: no answer in %.0f s' % (what, timeout))
    except (EOFError, ConnectionResetError):
        raise Fail('%s: connection closed without an answer' % what)


def legit(what, *args):
    """A legitimate user's tessera run beside the attack: it must succeed
    (a hang is cut off after --legit-timeout seconds and fails)."""
    cmd = [OPT.tessera, '--server', OPT.server, '-q'] + list(args)
    try:
        r = subprocess.run(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                           timeout=OPT.legit_timeout)
    except subprocess.TimeoutExpired:
        raise Fail('%s: `%s` did not finish in %d s' % (what, ' '.join(cmd),
                                                       OPT.legit_timeout))
    need(r.returncode == 0, '%s: `%s` exited %d: %s'
         % (what, ' '.join(cmd), r.returncode,
            r.stderr.decode(errors='replace').strip()))
    return r.stdout.decode().strip()


def wait_rss_back(idle_kb, what):
    """Waits for the daemon's RSS to come back within the slack of idle_kb
    (the state the issue asks for), for at most --settle seconds."""
    limit = idle_kb + OPT.rss_slack_mb * 1024
    deadline = time.monotonic() + OPT.settle
    while True:
        now = rss_kb(OPT.pid)
        if now <= limit:
            return now
        if time.monotonic() > deadline:
            raise Fail('%s: daemon RSS %d MB, %d s after the attack ended; '
                       'idle was %d MB (slack %d MB)'
                       % (what, now // 1024, OPT.settle, idle_kb // 1024,
                          OPT.rss_slack_mb))
        time.sleep(0.1)


def tiny_job(what):
    out = os.path.join(OPT.tmp, 'legit.exr')
    legit(what, 'submit', OPT.scene, '-o', out)
    need(os.path.getsize(out) > 0, '%s: no image written' % what)


# ------------------------------------------------------------------ pings

def attack_pings():
    idle = rss_kb(OPT.pid)
    n, per = 4, 60 << 20
    ping = pc.frame(pc.PING, 7, struct.pack('<Q', 12345))
    block = ping * ((1 << 20) // len(ping))         # ~1 MiB of PINGs
    conns = [hello_conn(rcvbuf=4096) for _ in range(n)]
    sent = [0] * n
    peak = idle
    for c in conns:
        c.sock.setblocking(False)
    # send until each has sent `per` bytes or the daemon has stopped taking
    # them (the send buffer stays full for a while: it stopped reading)
    stuck_since = [None] * n
    while True:
        progress = False
        for k, c in enumerate(conns):
            if sent[k] >= per or stuck_since[k] and \
                    time.monotonic() - stuck_since[k] > 2.0:
                continue
            try:
                w = c.sock.send(block)
                sent[k] += w
                stuck_since[k] = None
                progress = True
            except BlockingIOError:
                if stuck_since[k] is None:
                    stuck_since[k] = time.monotonic()
        peak = max(peak, rss_kb(OPT.pid))
        if all(sent[k] >= per or (stuck_since[k] and time.monotonic() -
                                  stuck_since[k] > 2.0) for k in range(n)):
            break
        if not progress:
            time.sleep(0.01)
    # (how much got sent depends on the kernel's socket buffers, which
    # grow to tens of MiB on loopback: the daemon's own memory is the test)
    tiny_job('a job beside 4 connections that do not read')
    peak = max(peak, rss_kb(OPT.pid))
    reset_all(conns)
    after = wait_rss_back(idle, 'pings')
    need(peak - idle < OPT.rss_slack_mb * 1024,
         'daemon RSS rose by %d MB under the PING attack (idle %d MB)'
         % ((peak - idle) // 1024, idle // 1024))
    RESULT.update(idle_kb=idle, peak_kb=peak, after_kb=after,
                  sent_mib=[s >> 20 for s in sent])
    return 'sent %s MiB each; RSS idle %d MB, peak %d MB, after %d MB' % (
        [s >> 20 for s in sent], idle // 1024, peak // 1024, after // 1024)


# ---------------------------------------------------------------- readers

def attack_readers():
    # a finished 4096x4096 float image without compression: 256 MiB of tiles
    job = legit('the large job', 'submit', OPT.scene, '--detach', '--width',
                '4096', '--height', '4096', '--float', '--compression', 'none')
    job = int(job.split()[-1])
    legit('waiting for the large job', 'wait', str(job))
    idle = rss_kb(OPT.pid)
    n = OPT.readers
    conns = []
    peak = idle
    for k in range(n):
        c = hello_conn(rcvbuf=4096)
        mtype, tag, p = answer(c, 'reader %d HELLO' % k)
        need(mtype == pc.HELLO_OK, 'reader %d: %s' % (k, pc.TYPE_NAMES.get(
            mtype, mtype)))
        c.send(pc.ATTACH, 2, pc.attach_payload(job, 1 | 2))
        conns.append(c)
        if k % 20 == 19:
            peak = max(peak, rss_kb(OPT.pid))
    # the daemon filled what it would into each; then it must hold steady
    for _ in range(20):
        peak = max(peak, rss_kb(OPT.pid))
        time.sleep(0.05)
    fetched = os.path.join(OPT.tmp, 'fetched.exr')
    legit('fetching a job beside %d readers that do not read' % n, 'fetch',
          str(job), '-o', fetched)
    need(os.path.getsize(fetched) > 256 << 20, 'the fetched image is short')
    os.unlink(fetched)
    tiny_job('a job beside %d readers that do not read' % n)
    peak = max(peak, rss_kb(OPT.pid))
    reset_all(conns)
    after = wait_rss_back(idle, 'readers')
    need(peak - idle < OPT.readers_mb * 1024,
         'daemon RSS rose by %d MB with %d readers that do not read (idle '
         '%d MB, bound %d MB)' % ((peak - idle) // 1024, n, idle // 1024,
                                  OPT.readers_mb))
    RESULT.update(idle_kb=idle, peak_kb=peak, after_kb=after, readers=n)
    return '%d readers; RSS idle %d MB, peak %d MB, after %d MB' % (
        n, idle // 1024, peak // 1024, after // 1024)


# ----------------------------------------------------------------- intake

def attack_intake():
    """Four 62 MB scenes of 30M inline numbers submitted at once: each is
    refused (more JSON values than a scene may hold, said before parsing),
    a legitimate job goes through beside them, and the daemon's memory
    stays near its idle value (a parser tree of 30M numbers is 2 GB)."""
    path = os.path.join(OPT.tmp, 'numbers.json')
    with open(path, 'w') as f:
        f.write('{"tessera": 1, "render": {"width": 64, "height": 48}, '
                '"camera": {"position": [0, -5, 2], "look_at": [0, 0, 0]}, '
                '"objects": [{"type": "mesh", "triangles": [], "vertices": [')
        chunk = ','.join(['0'] * 100000)
        for k in range(300):
            f.write((',' if k else '') + chunk)
        f.write(']}]}\n')
    need(56 << 20 < os.path.getsize(path) <= 64 << 20,
         'the scene is not the 57-64 MiB meant')
    idle = rss_kb(OPT.pid)
    cmd = [OPT.tessera, '--server', OPT.server, 'submit', path, '-o',
           os.path.join(OPT.tmp, 'numbers.exr')]
    procs = [subprocess.Popen(cmd, stdout=subprocess.DEVNULL,
                              stderr=subprocess.PIPE) for _ in range(4)]
    peak = idle
    while any(p.poll() is None for p in procs):
        peak = max(peak, rss_kb(OPT.pid))
        time.sleep(0.02)
    tiny_job('a job beside four huge scenes')
    for k, p in enumerate(procs):
        err = p.stderr.read().decode(errors='replace')
        need(p.returncode == 65, 'huge scene %d: exit %d, not 65: %s'
             % (k + 1, p.returncode, err.strip()))
        need('more than 2000000 JSON values' in err and 'binary mesh' in err,
             'huge scene %d: the refusal does not say why: %s' % (k + 1, err))
    os.unlink(path)
    after = wait_rss_back(idle, 'intake')
    need(peak - idle < OPT.intake_mb * 1024,
         'daemon RSS rose by %d MB checking four 62 MB scenes (bound %d MB)'
         % ((peak - idle) // 1024, OPT.intake_mb))
    RESULT.update(idle_kb=idle, peak_kb=peak, after_kb=after)
    return 'RSS idle %d MB, peak %d MB, after %d MB' % (
        idle // 1024, peak // 1024, after // 1024)


# ---------------------------------------------------------------- reserve

def admitted(c, what):
    mtype, tag, p = answer(c, what)
    if mtype == pc.HELLO_OK:
        return None
    need(mtype == pc.ERROR, '%s: %s' % (what, pc.TYPE_NAMES.get(mtype, mtype)))
    return pc.decode_error(p)


def attack_reserve():
    # The daemon: max_connections 8, per owner 4, reserve 2. This peer
    # (127.0.0.1) owns a job; strangers come from 127.0.0.2..4.
    tiny_job('the owner\'s job')
    held = []
    try:
        for k in range(4):
            c = hello_conn('127.0.0.2')
            e = admitted(c, 'stranger A, connection %d' % (k + 1))
            need(e is None, 'stranger A, connection %d refused: %s' % (k + 1, e))
            held.append(c)
        c = hello_conn('127.0.0.2')
        e = admitted(c, 'stranger A, connection 5')
        need(e and e.code == 9 and 'from you' in e.message,
             'stranger A\'s 5th connection: expected BUSY for the owner cap, '
             'got %s' % e)
        c.close()
        for k in range(2):
            c = hello_conn('127.0.0.3')
            e = admitted(c, 'stranger B, connection %d' % (k + 1))
            need(e is None, 'stranger B, connection %d refused: %s' % (k + 1, e))
            held.append(c)
        # 6 of 8 taken: the last 2 are the reserve
        c = hello_conn('127.0.0.4')
        e = admitted(c, 'stranger C in the reserve')
        need(e and e.code == 9 and e.fatal,
             'a stranger without a job was let into the reserve: %s' % e)
        c.close()
        out = legit('the owner of a job, table full of strangers', 'list')
        need('done' in out, 'the owner\'s list does not show the job: %r' % out)
        c1 = hello_conn('127.0.0.1')
        need(admitted(c1, 'the owner, reserve 1') is None, 'owner refused')
        held.append(c1)
        c2 = hello_conn('127.0.0.1')
        need(admitted(c2, 'the owner, reserve 2') is None, 'owner refused')
        held.append(c2)
        c3 = hello_conn('127.0.0.1')
        e = admitted(c3, 'the owner, a 9th connection')
        need(e and e.code == 9, 'a 9th connection was admitted: %s' % e)
        c3.close()
    finally:
        for c in held:
            c.close()
    return 'per-owner cap, reserve for owners, table limit all held'


def main():
    global OPT
    ap = argparse.ArgumentParser()
    ap.add_argument('attack', choices=['pings', 'readers', 'reserve',
                                       'intake'])
    ap.add_argument('--server', required=True)
    ap.add_argument('--pid', type=int, required=True)
    ap.add_argument('--tessera', required=True)
    ap.add_argument('--scene', default='scenes/tiny.json')
    ap.add_argument('--tmp', required=True)
    ap.add_argument('--rss-slack-mb', type=int, default=32)
    ap.add_argument('--readers', type=int, default=200)
    ap.add_argument('--readers-mb', type=int, default=0,
                    help='bound on the RSS rise with --readers readers '
                    '(default: each holds an output buffer of at most 512 KiB, '
                    'the power of two above the stream low-water mark, 256 '
                    'KiB, plus one 64x64 float tile; plus the slack)')
    ap.add_argument('--intake-mb', type=int, default=128,
                    help='bound on the RSS rise while the huge scenes are '
                    'checked (the upload file is mapped: 62 MB of it)')
    ap.add_argument('--settle', type=int, default=30)
    ap.add_argument('--legit-timeout', type=int, default=120)
    ap.add_argument('--json', help='write the figures to this file')
    OPT = ap.parse_args()
    if not OPT.readers_mb:
        OPT.readers_mb = (OPT.readers * 512 + 1023) // 1024 + OPT.rss_slack_mb
    fn = {'pings': attack_pings, 'readers': attack_readers,
          'reserve': attack_reserve, 'intake': attack_intake}[OPT.attack]
    try:
        note = fn()
    except (Fail, OSError, pc.ProtocolError, pc.ServerError) as e:
        print('FAIL: bounds.py %s: %s' % (OPT.attack, e))
        return 1
    print('bounds.py %s: ok (%s)' % (OPT.attack, note))
    if OPT.json:
        with open(OPT.json, 'w') as f:
            json.dump(RESULT, f)
    return 0


if __name__ == '__main__':
    sys.exit(main())
