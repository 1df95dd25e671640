"""The default estimator against Embree on all cores, at equal error (issue 11).

For each mesh (default view, R = 0.1 x diagonal, 512x512): the project's G-buffer, the cached
converged reference (``voxao_cl.refcache.bench_reference``), then, side by side in one run:

* the default estimator (``Scene(mesh)``: the hybrid), median of ``--repeats`` frames after a
  warm-up: its frame wall time (G-buffer included) and its AO time (near + far kernels and
  the denoise);
* Embree (embreex) with one process per core, each tracing its share of the pixels:
  cosine-weighted stratified rays (Hammersley with a per-pixel Cranley-Patterson rotation)
  of length R from the same G-buffer points and normals as the reference (origins refined in
  float64 and offset along the normal as the reference does). Only the AO rays are timed
  (the directions are made before a barrier; a frame's time is the slowest worker's); the
  BVH build is setup, like voxelization. Its time-against-RMSE curve over ``--spp`` is
  interpolated (log-log) at the estimator's RMSE;
* the project's OpenCL ray tracer (``voxao_cl.reference.reference_ao``, seed 1) at
  ``--rt-spp``, its kernel time, interpolated the same way.

Then on the bunny: the first frame (Scene construction + render, kernels already built in
this process) against a later frame; a 36-view orbit (setup + 36 frames) against 36 Embree
frames at the spp that matched on the default view; and the AO time per doubling of the
radius from 5 to 80 voxels. Device memory (``device_bytes_scene``, ``device_bytes_frame``:
the sizes of the pyopencl buffers held) comes from the render stats.

    python benchmarks/vs_embree.py [--meshes stanford-bunny spot homer teapot] [--size 512]
        [--spp 1,2,...,1024] [--rt-spp 4,...,256] [--workers N] [--repeats 3] [--quick]
        [--out benchmarks/results]

Writes OUT/vs_embree.json and OUT/vs_embree.md.
"""
from __future__ import annotations

import argparse
import math
import multiprocessing as mp
import os
import statistics
import sys
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
MESH_DIR = os.path.join(HERE, '..', '..', 'shared', 'meshes')
DEFAULT_MESHES = ('stanford-bunny', 'spot', 'homer', 'teapot')
#: up to 2048 (and 256 for the ray tracer): the default's RMSE against the references of 8192
#: spp, 0.0010-0.0016, lies at 1024 spp's or beyond on all four meshes, where the curves
#: would be extrapolated
DEFAULT_SPP = (1, 2, 4, 8, 16, 32, 64, 128, 256, 512, 1024, 2048)
DEFAULT_RT_SPP = (4, 8, 16, 32, 64, 128, 256)
RADII_VOX = (5, 10, 20, 40, 80)
ORBIT_VIEWS = 36
#: rays one worker hands to Embree per call (bounds the direction arrays' memory)
CHUNK_RAYS = 1 << 22


# -- Embree workers (one process per core) ------------------------------------------------------
def _hammersley(spp):
    i = np.arange(spp, dtype=np.uint32)
    bits = i.copy()
    bits = ((bits << 16) | (bits >> 16)) & 0xFFFFFFFF
    bits = ((bits & 0x55555555) << 1) | ((bits & 0xAAAAAAAA) >> 1)
    bits = ((bits & 0x33333333) << 2) | ((bits & 0xCCCCCCCC) >> 2)
    bits = ((bits & 0x0F0F0F0F) << 4) | ((bits & 0xF0F0F0F0) >> 4)
    bits = ((bits & 0x00FF00FF) << 8) | ((bits & 0xFF00FF00) >> 8)
    return (i + 0.5) / spp, bits.astype(np.float64) / 2.0 ** 32


def cosine_directions(normals, keys, spp, seed):
    """(n, spp, 3) float32 cosine-weighted directions around unit ``normals`` (n, 3):
    Hammersley points rotated per point (Cranley-Patterson, from ``keys`` and ``seed``)."""
    u1, u2 = _hammersley(spp)
    rng = np.random.default_rng([int(seed)])
    shift = rng.random((int(keys.max()) + 1 if len(keys) else 1, 2))[keys]
    a = (u1[None, :] + shift[:, :1]) % 1.0
    b = (u2[None, :] + shift[:, 1:]) % 1.0
    r, phi = np.sqrt(a), 2.0 * np.pi * b
    n = np.asarray(normals, np.float64)
    # branchless orthonormal basis (Duff et al. 2017)
    s = np.where(n[:, 2] >= 0, 1.0, -1.0)
    c = -1.0 / (s + n[:, 2])
    d = n[:, 0] * n[:, 1] * c
    t = np.stack([1.0 + s * n[:, 0] ** 2 * c, s * d, -s * n[:, 0]], -1)
    bt = np.stack([d, s + n[:, 1] ** 2 * c, -n[:, 1]], -1)
    x, y, z = r * np.cos(phi), r * np.sin(phi), np.sqrt(np.clip(1.0 - a, 0.0, 1.0))
    out = x[..., None] * t[:, None] + y[..., None] * bt[:, None] + z[..., None] * n[:, None]
    return out.astype(np.float32)


def _worker(conn, barrier):
    from embreex import rtcore_scene
    from embreex.mesh_construction import TriangleMesh
    scene = None
    while True:
        msg = conn.recv()
        if msg[0] == 'quit':
            return
        if msg[0] == 'mesh':
            _, vertices, faces = msg
            scene = rtcore_scene.EmbreeScene()
            TriangleMesh(scene=scene, vertices=vertices.astype(np.float32),
                         indices=faces.astype(np.int32))
            conn.send('ok')
            continue
        _, origins, normals, keys, radius, spp, seed = msg
        dirs = cosine_directions(normals, keys, spp, seed).reshape(-1, 3)
        orig = np.repeat(origins.astype(np.float32), spp, axis=0)
        dists = np.full(len(dirs), radius, np.float32)
        barrier.wait()
        ms = 0.0
        occluded = np.empty(len(dirs), bool)
        for k0 in range(0, len(dirs), CHUNK_RAYS):
            k1 = min(len(dirs), k0 + CHUNK_RAYS)
            t0 = time.perf_counter()
            res = scene.run(orig[k0:k1], dirs[k0:k1], dists=dists[k0:k1], query='OCCLUDED')
            ms += 1e3 * (time.perf_counter() - t0)
            occluded[k0:k1] = np.asarray(res) >= 0
        hits = occluded.reshape(-1, spp).sum(axis=1).astype(np.int32)
        conn.send((hits, ms))


class EmbreePool:
    """``workers`` processes (default: one per core), each with its own Embree scene."""

    def __init__(self, workers=None):
        self.n = int(workers or os.cpu_count() or 1)
        ctx = mp.get_context('spawn')  # no fork of a process holding an OpenCL context
        self.barrier = ctx.Barrier(self.n)
        self.conns, self.procs = [], []
        for _ in range(self.n):
            parent, child = ctx.Pipe()
            p = ctx.Process(target=_worker, args=(child, self.barrier), daemon=True)
            p.start()
            self.conns.append(parent)
            self.procs.append(p)

    def set_mesh(self, vertices_local, faces):
        for c in self.conns:
            c.send(('mesh', vertices_local, faces))
        for c in self.conns:
            c.recv()

    def trace(self, origins, normals, radius, spp, seed=0):
        """(hits (n,) int, ms): occluded rays per point, and the slowest worker's trace time."""
        n = len(origins)
        keys = np.arange(n)
        parts = [keys[i::self.n] for i in range(self.n)]  # every n-th pixel: balanced work
        for c, idx in zip(self.conns, parts):
            c.send(('trace', origins[idx], normals[idx], keys[idx], float(radius), int(spp),
                    int(seed)))
        hits = np.zeros(n, np.int64)
        ms = []
        for c, idx in zip(self.conns, parts):
            h, t = c.recv()
            hits[idx] = h
            ms.append(t)
        return hits, max(ms)

    def close(self):
        for c in self.conns:
            c.send(('quit',))
        for p in self.procs:
            p.join(timeout=10)


# -- helpers ---------------------------------------------------------------------------------------
def interpolate(curve, error):
    """Time (ms) the (spp, ms, rmse) curve needs for ``error``: log-log between neighbours,
    extrapolated along the end segment outside; (ms, spp, extrapolated)."""
    pts = sorted(curve, key=lambda p: p['spp'])
    le = [math.log(p['rmse']) for p in pts]
    lt = [math.log(p['ms']) for p in pts]
    ls = [math.log(p['spp']) for p in pts]
    t = math.log(error)
    for i in range(len(pts) - 1):
        lo, hi = sorted((le[i], le[i + 1]))
        if lo <= t <= hi and le[i] != le[i + 1]:
            w = (t - le[i]) / (le[i + 1] - le[i])
            return (math.exp(lt[i] + w * (lt[i + 1] - lt[i])),
                    math.exp(ls[i] + w * (ls[i + 1] - ls[i])), False)
    i = 0 if t > le[0] else len(pts) - 2
    w = (t - le[i]) / (le[i + 1] - le[i])
    return (math.exp(lt[i] + w * (lt[i + 1] - lt[i])),
            math.exp(ls[i] + w * (ls[i + 1] - ls[i])), True)


def embree_inputs(bvh, gb, offset=1e-5):
    """Origins (BVH local frame, float32, offset along the normal as the reference does) and
    normals of the G-buffer's foreground pixels."""
    from voxao_cl.reference import refine_positions
    pos, refined = refine_positions(bvh, gb)
    nrm = gb.normal_world[gb.mask].astype(np.float64)
    dist = gb.distance[gb.mask].astype(np.float64)
    eps = offset * bvh.diagonal + np.where(refined, 0.0, 8.0 * 2.0 ** -24 * dist)
    origins = (pos - bvh.origin_world) + eps[:, None] * nrm
    return origins.astype(np.float32), nrm.astype(np.float32)


def embree_image(pool, bvh, gb, radius, spp, seed=0):
    origins, normals = embree_inputs(bvh, gb)
    hits, ms = pool.trace(origins, normals, radius, spp, seed)
    vis = np.full(gb.shape, np.nan, np.float32)
    vis[gb.mask] = 1.0 - hits / spp
    return vis, ms


def median(xs):
    return float(statistics.median(xs))


def _ao_ms(stats):
    return float(stats.get('ao_ms', 0.0) + stats.get('denoise_ms', 0.0))


def estimator_frames(scene, cam, repeats):
    """Median frame stats of the scene's default estimator (after one warm-up frame)."""
    scene.render(cam.resized(32, 32))
    runs = [scene.render(cam) for _ in range(max(1, repeats))]
    last = runs[-1]
    return last, dict(frame_ms=median([r.stats['frame_wall_ms'] for r in runs]),
                      ao_ms=median([_ao_ms(r.stats) for r in runs]),
                      near_ms=median([r.stats.get('near_ms', 0.0) for r in runs]),
                      far_ms=median([r.stats.get('far_ms', 0.0) for r in runs]),
                      denoise_ms=median([r.stats.get('denoise_ms', 0.0) for r in runs]),
                      gbuffer_ms=median([r.stats.get('gbuffer_ms', 0.0) for r in runs]),
                      device_bytes_scene=last.stats.get('device_bytes_scene'),
                      device_bytes_frame=last.stats.get('device_bytes_frame'))


# -- the measurements --------------------------------------------------------------------------------
def run_mesh(name, mesh, pool, args, log):
    import voxao_cl as vx
    from voxao_cl.refcache import bench_reference
    from voxao_cl.gbuffer import render_gbuffer
    from voxao_cl.metrics import compare
    from voxao_cl.reference import reference_ao
    from voxao_cl.bvh import TRACE_LEAF_SIZE
    rt = vx.get_runtime()
    # the ray-traced baselines' BVH: leaves of the size fastest for full-length rays
    bvh = vx.BVH(mesh, leaf_size=TRACE_LEAF_SIZE)
    cam = vx.Camera.default_for_bounds(mesh.bounds, args.size, args.size)
    radius = 0.1 * bvh.diagonal
    gb = render_gbuffer(bvh, cam, runtime=rt)
    ref, se, info = bench_reference(args.cache, name, mesh, bvh, cam, radius, gb, runtime=rt,
                                    log=log)
    row = dict(mesh=name, pixels=int(gb.mask.sum()), faces=int(len(mesh.faces)), **info)

    t0 = time.perf_counter()
    scene = vx.Scene(mesh)
    row['setup_ms'] = 1e3 * (time.perf_counter() - t0)
    res, est = estimator_frames(scene, cam, args.repeats)
    est['rmse'] = compare(res.visibility, ref, se)['rmse']
    est['ssim'] = compare(res.visibility, ref, se)['ssim']
    est['method'] = res.stats['method']
    est['resolution'] = scene.setup_stats['resolution']
    row['estimator'] = est
    log(f"  {name}: default {est['method']} N={est['resolution']}: frame {est['frame_ms']:.0f} ms"
        f" (AO {est['ao_ms']:.0f}), RMSE {est['rmse']:.4f}")

    pool.set_mesh((np.asarray(mesh.vertices, np.float64) - bvh.origin_world).astype(np.float32),
                  np.asarray(mesh.faces))
    embree_image(pool, bvh, gb, radius, 1, seed=7)  # warm-up (page faults, scene commit)
    curve = []
    for spp in args.spp:
        vis, ms = embree_image(pool, bvh, gb, radius, spp, seed=1)
        curve.append(dict(spp=spp, ms=ms, rmse=compare(vis, ref, se)['rmse']))
        log(f"    embree {spp:4d} spp: {ms:8.1f} ms  RMSE {curve[-1]['rmse']:.4f}")
    row['embree_curve'] = curve
    rt_curve = []
    reference_ao(bvh, cam, radius=radius, samples=1, seed=1, runtime=rt, gbuffer=gb)
    for spp in args.rt_spp:
        r = reference_ao(bvh, cam, radius=radius, samples=spp, seed=1, runtime=rt, gbuffer=gb,
                         progress=False)
        rt_curve.append(dict(spp=spp, ms=r.stats['ms'], wall_ms=r.stats['wall_ms'],
                             rmse=compare(r.visibility, ref, se)['rmse']))
        log(f"    opencl rt {spp:4d} spp: {r.stats['ms']:8.1f} ms  RMSE {rt_curve[-1]['rmse']:.4f}")
    row['opencl_rt_curve'] = rt_curve
    for key, c in (('embree', curve), ('opencl_rt', rt_curve)):
        ms, spp, extra = interpolate(c, est['rmse'])
        row[f'{key}_ms_at_rmse'] = ms
        row[f'{key}_spp_at_rmse'] = spp
        row[f'{key}_extrapolated'] = extra
        row[f'speedup_vs_{key}'] = ms / est['frame_ms']
        row[f'speedup_vs_{key}_ao_only'] = ms / est['ao_ms']
    log(f"  {name}: Embree needs {row['embree_ms_at_rmse']:.0f} ms "
        f"({row['embree_spp_at_rmse']:.1f} spp) -> {row['speedup_vs_embree']:.2f}x; "
        f"OpenCL RT {row['opencl_rt_ms_at_rmse']:.0f} ms -> {row['speedup_vs_opencl_rt']:.2f}x")
    return row, scene, bvh, cam, radius


def first_frame(mesh, cam, log):
    """Setup + first render (kernels already built in this process) against later renders."""
    import voxao_cl as vx
    t0 = time.perf_counter()
    scene = vx.Scene(mesh)
    setup = 1e3 * (time.perf_counter() - t0)
    r1 = scene.render(cam)
    first = 1e3 * (time.perf_counter() - t0)
    later = median([scene.render(cam).stats['frame_wall_ms'] for _ in range(3)])
    out = dict(setup_ms=setup, first_frame_ms=first, first_render_ms=r1.stats['frame_wall_ms'],
               next_frame_ms=later, ratio=first / later,
               setup_stats={k: v for k, v in scene.setup_stats.items()
                            if k.endswith('_ms') and isinstance(v, (int, float))})
    log(f"  first frame {first:.0f} ms (setup {setup:.0f}) vs next {later:.0f} ms: "
        f"{out['ratio']:.2f}x")
    return out


def orbit(mesh, bvh, pool, cam, radius, spp_at, log):
    """Setup + 36 frames of the default estimator against 36 Embree frames at the spp that
    matched the estimator's RMSE on the default view (log-interpolated between the two
    bracketing spp counts, per view)."""
    import voxao_cl as vx
    from voxao_cl.gbuffer import render_gbuffer
    cams = [cam.orbit(360.0 * k / ORBIT_VIEWS) for k in range(ORBIT_VIEWS)]
    t0 = time.perf_counter()
    scene = vx.Scene(mesh)
    for c in cams:
        scene.render(c)
    ours = 1e3 * (time.perf_counter() - t0)
    lo = 2 ** int(math.floor(math.log2(spp_at)))
    hi = lo * 2
    w = (math.log(spp_at) - math.log(lo)) / (math.log(hi) - math.log(lo))
    total = 0.0
    for c in cams:
        gb = render_gbuffer(bvh, c)
        t_lo = embree_image(pool, bvh, gb, radius, lo)[1]
        t_hi = embree_image(pool, bvh, gb, radius, hi)[1]
        total += math.exp((1 - w) * math.log(t_lo) + w * math.log(t_hi))
    out = dict(views=ORBIT_VIEWS, ours_total_ms=ours, embree_total_ms=total,
               embree_spp=spp_at, speedup=total / ours)
    log(f"  orbit {ORBIT_VIEWS}: ours {ours:.0f} ms (setup included) vs Embree {total:.0f} ms "
        f"at {spp_at:.1f} spp: {out['speedup']:.2f}x")
    return out


def radius_sweep(scene, cam, repeats, log):
    """AO time (near + far + denoise) at radii of 5..80 voxels of the scene's grid."""
    rows = []
    voxel = scene.grid.voxel_size
    for rv in RADII_VOX:
        est = scene.with_settings(radius_world=rv * voxel)
        scene.render(cam.resized(32, 32), estimator=est)
        runs = [scene.render(cam, estimator=est).stats for _ in range(max(1, repeats))]
        rows.append(dict(radius_vox=rv, ao_ms=median([_ao_ms(s) for s in runs]),
                         near_ms=median([s.get('near_ms', 0) for s in runs]),
                         far_ms=median([s.get('far_ms', 0) for s in runs])))
    for a, b in zip(rows, rows[1:]):
        b['ratio_to_previous'] = b['ao_ms'] / a['ao_ms']
    log('  radius sweep: ' + ', '.join(f"{r['radius_vox']} vox {r['ao_ms']:.0f} ms"
                                       for r in rows))
    return rows


# -- report (voxao_cl.report imported late: the spawned Embree workers never load voxao_cl)
def mib(b):
    from voxao_cl.report import fmt
    return fmt(None if b is None else b / 2 ** 20, '.1f')


MESH_HEADER = ['mesh', 'default RMSE', 'frame ms', 'AO ms (near/far/denoise)',
               'Embree ms at equal RMSE (spp)', 'speed-up vs Embree (frame / AO only)',
               'OpenCL RT ms at equal RMSE', 'speed-up vs OpenCL RT (frame / AO only)',
               'device MiB scene / frame']


def _mesh_row(r):
    e = r['estimator']
    star = lambda k: '*' if r[f'{k}_extrapolated'] else ''  # noqa: E731
    return [r['mesh'], f"{e['rmse']:.4f}", f"{e['frame_ms']:.0f}",
            f"{e['ao_ms']:.0f} ({e['near_ms']:.0f}/{e['far_ms']:.0f}/{e['denoise_ms']:.0f})",
            f"{r['embree_ms_at_rmse']:.0f}{star('embree')} ({r['embree_spp_at_rmse']:.1f})",
            f"{r['speedup_vs_embree']:.2f}x / {r['speedup_vs_embree_ao_only']:.2f}x",
            f"{r['opencl_rt_ms_at_rmse']:.0f}{star('opencl_rt')}",
            f"{r['speedup_vs_opencl_rt']:.2f}x / {r['speedup_vs_opencl_rt_ao_only']:.2f}x",
            f"{mib(e['device_bytes_scene'])} / {mib(e['device_bytes_frame'])}"]


def _curves(res, key):
    return [f"* {r['mesh']}: " + '; '.join(f"{p['spp']}: {p['ms']:.0f} ms, {p['rmse']:.4f}"
                                           for p in r[key]) for r in res['meshes']]


def _extras(res):
    from voxao_cl.report import fmt, table
    L = []
    f = res.get('first_frame')
    if f:
        L += ['', f"First frame on {res['extra_mesh']} (Scene construction + render, kernels "
              f"already compiled in the process): {f['first_frame_ms']:.0f} ms (setup "
              f"{f['setup_ms']:.0f} ms) against {f['next_frame_ms']:.0f} ms for a later frame: "
              f"**{f['ratio']:.2f}x** (target <= 2x)."]
    o = res.get('orbit')
    if o:
        L += ['', f"Orbit of {o['views']} views on {res['extra_mesh']}: setup + {o['views']} "
              f"frames {o['ours_total_ms']:.0f} ms; {o['views']} Embree frames at "
              f"{o['embree_spp']:.1f} spp (the equal-RMSE count of the default view) "
              f"{o['embree_total_ms']:.0f} ms: **{o['speedup']:.2f}x** (target >= 5x)."]
    rs = res.get('radius')
    if rs:
        L += ['', f"Radius (on {res['extra_mesh']}, AO time = near + far + denoise):", '',
              *table(['radius voxels', 'AO ms', 'near ms', 'far ms', 'x previous'],
                     [[r['radius_vox'], f"{r['ao_ms']:.0f}", f"{r['near_ms']:.0f}",
                       f"{r['far_ms']:.0f}", fmt(r.get('ratio_to_previous'), '.2f')]
                      for r in rs])]
    return L


def markdown(res):
    from voxao_cl.report import table
    L = [f"Device: {res['device']}; Embree: embreex, {res['workers']} processes (one per core). "
         f"{res['size']}x{res['size']}, default views, R = 0.1 diagonal. Times are medians of "
         f"{res['repeats']} frames after a warm-up, measured side by side in one run.", '',
         *table(MESH_HEADER, [_mesh_row(r) for r in res['meshes']])]
    L += ['', '(* extrapolated beyond the measured spp range.)', '',
          'Embree curves (spp: ms, RMSE):', '', *_curves(res, 'embree_curve')]
    L += ['', 'OpenCL ray tracer curves (spp: kernel ms, RMSE):', '',
          *_curves(res, 'opencl_rt_curve')]
    return '\n'.join(L + _extras(res)) + '\n'


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument('--meshes', nargs='+', default=list(DEFAULT_MESHES))
    p.add_argument('--mesh-dir', default=MESH_DIR)
    p.add_argument('--size', type=int, default=512)
    p.add_argument('--spp', default=','.join(map(str, DEFAULT_SPP)))
    p.add_argument('--rt-spp', default=','.join(map(str, DEFAULT_RT_SPP)))
    p.add_argument('--workers', type=int, default=None, help='Embree processes (default: cores)')
    p.add_argument('--repeats', type=int, default=3)
    p.add_argument('--cache', default=os.path.expanduser('~/.cache/voxao/refcache'))
    p.add_argument('--extra-mesh', default='stanford-bunny',
                   help='mesh of the first-frame, orbit and radius measurements')
    p.add_argument('--skip-extra', action='store_true')
    p.add_argument('--quick', action='store_true', help='256x256, fewer spp, no extras')
    p.add_argument('--out', default=os.path.join(HERE, 'results'))
    a = p.parse_args(argv)
    if a.quick:
        a.size, a.spp, a.rt_spp, a.repeats, a.skip_extra = 256, '1,4,16,64', '4,16', 1, True
    a.spp = [int(s) for s in a.spp.split(',')]
    a.rt_spp = [int(s) for s in a.rt_spp.split(',')]
    try:
        import embreex  # noqa: F401
    except ImportError:
        print('vs_embree: error: embreex is missing; pip install ".[test]"', file=sys.stderr)
        return 2
    import voxao_cl as vx
    log = lambda s: print(s, flush=True)
    pool = EmbreePool(a.workers)
    res = dict(device=vx.get_runtime().name, workers=pool.n, size=a.size, repeats=a.repeats,
               spp=a.spp, rt_spp=a.rt_spp, meshes=[], extra_mesh=a.extra_mesh)
    try:
        extra = None
        for name in a.meshes:
            mesh = vx.load_mesh(os.path.join(a.mesh_dir, name + '.obj'))
            row, scene, bvh, cam, radius = run_mesh(name, mesh, pool, a, log)
            res['meshes'].append(row)
            if name == a.extra_mesh:
                extra = (mesh, scene, bvh, cam, radius, row)
        if extra and not a.skip_extra:
            mesh, scene, bvh, cam, radius, row = extra
            res['first_frame'] = first_frame(mesh, cam, log)
            pool.set_mesh((np.asarray(mesh.vertices, np.float64) - bvh.origin_world)
                          .astype(np.float32), np.asarray(mesh.faces))
            res['orbit'] = orbit(mesh, bvh, pool, cam, radius, row['embree_spp_at_rmse'], log)
            res['radius'] = radius_sweep(scene, cam, a.repeats, log)
    finally:
        pool.close()
    from voxao_cl.report import write_results
    md = markdown(res)
    write_results(a.out, 'vs_embree', res, md)
    print(md)
    return 0


if __name__ == '__main__':
    sys.exit(main())
