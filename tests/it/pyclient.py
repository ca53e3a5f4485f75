#!/usr/bin/env python3
"""pyclient.py -- a TSRP (Tessera render protocol, version 1) client written
from proto/PROTOCOL.md alone, with the Python standard library only.

It proves the specification is complete: it connects, says HELLO, submits a
scene with its mesh attachments, uploads it in DATA frames, receives the
job's stream and writes the tiled OpenEXR file itself (container in pure
Python, chunk bytes exactly as the TILE frames carry them).

    pyclient.py --server ADDR submit SCENE.json -o OUT.exr
                [--width W] [--height H] [--spp N] [--depth D] [--tile N]
                [--float] [--compression NAME] [--label TEXT]
                [--priority P] [--retries N] [-q]
    pyclient.py --server ADDR fetch JOB -o OUT.exr
    pyclient.py --server ADDR status JOB
    pyclient.py --server ADDR ping

ADDR is HOST:PORT ([v6]:PORT too) or the path of a Unix socket; the default
is $TESSERA_SERVER. Exit status: 0 done, 1 the job failed or was cancelled
or the server refused, 2 usage, 3 protocol violation by the server, 4
connection problem.

The module is also imported by abuse.py for its frame helpers.
"""

import argparse
import json
import os
import socket
import struct
import sys
import time

# --------------------------------------------------------------- section 4

MAGIC = b'TSRP'
HEADER = struct.Struct('<4sHHII')

HELLO, PING, SUBMIT, DATA, SUBMIT_END, ATTACH, STATUS, LIST, CANCEL, \
    SET_PRIORITY = range(0x01, 0x0b)
ERROR, HELLO_OK, PONG, READY, ACCEPTED, IMAGE_INFO, TILE, PROGRESS, END, \
    STATUS_REPLY, LIST_REPLY, OK = range(0x40, 0x4c)

TYPE_NAMES = {
    HELLO: 'HELLO', PING: 'PING', SUBMIT: 'SUBMIT', DATA: 'DATA',
    SUBMIT_END: 'SUBMIT_END', ATTACH: 'ATTACH', STATUS: 'STATUS',
    LIST: 'LIST', CANCEL: 'CANCEL', SET_PRIORITY: 'SET_PRIORITY',
    ERROR: 'ERROR', HELLO_OK: 'HELLO_OK', PONG: 'PONG', READY: 'READY',
    ACCEPTED: 'ACCEPTED', IMAGE_INFO: 'IMAGE_INFO', TILE: 'TILE',
    PROGRESS: 'PROGRESS', END: 'END', STATUS_REPLY: 'STATUS_REPLY',
    LIST_REPLY: 'LIST_REPLY', OK: 'OK',
}

# payload limit per type (section 4 table)
TYPE_LIMITS = {
    HELLO: 4096, PING: 8, SUBMIT: 17525, DATA: 1048588, SUBMIT_END: 0,
    ATTACH: 524304, STATUS: 8, LIST: 4, CANCEL: 8, SET_PRIORITY: 12,
    ERROR: 4096, HELLO_OK: 4096, PONG: 8, READY: 8, ACCEPTED: 16,
    IMAGE_INFO: 43, TILE: 16777236, PROGRESS: 45, END: 1051,
    STATUS_REPLY: 1626, LIST_REPLY: 6660104, OK: 9,
}
MAX_PAYLOAD = 16842752

# --------------------------------------------------------------- section 6

ERROR_CODES = {
    1: 'BAD_FRAME', 2: 'VERSION', 3: 'TOO_LARGE', 4: 'UNKNOWN_TYPE',
    5: 'SEQUENCE', 6: 'BAD_REQUEST', 7: 'BAD_SCENE', 8: 'NO_SUCH_JOB',
    9: 'BUSY', 10: 'INTERNAL', 11: 'AUTH', 12: 'PERMISSION',
    13: 'JOB_STATE', 14: 'TIMEOUT', 15: 'SHUTDOWN', 16: 'LIMIT',
}
CODE = {v: k for k, v in ERROR_CODES.items()}

# --------------------------------------------------------------- section 9

STATES = {1: 'queued', 2: 'running', 3: 'done', 4: 'failed', 5: 'cancelled',
          6: 'blocked'}
QUEUED, RUNNING, DONE, FAILED, CANCELLED = 1, 2, 3, 4, 5

# SUBMIT / ATTACH flags (7.5, 7.10), ACCEPTED flags (7.9)
F_TILES, F_PROGRESS = 1, 2
F_EXISTING = 1

COMPRESSIONS = ['none', 'rle', 'zips', 'zip', 'piz', 'pxr24', 'b44', 'b44a']
PIXEL_TYPES = {1: 'half', 2: 'float'}

# section 10
DATA_CHUNK = 1048576
MAX_SCENE = 67108864
MAX_ATTACHMENTS = 64
MAX_ATTACHMENT = 1073741824
MAX_ATTACHMENTS_TOTAL = 2147483648
MAX_LABEL = 256
MAX_NAME = 255
MAX_MESSAGE = 1024
MAX_SOFTWARE = 128

SOFTWARE = 'pyclient 1 (tessera tests)'


class ProtocolError(Exception):
    """The server broke the protocol (or the stream ended unexpectedly)."""


class ServerError(Exception):
    """The server answered ERROR."""

    def __init__(self, job, code, fatal, message, tag=0):
        self.job, self.code, self.fatal, self.message, self.tag = \
            job, code, fatal, message, tag
        name = ERROR_CODES.get(code, 'code %d' % code)
        super().__init__('%s%s: %s' % (name, ' (fatal)' if fatal else '',
                                       message))

    @property
    def name(self):
        return ERROR_CODES.get(self.code, 'code %d' % self.code)


# --------------------------------------------------------------- section 3

def check_str(text_bytes, kind, limit, field):
    """Validates a str field's bytes (section 3); returns the text."""
    if len(text_bytes) > limit:
        raise ProtocolError('%s: %d bytes, limit %d'
                            % (field, len(text_bytes), limit))
    try:
        text = text_bytes.decode('utf-8')   # strict: no overlong/surrogates
    except UnicodeDecodeError as e:
        raise ProtocolError('%s: invalid UTF-8 at byte %d' % (field, e.start))
    for i, b in enumerate(text_bytes):
        if b == 0 or b == 0x7f or (b < 0x20 and not
                                   (kind == 'text' and b in (0x09, 0x0a))):
            raise ProtocolError('%s: forbidden byte 0x%02x at byte %d'
                                % (field, b, i))
    for i, ch in enumerate(text):
        cp = ord(ch)
        if (0x80 <= cp <= 0x9f or cp in (0x061c, 0x200e, 0x200f) or
                0x2028 <= cp <= 0x202e or 0x2066 <= cp <= 0x2069):
            raise ProtocolError('%s: display control U+%04X at character %d'
                                % (field, cp, i))
    if kind == 'name' and ('/' in text or '\\' in text or
                           text in ('.', '..')):
        raise ProtocolError('%s: not a valid name: %r' % (field, text))
    if kind == 'path' and (not text or text.startswith('/') or '\\' in text or
                           any(p in ('', '.', '..') for p in text.split('/'))):
        raise ProtocolError('%s: not a valid path: %r' % (field, text))
    return text


def enc_str(text, kind='line', limit=MAX_MESSAGE, field='str'):
    b = text.encode('utf-8') if isinstance(text, str) else bytes(text)
    if kind is not None:
        check_str(b, kind, limit, field)
    return struct.pack('<H', len(b)) + b


def enc_bytes(b):
    return struct.pack('<I', len(b)) + bytes(b)


class Reader:
    """Decodes a payload field by field, checking every length."""

    def __init__(self, payload, what):
        self.p, self.pos, self.what = payload, 0, what

    def take(self, n, field):
        if n > len(self.p) - self.pos:
            raise ProtocolError('%s: truncated at %s (need %d bytes, %d left)'
                                % (self.what, field, n,
                                   len(self.p) - self.pos))
        b = self.p[self.pos:self.pos + n]
        self.pos += n
        return b

    def fixed(self, fmt, field):
        s = struct.Struct(fmt)
        return s.unpack(self.take(s.size, field))

    def str(self, kind, limit, field):
        (n,) = self.fixed('<H', field)
        if n > limit:
            raise ProtocolError('%s: %s has %d bytes, limit %d'
                                % (self.what, field, n, limit))
        return check_str(self.take(n, field), kind, limit,
                         '%s.%s' % (self.what, field))

    def bytes(self, limit, field):
        (n,) = self.fixed('<I', field)
        if n > limit:
            raise ProtocolError('%s: %s has %d bytes, limit %d'
                                % (self.what, field, n, limit))
        return self.take(n, field)

    def end(self, extensible=False):
        if not extensible and self.pos != len(self.p):
            raise ProtocolError('%s: %d bytes after the last field'
                                % (self.what, len(self.p) - self.pos))


# --------------------------------------------------------------- framing

def frame(mtype, tag, payload=b'', flags=0, length=None, magic=MAGIC):
    """Builds a frame; abuse.py overrides flags, length or magic."""
    if length is None:
        length = len(payload)
    return HEADER.pack(magic, mtype, flags, length, tag) + payload


def hello_payload(vmin=1, vmax=1, method=0, software=SOFTWARE, creds=b''):
    return struct.pack('<HHH', vmin, vmax, method) + \
        enc_str(software, None) + enc_bytes(creds)


def parse_address(addr):
    """('unix', path) or ('tcp', (host, port))."""
    if addr.startswith('['):
        host, _, port = addr[1:].partition(']:')
        return 'tcp', (host, int(port))
    if '/' in addr or ':' not in addr:
        return 'unix', addr
    host, _, port = addr.rpartition(':')
    return 'tcp', (host, int(port))


class Conn:
    """One TSRP connection, client side."""

    def __init__(self, addr, timeout=60.0):
        kind, where = parse_address(addr)
        if kind == 'unix':
            self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        else:
            fam = socket.AF_INET6 if ':' in where[0] else socket.AF_INET
            self.sock = socket.socket(fam, socket.SOCK_STREAM)
            # small frames (SUBMIT_END) must not wait for Nagle's delay
            self.sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self.sock.settimeout(timeout)
        self.sock.connect(where)
        self.rbuf = bytearray()

    def close(self):
        try:
            self.sock.close()
        except OSError:
            pass

    def settimeout(self, t):
        self.sock.settimeout(t)

    def send_raw(self, b):
        self.sock.sendall(b)

    def send(self, mtype, tag, payload=b''):
        if len(payload) > TYPE_LIMITS[mtype]:
            raise ValueError('%s payload of %d bytes exceeds %d'
                             % (TYPE_NAMES[mtype], len(payload),
                                TYPE_LIMITS[mtype]))
        self.sock.sendall(frame(mtype, tag, payload))

    def recv_exact(self, n):
        while len(self.rbuf) < n:
            part = self.sock.recv(max(65536, n - len(self.rbuf)))
            if not part:
                raise EOFError('connection closed by the server')
            self.rbuf += part
        b = bytes(self.rbuf[:n])
        del self.rbuf[:n]
        return b

    def recv_frame(self):
        """Reads one frame, checking the header before reading the payload
        (section 4). Returns (type, tag, payload)."""
        magic, mtype, flags, length, tag = HEADER.unpack(self.recv_exact(16))
        if magic != MAGIC:
            raise ProtocolError('bad magic %r' % magic)
        if flags != 0:
            raise ProtocolError('flags 0x%04x in a %s frame'
                                % (flags, TYPE_NAMES.get(mtype, mtype)))
        if mtype not in TYPE_NAMES:
            raise ProtocolError('unknown frame type 0x%02x' % mtype)
        if mtype < 0x40:
            raise ProtocolError('client-only type %s from the server'
                                % TYPE_NAMES[mtype])
        if length > TYPE_LIMITS[mtype] or length > MAX_PAYLOAD:
            raise ProtocolError('%s payload of %d bytes exceeds the limit '
                                'of %d' % (TYPE_NAMES[mtype], length,
                                           TYPE_LIMITS[mtype]))
        return mtype, tag, self.recv_exact(length)

    def reply(self, tag, request):
        """The next frame, which must answer tag; ERROR is raised."""
        mtype, rtag, p = self.recv_frame()
        if rtag != tag:
            raise ProtocolError('%s with tag %d, %s had %d'
                                % (TYPE_NAMES[mtype], rtag, request, tag))
        if mtype == ERROR:
            raise decode_error(p, rtag)
        return mtype, p

    def hello(self, tag=1, vmin=1, vmax=1):
        """Handshake; returns (version, software)."""
        self.send(HELLO, tag, hello_payload(vmin, vmax))
        mtype, rtag, p = self.recv_frame()
        if mtype == ERROR:
            raise decode_error(p, rtag)
        if mtype != HELLO_OK:
            raise ProtocolError('expected HELLO_OK, got %s'
                                % TYPE_NAMES[mtype])
        if rtag != tag:
            raise ProtocolError('HELLO_OK with tag %d, HELLO had %d'
                                % (rtag, tag))
        r = Reader(p, 'HELLO_OK')
        (version,) = r.fixed('<H', 'version')
        software = r.str('line', MAX_SOFTWARE, 'software')
        r.end(extensible=True)
        if not vmin <= version <= vmax:
            raise ProtocolError('server chose version %d outside %d..%d'
                                % (version, vmin, vmax))
        return version, software


# --------------------------------------------------------------- section 7

def decode_error(p, tag=0):
    r = Reader(p, 'ERROR')
    job, code, fatal = r.fixed('<QHB', 'job_id/code/fatal')
    message = r.str('text', MAX_MESSAGE, 'message')
    r.end(extensible=True)
    if code == 0:
        raise ProtocolError('ERROR with code 0')
    if fatal not in (0, 1):
        raise ProtocolError('ERROR.fatal is %d, not a boolean' % fatal)
    return ServerError(job, code, fatal, message, tag)


def decode_accepted(p):
    r = Reader(p, 'ACCEPTED')
    job, flags, qpos = r.fixed('<QII', 'fields')
    r.end()
    if job == 0:
        raise ProtocolError('ACCEPTED job id 0')
    if flags & ~F_EXISTING:
        raise ProtocolError('ACCEPTED flags 0x%x' % flags)
    return job, flags, qpos


def decode_ready(p):
    r = Reader(p, 'READY')
    (n,) = r.fixed('<Q', 'upload_bytes')
    r.end()
    return n


class ImageInfo:
    FMT = '<QIIIIIIIIBBB'

    def __init__(self, p):
        r = Reader(p, 'IMAGE_INFO')
        (self.job, self.width, self.height, self.tile_w, self.tile_h,
         self.tiles_x, self.tiles_y, self.spp, self.depth, self.pixel_type,
         self.compression, self.channels) = r.fixed(self.FMT, 'fields')
        r.end()
        self.raw = p
        bad = []
        if not 1 <= self.width <= 16384:
            bad.append('width %d' % self.width)
        if not 1 <= self.height <= 16384:
            bad.append('height %d' % self.height)
        if not 8 <= self.tile_w <= 1024:
            bad.append('tile_w %d' % self.tile_w)
        if not 8 <= self.tile_h <= 1024:
            bad.append('tile_h %d' % self.tile_h)
        if not bad:
            if self.tiles_x != -(-self.width // self.tile_w):
                bad.append('tiles_x %d' % self.tiles_x)
            if self.tiles_y != -(-self.height // self.tile_h):
                bad.append('tiles_y %d' % self.tiles_y)
        if not 1 <= self.spp <= 4096:
            bad.append('spp %d' % self.spp)
        if self.depth > 16:
            bad.append('depth %d' % self.depth)
        if self.pixel_type not in PIXEL_TYPES:
            bad.append('pixel_type %d' % self.pixel_type)
        if self.compression > 7:
            bad.append('compression %d' % self.compression)
        if self.channels != 4:
            bad.append('channels %d' % self.channels)
        if bad:
            raise ProtocolError('IMAGE_INFO out of range: ' + ', '.join(bad))

    @property
    def tiles(self):
        return self.tiles_x * self.tiles_y

    def raw_tile_size(self, tx, ty):
        w = min(self.tile_w, self.width - tx * self.tile_w)
        h = min(self.tile_h, self.height - ty * self.tile_h)
        return w * h * 4 * (2 if self.pixel_type == 1 else 4)

    def __str__(self):
        return '%dx%d, tiles %dx%d (%dx%d), %s, %s, %d spp' % (
            self.width, self.height, self.tile_w, self.tile_h, self.tiles_x,
            self.tiles_y, PIXEL_TYPES[self.pixel_type],
            COMPRESSIONS[self.compression], self.spp)


def decode_tile(p):
    r = Reader(p, 'TILE')
    job, tx, ty = r.fixed('<QII', 'fields')
    chunk = r.bytes(16777216, 'chunk')
    r.end()
    if not chunk:
        raise ProtocolError('TILE (%d, %d): empty chunk' % (tx, ty))
    return job, tx, ty, chunk


def decode_progress(p):
    r = Reader(p, 'PROGRESS')
    f = r.fixed('<QIIQQqIB', 'fields')
    r.end()
    job, done, total, rays, elapsed, eta, qpos, state = f
    if done > total:
        raise ProtocolError('PROGRESS %d/%d tiles' % (done, total))
    if state not in STATES:
        raise ProtocolError('PROGRESS state %d' % state)
    return dict(job=job, done=done, total=total, rays=rays, elapsed=elapsed,
                eta=eta, queue_pos=qpos, state=state)


def decode_end(p):
    r = Reader(p, 'END')
    job, rays, elapsed, state = r.fixed('<QQQB', 'fields')
    message = r.str('text', MAX_MESSAGE, 'message')
    r.end()
    if state not in (DONE, FAILED, CANCELLED):
        raise ProtocolError('END state %d' % state)
    return dict(job=job, rays=rays, elapsed=elapsed, state=state,
                message=message)


def decode_record(r):
    f = r.fixed('<QiIIIIIIQqqqQqB', 'job record')
    keys = ('job', 'priority', 'tiles_done', 'tiles_total', 'width',
            'height', 'spp', 'queue_pos', 'rays', 'submitted_ms',
            'started_ms', 'finished_ms', 'elapsed_ms', 'eta_ms', 'state')
    rec = dict(zip(keys, f))
    rec['label'] = r.str('line', MAX_LABEL, 'label')
    rec['scene_name'] = r.str('line', MAX_NAME, 'scene_name')
    rec['message'] = r.str('text', MAX_MESSAGE, 'message')
    if rec['state'] not in STATES:
        raise ProtocolError('job record state %d' % rec['state'])
    return rec


def submit_payload(flags, priority, token, width, height, spp, depth,
                   tile_w, tile_h, pixel_type, compression, scene_size,
                   label, scene_name, attachments, check=True):
    """SUBMIT (7.5); check=False lets abuse.py build invalid strings."""
    p = struct.pack('<IiQIIIiIIBBI', flags, priority, token, width, height,
                    spp, depth, tile_w, tile_h, pixel_type, compression,
                    scene_size)
    p += enc_str(label, 'line' if check else None, MAX_LABEL, 'label')
    p += enc_str(scene_name, 'name' if check else None, MAX_NAME,
                 'scene_name')
    p += struct.pack('<I', len(attachments))
    for name, size in attachments:
        p += enc_str(name, 'path' if check else None, MAX_NAME,
                     'attachment name')
        p += struct.pack('<Q', size)
    return p


# --------------------------------------------------------------- section 8

EXR_MAGIC = b'\x76\x2f\x31\x01'
EXR_TILED = 0x200


def exr_attr(name, atype, value):
    return (name.encode() + b'\0' + atype.encode() + b'\0' +
            struct.pack('<i', len(value)) + value)


def exr_header(info):
    """The header attributes section 8 prescribes, sorted by name."""
    chl = b''
    for ch in ('A', 'B', 'G', 'R'):
        # name, pixel type, pLinear 0, 3 reserved bytes, x/y sampling 1
        chl += ch.encode() + b'\0' + struct.pack('<iB3xii', info.pixel_type,
                                                 0, 1, 1)
    chl += b'\0'
    box = struct.pack('<iiii', 0, 0, info.width - 1, info.height - 1)
    attrs = [
        exr_attr('channels', 'chlist', chl),
        exr_attr('compression', 'compression',
                 struct.pack('<B', info.compression)),
        exr_attr('dataWindow', 'box2i', box),
        exr_attr('displayWindow', 'box2i', box),
        exr_attr('lineOrder', 'lineOrder', struct.pack('<B', 2)),  # RANDOM_Y
        exr_attr('pixelAspectRatio', 'float', struct.pack('<f', 1.0)),
        exr_attr('screenWindowCenter', 'v2f', struct.pack('<ff', 0.0, 0.0)),
        exr_attr('screenWindowWidth', 'float', struct.pack('<f', 1.0)),
        # ONE_LEVEL (0) + 16 * ROUND_DOWN (0)
        exr_attr('tiles', 'tiledesc', struct.pack('<IIB', info.tile_w,
                                                  info.tile_h, 0)),
    ]
    return b''.join(attrs) + b'\0'


class ExrWriter:
    """A single-part tiled OpenEXR file, written by hand: magic, version
    with the tiled bit, header, offset table (filled at the end), chunks in
    arrival order. The file is written to PATH.part and renamed when
    finished, so an interrupted run leaves no half file under PATH."""

    def __init__(self, path, info):
        self.path, self.info = path, info
        self.tmp = path + '.part'
        self.f = open(self.tmp, 'wb')
        self.f.write(EXR_MAGIC + struct.pack('<I', 2 | EXR_TILED))
        self.f.write(exr_header(info))
        self.table_at = self.f.tell()
        self.offsets = [0] * info.tiles
        self.f.write(b'\0' * (8 * info.tiles))
        self.have = bytearray(-(-info.tiles // 8))
        self.count = 0

    def has(self, i):
        return self.have[i >> 3] >> (i & 7) & 1

    def write_tile(self, tx, ty, chunk):
        i = ty * self.info.tiles_x + tx
        self.offsets[i] = self.f.tell()
        self.f.write(struct.pack('<iiiii', tx, ty, 0, 0, len(chunk)))
        self.f.write(chunk)
        self.have[i >> 3] |= 1 << (i & 7)
        self.count += 1

    def finish(self):
        self.f.seek(self.table_at)
        self.f.write(struct.pack('<%dQ' % len(self.offsets), *self.offsets))
        self.f.close()
        os.replace(self.tmp, self.path)

    def abandon(self):
        self.f.close()
        try:
            os.unlink(self.tmp)
        except OSError:
            pass


# --------------------------------------------------------------- the client

def log(args, msg):
    if not getattr(args, 'quiet', False):
        print('pyclient: ' + msg, file=sys.stderr, flush=True)


def scene_attachments(scene_path, scene_bytes):
    """The scene's mesh "file" entries as [(name, path, size)], in order of
    first mention. A scene that does not parse here is uploaded as it is so
    the server reports where it is wrong (BAD_SCENE)."""
    try:
        doc = json.loads(scene_bytes.decode('utf-8'))
    except (ValueError, UnicodeDecodeError):
        return []
    objs = doc.get('objects') if isinstance(doc, dict) else None
    out, seen = [], set()
    base = os.path.dirname(os.path.abspath(scene_path))
    for obj in objs if isinstance(objs, list) else []:
        if not isinstance(obj, dict) or not isinstance(obj.get('file'), str):
            continue
        name = obj['file']
        if name in seen:
            continue
        seen.add(name)
        path = os.path.join(base, name)
        out.append((name, path, os.path.getsize(path)))
    return out


def upload_chunks(scene_bytes, attachments):
    """Yields the upload (scene, then attachments in manifest order) in
    pieces of at most DATA_CHUNK bytes; boundaries may fall anywhere."""
    pending = bytearray()

    def pieces():
        yield scene_bytes
        for _, path, size in attachments:
            got = 0
            with open(path, 'rb') as f:
                while True:
                    b = f.read(DATA_CHUNK)
                    if not b:
                        break
                    got += len(b)
                    yield b
            if got != size:
                raise OSError('%s changed size while uploading' % path)

    for b in pieces():
        pending += b
        while len(pending) >= DATA_CHUNK:
            yield bytes(pending[:DATA_CHUNK])
            del pending[:DATA_CHUNK]
    if pending:
        yield bytes(pending)


class Stream:
    """Receives one job's stream (section 5.4) into an ExrWriter."""

    def __init__(self, args, tag, out_path):
        self.args, self.tag, self.out_path = args, tag, out_path
        self.info = None
        self.writer = None
        self.last_progress = None

    def on_info(self, p):
        info = ImageInfo(p)
        if self.info is None:
            self.info = info
            self.writer = ExrWriter(self.out_path, info)
            log(self.args, 'job %d: %s' % (info.job, info))
        elif info.raw != self.info.raw:   # 5.4: identical on every stream
            raise ProtocolError('IMAGE_INFO of the resumed stream differs')

    def on_tile(self, p):
        if self.info is None:
            raise ProtocolError('TILE before IMAGE_INFO')
        job, tx, ty, chunk = decode_tile(p)
        if job != self.info.job:
            raise ProtocolError('TILE of job %d in the stream of job %d'
                                % (job, self.info.job))
        if tx >= self.info.tiles_x or ty >= self.info.tiles_y:
            raise ProtocolError('TILE (%d, %d) outside the %dx%d grid'
                                % (tx, ty, self.info.tiles_x,
                                   self.info.tiles_y))
        if len(chunk) > self.info.raw_tile_size(tx, ty):
            raise ProtocolError('TILE (%d, %d): chunk of %d bytes exceeds the'
                                ' raw size %d' % (tx, ty, len(chunk),
                                                  self.info.raw_tile_size(
                                                      tx, ty)))
        if self.writer.has(ty * self.info.tiles_x + tx):
            raise ProtocolError('TILE (%d, %d) sent twice' % (tx, ty))
        self.writer.write_tile(tx, ty, chunk)

    def on_progress(self, p):
        pr = decode_progress(p)
        now = time.monotonic()
        if self.last_progress is not None and \
                now - self.last_progress < 0.2 and pr['state'] == RUNNING:
            # 5.4 says >= 250 ms apart; allow for scheduling jitter
            log(self.args, 'note: PROGRESS %.0f ms after the previous one'
                % ((now - self.last_progress) * 1000))
        self.last_progress = now
        log(self.args, 'job %d: %d/%d tiles, %s%s' % (
            pr['job'], pr['done'], pr['total'], STATES[pr['state']],
            ', queue position %d' % pr['queue_pos'] if pr['queue_pos']
            else ''))

    def on_end(self, p):
        end = decode_end(p)
        if self.info is None:
            raise ProtocolError('END before IMAGE_INFO')
        if end['job'] != self.info.job:
            raise ProtocolError('END of job %d in the stream of job %d'
                                % (end['job'], self.info.job))
        if end['state'] == DONE:
            if self.writer.count != self.info.tiles:
                raise ProtocolError('END done after %d of %d tiles'
                                    % (self.writer.count, self.info.tiles))
            self.writer.finish()
            log(self.args, 'job %d: done, %d rays, %.1f s; wrote %s' % (
                end['job'], end['rays'], end['elapsed'] / 1000.0,
                self.out_path))
        else:
            self.writer.abandon()
            log(self.args, 'job %d: %s: %s' % (end['job'],
                                               STATES[end['state']],
                                               end['message']))
        return end

    def run(self, conn, ignore_tags=()):
        """Dispatches frames until this stream's END. Frames of other tags
        (replies to nothing we sent) are a protocol error."""
        while True:
            mtype, tag, p = conn.recv_frame()
            if mtype == ERROR:
                err = decode_error(p, tag)
                if err.fatal or tag == self.tag:
                    raise err
                log(self.args, 'server: %s' % err)
                continue
            if tag != self.tag:
                if tag in ignore_tags:
                    continue
                raise ProtocolError('%s with tag %d, expected %d'
                                    % (TYPE_NAMES[mtype], tag, self.tag))
            if mtype == IMAGE_INFO:
                self.on_info(p)
            elif self.info is None:
                raise ProtocolError('%s before IMAGE_INFO'
                                    % TYPE_NAMES[mtype])
            elif mtype == TILE:
                self.on_tile(p)
            elif mtype == PROGRESS:
                self.on_progress(p)
            elif mtype == END:
                return self.on_end(p)
            else:
                raise ProtocolError('unexpected %s in a stream'
                                    % TYPE_NAMES[mtype])


def attach_payload(job, flags, have=b''):
    return struct.pack('<QI', job, flags) + enc_bytes(have)


def reattach(args, stream, job, attempt):
    """Reconnects with a back-off and ATTACHes with the bitmap of the tiles
    already written (section 5.4, resume)."""
    time.sleep(min(0.5 * 2 ** attempt, 5.0))
    conn = Conn(args.server, args.timeout)
    conn.hello()
    have = bytes(stream.writer.have) if stream.writer else b''
    stream.tag += 1
    conn.send(ATTACH, stream.tag, attach_payload(job, F_TILES | F_PROGRESS,
                                                 have))
    return conn


def follow(args, conn, stream, job):
    """Runs the stream to END, resuming after a broken connection."""
    attempt = 0
    while True:
        try:
            return stream.run(conn)
        except (EOFError, OSError, ServerError) as e:
            conn.close()
            retryable = not isinstance(e, ServerError) or \
                e.name in ('SHUTDOWN', 'TIMEOUT')
            if job is None or not retryable or attempt >= args.retries:
                raise
            log(args, 'connection lost (%s); resuming job %d' % (e, job))
            conn = reattach(args, stream, job, attempt)
            attempt += 1


def cmd_submit(args):
    with open(args.scene, 'rb') as f:
        scene = f.read()
    if not 1 <= len(scene) <= MAX_SCENE:
        print('pyclient: %s: the scene must be 1 .. %d bytes'
              % (args.scene, MAX_SCENE), file=sys.stderr)
        return 2
    atts = scene_attachments(args.scene, scene)
    for name, _, size in atts:
        try:
            check_str(name.encode(), 'path', MAX_NAME, 'attachment name')
        except ProtocolError:
            print('pyclient: mesh file %r cannot be an attachment name '
                  '(PROTOCOL.md section 3, kind "path")' % name,
                  file=sys.stderr)
            return 2
    token = int.from_bytes(os.urandom(8), 'little') or 1
    flags = F_TILES | (0 if args.no_progress else F_PROGRESS)
    label = args.label if args.label is not None else \
        os.path.basename(args.scene)
    payload = submit_payload(
        flags, args.priority, token, args.width, args.height, args.spp,
        args.depth, args.tile, args.tile, 2 if args.float else 1,
        COMPRESSIONS.index(args.compression), len(scene), label,
        os.path.basename(args.scene), [(n, s) for n, _, s in atts])
    total = len(scene) + sum(s for _, _, s in atts)

    attempt = 0
    while True:   # 5.3 resubmission: the very same SUBMIT after a break
        conn = Conn(args.server, args.timeout)
        try:
            conn.hello()
            tag = 2
            conn.send(SUBMIT, tag, payload)
            mtype, p = conn.reply(tag, 'SUBMIT')
            if mtype == READY:
                n = decode_ready(p)
                if n != total:
                    raise ProtocolError('READY for %d bytes, the manifest '
                                        'says %d' % (n, total))
                offset = 0
                for piece in upload_chunks(scene, atts):
                    conn.send(DATA, tag, struct.pack('<Q', offset) +
                              enc_bytes(piece))
                    offset += len(piece)
                conn.send(SUBMIT_END, tag)
                log(args, 'uploaded %d bytes (%d attachments)'
                    % (offset, len(atts)))
                mtype, p = conn.reply(tag, 'SUBMIT')
                if mtype != ACCEPTED:
                    raise ProtocolError('expected ACCEPTED, got %s'
                                        % TYPE_NAMES[mtype])
                job, aflags, qpos = decode_accepted(p)
                if aflags & F_EXISTING:
                    raise ProtocolError('ACCEPTED EXISTING after an upload')
            elif mtype == ACCEPTED:
                job, aflags, qpos = decode_accepted(p)
                if not aflags & F_EXISTING:
                    raise ProtocolError('ACCEPTED without EXISTING before '
                                        'the upload')
            else:
                raise ProtocolError('expected READY or ACCEPTED, got %s'
                                    % TYPE_NAMES[mtype])
            break
        except (EOFError, OSError) as e:
            # the server may have sent a fatal ERROR before closing
            err = drain_error(conn)
            conn.close()
            if err is not None:
                raise err
            if attempt >= args.retries:
                raise
            log(args, 'connection lost (%s); submitting again' % e)
            time.sleep(min(0.5 * 2 ** attempt, 5.0))
            attempt += 1
    log(args, 'job %d accepted%s, queue position %d' % (
        job, ' (existing)' if aflags & F_EXISTING else '', qpos))
    print(job, flush=True)
    stream = Stream(args, tag, args.output)
    end = follow(args, conn, stream, job)
    conn.close()
    return 0 if end['state'] == DONE else 1


def drain_error(conn):
    """After a failed send: a fatal ERROR may be waiting to be read."""
    try:
        conn.settimeout(2.0)
        while True:
            mtype, tag, p = conn.recv_frame()
            if mtype == ERROR:
                return decode_error(p, tag)
    except (EOFError, OSError, ProtocolError, struct.error):
        return None


def cmd_fetch(args):
    conn = Conn(args.server, args.timeout)
    conn.hello()
    conn.send(ATTACH, 2, attach_payload(args.job, F_TILES | F_PROGRESS))
    stream = Stream(args, 2, args.output)
    end = follow(args, conn, stream, args.job)
    conn.close()
    return 0 if end['state'] == DONE else 1


def cmd_status(args):
    conn = Conn(args.server, args.timeout)
    conn.hello()
    conn.send(STATUS, 2, struct.pack('<Q', args.job))
    mtype, tag, p = conn.recv_frame()
    if mtype == ERROR:
        raise decode_error(p, tag)
    if mtype != STATUS_REPLY or tag != 2:
        raise ProtocolError('expected STATUS_REPLY, got %s'
                            % TYPE_NAMES[mtype])
    r = Reader(p, 'STATUS_REPLY')
    rec = decode_record(r)
    r.end()
    print('job %d: %s, %d/%d tiles, %dx%d, %d spp%s' % (
        rec['job'], STATES[rec['state']], rec['tiles_done'],
        rec['tiles_total'], rec['width'], rec['height'], rec['spp'],
        ': ' + rec['message'] if rec['message'] else ''))
    conn.close()
    return 0


def cmd_ping(args):
    conn = Conn(args.server, args.timeout)
    version, software = conn.hello()
    nonce = int.from_bytes(os.urandom(8), 'little')
    conn.send(PING, 2, struct.pack('<Q', nonce))
    mtype, tag, p = conn.recv_frame()
    if mtype == ERROR:
        raise decode_error(p, tag)
    if mtype != PONG or tag != 2 or p != struct.pack('<Q', nonce):
        raise ProtocolError('bad answer to PING: %s' % TYPE_NAMES[mtype])
    print('%s, protocol version %d' % (software, version))
    conn.close()
    return 0


def main(argv=None):
    ap = argparse.ArgumentParser(prog='pyclient.py',
                                 description='TSRP client from PROTOCOL.md')
    ap.add_argument('--server', default=os.environ.get('TESSERA_SERVER'),
                    help='HOST:PORT or a Unix socket path')
    ap.add_argument('--timeout', type=float, default=120.0,
                    help='seconds of silence before giving up')
    ap.add_argument('--retries', type=int, default=0,
                    help='reconnect this often after a broken connection')
    ap.add_argument('-q', '--quiet', action='store_true')
    sub = ap.add_subparsers(dest='cmd', required=True)
    s = sub.add_parser('submit')
    s.add_argument('scene')
    s.add_argument('-o', '--output', required=True)
    s.add_argument('--width', type=int, default=0)
    s.add_argument('--height', type=int, default=0)
    s.add_argument('--spp', type=int, default=0)
    s.add_argument('--depth', type=int, default=-1)
    s.add_argument('--tile', type=int, default=0)
    s.add_argument('--float', action='store_true')
    s.add_argument('--compression', choices=COMPRESSIONS, default='rle')
    s.add_argument('--label')
    s.add_argument('--priority', type=int, default=0)
    s.add_argument('--no-progress', action='store_true')
    f = sub.add_parser('fetch')
    f.add_argument('job', type=int)
    f.add_argument('-o', '--output', required=True)
    st = sub.add_parser('status')
    st.add_argument('job', type=int)
    pg = sub.add_parser('ping')
    for sp in (s, f, st, pg):   # -q is accepted after the command too
        sp.add_argument('-q', '--quiet', action='store_true',
                        default=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if not args.server:
        ap.error('no server: give --server or set TESSERA_SERVER')
    cmds = dict(submit=cmd_submit, fetch=cmd_fetch, status=cmd_status,
                ping=cmd_ping)
    try:
        return cmds[args.cmd](args)
    except ServerError as e:
        print('pyclient: server: %s' % e, file=sys.stderr)
        return 1
    except (ProtocolError, struct.error) as e:
        print('pyclient: protocol error: %s' % e, file=sys.stderr)
        return 3
    except (EOFError, OSError) as e:
        print('pyclient: %s' % e, file=sys.stderr)
        return 4


if __name__ == '__main__':
    sys.exit(main())
