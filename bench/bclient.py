"""bclient.py -- the benchmark's view of tesserad: a job's timeline as a
client sees it (connected, accepted, first tile, end) and bursts of jobs.

Built on tests/it/pyclient.py (the reference client written from
proto/PROTOCOL.md), whose frame helpers it imports; it keeps only what the
measurements need: it counts the TILE frames instead of writing an EXR.
Used by bench/bench.py; standard library only.
"""

import os
import socket
import struct
import sys
import threading
import time

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)),
                                '..', 'tests', 'it'))
import pyclient as pc  # noqa: E402


def submit(server, scene_path, width=0, height=0, spp=0, depth=-1, tile=0,
           compression='rle', timeout=300.0):
    """Submits one job, receives its stream to the end and returns its
    timeline in seconds of time.monotonic(): t0 (before connecting),
    accepted, first_tile, end, plus tiles, rays, state (pc.DONE...)."""
    with open(scene_path, 'rb') as f:
        scene = f.read()
    atts = pc.scene_attachments(scene_path, scene)
    token = int.from_bytes(os.urandom(8), 'little') or 1
    payload = pc.submit_payload(
        pc.F_TILES, 0, token, width, height, spp, depth, tile, tile, 1,
        pc.COMPRESSIONS.index(compression), len(scene), 'bench',
        os.path.basename(scene_path), [(n, s) for n, _, s in atts])
    out = dict(t0=time.monotonic(), accepted=None, first_tile=None,
               end=None, tiles=0, rays=0, state=None)
    conn = pc.Conn(server, timeout)
    if conn.sock.family != socket.AF_UNIX:
        # Without it Nagle holds back SUBMIT_END behind the unacknowledged
        # DATA frame for a delayed ACK (~40 ms): a client artefact, not the
        # daemon's time. (The tessera client does not wait like that.)
        conn.sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
    try:
        conn.hello()
        tag = 2
        conn.send(pc.SUBMIT, tag, payload)
        mtype, _, p = conn.recv_frame()
        if mtype == pc.ERROR:
            raise pc.decode_error(p, tag)
        if mtype == pc.READY:
            offset = 0
            for piece in pc.upload_chunks(scene, atts):
                conn.send(pc.DATA, tag, struct.pack('<Q', offset) +
                          pc.enc_bytes(piece))
                offset += len(piece)
            conn.send(pc.SUBMIT_END, tag)
            mtype, _, p = conn.recv_frame()
            if mtype == pc.ERROR:
                raise pc.decode_error(p, tag)
        if mtype != pc.ACCEPTED:
            raise pc.ProtocolError('expected ACCEPTED, got %s'
                                   % pc.TYPE_NAMES[mtype])
        out['accepted'] = time.monotonic()
        out['job'] = pc.decode_accepted(p)[0]
        while True:
            mtype, _, p = conn.recv_frame()
            if mtype == pc.TILE:
                if out['first_tile'] is None:
                    out['first_tile'] = time.monotonic()
                out['tiles'] += 1
            elif mtype == pc.END:
                out['end'] = time.monotonic()
                end = pc.decode_end(p)
                out['state'] = end['state']
                out['rays'] = end['rays']
                if end['state'] != pc.DONE:
                    raise RuntimeError('job %d ended %s: %s' % (
                        end['job'], pc.STATES[end['state']],
                        end['message']))
                return out
            elif mtype == pc.ERROR:
                err = pc.decode_error(p, tag)
                if err.fatal:
                    raise err
    finally:
        conn.close()


def burst(server, scene_path, jobs, concurrency, **overrides):
    """Submits `jobs` jobs from `concurrency` connections at once (each one
    job after the other) and returns (seconds from the first submission to
    the last END, list of per-job timelines)."""
    lock = threading.Lock()
    left = [jobs]
    results, errors = [], []

    def run():
        while True:
            with lock:
                if left[0] == 0:
                    return
                left[0] -= 1
            try:
                r = submit(server, scene_path, **overrides)
            except Exception as e:   # reported by the caller
                with lock:
                    errors.append(repr(e))
                return
            with lock:
                results.append(r)

    t0 = time.monotonic()
    threads = [threading.Thread(target=run) for _ in range(concurrency)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    elapsed = time.monotonic() - t0
    if errors:
        raise RuntimeError('%d of %d jobs failed, first: %s'
                           % (len(errors), jobs, errors[0]))
    return elapsed, results


def ping_rtts(server, n):
    """n PING round trips on one connection, one at a time: their times in
    seconds."""
    conn = pc.Conn(server, 30.0)
    if conn.sock.family != socket.AF_UNIX:
        conn.sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
    out = []
    try:
        conn.hello()
        for k in range(n):
            t0 = time.monotonic()
            conn.send(pc.PING, 3, struct.pack('<Q', k))
            while True:
                mtype, _, p = conn.recv_frame()
                if mtype == pc.PONG:
                    break
            out.append(time.monotonic() - t0)
    finally:
        conn.close()
    return out


def stream_quietly(server, job):
    """Opens a stream of job (tiles and progress) and, once its IMAGE_INFO
    came, reads whatever else comes on a thread of its own; returns a
    function that ends it."""
    conn = pc.Conn(server, 30.0)
    conn.hello()
    conn.send(pc.ATTACH, 2, pc.attach_payload(job, pc.F_TILES | pc.F_PROGRESS))
    while conn.recv_frame()[0] != pc.IMAGE_INFO:
        pass
    stop = threading.Event()

    def run():
        conn.settimeout(0.2)
        while not stop.is_set():
            try:
                conn.recv_frame()
            except socket.timeout:
                continue
            except (OSError, EOFError):
                return

    t = threading.Thread(target=run)
    t.start()

    def end():
        stop.set()
        t.join()
        conn.close()
    return end
