#!/usr/bin/env python3
"""authcheck.py -- raw-protocol cases of authentication (PROTOCOL.md 5.2,
2) against a live tesserad, for auth.sh: a HELLO with any versions,
method and credentials, over plain TCP or TLS, and connections that stall
the TLS handshake. Python standard library only; frames from pyclient.py.

    authcheck.py hello --server ADDR [--versions 1-4] [--method N]
                       [--creds TEXT | --creds-file FILE | --creds-hex HEX]
                       [--tls CAFILE]
        ADDR is HOST:PORT, or a Unix socket path;
        prints one JSON object: {"type": "hello_ok", "version", "user",
        "uid", "auth", "admin"} or {"type": "error", "code", "fatal",
        "message", "tag"}; exit 0 when one of them came, 1 otherwise.
    authcheck.py stall --server HOST:PORT [--send HEX] [--guard 30]
        connects, sends HEX (nothing by default) and waits for the server
        to close; prints {"closed_after": seconds, "got": bytes}; exit 0
        when it closed within --guard (a hang guard, not a measurement).
    authcheck.py field FILE KEY
        prints member KEY of the JSON object in FILE (true/false for
        booleans, None when missing), for the shell's comparisons.
"""

import argparse
import json
import os
import socket
import ssl
import sys
import time

sys.dont_write_bytecode = True
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import pyclient as pc  # noqa: E402

OWNER_AUTH = {0: 'none', 1: 'unix', 2: 'munge', 3: 'token'}


def connect(server, ca):
    kind, where = pc.parse_address(server)
    if kind == 'unix':
        sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        sock.settimeout(30)
        sock.connect(where)
        return sock
    sock = socket.create_connection(where, timeout=30)
    if ca:
        ctx = ssl.create_default_context(cafile=ca)
        ctx.minimum_version = ssl.TLSVersion.TLSv1_2
        sock = ctx.wrap_socket(sock, server_hostname=where[0])
    return sock


def recv_exact(sock, n):
    b = b''
    while len(b) < n:
        part = sock.recv(n - len(b))
        if not part:
            raise EOFError('connection closed')
        b += part
    return b


def cmd_hello(a):
    vmin, _, vmax = a.versions.partition('-')
    vmin, vmax = int(vmin), int(vmax or vmin)
    creds = b''
    if a.creds is not None:
        creds = a.creds.encode()
    elif a.creds_file:
        with open(a.creds_file, 'rb') as f:
            creds = f.read().strip()
    elif a.creds_hex:
        creds = bytes.fromhex(a.creds_hex)
    sock = connect(a.server, a.tls)
    sock.sendall(pc.frame(pc.HELLO, 7, pc.hello_payload(vmin, vmax, a.method,
                                                       creds=creds)))
    try:
        magic, mtype, flags, length, tag = pc.HEADER.unpack(recv_exact(sock, 16))
        if magic != pc.MAGIC or length > 4096:
            print(json.dumps({'type': 'garbage'}))
            return 1
        p = recv_exact(sock, length)
    except (EOFError, OSError) as e:
        print(json.dumps({'type': 'closed', 'why': str(e)}))
        return 1
    if mtype == pc.ERROR:
        e = pc.decode_error(p, tag)
        print(json.dumps({'type': 'error', 'code': e.name, 'fatal': e.fatal,
                          'message': e.message, 'tag': tag}))
        return 0
    if mtype != pc.HELLO_OK:
        print(json.dumps({'type': pc.TYPE_NAMES.get(mtype, mtype)}))
        return 1
    r = pc.Reader(p, 'HELLO_OK')
    (version,) = r.fixed('<H', 'version')
    r.str('line', pc.MAX_SOFTWARE, 'software')
    out = {'type': 'hello_ok', 'version': version, 'tag': tag}
    if version >= 4:
        out['user'] = r.str('line', 64, 'user')
        uid, auth, fl = r.fixed('<qBB', 'uid/auth/flags')
        out.update(uid=uid, auth=OWNER_AUTH.get(auth, auth), admin=bool(fl & 1))
    r.end(extensible=True)
    print(json.dumps(out))
    return 0


def cmd_stall(a):
    kind, where = pc.parse_address(a.server)
    sock = socket.create_connection(where, timeout=a.guard)
    t0 = time.monotonic()
    if a.send:
        sock.sendall(bytes.fromhex(a.send))
    got = b''
    try:
        while True:
            part = sock.recv(4096)
            if not part:
                break
            got += part
    except ConnectionResetError:
        pass
    except socket.timeout:
        print(json.dumps({'closed_after': None, 'got': got.hex()}))
        return 1
    print(json.dumps({'closed_after': round(time.monotonic() - t0, 3),
                      'got': got.hex()}))
    return 0


def cmd_field(a):
    try:
        with open(a.file) as f:
            v = json.load(f).get(a.key)
    except (OSError, ValueError):
        v = None
    print(str(v).lower() if isinstance(v, bool) else v)
    return 0


def main():
    ap = argparse.ArgumentParser(prog='authcheck.py')
    sub = ap.add_subparsers(dest='cmd', required=True)
    h = sub.add_parser('hello')
    h.add_argument('--server', required=True)
    h.add_argument('--versions', default='1-4')
    h.add_argument('--method', type=int, default=0)
    h.add_argument('--creds')
    h.add_argument('--creds-file')
    h.add_argument('--creds-hex')
    h.add_argument('--tls', metavar='CAFILE')
    s = sub.add_parser('stall')
    s.add_argument('--server', required=True)
    s.add_argument('--send', default='')
    s.add_argument('--guard', type=float, default=30.0)
    f = sub.add_parser('field')
    f.add_argument('file')
    f.add_argument('key')
    a = ap.parse_args()
    return {'hello': cmd_hello, 'stall': cmd_stall, 'field': cmd_field}[a.cmd](a)


if __name__ == '__main__':
    sys.exit(main())
