#!/usr/bin/env python3
"""abuse.py -- protocol abuse against a live tesserad (PROTOCOL.md v2).

Every case misbehaves in one way and asserts the reaction the specification
prescribes: an ERROR with the expected code and fatal flag, the connection
closed after a fatal one (cleanly: the ERROR must not be lost to a reset),
the connection still usable after a non-fatal one. After every case the
daemon must still answer a fresh HELLO (and its process must be alive).

    abuse.py --server 127.0.0.1:PORT --pid PID [--socket PATH]
             [--log PATH] [--handshake-timeout 2] [--only NAME,...] [-v]

The daemon should be started with a short --handshake-timeout (2 s) to
keep the handshake cases quick. Loopback addresses only. Prints
`abuse: N passed, N failed` and exits non-zero on any failure.

Cases wait for states, not for times: for a close the daemon has seen,
its log (--log, or the daemon's standard error when that is a file, at
--log-level debug); for a job held queued, the queue's hold (SIGUSR1 and
SIGUSR2 to --pid). Timeouts are hang guards (GUARD, 30 s), never what a
case measures; the one time a case measures, the PROGRESS pacing, is
read from the daemon's own clock (the frames' elapsed_ms).
"""

import argparse
import contextlib
import os
import re
import signal
import socket
import struct
import subprocess
import sys
import tempfile
import threading
import time

sys.dont_write_bytecode = True     # no __pycache__ in the work tree
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import pyclient as pc  # noqa: E402
from pyclient import (HELLO, PING, SUBMIT, DATA, SUBMIT_END, ATTACH,  # noqa
                      STATUS, LIST, CANCEL, SET_PRIORITY, ERROR, HELLO_OK,
                      PONG, READY, ACCEPTED, IMAGE_INFO, TILE, PROGRESS, END,
                      STATUS_REPLY, LIST_REPLY, OK, frame, hello_payload)

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(os.path.dirname(HERE))

EMPTY_SCENE = (b'{"camera": {"position": [0, -10, 2], "look_at": [0, 0, 0]},'
               b' "objects": []}\n')
BAD_RADIUS_SCENE = (b'{\n  "camera": {"position": [0, -10, 2], '
                    b'"look_at": [0, 0, 0]},\n'
                    b'  "objects": [\n    {"type": "sphere"},\n'
                    b'    {"type": "sphere", "radius": -1}\n  ]\n}\n')
SYNTAX_SCENE = b'{\n  "camera": {"position": [0, -10, 2],,\n}\n'

OPT = None          # parsed command line
NOTES = []          # observations that are not failures
GUARD = 30.0        # seconds: a hang guard, not a measurement


class Fail(Exception):
    pass


def need(cond, msg):
    if not cond:
        raise Fail(msg)


def each(items, fn):
    """Runs fn(item) for every item; collects the failures of all."""
    errs = []
    for it in items:
        try:
            fn(it)
        except Fail as e:
            errs.append(str(e))
    if errs:
        raise Fail('; '.join(errs))


def note(msg):
    NOTES.append(msg)
    if OPT.verbose:
        print('  note: ' + msg, file=sys.stderr)


# ----------------------------------------------------------------- helpers

def conn(timeout=10.0, addr=None, rcvbuf=None):
    if rcvbuf is None:
        return pc.Conn(addr or OPT.server, timeout)
    c = pc.Conn.__new__(pc.Conn)
    kind, where = pc.parse_address(addr or OPT.server)
    fam = socket.AF_UNIX if kind == 'unix' else \
        socket.AF_INET6 if ':' in where[0] else socket.AF_INET
    c.sock = socket.socket(fam, socket.SOCK_STREAM)
    c.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, rcvbuf)
    c.sock.settimeout(timeout)
    c.sock.connect(where)
    c.rbuf = bytearray()
    return c


def hello_conn(timeout=GUARD):
    c = conn(timeout)
    c.hello()
    return c


def recv(c, what, timeout=GUARD):
    c.settimeout(timeout)
    try:
        return c.recv_frame()
    except socket.timeout:
        raise Fail('%s: nothing received within %.0f s' % (what, timeout))
    except EOFError:
        raise Fail('%s: connection closed without an answer' % what)
    except ConnectionResetError:
        raise Fail('%s: connection reset (an ERROR, if any, was lost)' % what)


def expect_closed(c, what, timeout=GUARD):
    """After a fatal ERROR: the server closes; nothing else may arrive."""
    c.settimeout(timeout)
    try:
        while True:
            if c.rbuf:
                raise Fail('%s: %d more bytes after the fatal ERROR'
                           % (what, len(c.rbuf)))
            b = c.sock.recv(65536)
            if not b:
                return
            c.rbuf += b
    except socket.timeout:
        raise Fail('%s: connection still open %.0f s after a fatal ERROR'
                   % (what, timeout))
    except ConnectionResetError:
        note('%s: reset instead of a clean close after the fatal ERROR'
             % what)
    finally:
        c.close()


def expect_error(c, code, fatal, what, tag=None, msg_re=None, timeout=GUARD,
                 codes=None):
    """Reads the next frame: it must be ERROR with CODE (or one of CODES)
    and FATAL. Closes and checks the close when fatal."""
    mtype, rtag, p = recv(c, what, timeout)
    need(mtype == ERROR, '%s: expected ERROR %s, got %s'
         % (what, code, pc.TYPE_NAMES[mtype]))
    err = pc.decode_error(p, rtag)
    want = codes or [code]
    need(err.name in want, '%s: expected ERROR %s, got %s'
         % (what, '/'.join(want), err))
    if fatal is not None:
        need(err.fatal == fatal, '%s: %s has fatal=%d, expected %d'
             % (what, err.name, err.fatal, fatal))
    need(err.message != '', '%s: ERROR %s without a message'
         % (what, err.name))
    if tag is not None:
        need(rtag == tag, '%s: ERROR with tag %d, the request had %d'
             % (what, rtag, tag))
    if msg_re is not None:
        need(re.search(msg_re, err.message), '%s: message %r does not match'
             ' %r' % (what, err.message, msg_re))
    if OPT.verbose:
        print('    %s -> %s' % (what, err), file=sys.stderr)
    if err.fatal:
        expect_closed(c, what)
    return err


def expect_usable(c, what, tag=0x7777):
    """A PING on the same connection is answered: it is still OPEN."""
    nonce = 0x0123456789abcdef
    c.send(PING, tag, struct.pack('<Q', nonce))
    while True:
        mtype, rtag, p = recv(c, what + ' (PING after)')
        if mtype in (PROGRESS, TILE, IMAGE_INFO, END) and rtag != tag:
            continue        # frames of an open stream may come in between
        break
    need(mtype == PONG and rtag == tag and p == struct.pack('<Q', nonce),
         '%s: the connection is not usable afterwards (got %s)'
         % (what, pc.TYPE_NAMES[mtype]))


def submit_msg(scene, flags=0, width=64, height=64, token=0, atts=(),
               pixel_type=2, compression=0, tile=0, spp=1, priority=0,
               scene_size=None, label='abuse', scene_name='abuse.json'):
    return pc.submit_payload(flags, priority, token, width, height, spp, -1,
                             tile, tile, pixel_type, compression,
                             len(scene) if scene_size is None else
                             scene_size, label, scene_name, list(atts),
                             check=False)


def upload(c, tag, data, chunk=pc.DATA_CHUNK):
    off = 0
    while off < len(data):
        piece = data[off:off + chunk]
        c.send(DATA, tag, struct.pack('<Q', off) + pc.enc_bytes(piece))
        off += len(piece)
    c.send(SUBMIT_END, tag)


def submit_job(c, scene, tag, what, **kw):
    """SUBMIT, READY, DATA, SUBMIT_END, ACCEPTED; returns the job id."""
    c.send(SUBMIT, tag, submit_msg(scene, **kw))
    mtype, rtag, p = recv(c, what + ' SUBMIT')
    if mtype == ERROR:
        raise Fail('%s: SUBMIT refused: %s' % (what, pc.decode_error(p)))
    need(mtype == READY and rtag == tag, '%s: expected READY, got %s'
         % (what, pc.TYPE_NAMES[mtype]))
    upload(c, tag, scene)
    mtype, rtag, p = recv(c, what + ' SUBMIT_END')
    if mtype == ERROR:
        raise Fail('%s: upload refused: %s' % (what, pc.decode_error(p)))
    need(mtype == ACCEPTED and rtag == tag, '%s: expected ACCEPTED, got %s'
         % (what, pc.TYPE_NAMES[mtype]))
    return pc.decode_accepted(p)[0]


def status(job, timeout=GUARD):
    c = hello_conn(timeout)
    try:
        c.send(STATUS, 9, struct.pack('<Q', job))
        mtype, tag, p = recv(c, 'STATUS')
        need(mtype == STATUS_REPLY, 'STATUS %d: got %s'
             % (job, pc.TYPE_NAMES[mtype]))
        r = pc.Reader(p, 'STATUS_REPLY')
        rec = pc.decode_record(r)
        r.end()
        return rec
    finally:
        c.close()


def wait_done(job, timeout):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        rec = status(job)
        if rec['state'] >= pc.DONE:
            return rec
        time.sleep(0.2)
    raise Fail('job %d not finished after %.0f s' % (job, timeout))


def daemon_alive():
    if not OPT.pid:
        return True
    try:
        with open('/proc/%d/status' % OPT.pid) as f:
            for line in f:
                if line.startswith('State:'):
                    return 'Z' not in line.split()[1]
    except OSError:
        return False
    return True


def vmrss_kb():
    with open('/proc/%d/status' % OPT.pid) as f:
        for line in f:
            if line.startswith('VmRSS:'):
                return int(line.split()[1])
    return 0


def daemon_log():
    """The daemon's log file: --log, or its standard error if that is a
    regular file (tests/lib.sh's start_daemon sends it to one); None."""
    if OPT.log:
        return OPT.log
    if OPT.pid:
        p = '/proc/%d/fd/2' % OPT.pid
        try:
            if os.path.isfile(p):
                return os.path.realpath(p)
        except OSError:
            pass
    return None


def log_size():
    path = daemon_log()
    try:
        return os.path.getsize(path) if path else 0
    except OSError:
        return 0


def wait_log(pattern, since, what, count=1):
    """Until the daemon's log has COUNT lines matching PATTERN (a regular
    expression) after byte offset SINCE; GUARD seconds at most. Returns
    False (after a note) when there is no log to read."""
    path = daemon_log()
    if not path:
        note('%s: no daemon log to wait on (--log)' % what)
        return False
    rx = re.compile(pattern)
    deadline = time.monotonic() + GUARD
    while True:
        with open(path, 'rb') as f:
            f.seek(since)
            text = f.read().decode(errors='replace')
        if sum(1 for line in text.splitlines() if rx.search(line)) >= count:
            return True
        need(time.monotonic() < deadline, '%s: no log line /%s/ in %.0f s'
             % (what, pattern, GUARD))
        time.sleep(0.02)


def peer_name(c):
    """How the daemon's log names this connection's peer."""
    host, port = c.sock.getsockname()[:2]
    return '%s:%d' % (host, port)


def wait_closed_seen(peers, since, what):
    """Until the daemon has logged the close of every peer in PEERS."""
    for p in peers:
        wait_log(r'\b%s: connection closed' % re.escape(p), since, what)


@contextlib.contextmanager
def queue_held(what):
    """The daemon's queue held (SIGUSR1) for the block, released (SIGUSR2)
    after it; each waits for the log line saying it took effect. Without
    --pid or a log, the block runs unheld (noted)."""
    if not OPT.pid or not daemon_log():
        note('%s: the queue is not held (needs --pid and the log)' % what)
        yield False
        return
    since = log_size()
    os.kill(OPT.pid, signal.SIGUSR1)
    wait_log(r'queue paused$', since, what + ': hold')
    try:
        yield True
    finally:
        since = log_size()
        os.kill(OPT.pid, signal.SIGUSR2)
        wait_log(r'queue resumed$', since, what + ': release')


def fresh_hello():
    c = conn(GUARD)
    try:
        c.hello(tag=0xabc)
    finally:
        c.close()


def render_with_pyclient(out, width=160, height=90, timeout=60.0):
    """A well-behaved client: pyclient.py submit; returns seconds taken."""
    t0 = time.monotonic()
    try:
        r = subprocess.run([sys.executable, os.path.join(HERE, 'pyclient.py'),
                            '--server', OPT.server, '--timeout', '30', '-q',
                            'submit', OPT.scene, '-o', out, '--width',
                            str(width), '--height', str(height)],
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                           timeout=timeout)
    except subprocess.TimeoutExpired:
        raise Fail('pyclient did not finish in %.0f s (a hang guard)'
                   % timeout)
    need(r.returncode == 0, 'pyclient failed (%d): %s'
         % (r.returncode, r.stderr.decode(errors='replace').strip()))
    need(os.path.getsize(out) > 0, 'pyclient wrote no image')
    return time.monotonic() - t0


# ----------------------------------------------------------------- cases

CASES = []


def case(fn):
    CASES.append(fn)
    return fn


# -- headers

@case
def hello_length_1gib(ctx):
    c = conn()
    c.send_raw(frame(HELLO, 1, length=1 << 30))
    expect_error(c, 'TOO_LARGE', 1, 'HELLO len 1 GiB')


@case
def hello_length_4097(ctx):
    c = conn()
    c.send_raw(frame(HELLO, 1, length=4097) + b'\0' * 4097)
    expect_error(c, 'TOO_LARGE', 1, 'HELLO len 4097')


@case
def ping_length_above_limit(ctx):
    c = hello_conn()
    c.send_raw(frame(PING, 2, b'\0' * 9))
    expect_error(c, 'TOO_LARGE', 1, 'PING len 9')


@case
def submit_end_with_payload(ctx):
    c = hello_conn()
    c.send_raw(frame(SUBMIT_END, 2, b'x'))
    expect_error(c, 'TOO_LARGE', 1, 'SUBMIT_END len 1', codes=['TOO_LARGE'])


@case
def max_uint32_length(ctx):
    c = hello_conn()
    c.send_raw(frame(DATA, 2, length=0xffffffff))
    expect_error(c, None, 1, 'DATA len 0xffffffff outside an upload',
                 codes=['TOO_LARGE', 'SEQUENCE'])


@case
def data_length_above_limit_in_upload(ctx):
    c = hello_conn()
    scene = EMPTY_SCENE
    c.send(SUBMIT, 5, submit_msg(scene))
    mtype, _, _ = recv(c, 'SUBMIT')
    need(mtype == READY, 'SUBMIT: expected READY, got %s'
         % pc.TYPE_NAMES[mtype])
    c.send_raw(frame(DATA, 5, length=1048589))
    expect_error(c, 'TOO_LARGE', 1, 'DATA len 1048589 in an upload')


@case
def unknown_types(ctx):
    for t in (0x00, 0x0b, 0x3f, 0x80, 0x1234, 0xffff):
        c = hello_conn()
        c.send_raw(frame(t, 3, b''))
        expect_error(c, 'UNKNOWN_TYPE', 1, 'type 0x%04x' % t)


@case
def undefined_server_range_type(ctx):
    # 0x4c is in the server range but undefined: section 4 says a server
    # type is SEQUENCE and "any other value" UNKNOWN_TYPE (see report)
    c = hello_conn()
    c.send_raw(frame(0x4c, 3, b''))
    e = expect_error(c, None, 1, 'type 0x4c',
                     codes=['UNKNOWN_TYPE', 'SEQUENCE'])
    if e.name != 'UNKNOWN_TYPE':
        note('undefined type 0x4c answered %s' % e.name)


@case
def unknown_type_before_hello(ctx):
    c = conn()
    c.send_raw(frame(0x77ff, 3, b''))
    expect_error(c, 'UNKNOWN_TYPE', 1, 'unknown type first',
                 codes=['UNKNOWN_TYPE', 'SEQUENCE'])


@case
def server_types_from_client(ctx):
    samples = {
        ERROR: struct.pack('<QHB', 0, 1, 0) + pc.enc_str('x', None),
        HELLO_OK: struct.pack('<H', 1) + pc.enc_str('x', None),
        PONG: b'\0' * 8, READY: b'\0' * 8, ACCEPTED: b'\0' * 16,
        TILE: struct.pack('<QII', 1, 0, 0) + pc.enc_bytes(b'x'),
        END: struct.pack('<QQQB', 1, 0, 0, 3) + pc.enc_str('', None),
        OK: b'\0' * 9,
    }
    for t, p in samples.items():
        c = hello_conn()
        c.send_raw(frame(t, 4, p))
        expect_error(c, 'SEQUENCE', 1, '%s from a client' % pc.TYPE_NAMES[t])
    c = conn()
    c.send_raw(frame(HELLO_OK, 4, samples[HELLO_OK]))
    expect_error(c, 'SEQUENCE', 1, 'HELLO_OK as the first frame')


@case
def truncated_then_close(ctx):
    pieces = [
        b'TS',                                           # half a magic
        frame(HELLO, 1)[:10],                            # half a header
        frame(HELLO, 1, hello_payload())[:20],           # half a payload
        frame(HELLO, 1, length=4000) + b'\0' * 100,      # promised, not sent
    ]
    since = log_size()
    peers = []
    for b in pieces:
        c = conn()
        peers.append(peer_name(c))
        c.send_raw(b)
        c.close()
    c = hello_conn()
    peers.append(peer_name(c))
    c.send_raw(frame(SUBMIT, 2, submit_msg(EMPTY_SCENE))[:30])
    c.close()
    c = hello_conn()     # in an upload: half a DATA frame, then close
    peers.append(peer_name(c))
    c.send(SUBMIT, 2, submit_msg(EMPTY_SCENE))
    recv(c, 'SUBMIT')
    c.send_raw(frame(DATA, 2, struct.pack('<Q', 0) +
                     pc.enc_bytes(EMPTY_SCENE))[:25])
    c.close()
    # an RST instead of a FIN
    c = conn()
    peers.append(peer_name(c))
    c.send_raw(frame(HELLO, 1, hello_payload())[:12])
    c.sock.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER,
                      struct.pack('ii', 1, 0))
    c.close()
    # the daemon has taken every close before the fresh HELLO after the case
    wait_closed_seen(peers, since, 'truncated frames')


@case
def pure_garbage(ctx):
    c = conn()
    c.send_raw(b'GET / HTTP/1.1\r\nHost: localhost\r\n\r\n' +
               bytes((i * 151 + 7) & 0xff for i in range(4000)))
    expect_error(c, 'BAD_FRAME', 1, 'HTTP request and garbage')
    c = hello_conn()
    c.send_raw(bytes((i * 37 + 11) & 0xff for i in range(64)))
    expect_error(c, 'BAD_FRAME', 1, 'garbage after HELLO')


@case
def wrong_magic(ctx):
    for m in (b'TSRQ', b'tsrp', b'PRST', b'\0\0\0\0'):
        c = conn()
        c.send_raw(frame(HELLO, 1, hello_payload(), magic=m))
        expect_error(c, 'BAD_FRAME', 1, 'magic %r' % m)


@case
def nonzero_flags(ctx):
    c = conn()
    c.send_raw(frame(HELLO, 1, hello_payload(), flags=1))
    expect_error(c, 'BAD_FRAME', 1, 'HELLO flags 1')
    c = hello_conn()
    c.send_raw(frame(PING, 2, b'\0' * 8, flags=0x8000))
    expect_error(c, 'BAD_FRAME', 1, 'PING flags 0x8000')


# -- handshake

@case
def version_above_4(ctx):
    for lo, hi in ((5, 6), (5, 5), (7, 65535)):
        c = conn()
        c.send(HELLO, 1, hello_payload(lo, hi))
        e = expect_error(c, 'VERSION', 1, 'HELLO versions %d..%d' % (lo, hi),
                         tag=1)
        need(re.search(r'\b1 to 4\b', e.message) and
             re.search(r'\b%d\b.*\b%d\b' % (lo, hi), e.message),
             'VERSION message does not name both ranges: %r' % e.message)


@case
def version_highest_in_common(ctx):
    for lo, hi, want in ((1, 9, 4), (1, 1, 1), (2, 2, 2), (1, 2, 2), (3, 3, 3),
                         (4, 4, 4)):
        c = conn()
        v = c.hello(vmin=lo, vmax=hi)[0]
        need(v == want, 'HELLO %d..%d: version %d, expected %d'
             % (lo, hi, v, want))
        c.close()


@case
def version_invalid_ranges(ctx):
    # min_version >= 1, max >= min (7.1); a bad HELLO is fatal (5.1)
    def one(r):
        lo, hi = r
        c = conn()
        c.send(HELLO, 1, hello_payload(lo, hi))
        mtype, tag, p = recv(c, 'HELLO %d..%d' % (lo, hi))
        if mtype == HELLO_OK:
            c.close()
            raise Fail('HELLO %d..%d accepted' % (lo, hi))
        c.rbuf[:0] = frame(mtype, tag, p)
        expect_error(c, None, 1, 'HELLO %d..%d' % (lo, hi),
                     codes=['VERSION', 'BAD_REQUEST', 'BAD_FRAME'])
    each(((0, 0), (0, 1), (2, 1)), one)


@case
def auth_method_1(ctx):
    def one(t):
        what, method, creds = t
        c = conn()
        c.send(HELLO, 1, hello_payload(method=method, creds=creds))
        expect_error(c, 'AUTH', 1, what, tag=1)
    each((('HELLO auth method 1', 1, b''),
          ('HELLO auth method 0xffff', 0xffff, b'x'),
          ('HELLO method 0 with credentials', 0, b'secret')), one)


@case
def hello_bad_strings(ctx):
    head = struct.pack('<HHH', 1, 1, 0)
    tests = [('HELLO software %r' % b, head + pc.enc_str(b, None) +
              pc.enc_bytes(b''), ['BAD_FRAME'])
             for b in (b'\xc0\xaf', b'\xed\xa0\x80', b'\xf4\x90\x80\x80',
                       b'a\0b', b'tab\there', b'\x7f')]
    tests += [
        ('HELLO software of 129 bytes', head + pc.enc_str('x' * 129, None) +
         pc.enc_bytes(b''), ['TOO_LARGE', 'BAD_FRAME']),
        ('HELLO credentials of 1025 bytes', head + pc.enc_str('x', None) +
         pc.enc_bytes(b'c' * 1025), ['TOO_LARGE', 'AUTH', 'BAD_FRAME']),
        ('HELLO software length 500 beyond the payload',
         struct.pack('<HHHH', 1, 1, 0, 500) + b'abc',
         ['BAD_FRAME', 'TOO_LARGE']),
        ('HELLO software length 100 beyond the payload',
         struct.pack('<HHHH', 1, 1, 0, 100) + b'abc', ['BAD_FRAME']),
        ('HELLO without credentials', head + pc.enc_str('x', None),
         ['BAD_FRAME']),
    ]

    def one(t):
        what, p, codes = t
        c = conn()
        c.send(HELLO, 1, p)
        expect_error(c, codes[0], 1, what, codes=codes)
    each(tests, one)


@case
def hello_extensible(ctx):
    # section 11: receivers ignore bytes after the fields they know
    c = conn()
    c.send(HELLO, 1, hello_payload() + b'\x01\x02future fields')
    mtype, tag, p = recv(c, 'HELLO with extra bytes')
    need(mtype == HELLO_OK, 'HELLO with extra bytes: got %s (section 11: '
         'extensible)' % (pc.decode_error(p) if mtype == ERROR else
                          pc.TYPE_NAMES[mtype]))
    c.close()


@case
def frames_before_hello(ctx):
    tests = {
        PING: struct.pack('<Q', 1),
        STATUS: struct.pack('<Q', 1),
        LIST: struct.pack('<I', 0),
        SUBMIT: submit_msg(EMPTY_SCENE),
        DATA: struct.pack('<Q', 0) + pc.enc_bytes(b'{}'),
        SUBMIT_END: b'',
    }
    for t, p in tests.items():
        c = conn()
        c.send(t, 2, p)
        expect_error(c, 'SEQUENCE', 1, '%s before HELLO' % pc.TYPE_NAMES[t])
    # only a header announcing a big payload, before HELLO: refused on the
    # header, without waiting for (or making room for) the payload
    for t, n in ((DATA, 1 << 20), (SUBMIT, 17000), (ATTACH, 500000)):
        c = conn()
        c.send_raw(frame(t, 3, b'', length=n))
        expect_error(c, 'SEQUENCE', 1, '%s header of %d bytes before HELLO'
                     % (pc.TYPE_NAMES[t], n))


@case
def second_hello(ctx):
    c = hello_conn()
    c.send(HELLO, 2, hello_payload())
    expect_error(c, 'SEQUENCE', 1, 'second HELLO')


@case
def pipelined_requests(ctx):
    c = hello_conn()
    c.send_raw(b''.join(frame(PING, 100 + i, struct.pack('<Q', i))
                        for i in range(20)))
    for i in range(20):
        mtype, tag, p = recv(c, 'pipelined PING %d' % i)
        need(mtype == PONG and tag == 100 + i and
             p == struct.pack('<Q', i), 'pipelined PING %d: got %s tag %d'
             % (i, pc.TYPE_NAMES[mtype], tag))
    c.close()


@case
def hello_over_unix_socket(ctx):
    if not OPT.socket:
        return
    c = pc.Conn(OPT.socket, 10)
    c.hello()
    c.send(PING, 2, b'\0' * 8)
    need(recv(c, 'PING over Unix socket')[0] == PONG, 'no PONG')
    c.close()


# -- SUBMIT with FILES (version 2, Unix socket): attachments by descriptor

TRI_MESH = (b'TSRMESH1' + struct.pack('<IIII', 3, 1, 0, 0) +
            struct.pack('<9f', -1, 0, 0, 1, 0, 0, 0, 0, 1) +
            struct.pack('<3I', 0, 1, 2))
MESH_SCENE = (b'{"camera": {"position": [0, -10, 0.3], "look_at": [0, 0, 0.3]'
              b'}, "objects": [{"type": "mesh", "file": "tri.tmsh"}]}\n')


def v2_conn(addr=None):
    c = conn(addr=addr or OPT.socket)
    need(c.hello(vmin=1, vmax=2)[0] == 2, 'HELLO 1..2: version not 2')
    return c


def submit_files(c, tag, fds, atts, scene=MESH_SCENE, flags=4, **kw):
    """A SUBMIT with FILES, the descriptors passed along with its bytes."""
    msg = frame(SUBMIT, tag, submit_msg(scene, flags=flags, atts=atts, **kw))
    if fds:
        socket.send_fds(c.sock, [msg], fds)
    else:
        c.send_raw(msg)


@contextlib.contextmanager
def tri_mesh_file():
    """A temporary TRI_MESH file, open for reading: (path, fd)."""
    d = tempfile.mkdtemp(prefix='abuse-files.')
    path = os.path.join(d, 'tri.tmsh')
    with open(path, 'wb') as f:
        f.write(TRI_MESH)
    fd = os.open(path, os.O_RDONLY)
    try:
        yield path, fd
    finally:
        os.close(fd)
        os.unlink(path)
        os.rmdir(d)


def files_case(fn):
    """Skipped without a Unix socket (or a Python without send_fds)."""
    def run(ctx):
        if OPT.socket and hasattr(socket, 'send_fds'):
            fn(ctx)
    run.__name__ = fn.__name__
    return case(run)


@files_case
def files_attachment_by_descriptor(ctx):
    """Only the scene is uploaded; the mesh comes from the open file, which
    the client may change once ACCEPTED came: the job keeps its copy."""
    with tri_mesh_file() as (path, fd):
        c = v2_conn()
        submit_files(c, 20, [fd], [('tri.tmsh', len(TRI_MESH))])
        mtype, rtag, p = recv(c, 'SUBMIT with FILES')
        need(mtype == READY, 'SUBMIT with FILES: expected READY, got %s%s'
             % (pc.TYPE_NAMES[mtype], ': %s' % pc.decode_error(p)
                if mtype == ERROR else ''))
        (n,) = struct.unpack('<Q', p)
        need(n == len(MESH_SCENE), 'READY for %d bytes, the scene has %d'
             % (n, len(MESH_SCENE)))
        upload(c, 20, MESH_SCENE)
        mtype, rtag, p = recv(c, 'SUBMIT_END with FILES')
        need(mtype == ACCEPTED, 'FILES upload: expected ACCEPTED, got %s%s'
             % (pc.TYPE_NAMES[mtype], ': %s' % pc.decode_error(p)
                if mtype == ERROR else ''))
        job = pc.decode_accepted(p)[0]
        with open(path, 'wb') as f:         # too late to matter
            f.write(b'garbage')
        rec = wait_done(job, 30)
        need(rec['state'] == pc.DONE, 'FILES job %d ended %s: %s'
             % (job, rec['state'], rec.get('message')))
        expect_usable(c, 'after a SUBMIT with FILES')
        c.close()


@files_case
def files_after_a_pipelined_ping(ctx):
    """A PING and a SUBMIT with FILES in one send, the descriptors with
    both: they go to the SUBMIT, whose bytes they came with."""
    with tri_mesh_file() as (path, fd):
        c = v2_conn()
        msg = frame(PING, 36, b'\0' * 8) + frame(
            SUBMIT, 37, submit_msg(MESH_SCENE, flags=4,
                                   atts=[('tri.tmsh', len(TRI_MESH))]))
        socket.send_fds(c.sock, [msg], [fd])
        mtype, rtag, p = recv(c, 'PING before SUBMIT with FILES')
        need(mtype == PONG and rtag == 36, 'expected PONG first, got %s'
             % pc.TYPE_NAMES[mtype])
        mtype, rtag, p = recv(c, 'SUBMIT with FILES after a PING')
        need(mtype == READY and rtag == 37, 'expected READY, got %s%s'
             % (pc.TYPE_NAMES[mtype], ': %s' % pc.decode_error(p)
                if mtype == ERROR else ''))
        c.close()


@files_case
def files_refused(ctx):
    """Descriptors that cannot be the attachments: BAD_REQUEST naming the
    attachment, before any upload, not fatal."""
    d = tempfile.mkdtemp(prefix='abuse-files.')
    path = os.path.join(d, 'tri.tmsh')
    fifo = os.path.join(d, 'fifo')
    with open(path, 'wb') as f:
        f.write(TRI_MESH)
    os.mkfifo(fifo)
    rd = os.open(path, os.O_RDONLY)
    wr = os.open(path, os.O_WRONLY)
    ff = os.open(fifo, os.O_RDWR)           # a pipe would block a reader
    att = [('tri.tmsh', len(TRI_MESH))]
    tests = [
        ('no descriptor', [], att, r'1 attachments, but 0 file descriptors'),
        ('two descriptors for one attachment', [rd, rd], att,
         r'1 attachments, but 2'),
        ('a FIFO', [ff], att, r'tri\.tmsh: .*not a regular file'),
        ('a write-only file', [wr], att, r'tri\.tmsh: .*not open for reading'),
        ('a size other than the manifest\'s', [rd],
         [('tri.tmsh', len(TRI_MESH) + 1)], r'tri\.tmsh: the file has'),
        ('no attachments', [rd], [], r'without attachments'),
    ]

    def one(t):
        what, fds, atts, msg = t
        c = v2_conn()
        submit_files(c, 30, fds, atts)
        expect_error(c, 'BAD_REQUEST', 0, 'FILES with ' + what, tag=30,
                     msg_re=msg)
        expect_usable(c, 'after FILES with ' + what)
        c.close()
    try:
        each(tests, one)
        # version 1, or TCP: the flag is not there
        c = conn(addr=OPT.socket)
        c.hello()
        submit_files(c, 31, [rd], att)
        expect_error(c, 'BAD_REQUEST', 0, 'FILES in version 1', tag=31,
                     msg_re='version 2')
        c.close()
        c = v2_conn(OPT.server)
        submit_files(c, 32, [], att)
        expect_error(c, 'BAD_REQUEST', 0, 'FILES over TCP', tag=32,
                     msg_re='Unix socket')
        c.close()
        # descriptors belong to the frame they came with: with a SUBMIT
        # without FILES they are refused, with any other frame fatal
        c = v2_conn()
        submit_files(c, 34, [rd], att, flags=0)
        expect_error(c, 'BAD_REQUEST', 0, 'descriptors with a SUBMIT without '
                     'FILES', tag=34, msg_re='does not have the flag FILES')
        expect_usable(c, 'after descriptors with a SUBMIT without FILES')
        c.close()
        c = v2_conn()
        socket.send_fds(c.sock, [frame(PING, 35, b'\0' * 8)], [rd])
        expect_error(c, 'BAD_REQUEST', 1, 'descriptors with a PING',
                     msg_re='only with a SUBMIT', codes=None)
        # more descriptors than any SUBMIT can claim end the connection
        c = v2_conn()
        socket.send_fds(c.sock, [frame(PING, 33, b'\0' * 8)], [rd] * 65)
        mtype, rtag, p = recv(c, '65 descriptors')
        if mtype == PONG:
            mtype, rtag, p = recv(c, '65 descriptors')
        need(mtype == ERROR and pc.decode_error(p, rtag).fatal,
             '65 descriptors: expected a fatal ERROR, got %s'
             % pc.TYPE_NAMES[mtype])
        expect_closed(c, '65 descriptors')
    finally:
        for fd in (rd, wr, ff):
            os.close(fd)
        for p_ in (path, fifo):
            os.unlink(p_)
        os.rmdir(d)


# -- upload state machine

@case
def data_without_submit(ctx):
    c = hello_conn()
    c.send(DATA, 2, struct.pack('<Q', 0) + pc.enc_bytes(b'{}'))
    expect_error(c, 'SEQUENCE', 1, 'DATA without SUBMIT')
    c = hello_conn()
    c.send(SUBMIT_END, 2)
    expect_error(c, 'SEQUENCE', 1, 'SUBMIT_END without SUBMIT')


def start_upload(tag=6, scene=EMPTY_SCENE, **kw):
    c = hello_conn()
    c.send(SUBMIT, tag, submit_msg(scene, **kw))
    mtype, rtag, p = recv(c, 'SUBMIT')
    need(mtype == READY, 'SUBMIT: expected READY, got %s'
         % (pc.decode_error(p) if mtype == ERROR else pc.TYPE_NAMES[mtype]))
    need(rtag == tag, 'READY with tag %d, SUBMIT had %d' % (rtag, tag))
    need(pc.decode_ready(p) == len(scene), 'READY upload_bytes wrong')
    return c


def data(off, b):
    return struct.pack('<Q', off) + pc.enc_bytes(b)


@case
def bad_data_offset(ctx):
    c = start_upload()
    c.send(DATA, 6, data(5, EMPTY_SCENE[:10]))
    expect_error(c, 'BAD_REQUEST', 1, 'first DATA at offset 5')
    c = start_upload()
    c.send(DATA, 6, data(0, EMPTY_SCENE[:10]))
    c.send(DATA, 6, data(9, EMPTY_SCENE[9:]))      # overlaps by one byte
    expect_error(c, 'BAD_REQUEST', 1, 'second DATA at offset 9, not 10')
    c = start_upload()
    c.send(DATA, 6, data(0, EMPTY_SCENE[:10]))
    c.send(DATA, 6, data(11, EMPTY_SCENE[11:]))    # a gap of one byte
    expect_error(c, 'BAD_REQUEST', 1, 'second DATA at offset 11, not 10')


@case
def upload_size_violations(ctx):
    def past_total():
        c = start_upload()
        c.send(DATA, 6, data(0, EMPTY_SCENE + b' '))
        expect_error(c, 'BAD_REQUEST', 1, 'DATA past the declared total')

    def short():
        c = start_upload()
        c.send(DATA, 6, data(0, EMPTY_SCENE[:-1]))
        c.send(SUBMIT_END, 6)
        expect_error(c, 'BAD_REQUEST', 1, 'SUBMIT_END one byte short')

    def nodata():
        c = start_upload()
        c.send(SUBMIT_END, 6)
        expect_error(c, 'BAD_REQUEST', 1, 'SUBMIT_END with no DATA')

    def empty():
        c = start_upload()
        c.send(DATA, 6, data(0, b''))
        expect_error(c, 'BAD_REQUEST', 1, 'DATA with 0 bytes',
                     codes=['BAD_REQUEST', 'BAD_FRAME'])

    def trailing():
        c = start_upload()
        c.send(DATA, 6, data(0, EMPTY_SCENE) + b'\0')
        expect_error(c, 'BAD_FRAME', 1, 'DATA with a byte after its data')
    each((past_total, short, nodata, empty, trailing), lambda f: f())


@case
def other_frames_during_upload(ctx):
    # 5.1 UPLOAD: only DATA then SUBMIT_END; anything else is fatal
    def one(t):
        mtype, p = t
        c = start_upload()
        c.send(mtype, 6, p)
        expect_error(c, 'SEQUENCE', 1, '%s during an upload'
                     % pc.TYPE_NAMES[mtype], codes=['SEQUENCE', 'BAD_REQUEST'])

    def wrong_tag(_):
        c = start_upload()
        c.send(DATA, 7, data(0, EMPTY_SCENE))      # not the SUBMIT's tag
        c.send(SUBMIT_END, 7)
        e = expect_error(c, None, None, 'DATA with a tag other than '
                         'the SUBMIT\'s', codes=['SEQUENCE', 'BAD_REQUEST'])
        need(e.fatal, 'DATA with the wrong tag: not fatal (5.1: fatal)')
    each(((PING, b'\0' * 8), (STATUS, struct.pack('<Q', 1)),
          (STATUS, struct.pack('<Q', 0)), (LIST, b'\0' * 4),
          (SUBMIT, submit_msg(EMPTY_SCENE)),
          (ATTACH, pc.attach_payload(1, 0))), one)
    each((None,), wrong_tag)


@case
def frames_while_submit_waits(ctx):
    # 5.1 SUBMIT_WAIT: "the client sends nothing until the server answers";
    # a PING sent right behind a SUBMIT that will be refused must not be
    # taken as part of an upload
    c = hello_conn()
    c.send_raw(frame(SUBMIT, 8, submit_msg(EMPTY_SCENE, width=99999)) +
               frame(PING, 9, b'\0' * 8))
    mtype, tag, p = recv(c, 'SUBMIT width 99999')
    need(mtype == ERROR, 'SUBMIT width 99999: got %s' % pc.TYPE_NAMES[mtype])
    err = pc.decode_error(p, tag)
    need(err.name == 'BAD_REQUEST' and not err.fatal,
         'SUBMIT width 99999: %s, expected BAD_REQUEST not fatal' % err)
    mtype, tag, p = recv(c, 'PING after a refused SUBMIT')
    if mtype == ERROR:
        note('PING pipelined behind a SUBMIT: %s' % pc.decode_error(p))
        c.close()
    else:
        need(mtype == PONG and tag == 9, 'PING behind SUBMIT: got %s'
             % pc.TYPE_NAMES[mtype])
        c.close()


@case
def submit_field_errors(ctx):
    """Non-fatal refusals of SUBMIT: nothing was uploaded (5.3 step 2)."""
    big = pc.MAX_ATTACHMENT

    def patch(off, fmt, v):
        p = bytearray(submit_msg(EMPTY_SCENE))
        p[off:off + struct.calcsize(fmt)] = struct.pack(fmt, v)
        return dict(raw=bytes(p))
    tests = [
        ('width 16385', dict(width=16385), 'BAD_REQUEST'),
        ('tile 7', dict(tile=7), 'BAD_REQUEST'),
        ('tile 1025', dict(tile=1025), 'BAD_REQUEST'),
        ('spp 4097', dict(spp=4097), 'BAD_REQUEST'),
        ('pixel_type 3', dict(pixel_type=3), 'BAD_REQUEST'),
        ('pixel_type 0', dict(pixel_type=0), 'BAD_REQUEST'),
        ('compression 8', dict(compression=8), 'BAD_REQUEST'),
        ('priority 101', dict(priority=101), 'BAD_REQUEST'),
        ('scene_size 0', dict(scene_size=0), 'BAD_REQUEST'),
        ('scene_size 64 MiB + 1', dict(scene_size=pc.MAX_SCENE + 1),
         'TOO_LARGE'),
        ('attachment of 1 GiB + 1', dict(atts=[('m.tmsh', big + 1)]),
         'TOO_LARGE'),
        ('attachments above 2 GiB in all',
         dict(atts=[('a.tmsh', big), ('b.tmsh', big), ('c.tmsh', 1)]),
         'TOO_LARGE'),
        ('65 attachments',
         dict(atts=[('m%d.tmsh' % i, 8) for i in range(65)]), 'TOO_LARGE'),
        ('attachment of 0 bytes', dict(atts=[('m.tmsh', 0)]),
         'BAD_REQUEST'),
        ('duplicate attachment names',
         dict(atts=[('m.tmsh', 8), ('m.tmsh', 8)]), 'BAD_REQUEST'),
        ('label of 257 bytes', dict(label='x' * 257), 'TOO_LARGE'),
        ('flags bit 2 (section 11)', patch(0, '<I', 4), 'BAD_REQUEST'),
        ('depth -2', patch(28, '<i', -2), 'BAD_REQUEST'),
        ('depth 17', patch(28, '<i', 17), 'BAD_REQUEST'),
    ]

    def one(t):
        what, kw, code = t
        c = hello_conn()
        raw = kw.pop('raw', None)
        c.send(SUBMIT, 50, raw or submit_msg(EMPTY_SCENE, **kw))
        expect_error(c, code, 0, 'SUBMIT ' + what, tag=50)
        expect_usable(c, 'after SUBMIT ' + what)
        c.close()
    each(tests, one)


@case
def submit_malformed(ctx):
    """Payloads that do not parse: BAD_FRAME (fatal by the table)."""
    ok = submit_msg(EMPTY_SCENE, atts=[('m.tmsh', 8)])
    tests = [
        ('truncated', ok[:-3], ['BAD_FRAME']),
        ('extra byte', ok + b'\0', ['BAD_FRAME']),
        ('attachment_count 0xffffffff, no records',
         submit_msg(EMPTY_SCENE)[:-4] + struct.pack('<I', 0xffffffff),
         ['TOO_LARGE', 'BAD_FRAME']),
        ('attachment name with an empty path component',
         submit_msg(EMPTY_SCENE)[:-4] + struct.pack('<I', 1) +
         pc.enc_str('a//b.tmsh', None) + struct.pack('<Q', 8),
         ['BAD_FRAME', 'BAD_REQUEST']),
        ('attachment name ".."',
         submit_msg(EMPTY_SCENE)[:-4] + struct.pack('<I', 1) +
         pc.enc_str('..', None) + struct.pack('<Q', 8),
         ['BAD_FRAME', 'BAD_REQUEST']),
        ('label with a newline',
         submit_msg(EMPTY_SCENE)[:46] + pc.enc_str('a\nb', None) +
         submit_msg(EMPTY_SCENE)[46 + 2 + len('abuse'):],
         ['BAD_FRAME']),
        ('label with U+202E (right-to-left override)',
         submit_msg(EMPTY_SCENE)[:46] + pc.enc_str('gnp.\u202eexe', None) +
         submit_msg(EMPTY_SCENE)[46 + 2 + len('abuse'):],
         ['BAD_FRAME']),
        ('label with U+009B (CSI)',
         submit_msg(EMPTY_SCENE)[:46] + pc.enc_str('a\u009b2Jb', None) +
         submit_msg(EMPTY_SCENE)[46 + 2 + len('abuse'):],
         ['BAD_FRAME']),
    ]
    for what, p, codes in tests:
        c = hello_conn()
        c.send(SUBMIT, 80, p)
        e = expect_error(c, codes[0], None, 'SUBMIT ' + what, codes=codes)
        if 'name' in what:
            need('attachments[0].name' in e.message,
                 'SUBMIT %s: message does not name attachments[0].name: %r'
                 % (what, e.message))
        if not e.fatal:
            expect_usable(c, 'after SUBMIT ' + what)
            c.close()


@case
def bad_scene_json(ctx):
    c = hello_conn()
    c.send(SUBMIT, 10, submit_msg(BAD_RADIUS_SCENE, scene_name='bad.json'))
    need(recv(c, 'SUBMIT')[0] == READY, 'no READY')
    upload(c, 10, BAD_RADIUS_SCENE)
    e = expect_error(c, 'BAD_SCENE', 0, 'scene with radius -1', tag=10)
    need(re.match(r'bad\.json:5:\d+: objects\[1\]\.radius: ', e.message),
         'BAD_SCENE message lacks file:line:col: path: %r' % e.message)
    expect_usable(c, 'after BAD_SCENE')
    c.send(SUBMIT, 11, submit_msg(SYNTAX_SCENE, scene_name='syn.json'))
    need(recv(c, 'SUBMIT')[0] == READY, 'no READY')
    upload(c, 11, SYNTAX_SCENE, chunk=7)   # in 7-byte DATA frames
    e = expect_error(c, 'BAD_SCENE', 0, 'scene with a syntax error', tag=11)
    need(re.match(r'syn\.json:2:\d+: ', e.message),
         'BAD_SCENE message lacks file:line:col: %r' % e.message)
    expect_usable(c, 'after the second BAD_SCENE')
    # a mesh "file" with no such attachment
    mesh = (b'{"camera": {"position": [0, -10, 2], "look_at": [0, 0, 0]}, '
            b'"objects": [{"type": "mesh", "file": "nope.tmsh"}]}')
    c.send(SUBMIT, 12, submit_msg(mesh, scene_name='m.json'))
    need(recv(c, 'SUBMIT')[0] == READY, 'no READY')
    upload(c, 12, mesh)
    e = expect_error(c, 'BAD_SCENE', 0, 'mesh without its attachment',
                     tag=12)
    need('objects[0].file' in e.message, 'message lacks objects[0].file: %r'
         % e.message)
    expect_usable(c, 'after the third BAD_SCENE')
    c.close()


@case
def resubmission_token(ctx):
    token = 0x5eed0000 + os.getpid()
    c = hello_conn()
    # first try breaks in the middle of the upload: the upload is discarded
    c.send(SUBMIT, 20, submit_msg(EMPTY_SCENE, token=token))
    need(recv(c, 'SUBMIT')[0] == READY, 'no READY')
    c.send(DATA, 20, data(0, EMPTY_SCENE[:10]))
    since, peer = log_size(), peer_name(c)
    c.close()
    # the daemon has seen the close (and discarded the upload) first
    wait_closed_seen([peer], since, 'the broken upload')
    c = hello_conn()
    job = submit_job(c, EMPTY_SCENE, 21, 'resubmit', token=token)
    c.send(SUBMIT, 22, submit_msg(EMPTY_SCENE, token=token))
    mtype, tag, p = recv(c, 'SUBMIT again')
    need(mtype == ACCEPTED, 'same token again: got %s (5.3: ACCEPTED '
         'EXISTING)' % pc.TYPE_NAMES[mtype])
    j2, flags, _ = pc.decode_accepted(p)
    need(j2 == job and flags & pc.F_EXISTING, 'same token: job %d flags %d,'
         ' expected job %d EXISTING' % (j2, flags, job))
    expect_usable(c, 'after ACCEPTED EXISTING')
    c.close()


# -- jobs

@case
def unknown_jobs(ctx):
    c = hello_conn()
    for t, p, what in (
            (STATUS, struct.pack('<Q', 0xdeadbeef00), 'STATUS'),
            (CANCEL, struct.pack('<Q', 0xdeadbeef00), 'CANCEL'),
            (SET_PRIORITY, struct.pack('<Qi', 0xdeadbeef00, 5),
             'SET_PRIORITY'),
            (ATTACH, pc.attach_payload(0xdeadbeef00, 3), 'ATTACH')):
        c.send(t, 30, p)
        expect_error(c, 'NO_SUCH_JOB', 0, what + ' of an unknown job', tag=30)
    expect_usable(c, 'after NO_SUCH_JOB')
    c.send(STATUS, 31, struct.pack('<Q', 0))
    expect_error(c, 'NO_SUCH_JOB', 0, 'STATUS job 0', tag=31,
                 codes=['NO_SUCH_JOB', 'BAD_REQUEST'])
    c.send(STATUS, 32, struct.pack('<I', 1))
    expect_error(c, 'BAD_FRAME', 1, 'STATUS with a 4-byte payload')


def small_job():
    """A finished 100x70 job of 2x2 tiles of 64x64."""
    if 'small' not in CTX:
        c = hello_conn()
        job = submit_job(c, EMPTY_SCENE, 40, 'small job', width=100,
                         height=70, tile=64)
        c.close()
        wait_done(job, 30)
        CTX['small'] = job
    return CTX['small']


def collect_stream(c, tag, what, timeout=GUARD):
    tiles, info, end = [], None, None
    deadline = time.monotonic() + timeout
    while end is None:
        mtype, rtag, p = recv(c, what, max(0.1, deadline - time.monotonic()))
        if rtag != tag:
            continue
        if mtype == IMAGE_INFO:
            need(info is None, '%s: IMAGE_INFO twice' % what)
            info = pc.ImageInfo(p)
        elif mtype == TILE:
            need(info is not None, '%s: TILE before IMAGE_INFO' % what)
            _, tx, ty, chunk = pc.decode_tile(p)
            tiles.append((tx, ty))
        elif mtype == END:
            end = pc.decode_end(p)
        elif mtype == ERROR:
            raise Fail('%s: %s' % (what, pc.decode_error(p)))
    return info, tiles, end


@case
def attach_bitmaps(ctx):
    job = small_job()
    c = hello_conn()
    for have, what in ((b'\0\0', 'bitmap of 2 bytes for 4 tiles'),
                       (b'\xf0', 'bitmap with bits past the last tile'),
                       (b'\0' * 524289, 'bitmap of 524289 bytes')):
        c.send_raw(frame(ATTACH, 41, pc.attach_payload(job, 1, have)))
        if len(have) > 524288:
            expect_error(c, 'TOO_LARGE', 1, 'ATTACH ' + what)
            break
        expect_error(c, 'BAD_REQUEST', 0, 'ATTACH ' + what, tag=41)
    c.close()
    c = hello_conn()
    c.send(ATTACH, 42, pc.attach_payload(job, 4))
    expect_error(c, 'BAD_REQUEST', 0, 'ATTACH flags bit 2', tag=42)
    # a valid bitmap: tiles 0 and 2 held, so only (1,0) and (1,1) come
    c.send(ATTACH, 43, pc.attach_payload(job, 1, b'\x05'))
    info, tiles, end = collect_stream(c, 43, 'ATTACH with bitmap 0x05')
    need(info.tiles_x == 2 and info.tiles_y == 2, 'small job not 2x2 tiles')
    need(sorted(tiles) == [(1, 0), (1, 1)], 'ATTACH bitmap 0x05: got tiles '
         '%s, expected (1,0) and (1,1)' % sorted(tiles))
    need(end['state'] == pc.DONE, 'END state %d' % end['state'])
    # flags 0: just IMAGE_INFO and END
    c.send(ATTACH, 44, pc.attach_payload(job, 0))
    info, tiles, end = collect_stream(c, 44, 'ATTACH flags 0')
    need(not tiles, 'ATTACH flags 0 sent tiles')
    # CANCEL / SET_PRIORITY of a finished job: JOB_STATE
    c.send(CANCEL, 45, struct.pack('<Q', job))
    expect_error(c, 'JOB_STATE', 0, 'CANCEL a finished job', tag=45)
    c.send(SET_PRIORITY, 46, struct.pack('<Qi', job, 1))
    expect_error(c, 'JOB_STATE', 0, 'SET_PRIORITY of a finished job', tag=46)
    c.send(SET_PRIORITY, 47, struct.pack('<Qi', job, -101))
    expect_error(c, 'BAD_REQUEST', 0, 'SET_PRIORITY -101', tag=47,
                 codes=['BAD_REQUEST', 'JOB_STATE'])
    expect_usable(c, 'after ATTACH errors')
    c.close()


@case
def list_jobs(ctx):
    small_job()
    c = hello_conn()
    c.send(LIST, 48, struct.pack('<I', 1 << pc.DONE))
    mtype, tag, p = recv(c, 'LIST done')
    need(mtype == LIST_REPLY and tag == 48, 'LIST: got %s'
         % pc.TYPE_NAMES[mtype])
    r = pc.Reader(p, 'LIST_REPLY')
    total, count = r.fixed('<II', 'total/count')
    need(count <= total and count >= 1, 'LIST total %d count %d'
         % (total, count))
    recs = [pc.decode_record(r) for _ in range(count)]
    r.end()
    need(all(x['state'] == pc.DONE for x in recs), 'LIST mask ignored')
    ids = [x['job'] for x in recs]
    need(ids == sorted(ids), 'LIST not in ascending job id')
    expect_usable(c, 'after LIST')
    c.close()


# -- timing and resources

@case
def stream_order(ctx):
    """5.4: IMAGE_INFO first, a PROGRESS right away, PROGRESS at most every
    250 ms, every tile once, END last and only after every tile. (32 spp:
    a job of a few seconds, so that several PROGRESS frames are judged.)"""
    with open(OPT.scene, 'rb') as f:
        scene = f.read()
    c = hello_conn()
    job = submit_job(c, scene, 120, 'stream', flags=3, width=480,
                     height=270, spp=32, tile=32, pixel_type=1,
                     compression=1)
    seen, progress, info, end = [], [], None, None
    tiles = set()
    deadline = time.monotonic() + 120        # a hang guard
    while end is None:
        mtype, tag, p = recv(c, 'stream of job %d' % job,
                             max(0.1, deadline - time.monotonic()))
        need(tag == 120, 'stream frame %s with tag %d, SUBMIT had 120'
             % (pc.TYPE_NAMES[mtype], tag))
        seen.append(mtype)
        if mtype == IMAGE_INFO:
            need(info is None, 'IMAGE_INFO twice')
            info = pc.ImageInfo(p)
            need(info.job == job and info.width == 480 and
                 info.height == 270 and info.tile_w == 32 and
                 info.spp == 32, 'IMAGE_INFO does not match the SUBMIT')
        elif mtype == PROGRESS:
            pr = pc.decode_progress(p)
            need(pr['job'] == job, 'PROGRESS of another job')
            progress.append((time.monotonic(), pr['done'], pr['state'],
                             pr['elapsed']))
        elif mtype == TILE:
            j, tx, ty, chunk = pc.decode_tile(p)
            need(info is not None and j == job, 'TILE before IMAGE_INFO')
            need(tx < info.tiles_x and ty < info.tiles_y, 'tile outside')
            need(len(chunk) <= info.raw_tile_size(tx, ty), 'chunk too big')
            need((tx, ty) not in tiles, 'tile (%d, %d) twice' % (tx, ty))
            tiles.add((tx, ty))
        elif mtype == END:
            end = pc.decode_end(p)
        else:
            raise Fail('unexpected %s in a stream' % pc.TYPE_NAMES[mtype])
    c.close()
    need(seen[0] == IMAGE_INFO, 'first frame of the stream: %s'
         % pc.TYPE_NAMES[seen[0]])
    need(seen[1] == PROGRESS, 'no PROGRESS right after IMAGE_INFO')
    need(end['state'] == pc.DONE and len(tiles) == info.tiles,
         'END %s after %d of %d tiles' % (pc.STATES[end['state']],
                                          len(tiles), info.tiles))
    dones = [p_[1] for p_ in progress]
    need(dones == sorted(dones), 'PROGRESS tiles_done goes back: %s' % dones)
    if OPT.verbose:
        t0 = progress[0][0]
        print('    progress: %s' % [('%.3f' % (t - t0), d, st, e)
                                    for t, d, st, e in progress],
              file=sys.stderr)
    # The pacing is judged on the daemon's clock: a PROGRESS made while the
    # job runs carries its run time (elapsed_ms) at that moment, so two of
    # them are that far apart however late this client reads them. (Arrival
    # times are not: a client that is slow to read finds frames piled up
    # and reads them at once.) The last one, in the final state, carries the
    # time the job ended, not when it was sent: judged apart, a note.
    running = [p_ for p_ in progress if p_[2] == pc.RUNNING]
    gaps = [b[3] - a[3] for a, b in zip(running, running[1:])]
    need(len(gaps) >= 2 and len(progress) < len(tiles),
         'too little to judge the pacing on: %d PROGRESS while running, %d '
         'tiles' % (len(running), len(tiles)))
    note('stream: %d tiles, %d PROGRESS, shortest gap while running %d ms '
         '(daemon clock), %.3f s (arrival)'
         % (len(tiles), len(progress), min(gaps),
            min(b[0] - a[0] for a, b in zip(progress, progress[1:]))))
    last = progress[-1]
    if last[2] >= pc.DONE and last[0] - progress[-2][0] < 0.25:
        note('the final PROGRESS (state %s) came %.3f s after the previous '
             'one; 5.4 says at most one per 250 ms'
             % (pc.STATES[last[2]], last[0] - progress[-2][0]))
    # 200 ms, not 250: the daemon's pacing clock is read once per pass of
    # its loop and the run time at the snapshot, a little later; a daemon
    # that did not pace would send one per tile, milliseconds apart
    short = [g for g in gaps if g < 200]
    need(not short, 'PROGRESS frames %s ms apart on the daemon\'s clock '
         '(5.4: at most one per 250 ms)' % ', '.join('%d' % g for g in short))


@case
def streams_cancel_permission(ctx):
    """9 unfinished jobs owned by the Unix-socket user: TCP (another owner,
    anonymous) gets PERMISSION for CANCEL/SET_PRIORITY/ATTACH; the owner's
    second connection gets 8 streams and BUSY for the ninth; the owner's
    CANCEL ends every stream with state cancelled."""
    if not OPT.socket:
        raise Fail('needs --socket')
    with open(OPT.scene, 'rb') as f:
        scene = f.read()
    # held: the long jobs stay unfinished (queued) until they are cancelled,
    # however fast or slow the machine
    with queue_held('9 long jobs'):
        one_owner_nine_jobs(scene)


def one_owner_nine_jobs(scene):
    u = pc.Conn(OPT.socket, GUARD)
    u.hello()
    jobs = []
    try:
        for i in range(9):
            jobs.append(submit_job(u, scene, 130 + i, 'long job %d' % i,
                                   width=1280, height=720, spp=64,
                                   priority=-50, pixel_type=1,
                                   compression=1))
        t = hello_conn()
        t.send(CANCEL, 140, struct.pack('<Q', jobs[0]))
        expect_error(t, 'PERMISSION', 0, 'CANCEL of another owner\'s job',
                     tag=140)
        t.send(SET_PRIORITY, 141, struct.pack('<Qi', jobs[1], 5))
        expect_error(t, 'PERMISSION', 0, 'SET_PRIORITY of another owner\'s '
                     'job', tag=141)
        # another owner may not fetch it either (PROTOCOL.md 9.2)
        t.send(ATTACH, 143, pc.attach_payload(jobs[0], pc.F_PROGRESS))
        expect_error(t, 'PERMISSION', 0, 'ATTACH of another owner\'s job',
                     tag=143)
        # the owner's second connection streams them
        w = pc.Conn(OPT.socket, GUARD)
        w.hello()
        for i, j in enumerate(jobs):
            w.send(ATTACH, 150 + i, pc.attach_payload(j, pc.F_PROGRESS))
        infos, busy = set(), None
        deadline = time.monotonic() + GUARD
        while (len(infos) < 8 or busy is None) and \
                time.monotonic() < deadline:
            mtype, tag, p = recv(w, '9 ATTACHes')
            if mtype == IMAGE_INFO:
                infos.add(tag)
            elif mtype == ERROR:
                busy = (tag, pc.decode_error(p, tag))
            elif mtype == END:
                raise Fail('job ended early: %s' % pc.decode_end(p))
        need(len(infos) == 8, 'only %d of 8 streams opened' % len(infos))
        need(busy is not None, 'the ninth ATTACH was not refused')
        need(busy[0] == 158 and busy[1].name == 'BUSY' and
             not busy[1].fatal, 'the ninth stream: tag %d %s, expected '
             'BUSY not fatal' % busy)
        u.send(SET_PRIORITY, 142, struct.pack('<Qi', jobs[1], 7))
        mtype, tag, p = recv(u, 'SET_PRIORITY by the owner')
        need(mtype == OK and tag == 142, 'SET_PRIORITY by the owner: %s'
             % (pc.decode_error(p) if mtype == ERROR else
                pc.TYPE_NAMES[mtype]))
        rec = status(jobs[1])
        need(rec['priority'] == 7, 'priority after SET_PRIORITY: %d'
             % rec['priority'])
        for i, j in enumerate(jobs):
            u.send(CANCEL, 160 + i, struct.pack('<Q', j))
            while True:
                mtype, tag, p = recv(u, 'CANCEL job %d' % j)
                if tag == 160 + i:
                    break
            need(mtype == OK, 'CANCEL job %d by its owner: %s'
                 % (j, pc.decode_error(p) if mtype == ERROR else
                    pc.TYPE_NAMES[mtype]))
            need(p[8] == pc.CANCELLED, 'OK after CANCEL: state %d' % p[8])
        ended = set()
        deadline = time.monotonic() + GUARD
        while len(ended) < 8 and time.monotonic() < deadline:
            mtype, tag, p = recv(w, 'END after CANCEL')
            if mtype == END:
                e = pc.decode_end(p)
                need(e['state'] == pc.CANCELLED, 'END state %d after CANCEL'
                     % e['state'])
                ended.add(tag)
        need(len(ended) == 8, 'only %d of 8 streams got END' % len(ended))
        u.send(CANCEL, 170, struct.pack('<Q', jobs[0]))
        expect_error(u, 'JOB_STATE', 0, 'CANCEL a cancelled job', tag=170)
        w.close()
        t.close()
        jobs = []
    finally:
        for j in jobs:
            try:
                u.send(CANCEL, 1, struct.pack('<Q', j))
            except OSError:
                break
        u.close()


@case
def handshake_timeout(ctx):
    # Each gets TIMEOUT no sooner than the handshake timeout after it
    # connected (a late look only makes that longer) and well before the
    # idle timeout (300 s) could be what ends it: t + GUARD is a hang guard.
    t = OPT.handshake_timeout
    c1 = conn(timeout=t + GUARD)              # says nothing at all
    c2 = conn(timeout=t + GUARD)              # half a HELLO, then stalls
    c2.send_raw(frame(HELLO, 1, hello_payload())[:9])
    c3 = conn(timeout=t + GUARD)              # trickles a HELLO slowly
    hello = frame(HELLO, 1, hello_payload())
    t0 = time.monotonic()
    stop = threading.Event()

    def trickle():
        for b in hello:
            if stop.wait(0.25):
                return
            try:
                c3.send_raw(bytes([b]))
            except OSError:
                return
    th = threading.Thread(target=trickle, daemon=True)
    th.start()
    try:
        for c, what in ((c1, 'silent client'), (c2, 'half a HELLO'),
                        (c3, 'HELLO trickled over %.1f s' % (len(hello) *
                                                             .25))):
            expect_error(c, 'TIMEOUT', 1, what, timeout=t + GUARD)
            dt = time.monotonic() - t0
            need(t * 0.75 <= dt, '%s: TIMEOUT after %.1f s, before the '
                 'handshake timeout of %g s' % (what, dt, t))
    finally:
        stop.set()
        th.join(5)


@case
def trickle_while_rendering(ctx):
    """A client trickling PINGs a byte every 100 ms holds up no render: a
    job submitted once it has begun renders while it is still mid-frame,
    and its PINGs are answered as they complete."""
    c = hello_conn()
    stop = threading.Event()
    sent = [0]
    pings = b''.join(frame(PING, 200 + i, struct.pack('<Q', i))
                     for i in range(200))

    def trickle():
        for i, b in enumerate(pings):
            if stop.wait(0.1):
                return
            try:
                c.send_raw(bytes([b]))
            except OSError:
                return
            sent[0] = i + 1
    th = threading.Thread(target=trickle, daemon=True)
    th.start()

    def wait_sent(n):
        deadline = time.monotonic() + GUARD
        while sent[0] < n and th.is_alive() and time.monotonic() < deadline:
            time.sleep(0.02)
        need(sent[0] >= n, 'the trickler sent %d bytes, not %d'
             % (sent[0], n))
    try:
        wait_sent(1)
        with tempfile.TemporaryDirectory() as d:
            dt = render_with_pyclient(os.path.join(d, 't.exr'), 480, 270,
                                      timeout=2 * GUARD)
        at = sent[0]
        note('job next to a trickling client took %.1f s' % dt)
        need(th.is_alive() and at < len(pings), 'the trickler was done '
             'before the job (%d of %d bytes)' % (at, len(pings)))
        wait_sent(26)               # one whole PING and then some
    finally:
        stop.set()
        th.join(5)
    full = sent[0] // 24
    for i in range(full):
        mtype, tag, p = recv(c, 'PONG %d to the trickled PINGs' % i)
        need(mtype == PONG and tag == 200 + i, 'trickled PING %d: got %s'
             % (i, pc.TYPE_NAMES[mtype]))
    c.close()


@case
def never_reading_client(ctx):
    """Streams a 1 GiB image to a client that never reads. The daemon must
    keep its memory bounded (back-pressure, section 12), serve another
    client meanwhile, and finish the job (its jobs continue)."""
    if not OPT.pid:
        raise Fail('needs --pid')
    W = H = 8192                       # float, no compression: 1 GiB
    c = conn(timeout=30, rcvbuf=65536)
    c.hello()
    c.send(SUBMIT, 60, submit_msg(EMPTY_SCENE, flags=3, width=W, height=H,
                                  pixel_type=2, compression=0, tile=256))
    mtype, tag, p = recv(c, 'big SUBMIT')
    need(mtype == READY, 'big SUBMIT: %s' % (pc.decode_error(p) if mtype ==
                                             ERROR else pc.TYPE_NAMES[mtype]))
    upload(c, 60, EMPTY_SCENE)
    mtype, tag, p = recv(c, 'big SUBMIT_END')
    need(mtype == ACCEPTED, 'big job: %s' % pc.TYPE_NAMES[mtype])
    job = pc.decode_accepted(p)[0]
    # from now on this connection reads nothing
    peak = [vmrss_kb()]
    stop = threading.Event()

    def sample():
        while not stop.wait(0.1):
            try:
                peak[0] = max(peak[0], vmrss_kb())
            except (OSError, ValueError):
                return
    th = threading.Thread(target=sample, daemon=True)
    th.start()
    try:
        # a second stream of the same job on one connection: BAD_REQUEST
        a = hello_conn()
        a.send(ATTACH, 61, pc.attach_payload(job, 0))
        a.send(ATTACH, 62, pc.attach_payload(job, 0))
        got = []
        deadline = time.monotonic() + GUARD
        second = None
        while second is None and time.monotonic() < deadline:
            mtype, tag, p = recv(a, 'double ATTACH')
            got.append((mtype, tag))
            if tag == 62:
                second = (mtype, p)
        need(second is not None, 'second ATTACH unanswered')
        if second[0] == ERROR:
            e = pc.decode_error(second[1])
            need(e.name == 'BAD_REQUEST' and not e.fatal,
                 'second stream of one job: %s, expected BAD_REQUEST' % e)
        else:
            need((END, 61) in got, 'two streams of job %d open on one '
                 'connection (5.4: BAD_REQUEST)' % job)
        a.close()
        with tempfile.TemporaryDirectory() as d:
            dt = render_with_pyclient(os.path.join(d, 'o.exr'),
                                      timeout=2 * GUARD)
        note('job beside a non-reading client took %.1f s' % dt)
        rec = wait_done(job, 90)
        need(rec['state'] == pc.DONE, 'the big job ended %s: %s'
             % (pc.STATES[rec['state']], rec['message']))
        need(daemon_alive(), 'the daemon died')
    finally:
        stop.set()
        th.join(5)
        c.close()
    note('daemon peak VmRSS with a 1 GiB image pending: %d MB'
         % (peak[0] // 1024))
    need(peak[0] < OPT.max_rss_mb * 1024, 'daemon VmRSS peaked at %d MB '
         '(limit %d MB)' % (peak[0] // 1024, OPT.max_rss_mb))


@case
def owner_connection_cap(ctx):
    # One owner (this peer's address) may hold max_connections_per_user
    # connections (32 by default, PROTOCOL.md 10); the next one is refused
    # with a fatal BUSY before a byte is read, and closing them frees the
    # places again.
    cap = OPT.per_owner
    conns = []
    try:
        for _ in range(cap):
            conns.append(conn(timeout=20))
        for c in conns:
            c.send(HELLO, 1, hello_payload())
        for i, c in enumerate(conns):
            mtype, tag, p = recv(c, 'connection %d of %d' % (i + 1, cap), 20)
            need(mtype == HELLO_OK, 'connection %d of %d: %s'
                 % (i + 1, cap, pc.decode_error(p) if mtype == ERROR else
                    pc.TYPE_NAMES[mtype]))
        extra = conn(timeout=20)
        mtype, tag, p = recv(extra, 'connection %d' % (cap + 1), 20)
        need(mtype == ERROR, 'connection %d of one owner was not refused: %s'
             % (cap + 1, pc.TYPE_NAMES.get(mtype, mtype)))
        e = pc.decode_error(p)
        need(e.code == 9 and e.fatal and 'from you' in e.message,
             'connection %d: expected a fatal BUSY naming the owner cap, got '
             '%s' % (cap + 1, e))
        extra.close()
    finally:
        for i, c in enumerate(conns):
            if i % 2:
                c.sock.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER,
                                  struct.pack('ii', 1, 0))
            c.close()
    # the places come back once the daemon has seen the closes
    wait_admitted('after closing %d connections' % cap)
    # and many that connect and go without a word (half of them refused)
    conns = [conn() for _ in range(2 * cap)]
    for c in conns:
        c.close()
    wait_admitted('after %d connections that said nothing' % (2 * cap))


def wait_admitted(what, limit_s=20):
    """Waits until a new connection gets HELLO_OK (the daemon has taken
    the closes of earlier ones); a refusal meanwhile is BUSY."""
    deadline = time.monotonic() + limit_s
    while True:
        c = conn(timeout=limit_s)
        c.send(HELLO, 1, hello_payload())
        mtype, tag, p = recv(c, 'a connection ' + what, limit_s)
        c.close()
        if mtype == HELLO_OK:
            return
        e = pc.decode_error(p)
        need(e.code == 9, 'a connection %s: %s' % (what, e))
        need(time.monotonic() < deadline, 'no connection admitted %d s %s'
             % (limit_s, what))
        time.sleep(0.02)


# ----------------------------------------------------------------- main

CTX = {}


def main():
    global OPT
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--server', required=True, help='HOST:PORT (loopback)')
    ap.add_argument('--socket', help='the daemon\'s Unix socket')
    ap.add_argument('--log', help='the daemon\'s log (default: its standard '
                    'error, when that is a file)')
    ap.add_argument('--pid', type=int, help='the daemon\'s process id')
    ap.add_argument('--handshake-timeout', type=float, default=10.0)
    ap.add_argument('--scene', default=os.path.join(ROOT, 'scenes',
                                                    'fig3.json'))
    ap.add_argument('--max-rss-mb', type=int, default=500)
    ap.add_argument('--per-owner', type=int, default=32,
                    help='the daemon\'s max_connections_per_user')
    ap.add_argument('--only', help='comma-separated case names')
    ap.add_argument('--list', action='store_true')
    ap.add_argument('-v', '--verbose', action='store_true')
    OPT = ap.parse_args()
    host = pc.parse_address(OPT.server)
    if host[0] != 'tcp' or host[1][0] not in ('127.0.0.1', '::1',
                                              'localhost'):
        ap.error('--server must be a loopback HOST:PORT')
    if OPT.list:
        print('\n'.join(f.__name__ for f in CASES))
        return 0
    only = set(OPT.only.split(',')) if OPT.only else None
    passed = failed = 0
    t_all = time.monotonic()
    for fn in CASES:
        if only and fn.__name__ not in only:
            continue
        t0 = time.monotonic()
        err = None
        try:
            fn(CTX)
        except Fail as e:
            err = str(e)
        except (pc.ProtocolError, pc.ServerError, OSError, EOFError,
                struct.error) as e:
            err = '%s: %s' % (type(e).__name__, e)
        if err is None:
            if not daemon_alive():
                err = 'the daemon process is gone'
            else:
                try:
                    fresh_hello()
                except Exception as e:     # noqa: BLE001 -- any failure
                    err = 'no answer to a fresh HELLO afterwards: %s' % e
        dt = time.monotonic() - t0
        if err is None:
            passed += 1
            print('ok   %-36s %5.1fs' % (fn.__name__, dt), flush=True)
        else:
            failed += 1
            print('FAIL %-36s %5.1fs  %s' % (fn.__name__, dt, err),
                  flush=True)
            if not daemon_alive():
                print('abuse: the daemon died; stopping', flush=True)
                break
    for n in NOTES:
        print('note: ' + n)
    print('abuse: %d passed, %d failed (%.1f s)'
          % (passed, failed, time.monotonic() - t_all))
    return 1 if failed else 0


if __name__ == '__main__':
    sys.exit(main())
