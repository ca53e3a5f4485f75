#!/usr/bin/python3
"""bench.py -- Tessera's benchmark: how fast it is against POV-Ray 3.7 and
where the time goes. Run through `make bench` (bench/run.sh), which builds
the programs and installs POV-Ray first.

    bench.py --build build [--quick] [--doc docs/BENCH.md]

Renders the same scenes in both renderers, alternating them (Tessera,
POV-Ray, Tessera, ...), at equal resolution, camera rays, depth and threads;
measures Embree's bare camera-ray speed with build/bench-probe; scales
pixels, triangles and threads; times jobs through the daemon; and writes
BUILD/bench/results.json and results.md (with --doc, also the table section
of docs/BENCH.md). --quick runs a small subset in well under a minute (make
check runs it so the benchmark cannot rot): it checks that everything runs
and reports, its numbers mean little. Exits non-zero when a run fails.

Only the standard library; times are wall clock (time.monotonic), peak RSS
is the child's own getrusage (os.wait4).
"""

import argparse
import datetime
import json
import os
import platform
import re
import shutil
import signal
import statistics
import subprocess
import sys
import tempfile
import threading
import time

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
# the daemons measured here serve anonymous clients on loopback (--auth
# none); whatever munged or token file this machine has, tessera too
os.environ.setdefault('TESSERA_AUTH', 'none')
sys.path.insert(0, HERE)
sys.dont_write_bytecode = True      # no __pycache__ in bench/ or tests/it/
import bclient  # noqa: E402

COMPRESSIONS = ['none', 'rle', 'zips', 'zip', 'piz', 'pxr24', 'b44', 'b44a']
# POV-Ray's AA that shoots more than one camera ray per pixel: every pixel is
# supersampled (threshold 0) with a jittered 2x2 grid on top of its first ray
POV_AA = ['+A0.0', '+AM1', '+R2']

TARGETS = {
    'spheres_speedup': 5.0,     # x, spheres 4 spp, per camera ray
    'mesh_speedup': 10.0,       # x, 1M triangles, end to end
    'probe_share': 0.70,        # Tessera total rays/s / probe single-ray
    'daemon_overhead': 0.05,    # daemon end to end / one-shot - 1
    'first_tile_s': 0.050,      # accepted -> first TILE, fig3
    'encode_share': 0.05,       # RLE encode / worker time
    'ping_streaming_s': 0.002,  # PING round trip beside a 4M-tile stream
    'attack_rss_kb': 32 * 1024,  # RSS after an attack - before it
    'share_first_tile_s': 0.100,  # B's accepted -> first tile, A flooding
    'share_completion': 2.0,    # B's completion under the flood / idle
}


class Bench:
    def __init__(self, args):
        self.args = args
        self.quick = args.quick
        self.b = os.path.abspath(args.build)
        self.out = os.path.join(self.b, 'bench')
        self.tmp = os.path.join(self.out, 'tmp')
        self.meshdir = os.path.join(self.out, 'meshes')
        for d in (self.out, self.tmp, self.meshdir):
            os.makedirs(d, exist_ok=True)
        self.tesserad = os.path.join(self.b, 'tesserad')
        self.tessera = os.path.join(self.b, 'tessera')
        self.mkmesh = os.path.join(self.b, 'mkmesh')
        self.probe = os.path.join(self.b, 'bench-probe')
        self.tmsh2pov = os.path.join(self.b, 'bench-tmsh2pov')
        # BENCH_POVRAY=none runs without POV-Ray, as on a machine without it
        pv = os.environ.get('BENCH_POVRAY')
        self.povray = None if pv == 'none' else pv or shutil.which('povray')
        self.threads = os.cpu_count() or 1
        self.failures = []
        self.res = {'quick': self.quick}

    # ------------------------------------------------------------ running

    def log(self, msg):
        print('bench: ' + msg, file=sys.stderr, flush=True)

    def spawn(self, cmd, cwd=None, logname='run', timeout=None):
        """Runs cmd to its end with output in tmp/LOGNAME.log; returns
        (wall s, peak RSS KiB, exit status, output text). A command still
        running after `timeout` seconds (default: 60 quick, 300 full) is
        killed and counts as failed."""
        path = os.path.join(self.tmp, logname + '.log')
        with open(path, 'wb') as lf:
            t0 = time.monotonic()
            p = subprocess.Popen(cmd, stdout=lf, stderr=subprocess.STDOUT,
                                 cwd=cwd)
            # wait4 blocks here; the timer kills only this child
            killer = threading.Timer(timeout or (60 if self.quick else 300),
                                     p.kill)
            killer.start()
            _, status, ru = os.wait4(p.pid, 0)
            killer.cancel()
            wall = time.monotonic() - t0
            p.returncode = os.waitstatus_to_exitcode(status)
        with open(path, 'rb') as lf:
            text = lf.read().decode('utf-8', 'replace')
        if p.returncode != 0:
            self.failures.append('%s: exit %d' % (' '.join(cmd),
                                                  p.returncode))
            self.log('FAILED (exit %d): %s\n%s' % (
                p.returncode, ' '.join(cmd), text[-2000:]))
        return wall, ru.ru_maxrss, p.returncode, text

    def tessera_render(self, scene, w, h, spp, depth=-1, threads=None,
                       compression=None, tag='t', isa=None):
        """One `tesserad render` (with isa: Embree forced to that ISA);
        returns a run record."""
        out = os.path.join(self.tmp, tag + '.exr')
        sj = os.path.join(self.tmp, tag + '.stats.json')
        cmd = [self.tesserad, 'render', scene, '-o', out, '--width', str(w),
               '--height', str(h), '--spp', str(spp), '--threads',
               str(threads or self.threads), '--stats-json', sj, '-q']
        if depth >= 0:
            cmd += ['--depth', str(depth)]
        if compression:
            cmd += ['--compression', compression]
        if isa:
            cmd += ['--embree-config', 'isa=' + isa]
        wall, rss, rc, _ = self.spawn(cmd, logname=tag)
        if rc != 0:
            return None
        with open(sj) as f:
            st = json.load(f)
        rays = st['rays']
        enc = st['render_s'] * st['encode_share']
        return dict(wall=wall, rss_kb=rss, load=st['parse_s'],
                    build=st['build_s'], render=st['render_s'] - enc,
                    encode=enc, encode_share=st['encode_share'],
                    render_wall=st['render_s'], rays=rays,
                    total_rays=sum(rays.values()),
                    exr_bytes=os.path.getsize(out),
                    triangles=st['triangles'], stats=st,
                    isa=st.get('embree_isa'))

    def pov_render(self, pov, w, h, spp, threads=None, incdir=None,
                   declares=(), tag='p'):
        """One POV-Ray render of bench/POV; returns a run record, or None
        when POV-Ray is missing or failed."""
        if not self.povray:
            return None
        out = os.path.join(self.tmp, tag + '.exr')
        cmd = [self.povray, os.path.join(HERE, pov), '+L' + HERE]
        if incdir:
            cmd.append('+L' + incdir)
        cmd += ['Declare=%s=%s' % kv for kv in declares]
        cmd += ['+W%d' % w, '+H%d' % h, '-D', '+WT%d' % (threads or
                                                         self.threads),
                '+FE', '+O' + out, '-V']
        if spp > 1:
            cmd += POV_AA
        # POV-Ray's I/O restrictions allow writing in the current folder
        wall, rss, rc, text = self.spawn(cmd, cwd=self.tmp, logname=tag)
        if rc != 0:
            return None
        st = pov_stats(text)
        if st is None:
            self.failures.append('%s: no statistics in its output' % pov)
            return None
        rays = st['rays']
        return dict(wall=wall, rss_kb=rss, load=st['parse'],
                    build=st['bounding'], render=st['trace'],
                    encode=max(0.0, wall - st['parse'] - st['bounding'] -
                               st['trace']),
                    render_wall=st['trace'], rays=rays,
                    total_rays=sum(rays.values()), stats=st)

    # ------------------------------------------------------------ scenes

    def mesh(self, n):
        """(json path, pov include folder or None, lift) of the mkmesh scene
        of about n triangles, generated once into BUILD/bench/meshes."""
        base = os.path.join(self.meshdir, 'mesh%d' % n)
        js = base + '.json'
        if not os.path.exists(js) or \
                os.path.getmtime(js) < os.path.getmtime(self.mkmesh):
            self.log('generating the %d-triangle mesh' % n)
            self.spawn([self.mkmesh, '-n', str(n), '-o', base],
                       logname='mkmesh')
        with open(js) as f:
            doc = json.load(f)
        lift = [o for o in doc['objects'] if o['type'] == 'mesh'][0][
            'transform']['translate'][2]
        return js, lift

    def mesh_pov(self, n):
        """The folder holding rock.inc for the n-triangle mesh."""
        base = os.path.join(self.meshdir, 'mesh%d' % n)
        inc_dir = base + '.pov'
        inc = os.path.join(inc_dir, 'rock.inc')
        os.makedirs(inc_dir, exist_ok=True)
        if not os.path.exists(inc) or \
                os.path.getmtime(inc) < os.path.getmtime(base + '.tmsh'):
            self.spawn([self.tmsh2pov, base + '.tmsh', inc, 'Rock'],
                       logname='tmsh2pov')
        return inc_dir

    def cases(self):
        """The scenes both renderers render: (key, label, tessera scene,
        pov file, width, height, spp, depth, pov include dir, declares,
        pairs)."""
        sph = os.path.join(ROOT, 'scenes', 'spheres.json')
        fig3 = os.path.join(ROOT, 'scenes', 'fig3.json')
        n = 10000 if self.quick else 1000000
        mjs, lift = self.mesh(n)
        minc = self.mesh_pov(n) if self.povray else None
        md = (('Rock_Lift', '%.6f' % lift),)
        if self.quick:
            return [
                ('spheres_1', 'spheres 480x270, 1 spp', sph, 'spheres.pov',
                 480, 270, 1, 8, None, (), 3),
                ('mesh_1', 'mesh 10k tris 480x270, 1 spp', mjs, 'mesh.pov',
                 480, 270, 1, 4, minc, md, 1),
                ('fig3', 'fig3 240x135, 4 spp', fig3, 'fig3.pov',
                 240, 135, 4, 4, None, (), 1),
            ]
        return [
            ('spheres_1', 'spheres 1920x1080, 1 spp', sph, 'spheres.pov',
             1920, 1080, 1, 8, None, (), 3),
            ('spheres_4', 'spheres 1920x1080, 4 spp', sph, 'spheres.pov',
             1920, 1080, 4, 8, None, (), 3),
            ('mesh_1', 'mesh 1M tris 1920x1080, 1 spp', mjs, 'mesh.pov',
             1920, 1080, 1, 4, minc, md, 3),
            ('mesh_4', 'mesh 1M tris 1920x1080, 4 spp', mjs, 'mesh.pov',
             1920, 1080, 4, 4, minc, md, 3),
            ('fig3', 'fig3 480x270, 4 spp', fig3, 'fig3.pov',
             480, 270, 4, 4, None, (), 3),
        ]

    # ------------------------------------------------------------ sections

    def compare(self):
        out = []
        for (key, label, scene, pov, w, h, spp, depth, incdir, decl,
             pairs) in self.cases():
            self.log('%s: %d pairs' % (label, pairs))
            load1 = os.getloadavg()[0]
            ts, ps = [], []
            for i in range(pairs):      # A B A B ...: drift hits both alike
                r = self.tessera_render(scene, w, h, spp, depth, tag=key)
                if r:
                    ts.append(r)
                r = self.pov_render(pov, w, h, spp, incdir=incdir,
                                    declares=decl, tag=key + '.pov')
                if r:
                    ps.append(r)
            c = dict(key=key, label=label, width=w, height=h, spp=spp,
                     depth=depth, threads=self.threads,
                     pov_aa=' '.join(POV_AA) if spp > 1 else 'off',
                     loadavg_before=load1,
                     tessera=summarise(ts), pov=summarise(ps))
            t, p = c['tessera'], c['pov']
            if t and p:
                c['speedup'] = p['wall']['median'] / t['wall']['median']
                # equal samples: POV-Ray's AA shoots about 5 camera rays a
                # pixel where Tessera's 4 spp shoots 4; compare per ray
                c['speedup_per_camera_ray'] = (
                    p['wall']['median'] / p['rays']['camera']) / (
                    t['wall']['median'] / t['rays']['camera'])
            out.append(c)
        self.res['compare'] = out
        if not self.povray:
            self.res['pov_skipped'] = 'no povray installed, or BENCH_POVRAY=none'

    def run_probe(self):
        n = 10000 if self.quick else 1000000
        js, _ = self.mesh(n)
        cmd = [self.probe, js, '--reps', '1' if self.quick else '3']
        if self.quick:
            cmd += ['--width', '480', '--height', '270']
        self.log('Embree probe on the %d-triangle mesh scene' % n)
        wall, rss, rc, text = self.spawn(cmd, logname='probe')
        if rc != 0:
            return
        try:
            pr = json.loads(text[text.index('{'):])
        except ValueError:
            self.failures.append('bench-probe: no JSON in its output')
            return
        pr['wall'] = wall
        # the same frame through Tessera, right after the probe, as many
        # times as the probe runs each mode; the median render counts
        runs = [self.tessera_render(js, pr['width'], pr['height'], 1,
                                    tag='probe.t')
                for _ in range(1 if self.quick else 3)]
        runs = sorted((r for r in runs if r), key=lambda r: r['render_wall'])
        t = runs[len(runs) // 2] if runs else None
        if t:
            pr['tessera'] = dict(
                total_mrays=t['total_rays'] / t['render_wall'] * 1e-6,
                camera_mrays=t['rays']['camera'] / t['render_wall'] * 1e-6,
                render_s=t['render_wall'], rays=t['rays'])
            single = [r for r in pr['runs'] if r['mode'] == 'single' and
                      r['robust'] and r['quality'] == 'medium' and
                      r['threads'] == pr['threads']]
            if single:
                pr['share_of_single'] = (pr['tessera']['total_mrays'] /
                                         single[0]['median_mrays'])
                pr['camera_share_of_single'] = (
                    pr['tessera']['camera_mrays'] / single[0]['median_mrays'])
        self.res['probe'] = pr

    def scaling(self):
        sph = os.path.join(ROOT, 'scenes', 'spheres.json')
        reps = 1 if self.quick else 3
        sizes = [(160, 90), (320, 180)] if self.quick else \
            [(640, 360), (1280, 720), (1920, 1080), (3840, 2160)]
        main = {c['key']: c for c in self.res.get('compare', [])}
        rows = []
        self.log('scaling: pixels')
        for w, h in sizes:
            ts = [self.tessera_render(sph, w, h, 1, tag='px') for _ in
                  range(reps)]
            row = dict(width=w, height=h, tessera=summarise(ts))
            m = main.get('spheres_1')
            if m and (w, h) == (m['width'], m['height']) and m['pov']:
                row['pov'] = m['pov']           # measured above already
            elif w * h <= 1920 * 1080 * 4:
                row['pov'] = summarise([self.pov_render(
                    'spheres.pov', w, h, 1, tag='px.pov')])
            rows.append(row)
        self.res['scale_pixels'] = dict(scene='spheres.json, 1 spp, depth 8',
                                        rows=rows)

        self.log('scaling: triangles')
        counts = [10000, 20000] if self.quick else \
            [10000, 100000, 1000000, 4000000]
        w, h = (480, 270) if self.quick else (1920, 1080)
        rows = []
        for n in counts:
            js, lift = self.mesh(n)
            ts = [self.tessera_render(js, w, h, 1, tag='tri') for _ in
                  range(reps)]
            row = dict(triangles_wanted=n, tessera=summarise(ts))
            m = main.get('mesh_1')
            if not self.quick and n == 1000000 and m and m['pov']:
                row['pov'] = m['pov']
            elif n <= 100000:
                row['pov'] = summarise([self.pov_render(
                    'mesh.pov', w, h, 1, incdir=self.mesh_pov(n)
                    if self.povray else None,
                    declares=(('Rock_Lift', '%.6f' % lift),),
                    tag='tri.pov')])
            rows.append(row)
        self.res['scale_triangles'] = dict(
            scene='mkmesh -n N, %dx%d, 1 spp, depth 4' % (w, h), rows=rows)

        self.log('scaling: threads')
        mjs, _ = self.mesh(10000 if self.quick else 1000000)
        w, h = (320, 180) if self.quick else (1920, 1080)
        rows = []
        for label, scene, pov in (('spheres', sph, 'spheres.pov'),
                                  ('mesh', mjs, None)):
            for th in sorted({1, self.threads}):
                ts = [self.tessera_render(scene, w, h, 1, threads=th,
                                          tag='thr') for _ in range(reps)]
                row = dict(scene=label, threads=th, tessera=summarise(ts))
                if pov and th == 1:
                    row['pov'] = summarise([self.pov_render(
                        pov, w, h, 1, threads=1, tag='thr.pov')])
                m = main.get('spheres_1')
                if pov and th == self.threads and m and \
                        (m['width'], m['height']) == (w, h):
                    row['pov'] = m['pov']
                rows.append(row)
        self.res['scale_threads'] = dict(
            scene='%dx%d, 1 spp; mesh: %s' % (w, h, os.path.basename(mjs)),
            rows=rows)

    def start_tesserad(self, d, extra=(), log_level='warn'):
        """Starts tesserad on loopback with its spool, socket and log in d;
        returns (process, TCP address or None if it did not start, socket
        path)."""
        sock = os.path.join(d, 'tesserad.sock')
        dout = os.path.join(d, 'tesserad.out')
        with open(dout, 'wb') as o, \
                open(os.path.join(d, 'tesserad.log'), 'wb') as dlog:
            p = subprocess.Popen(
                [self.tesserad, '--auth', 'none'] + list(extra) +
                ['--listen', '127.0.0.1:0', '--socket', sock, '--spool',
                 os.path.join(d, 'spool'), '--log-level', log_level],
                stdout=o, stderr=dlog)
        addr = None
        for _ in range(200):
            with open(dout) as f:
                m = re.search(r'listening on (\S+)', f.read())
            if m:
                addr = m.group(1)
                break
            if p.poll() is not None:
                break
            time.sleep(0.05)
        return p, addr, sock

    def daemon(self):
        sph = os.path.join(ROOT, 'scenes', 'spheres.json')
        fig3 = os.path.join(ROOT, 'scenes', 'fig3.json')
        d = tempfile.mkdtemp(prefix='daemon.', dir=self.tmp)
        p, addr, sock = self.start_tesserad(d)
        res = {}
        try:
            if not addr:
                self.failures.append('tesserad did not start')
                return
            res = self.daemon_measure(addr, sock, sph, fig3)
            try:
                with open('/proc/%d/status' % p.pid) as f:
                    m = re.search(r'VmHWM:\s+(\d+)', f.read())
                res['daemon_peak_rss_kb'] = int(m.group(1)) if m else None
            except OSError:
                pass
        finally:
            stop_tesserad(p)
            self.res['daemon'] = res
            shutil.rmtree(os.path.join(d, 'spool'), ignore_errors=True)

    def daemon_measure(self, addr, sock, sph, fig3):
        res = {}
        pairs = 1 if self.quick else 11   # sub-second jobs: noisy
        if self.quick:
            e2e = [('fig3', 'fig3 240x135, 4 spp', fig3, 240, 135, 4)]
        else:
            mjs, _ = self.mesh(1000000)
            e2e = [('spheres_1', 'spheres 1920x1080, 1 spp', sph, 1920, 1080,
                    1),
                   ('mesh_1', 'mesh 1M tris 1920x1080, 1 spp', mjs, 1920,
                    1080, 1),
                   ('fig3', 'fig3 480x270, 4 spp', fig3, 480, 270, 4)]
        rows = []
        # the local socket is what `tessera` takes on the daemon's host;
        # TCP loopback is a remote client's path without the network
        for key, label, scene, w, h, spp in e2e:
            self.log('daemon: end to end, %s' % label)
            rounds = []         # (one-shot, local socket, TCP) walls
            for i in range(pairs):
                r = self.tessera_render(scene, w, h, spp, tag='e2e')
                got = [r['wall'] if r else None]
                out = os.path.join(self.tmp, 'e2e.client.exr')
                for server in (sock, addr):
                    wall, _, rc, _ = self.spawn(
                        [self.tessera, '--server', server, '-q', 'submit',
                         scene, '-o', out, '--width', str(w), '--height',
                         str(h), '--spp', str(spp)], logname='e2e.client')
                    got.append(wall if rc == 0 else None)
                rounds.append(got)
            one = [g[0] for g in rounds]
            row = dict(key=key, label=label, oneshot=stats_of(one),
                       daemon=stats_of([g[1] for g in rounds]),
                       daemon_tcp=stats_of([g[2] for g in rounds]),
                       rounds=rounds)
            for k, suffix in ((1, ''), (2, '_tcp')):
                paired = [g[k] / g[0] - 1 for g in rounds
                          if g[0] is not None and g[k] is not None]
                walls = [g[k] for g in rounds if g[k] is not None]
                ones = [x for x in one if x is not None]
                if not paired:
                    continue
                # each round's three runs are neighbours in time and see
                # the same machine: the median of the rounds' ratios is
                # what disturbances move least (the target); the ratio of
                # medians and of minima are shown beside it
                row['overhead' + suffix] = statistics.median(paired)
                row['overhead_med' + suffix] = (statistics.median(walls) /
                                                statistics.median(ones) - 1)
                row['overhead_min' + suffix] = min(walls) / min(ones) - 1
            rows.append(row)
        res['end_to_end'] = rows

        n = 2 if self.quick else 5
        self.log('daemon: first tile, fig3 x %d' % n)
        ft = []
        for _ in range(n):
            try:
                ft.append(bclient.submit(addr, fig3))
            except Exception as e:
                self.failures.append('first tile: %r' % e)
                break
        if ft:
            res['first_tile'] = dict(
                scene='fig3.json (480x270, 4 spp, tile 64)', jobs=len(ft),
                submit_to_accepted=stats_of([r['accepted'] - r['t0']
                                             for r in ft]),
                accepted_to_first_tile=stats_of(
                    [r['first_tile'] - r['accepted'] for r in ft]),
                accepted_to_end=stats_of([r['end'] - r['accepted']
                                          for r in ft]))

        jobs, conc = (10, 2) if self.quick else (100, 4)
        self.log('daemon: burst of %d jobs of 64x64' % jobs)
        try:
            el, rs = bclient.burst(addr, fig3, jobs, conc, width=64,
                                   height=64)
            res['burst'] = dict(scene='fig3.json at 64x64, 4 spp (1 tile)',
                                jobs=jobs, connections=conc, seconds=el,
                                jobs_per_s=jobs / el,
                                latency=stats_of([r['end'] - r['t0']
                                                  for r in rs]))
        except Exception as e:
            self.failures.append('burst: %r' % e)
        return res

    def fairshare(self):
        """User B's job alone on an idle host, then beside user A's flood
        of 20 jobs of spheres.json at 1920x1080, 4 spp (tiles of tens of
        ms): B's accepted -> first tile and accepted -> end. A is the Unix
        socket's user, B an anonymous TCP client: two owners."""
        sph = os.path.join(ROOT, 'scenes', 'spheres.json')
        d = tempfile.mkdtemp(prefix='share.', dir=self.tmp)
        p, addr, sock = self.start_tesserad(d, extra=['--retention', '60'])
        res = {}
        bw, bh, bspp = 640, 360, 4
        runs = 2 if self.quick else 5
        try:
            if not addr:
                self.failures.append('fairshare: tesserad did not start')
                return
            self.log('fairshare: B alone, spheres %dx%d %d spp x %d'
                     % (bw, bh, bspp, runs))
            idle = [bclient.submit(addr, sph, bw, bh, bspp)
                    for _ in range(runs)]
            flood = 4 if self.quick else 20
            self.log('fairshare: A floods %d jobs of spheres 1920x1080 4 spp'
                     % flood)
            for _ in range(flood):
                _, _, rc, out = self.spawn(
                    [self.tessera, '--server', sock, 'submit', sph,
                     '--detach', '--spp', '4', '--label', 'flood'],
                    logname='share.flood')
                if rc != 0:
                    self.failures.append('fairshare: flood submit: %s' % out)
                    return
            # A has flooded for a while before B comes: two of its jobs are
            # done, so its usage is a flood's (more than B's runs will add),
            # as on a host where A has been rendering all day
            want = 1 if self.quick else 2
            for _ in range(2400):
                _, _, rc, out = self.spawn(
                    [self.tessera, '--server', sock, '--json', 'list',
                     '--state', 'done', '--mine'], logname='share.list')
                if rc == 0 and out.count('"job"') >= want:
                    break
                time.sleep(0.05)
            self.log('fairshare: B beside the flood x %d' % runs)
            busy = [bclient.submit(addr, sph, bw, bh, bspp)
                    for _ in range(runs)]
            _, _, _, out = self.spawn(
                [self.tessera, '--server', sock, '--json', 'list', '--state',
                 'active'], logname='share.list')
            left = out.count('"job"')
            self.spawn([self.tessera, '--server', sock, '-q', 'cancel',
                        '--mine'], logname='share.cancel')

            def tl(rs, a, b):
                return stats_of([r[b] - r[a] for r in rs])
            res = dict(
                scene_b='spheres.json %dx%d, %d spp' % (bw, bh, bspp),
                flood='%d jobs of spheres.json 1920x1080, 4 spp' % flood,
                flood_left=left, runs=runs,
                idle_first_tile=tl(idle, 'accepted', 'first_tile'),
                idle_end=tl(idle, 'accepted', 'end'),
                busy_first_tile=tl(busy, 'accepted', 'first_tile'),
                busy_end=tl(busy, 'accepted', 'end'))
            res['completion_ratio'] = (res['busy_end']['median'] /
                                       res['idle_end']['median'])
        except Exception as e:
            self.failures.append('fairshare: %r' % e)
        finally:
            stop_tesserad(p)
            self.res['fairshare'] = res
            shutil.rmtree(os.path.join(d, 'spool'), ignore_errors=True)

    def bounds(self):
        """What the resource bounds cost and hold: a PING's round trip
        while a 4M-tile job streams (queued, so the stream has nothing to
        send: it used to scan every tile on each pass), and the daemon's
        memory under the attacks of tests/it/bounds.py."""
        d = tempfile.mkdtemp(prefix='bounds.', dir=self.tmp)
        conf = os.path.join(d, 'bounds.conf')
        with open(conf, 'w') as f:
            f.write('max_connections = 400\nmax_connections_per_user = 300\n')
        p, addr, sock = self.start_tesserad(d, ['--config', conf], 'info')
        res = {}
        try:
            if not addr:
                self.failures.append('bounds: tesserad did not start')
                return
            side = 4096 if self.quick else 16384
            tiles = (side // 8) ** 2
            n = 50 if self.quick else 400
            self.log('bounds: PING round trips, then beside a stream of a '
                     'queued %d-tile job' % tiles)
            res['ping_idle'] = stats_of(bclient.ping_rtts(addr, n))
            p.send_signal(signal.SIGUSR1)       # hold the queue
            for _ in range(200):
                with open(os.path.join(d, 'tesserad.log')) as f:
                    if 'queue paused' in f.read():
                        break
                time.sleep(0.05)
            _, _, rc, out = self.spawn(
                [self.tessera, '--server', addr, 'submit', '--detach',
                 os.path.join(ROOT, 'scenes', 'tiny.json'), '--width',
                 str(side), '--height', str(side), '--spp', '1', '--tile',
                 '8'], logname='bounds.submit')
            job = int(out.split()[-1]) if rc == 0 else None
            if job:
                end = bclient.stream_quietly(addr, job)
                res['ping_streaming'] = stats_of(bclient.ping_rtts(addr, n))
                res['ping_streaming']['tiles'] = tiles
                end()
                self.spawn([self.tessera, '--server', addr, '-q', 'cancel',
                            str(job)], logname='bounds.cancel')
            else:
                self.failures.append('bounds: the %d-tile job was refused: %s'
                                     % (tiles, out))
            p.send_signal(signal.SIGUSR2)
            for attack in ('pings', 'readers', 'intake'):
                self.log('bounds: daemon memory under the %s attack' % attack)
                js = os.path.join(d, attack + '.json')
                cmd = [sys.executable, os.path.join(ROOT, 'tests', 'it',
                                                    'bounds.py'), attack,
                       '--server', addr, '--pid', str(p.pid), '--tessera',
                       self.tessera, '--tmp', d, '--json', js,
                       '--scene', os.path.join(ROOT, 'scenes', 'tiny.json')]
                if self.quick:
                    cmd += ['--readers', '20']
                _, _, rc, out = self.spawn(cmd, logname='bounds.' + attack)
                if rc != 0:
                    self.failures.append('bounds %s: %s' % (attack,
                                                            out.strip()))
                    continue
                with open(js) as f:
                    res[attack] = json.load(f)
        finally:
            stop_tesserad(p)
            self.res['bounds'] = res
            shutil.rmtree(d, ignore_errors=True)

    def compression(self):
        sph = os.path.join(ROOT, 'scenes', 'spheres.json')
        if self.quick:
            frames = [('spheres 320x180, 1 spp', sph, 320, 180)]
        else:
            mjs, _ = self.mesh(1000000)
            frames = [('spheres 1920x1080, 1 spp', sph, 1920, 1080),
                      ('mesh 1M tris 1920x1080, 1 spp', mjs, 1920, 1080)]
        out = []
        for label, scene, w, h in frames:
            self.log('compression: %s' % label)
            rows = []
            for c in COMPRESSIONS:
                r = self.tessera_render(scene, w, h, 1, compression=c,
                                        tag='comp')
                if r:
                    rows.append(dict(compression=c,
                                     encode_share=r['encode_share'],
                                     encode_s=r['stats']['worker_encode_s'],
                                     render_s=r['render_wall'],
                                     exr_bytes=r['exr_bytes']))
            out.append(dict(frame=label, rows=rows))
        self.res['compression'] = out

    def isas(self):
        """Rays/s at each Embree ISA this CPU runs, on the spheres and the
        1M-triangle mesh (a lab machine without AVX-512 runs the AVX2 or
        SSE4.2 row), alternating the ISAs round by round."""
        ver = subprocess.run([self.tesserad, '--version'], capture_output=True,
                             text=True).stdout
        m = re.search(r'^embree isa: (\S+)', ver, re.M)
        widest = m.group(1) if m else '?'
        order = ['sse4.2', 'avx2', 'avx512']
        isas = order[:order.index(widest) + 1] if widest in order else []
        sph = os.path.join(ROOT, 'scenes', 'spheres.json')
        mjs, _ = self.mesh(10000 if self.quick else 1000000)
        frames = [('spheres', 'spheres 480x270, 1 spp' if self.quick else
                   'spheres 1920x1080, 4 spp', sph,
                   (480, 270, 1) if self.quick else (1920, 1080, 4)),
                  ('mesh', 'mesh 10k tris 480x270, 1 spp' if self.quick else
                   'mesh 1M tris 1920x1080, 1 spp', mjs,
                   (480, 270, 1) if self.quick else (1920, 1080, 1))]
        reps = 1 if self.quick else 3
        out = []
        for key, label, scene, (w, h, spp) in frames:
            self.log('ISAs: %s' % label)
            runs = {i: [] for i in isas}
            for _ in range(reps):
                for i in isas:
                    r = self.tessera_render(scene, w, h, spp, tag='isa.' + key,
                                            isa=i)
                    if r:
                        runs[i].append(r)
            rows = []
            for i in isas:
                rs = runs[i]
                if not rs:
                    continue
                mr = [r['total_rays'] / r['render_wall'] * 1e-6 for r in rs]
                rows.append(dict(isa=i, reported=rs[0]['isa'],
                                 mrays=statistics.median(mr), best=max(mr),
                                 wall=statistics.median(r['wall'] for r in rs),
                                 render=statistics.median(r['render_wall']
                                                          for r in rs)))
            out.append(dict(key=key, frame=label, rows=rows))
        self.res['isas'] = dict(widest=widest, frames=out)

    # ------------------------------------------------------------ targets

    def targets(self):
        """Each target with its measured value and whether it is met; the
        quick run's frames are too small to judge them."""
        self.res['targets'] = []
        if self.quick:
            return
        cmp_ = {c['key']: c for c in self.res.get('compare', [])}
        pr = self.res.get('probe', {})
        dm = self.res.get('daemon', {})
        ov = [r.get('overhead') for r in dm.get('end_to_end', [])]
        rle = [r['encode_share'] for f in self.res.get('compression', [])
               for r in f['rows'] if r['compression'] == 'rle']
        x = '{:.2f}x'.format
        pct = '{:.1%}'.format
        rows = [
            ('spheres 4 spp: Tessera >= 5x faster than POV-Ray at equal '
             'samples (per camera ray) and threads',
             cmp_.get('spheres_4', {}).get('speedup_per_camera_ray'),
             lambda v: v >= TARGETS['spheres_speedup'], x),
            ('1M-triangle scene, 1 spp, end to end (load + build + render) '
             '>= 10x faster', cmp_.get('mesh_1', {}).get('speedup'),
             lambda v: v >= TARGETS['mesh_speedup'], x),
            ('mesh scene: total rays/s >= 70% of the Embree probe\'s '
             'single-ray rate (both threads)', pr.get('share_of_single'),
             lambda v: v >= TARGETS['probe_share'], '{:.0%}'.format),
            ('daemon overhead <= 5% (worst end-to-end scene, median of the '
             'rounds; the local socket, the client\'s default on the host)',
             max(ov) if ov and None not in ov else None,
             lambda v: v <= TARGETS['daemon_overhead'], pct),
            ('fig3: first tile within 50 ms of accepted (median)',
             dm.get('first_tile', {}).get('accepted_to_first_tile',
                                          {}).get('median'),
             lambda v: v <= TARGETS['first_tile_s'],
             lambda v: '%.0f ms' % (1000 * v)),
            ('encode <= 5% of render time with RLE (worst frame)',
             max(rle) if rle else None,
             lambda v: v <= TARGETS['encode_share'], pct),
        ]
        # the two speed targets again at AVX2, what most lab CPUs run:
        # POV-Ray's medians from the comparison against Tessera's AVX2 runs
        isa = {f['key']: {r['isa']: r for r in f['rows']}
               for f in self.res.get('isas', {}).get('frames', [])}
        a2 = isa.get('spheres', {}).get('avx2')
        p4 = cmp_.get('spheres_4', {}).get('pov')
        t4 = cmp_.get('spheres_4', {}).get('tessera')
        if a2 and p4 and t4:
            v = (p4['wall']['median'] / p4['rays']['camera']) / (
                a2['wall'] / t4['rays']['camera'])
        else:
            v = None
        rows.append(('... the same at AVX2 (Embree forced to isa=avx2)', v,
                     lambda v: v >= TARGETS['spheres_speedup'], x))
        m2 = isa.get('mesh', {}).get('avx2')
        p1 = cmp_.get('mesh_1', {}).get('pov')
        rows.append(('... the 1M-triangle scene at AVX2',
                     p1['wall']['median'] / m2['wall'] if m2 and p1 else None,
                     lambda v: v >= TARGETS['mesh_speedup'], x))
        bd = self.res.get('bounds', {})
        rows.append(('PING round trip <= 2 ms (median) while a 4M-tile job '
                     'streams', bd.get('ping_streaming', {}).get('median'),
                     lambda v: v <= TARGETS['ping_streaming_s'],
                     lambda v: '%.2f ms' % (1000 * v)))
        back = [bd[k]['after_kb'] - bd[k]['idle_kb'] for k in
                ('pings', 'readers', 'intake') if k in bd]
        rows.append(('daemon RSS back within 32 MiB of idle after each '
                     'attack (worst)', max(back) if back else None,
                     lambda v: v <= TARGETS['attack_rss_kb'],
                     lambda v: '%+.1f MiB' % (v / 1024)))
        fs = self.res.get('fairshare', {})
        rows.append(('fair share: user B\'s first tile within 100 ms of '
                     'accepted beside user A\'s flood of 20 jobs (median)',
                     fs.get('busy_first_tile', {}).get('median'),
                     lambda v: v <= TARGETS['share_first_tile_s'],
                     lambda v: '%.0f ms' % (1000 * v)))
        rows.append(('fair share: B\'s job completes within 2x its time on '
                     'an idle host (medians)', fs.get('completion_ratio'),
                     lambda v: v <= TARGETS['share_completion'], x))
        for name, v, ok, fmt in rows:
            self.res['targets'].append(dict(
                target=name, value=v, met=None if v is None else ok(v),
                text='n/a' if v is None else fmt(v)))

    # ------------------------------------------------------------ driver

    def machine(self):
        cpu = '?'
        try:
            with open('/proc/cpuinfo') as f:
                m = re.search(r'^model name\s*:\s*(.*)$', f.read(), re.M)
                cpu = m.group(1) if m else cpu
        except OSError:
            pass
        ver = subprocess.run([self.tesserad, '--version'],
                             capture_output=True, text=True).stdout.strip()
        pv = None
        if self.povray:
            o = subprocess.run([self.povray, '--version'],
                               capture_output=True, text=True)
            m = re.search(r'POV-Ray (\S+)', o.stdout + o.stderr)
            pv = m.group(1) if m else '?'
        git = subprocess.run(['git', '-C', ROOT, 'describe', '--always',
                              '--dirty'], capture_output=True, text=True)
        return dict(date=datetime.datetime.now().astimezone().isoformat(
                        timespec='seconds'),
                    commit=git.stdout.strip() or '?',
                    nproc=self.threads, cpu=cpu, kernel=platform.release(),
                    loadavg_start=os.getloadavg(), tessera=ver, povray=pv,
                    mem_gib=round(os.sysconf('SC_PAGE_SIZE') *
                                  os.sysconf('SC_PHYS_PAGES') / 2 ** 30, 1))

    def run(self):
        t0 = time.monotonic()
        self.res['machine'] = self.machine()
        self.res['command'] = 'BENCH_QUICK=1 make bench' if self.quick \
            else 'make bench'
        self.compare()
        self.run_probe()
        self.scaling()
        self.daemon()
        self.fairshare()
        self.bounds()
        self.compression()
        self.isas()
        self.targets()
        self.res['machine']['loadavg_end'] = os.getloadavg()
        self.res['seconds'] = time.monotonic() - t0
        self.res['failures'] = self.failures
        jpath = os.path.join(self.out, 'results.json')
        with open(jpath, 'w') as f:
            json.dump(self.res, f, indent=1)
        md = report(self.res)
        mpath = os.path.join(self.out, 'results.md')
        with open(mpath, 'w') as f:
            f.write(md)
        if self.args.doc and not self.quick:
            update_doc(self.args.doc, md)
        print(md)
        self.log('wrote %s and %s in %.0f s' % (jpath, mpath,
                                                self.res['seconds']))
        if self.failures:
            self.log('%d failures:\n  %s' % (len(self.failures),
                                             '\n  '.join(self.failures)))
            return 1
        return 0


# ---------------------------------------------------------------- helpers

def stop_tesserad(p):
    """SIGTERM, and SIGKILL if it is not gone in 10 s."""
    p.send_signal(signal.SIGTERM)
    try:
        p.wait(10)
    except subprocess.TimeoutExpired:
        p.kill()
        p.wait()


def pov_stats(text):
    """Times (s) and ray counts from POV-Ray 3.7's statistics output."""
    def num(pat, default=None):
        m = re.search(pat, text, re.M)
        return float(m.group(1)) if m else default

    trace = num(r'Trace Time:.*\(([\d.]+) seconds\)')
    rays = num(r'^Rays:\s+(\d+)')
    if trace is None or rays is None:
        return None
    refl = num(r'Reflected Rays:\s+(\d+)', 0)
    refr = num(r'Refracted Rays:\s+(\d+)', 0) + \
        num(r'Transmitted Rays:\s+(\d+)', 0)
    return dict(parse=num(r'Parse Time:.*\(([\d.]+) seconds\)', 0),
                bounding=num(r'Bounding Time:.*\(([\d.]+) seconds\)', 0),
                trace=trace,
                pixels=num(r'Pixels:\s+(\d+)', 0),
                samples=num(r'Samples:\s+(\d+)', 0),
                rays=dict(camera=int(rays - refl - refr),
                          shadow=int(num(r'Shadow Ray Tests:\s+(\d+)', 0)),
                          reflection=int(refl), refraction=int(refr)))


def stats_of(xs):
    xs = [x for x in xs if x is not None]
    if not xs:
        return None
    return dict(median=statistics.median(xs), min=min(xs), max=max(xs),
                n=len(xs))


def summarise(runs):
    """Median/min/max of a renderer's runs of one case."""
    runs = [r for r in runs if r]
    if not runs:
        return None
    med = statistics.median
    rays = {k: int(med([r['rays'][k] for r in runs])) for k in
            runs[0]['rays']}
    total = sum(rays.values())
    render_wall = med([r['render_wall'] for r in runs])
    return dict(wall=stats_of([r['wall'] for r in runs]),
                load=med([r['load'] for r in runs]),
                build=med([r['build'] for r in runs]),
                render=med([r['render'] for r in runs]),
                encode=med([r['encode'] for r in runs]),
                render_wall=render_wall, rays=rays, total_rays=total,
                mrays_per_s=total / render_wall * 1e-6 if render_wall else 0,
                mrays_per_s_by_type={k: v / render_wall * 1e-6 if render_wall
                                     else 0 for k, v in rays.items()},
                rss_kb=max(r['rss_kb'] for r in runs), n=len(runs),
                triangles=runs[0].get('triangles'))


# ---------------------------------------------------------------- report

def f3(x):
    return '—' if x is None else '%.3f' % x


def wall_txt(s):
    if not s:
        return '—'
    if s['n'] == 1:
        return '%.3f' % s['median']
    return '%.3f (%.3f–%.3f)' % (s['median'], s['min'], s['max'])


def mib(kb):
    return '%.0f' % (kb / 1024.0)


def head(L, *cols):
    """A Markdown table's header row and its separator."""
    L.append(row(*cols))
    L.append('|' + '---|' * len(cols))


def row(*cells):
    return '| ' + ' | '.join(cells) + ' |'


def speedup_txt(t, p):
    """POV-Ray wall / Tessera wall of two run records, or a dash."""
    if not (t and p):
        return '—'
    return '%.2fx' % (p['wall']['median'] / t['wall']['median'])


def rays_txt(r):
    return '%.2f / %.2f / %.2f / %.2f' % tuple(
        r['rays'][k] * 1e-6 for k in ('camera', 'shadow', 'reflection',
                                      'refraction'))


def report(res):
    m = res['machine']
    L = []
    L.append('Command: `%s` — %s, %d CPUs (%s), %.0f GiB, Linux %s; %s '
             'at %s; POV-Ray %s. Load average %.2f at the start, %.2f at the '
             'end; the run took %.0f s.' % (
                 res['command'], m['date'], m['nproc'], m['cpu'],
                 m['mem_gib'], m['kernel'], m['tessera'], m['commit'],
                 m['povray'] or 'not installed', m['loadavg_start'][0],
                 m['loadavg_end'][0], res['seconds']))
    L.append('')
    if res.get('quick'):
        L.append('Quick mode (`BENCH_QUICK=1`): small frames, few runs; '
                 'it shows that the benchmark runs, not how fast Tessera '
                 'is. Targets are judged by the full run only.')
        L.append('')
    if res.get('targets'):
        L.append('### Targets')
        L.append('')
        head(L, 'target', 'measured', 'met')
        for t in res['targets']:
            L.append('| %s | %s | %s |' % (
                t['target'], t['text'],
                'n/a' if t['met'] is None else 'yes' if t['met'] else
                '**no**'))
        L.append('')

    L.append('### Tessera against POV-Ray')
    L.append('')
    if res.get('pov_skipped'):
        L.append('POV-Ray: skipped (%s).' % res['pov_skipped'])
        L.append('')
    L.append('Wall time in seconds, median (min–max) of the runs, '
             'alternating the two renderers; load / build / render / '
             'encode are medians (POV-Ray: parse / bounding / trace / '
             'start-up and file output). Rays in millions, camera / shadow / '
             'reflection / refraction; Mrays/s counts them all over the '
             'render (trace) phase. Speed-up = POV-Ray wall / Tessera wall; '
             '"per ray" divides each wall time by its camera rays first.')
    L.append('')
    head(L, 'scene', 'renderer', 'runs', 'wall s', 'load', 'build', 'render',
         'encode', 'rays (M) c / s / rl / rr', 'Mrays/s', 'peak RSS MiB',
         'speed-up (per ray)')
    for c in res.get('compare', []):
        for who, name in (('tessera', 'Tessera'), ('pov', 'POV-Ray')):
            s = c[who]
            if not s:
                L.append('| %s | %s | 0 | skipped | | | | | | | | |'
                         % (c['label'], name))
                continue
            sp = ''
            if who == 'tessera' and 'speedup' in c:
                sp = '%.2fx (%.2fx)' % (c['speedup'],
                                        c['speedup_per_camera_ray'])
            L.append('| %s | %s%s | %d | %s | %s | %s | %s | %s | %s | %.1f '
                     '| %s | %s |' % (
                         c['label'], name,
                         ' (AA %s)' % c['pov_aa'] if who == 'pov' and
                         c['spp'] > 1 else '', s['n'], wall_txt(s['wall']),
                         f3(s['load']), f3(s['build']), f3(s['render']),
                         f3(s['encode']), rays_txt(s), s['mrays_per_s'],
                         mib(s['rss_kb']), sp))
    L.append('')

    pr = res.get('probe')
    if pr:
        L.append('### Embree probe (bare camera rays, %s, %dx%d, %d '
                 'triangles, Embree %s)' % (
                     os.path.basename(pr['scene']), pr['width'],
                     pr['height'], pr['triangles'], pr['embree']))
        L.append('')
        L.append('BVH build (robust, medium quality, as Tessera builds): '
                 '%.3f s; without the robust flag: %.3f s; robust, low '
                 'quality: %.3f s.' % (pr['build_s'], pr['build_plain_s'],
                                       pr['build_low_s']))
        L.append('')
        head(L, 'mode', 'threads', 'BVH', 'Mrays/s median', 'best')
        for r in pr['runs']:
            L.append('| %s | %d | %s | %.2f | %.2f |' % (
                r['mode'], r['threads'], '%s, %s' % (
                    'robust' if r['robust'] else 'not robust', r['quality']),
                r['median_mrays'], r['best_mrays']))
        if pr.get('tessera'):
            t = pr['tessera']
            L.append('| **Tessera** (all rays) | %d | robust, medium | %.2f | |'
                     % (pr['threads'], t['total_mrays']))
            L.append('| **Tessera** (camera rays only) | %d | robust, medium '
                     '| %.2f | |' % (pr['threads'], t['camera_mrays']))
            if 'share_of_single' in pr:
                L.append('')
                L.append('Tessera\'s total rays/s are %.0f%% of the probe\'s '
                         'single-ray rate on %d threads (its camera rays '
                         'alone: %.0f%%).' % (
                             100 * pr['share_of_single'], pr['threads'],
                             100 * pr['camera_share_of_single']))
        L.append('')

    sp = res.get('scale_pixels')
    if sp:
        L.append('### Scaling with pixels (%s, %d threads)'
                 % (sp['scene'], m['nproc']))
        L.append('')
        head(L, 'pixels', 'Tessera wall s', 'Tessera render s', 'Mrays/s',
             'POV-Ray wall s', 'speed-up')
        for r in sp['rows']:
            t, p = r['tessera'], r.get('pov')
            L.append(row('%dx%d' % (r['width'], r['height']),
                         wall_txt(t and t['wall']), f3(t and t['render_wall']),
                         '%.1f' % t['mrays_per_s'] if t else '—',
                         wall_txt(p and p['wall']), speedup_txt(t, p)))
        L.append('')
    st = res.get('scale_triangles')
    if st:
        L.append('### Scaling with triangles (%s)' % st['scene'])
        L.append('')
        head(L, 'triangles', 'Tessera wall s', 'load', 'build', 'render',
             'peak RSS MiB', 'POV-Ray wall s (parse)', 'speed-up')
        for r in st['rows']:
            t, p = r['tessera'], r.get('pov')
            tris = t['triangles'] if t else r['triangles_wanted']
            L.append(row(
                '{:,}'.format(tris), wall_txt(t and t['wall']),
                f3(t and t['load']), f3(t and t['build']),
                f3(t and t['render_wall']), mib(t['rss_kb']) if t else '—',
                '%s (%.2f)' % (wall_txt(p['wall']), p['load']) if p else '—',
                speedup_txt(t, p)))
        L.append('')
    sc = res.get('scale_threads')
    if sc:
        L.append('### Scaling with threads (%s)' % sc['scene'])
        L.append('')
        head(L, 'scene', 'threads', 'Tessera wall s', 'render s', 'Mrays/s',
             'POV-Ray wall s')
        for r in sc['rows']:
            t, p = r['tessera'], r.get('pov')
            L.append(row(r['scene'], '%d' % r['threads'],
                         wall_txt(t and t['wall']), f3(t and t['render_wall']),
                         '%.1f' % t['mrays_per_s'] if t else '—',
                         wall_txt(p and p['wall'])))
        L.append('')

    d = res.get('daemon')
    if d:
        L.append('### The daemon')
        L.append('')
        L.append('End to end: `tessera submit` (upload, queue, render, '
                 'stream, write) against `tesserad render` of the same '
                 'frame, in rounds of one-shot, local socket, TCP loopback; '
                 'wall seconds. On the local socket the daemon copies the '
                 'meshes from the client\'s open files; over TCP they are '
                 'uploaded. Overhead: the median of the rounds\' ratios '
                 '(the target), the ratio of the medians, of the minima.')
        L.append('')

        def pct_of(r, k):
            return '%+.1f%%' % (100 * r[k]) if k in r else '—'
        head(L, 'scene', 'one-shot s', 'local socket s', 'TCP s',
             'overhead, socket: rounds / medians / minima',
             'overhead, TCP: rounds / medians / minima')
        for r in d.get('end_to_end', []):
            L.append('| %s | %s | %s | %s | %s / %s / %s | %s / %s / %s |' % (
                r['label'], wall_txt(r['oneshot']), wall_txt(r['daemon']),
                wall_txt(r.get('daemon_tcp')),
                pct_of(r, 'overhead'), pct_of(r, 'overhead_med'),
                pct_of(r, 'overhead_min'), pct_of(r, 'overhead_tcp'),
                pct_of(r, 'overhead_med_tcp'), pct_of(r, 'overhead_min_tcp')))
        L.append('')
        ft = d.get('first_tile')
        if ft:
            def ms(s):
                return '%.1f (%.1f–%.1f)' % (1000 * s['median'],
                                             1000 * s['min'],
                                             1000 * s['max'])
            L.append('First tile, %s, %d jobs, ms median (min–max): '
                     'submit → accepted %s; accepted → first tile %s; '
                     'accepted → end %s.' % (
                         ft['scene'], ft['jobs'], ms(ft['submit_to_accepted']),
                         ms(ft['accepted_to_first_tile']),
                         ms(ft['accepted_to_end'])))
            L.append('')
        b = d.get('burst')
        if b:
            L.append('Burst: %d jobs of %s over %d connections at once: '
                     '%.2f s, **%.1f jobs/s**; per job %.0f ms median '
                     '(%.0f–%.0f) from connecting to END.' % (
                         b['jobs'], b['scene'], b['connections'],
                         b['seconds'], b['jobs_per_s'],
                         1000 * b['latency']['median'],
                         1000 * b['latency']['min'],
                         1000 * b['latency']['max']))
            L.append('')
        if d.get('daemon_peak_rss_kb'):
            L.append('Daemon peak RSS over all of this: %s MiB.'
                     % mib(d['daemon_peak_rss_kb']))
            L.append('')

    fs = res.get('fairshare')
    if fs and fs.get('idle_end'):
        L.append('### Fair share: user B beside user A\'s flood')
        L.append('')
        L.append('B submits %s over TCP (anonymous); A has queued %s over '
                 'the Unix socket, two of them are done (A\'s usage is a '
                 'flood\'s), and %d are still active at the end. Medians of %d jobs of B, ms (min–max):'
                 % (fs['scene_b'], fs['flood'], fs['flood_left'], fs['runs']))
        L.append('')
        head(L, 'B\'s host', 'accepted → first tile', 'accepted → end')

        def mm(r):
            return '%.1f (%.1f–%.1f)' % (1000 * r['median'], 1000 * r['min'],
                                         1000 * r['max'])
        L.append(row('idle', mm(fs['idle_first_tile']), mm(fs['idle_end'])))
        L.append(row('beside the flood', mm(fs['busy_first_tile']),
                     mm(fs['busy_end'])))
        L.append('')
        L.append('B\'s completion beside the flood is %.2f× its idle time '
                 '(docs/SCHEDULING.md says why).' % fs['completion_ratio'])
        L.append('')

    bd = res.get('bounds')
    if bd:
        L.append('### Bounds: a legitimate user beside an attacker')
        L.append('')
        L.append('PING round trip on TCP loopback, one at a time, ms median '
                 '(min–max):')
        L.append('')
        head(L, 'beside', 'round trip ms')
        for k, what in (('ping_idle', 'nothing'),
                        ('ping_streaming', 'a client streaming a queued '
                         'job of %s tiles (16384², 8-pixel tiles)')):
            r = bd.get(k)
            if r:
                L.append(row(what % r['tiles'] if '%s' in what else what,
                             '%.3f (%.3f–%.3f)' % (1000 * r['median'],
                                                   1000 * r['min'],
                                                   1000 * r['max'])))
        L.append('')
        head(L, 'attack (tests/it/bounds.py)', 'RSS before MiB',
             'peak MiB', 'after MiB')
        for k, what in (('pings', '4 connections that send PINGs and never '
                         'read'),
                        ('readers', '%s connections that ATTACH to a 256 MiB '
                         'job and never read'),
                        ('intake', 'four 62 MB scenes of 30M inline numbers '
                         'at once')):
            r = bd.get(k)
            if r:
                L.append(row(what % r.get('readers') if '%s' in what else what,
                             mib(r['idle_kb']), mib(r['peak_kb']),
                             mib(r['after_kb'])))
        L.append('')

    comp = res.get('compression')
    if comp:
        L.append('### EXR encode cost by compression (half RGBA, 64×64 '
                 'tiles; share of the workers\' time)')
        L.append('')
        hdr = '| compression |' + ''.join(
            ' %s: encode share | file MiB |' % f['frame'] for f in comp)
        L.append(hdr)
        L.append('|---|' + '---|---|' * len(comp))
        for i, c in enumerate(COMPRESSIONS):
            cells = []
            for f in comp:
                r = [x for x in f['rows'] if x['compression'] == c]
                cells.append('%.1f%% | %.2f' % (100 * r[0]['encode_share'],
                                                 r[0]['exr_bytes'] / 2 ** 20)
                             if r else '— | —')
            L.append('| %s%s | %s |' % (c, ' (default)' if c == 'rle' else
                                        '', ' | '.join(cells)))
        L.append('')
    isa = res.get('isas')
    if isa and isa.get('frames'):
        L.append('### Rays/s by Embree ISA (all rays; `--embree-config '
                 'isa=NAME`, median of the rounds)')
        L.append('')
        L.append('This CPU runs up to %s. A lab CPU without AVX-512 runs '
                 'the AVX2 row, an older one the SSE4.2 row (the images: '
                 'docs/RENDERING.md, "The same bits on every CPU").'
                 % isa['widest'])
        L.append('')
        head(L, 'frame', 'ISA', 'Mrays/s median', 'best', 'render s',
             'wall s', 'vs widest')
        for f in isa['frames']:
            top = f['rows'][-1]['mrays'] if f['rows'] else None
            for r in f['rows']:
                L.append(row(f['frame'], r['isa'] + ('' if r['reported'] ==
                                                     r['isa'] else
                                                     ' (ran %s)' % r['reported']),
                             '%.1f' % r['mrays'], '%.1f' % r['best'],
                             f3(r['render']), f3(r['wall']),
                             '%.0f%%' % (100 * r['mrays'] / top) if top else '—'))
        L.append('')
    if res.get('failures'):
        L.append('**Failures:** ' + '; '.join(res['failures']))
        L.append('')
    return '\n'.join(L)


BEGIN = '<!-- bench:begin (written by make bench) -->'
END = '<!-- bench:end -->'


def update_doc(path, md):
    """Replaces the part of docs/BENCH.md between the markers."""
    with open(path) as f:
        text = f.read()
    a, b = text.find(BEGIN), text.find(END)
    if a < 0 or b < a:
        print('bench: %s has no %s ... %s section; left alone'
              % (path, BEGIN, END), file=sys.stderr)
        return
    text = text[:a + len(BEGIN)] + '\n' + md + '\n' + text[b:]
    tmp = path + '.tmp'
    with open(tmp, 'w') as f:
        f.write(text)
    os.replace(tmp, path)


def main():
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--build', default='build')
    ap.add_argument('--quick', action='store_true')
    ap.add_argument('--doc', help='update this file\'s results section')
    return Bench(ap.parse_args()).run()


if __name__ == '__main__':
    sys.exit(main())
