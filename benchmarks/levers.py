"""Side-by-side cost and accuracy of hybrid configurations on every scene (the speed levers).

For each scene (demo + ../shared/meshes): the default view, R = 0.1 diagonal, the cached
converged reference (benchmarks/accuracy.py's cache), one Scene per configuration, then
--repeats rounds that render every configuration once each, alternating, so the shared cores'
load hits them alike. Reports per scene and configuration the median frame wall time, the
median near-ray, far-field, denoise and host times, voxel lookups and far terms per pixel, and
RMSE; then per configuration the median time ratio against the first configuration and the
worst scene.

    python benchmarks/levers.py --size 512 --configs default n96:resolution=96,... [--repeats 3]
        [--meshes NAME ...] [--out DIR]  # DIR/levers.json, DIR/levers.md
    python benchmarks/levers.py --from-json DIR/levers.json  # the tables again

benchmarks/results/levers.* (the kernels before and after the first round of exact
speed-ups) came from the command below. Its VOXAO_OCCUPANCY_BITS define is gone since the
element lists replaced the occupancy bits (docs/accuracy.md, "Cost"), so that run cannot be
repeated as such; the others still switch their speed-ups off.

    python benchmarks/levers.py --size 512 --out benchmarks/results --configs \
        before:D_VOXAO_OCCUPANCY_BITS=0,D_VOXAO_PUSH_CHECK=0,D_VOXAO_NEAR_START_NODE=0,xnear=0 \
        after:xnear=1

D_VOXAO_NEAR_PACKET=0 traces a receiver's near rays one traversal each (the second round's
one-traversal rays switched off). D_VOXAO_ELEMENT_LANES=0, D_VOXAO_CHILD_LANES=0 and
D_VOXAO_STACK_COORDS=0 switch off the third round's far-field lanes and coordinate stack on a
CPU (the child lanes need the stack); with the child lanes on, D_VOXAO_PUSH_CHECK=0 changes
nothing, since they judge the empty children with the rest.

Configurations are as benchmarks/accuracy.py's (a CONFIGS name or NAME:key=value,...); a key
D_NAME sets the kernel define NAME (variants with no setting), xlocal the hybrid's local size,
xnear (0/1) voxao_cl.hybrid.NEAR_BINS_PER_ITEM, xcw voxao_cl.denoise.CHECKER_MIN_WEIGHT (the
checkerboard's fill weight below which a receiver on an odd square traces its own).
"""
from __future__ import annotations

import argparse
import json
import os
import sys

import numpy as np

import voxao_cl as vx
from voxao_cl.refcache import bench_reference
from voxao_cl.report import fmt, table, write_results
from voxao_cl.gbuffer import render_gbuffer
from voxao_cl.metrics import compare

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from accuracy import MESH_DIR, meshes, parse_config  # noqa: E402


def render_with(scene, camera, xdef, xlocal, xnear=None, xcw=None):
    """scene.render(camera) with extra kernel defines (xdef: {NAME: value}, merged over the
    estimator's own) and the hybrid's local size (xlocal), for A/B runs of kernel variants
    that have no setting; xnear: voxao_cl.hybrid.NEAR_BINS_PER_ITEM; xcw:
    voxao_cl.denoise.CHECKER_MIN_WEIGHT. The estimator is rebuilt when the view carves air, so
    it is patched before every render."""
    import voxao_cl.hybrid as hybrid
    import voxao_cl.denoise as denoise
    est = scene.estimator
    if xdef and not getattr(est, '_xdef', False):
        own = est._defines
        est._defines = lambda *a, **k: {**own(*a, **k), **xdef}
        est._xdef = True
    keep = hybrid.HYBRID_LOCAL_SIZE, getattr(hybrid, 'NEAR_BINS_PER_ITEM', None)
    keep_cw = denoise.CHECKER_MIN_WEIGHT
    hybrid.HYBRID_LOCAL_SIZE = xlocal or keep[0]
    if xnear is not None:
        hybrid.NEAR_BINS_PER_ITEM = bool(xnear)
    if xcw is not None:
        denoise.CHECKER_MIN_WEIGHT = float(xcw)
    try:
        return scene.render(camera)
    finally:
        hybrid.HYBRID_LOCAL_SIZE, hybrid.NEAR_BINS_PER_ITEM = keep
        denoise.CHECKER_MIN_WEIGHT = keep_cw


def run_scene(name, mesh, configs, size, cache, repeats, log):
    rt = vx.get_runtime()
    bvh = vx.BVH(mesh)
    cam = vx.Camera.default_for_bounds(mesh.bounds, size, size)
    gb = render_gbuffer(bvh, cam, runtime=rt)
    ref, se, _ = bench_reference(cache, name, mesh, bvh, cam, 0.1 * bvh.diagonal, gb,
                                 runtime=rt, log=log)
    scenes = []
    for cname, kw in configs:
        kw = dict(kw)
        xdef, xlocal = dict(kw.pop('xdef', {})), kw.pop('xlocal', None)
        xnear, xcw = kw.pop('xnear', None), kw.pop('xcw', None)
        for key in [k for k in kw if k.startswith('D_')]:  # D_NAME=value: a kernel define
            xdef[key[2:]] = kw.pop(key)
        scene = vx.Scene(mesh, **kw)
        render = lambda c, s=scene, d=xdef, l=xlocal, q=xnear, w=xcw: render_with(  # noqa: E731
            s, c, d, l, q, w)
        render(vx.Camera.default_for_bounds(mesh.bounds, 32, 32))  # builds kernels
        render(cam)  # the view's seen air carved (which may rebuild the estimator)
        r = render(cam)
        scenes.append((cname, scene, compare(r.visibility, ref, se)['rmse'], render))
    runs = {c: [] for c, _ in configs}
    for _ in range(repeats):
        for cname, scene, _, render in scenes:
            runs[cname].append(dict(render(cam).stats))
    rows = []
    for cname, scene, rmse, _ in scenes:
        s = runs[cname]
        med = lambda key: float(np.median([x.get(key, 0.0) or 0.0 for x in s]))  # noqa: E731
        px = max(s[0].get('pixels_shaded', 1), 1)
        row = dict(scene=name, config=cname, rmse=rmse, frame_ms=med('frame_wall_ms'),
                   ao_ms=med('ao_ms'), near_ms=med('near_ms'), far_ms=med('far_ms'),
                   denoise_ms=med('denoise_ms'), gbuffer_ms=med('gbuffer_ms'),
                   lookups_px=s[0].get('voxel_lookups', 0) / px,
                   far_terms_px=s[0].get('far_terms', 0) / px,
                   nodes_px=s[0].get('nodes_visited', 0) / px, pixels=px,
                   resolution=scene.setup_stats.get('resolution'),
                   frames_ms=[x['frame_wall_ms'] for x in s])
        row['host_ms'] = row['frame_ms'] - row['ao_ms'] - row['denoise_ms'] - row['gbuffer_ms']
        rows.append(row)
        log(f"  {name:14s} {cname:12s} rmse {rmse:.4f} frame {row['frame_ms']:6.0f} ms "
            f"(near {row['near_ms']:5.0f} far {row['far_ms']:5.0f} den {row['denoise_ms']:4.0f} "
            f"gbuf {row['gbuffer_ms']:4.0f} host {row['host_ms']:4.0f}) "
            f"lookups/px {row['lookups_px']:6.0f} terms/px {row['far_terms_px']:5.0f} "
            f"nodes/px {row['nodes_px']:5.0f}")
    return rows


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument('--size', type=int, default=512)
    p.add_argument('--configs', nargs='+', default=['default'])
    p.add_argument('--meshes', nargs='*')
    p.add_argument('--mesh-dir', default=MESH_DIR)
    p.add_argument('--cache', default=os.path.expanduser('~/.cache/voxao/refcache'))
    p.add_argument('--repeats', type=int, default=3)
    p.add_argument('--out', help='write OUT/levers.json and OUT/levers.md')
    p.add_argument('--from-json', help='no measuring: the tables of a levers.json')
    a = p.parse_args(argv)
    if a.from_json:
        with open(a.from_json) as f:
            data = json.load(f)
        print(markdown(data))
        return 0
    configs = [parse_config(c) for c in a.configs]
    rows = []
    for name, mesh in meshes(a.meshes, a.mesh_dir):
        rows += run_scene(name, mesh, configs, a.size, a.cache, a.repeats,
                          lambda s: print(s, flush=True))
    data = dict(device=vx.get_runtime().name, size=a.size, repeats=a.repeats,
                configs=[[c, kw] for c, kw in configs], rows=rows)
    md = markdown(data)
    print(md)
    if a.out:
        write_results(a.out, 'levers', data, md)
    return 0


def markdown(data):
    """Per-scene rows and the per-configuration summary of a levers.json."""
    rows, configs = data['rows'], data['configs']
    lines = [f"Device: {data['device']}; {data['size']}x{data['size']}, default views, "
             f"R = 0.1 diagonal; medians of {data.get('repeats', 3)} alternating repeats in "
             "one process.", '']
    lines += table(['scene', 'config', 'RMSE', 'frame ms', 'near ms', 'far ms', 'denoise ms',
                    'voxel reads/px', 'far terms/px'],
                   [[r['scene'], r['config'], fmt(r['rmse'], '.4f')]
                    + [fmt(r[k], '.0f') for k in ('frame_ms', 'near_ms', 'far_ms', 'denoise_ms',
                                                  'lookups_px', 'far_terms_px')]
                    for r in rows])
    return '\n'.join(lines) + '\n\n' + summary(rows, configs) + '\n'


def summary(rows, configs):
    """Per configuration: the median over scenes of its frame, near and far time ratios to
    the first configuration's, the worst scene, and the largest per-scene RMSE rise."""
    base = configs[0][0]
    by = {(r['scene'], r['config']): r for r in rows}
    cells = []
    for c, _ in configs:
        rs = [r for r in rows if r['config'] == c]
        def ratio(key):  # NaN where the first configuration has no such part (binned)
            return [r[key] / by[(r['scene'], base)][key] if by[(r['scene'], base)][key] > 0
                    else float('nan') for r in rs]
        ratios, far, near = ratio('frame_ms'), ratio('far_ms'), ratio('near_ms')
        rises = [r['rmse'] / by[(r['scene'], base)]['rmse'] - 1 for r in rs]
        w = max(rs, key=lambda r: r['rmse'])
        cells.append([c, fmt(np.median(ratios), '.3f'), fmt(np.median(near), '.3f'),
                      fmt(np.median(far), '.3f'), w['scene'], fmt(w['rmse'], '.4f'),
                      f'{100 * max(rises):+.1f}%', fmt(np.mean([r['rmse'] for r in rs]), '.4f')])
    return '\n'.join(table([
        'config', f'frame time / {base} (median over scenes)', f'near-ray time / {base}',
        f'far-field time / {base}', 'worst scene', 'worst RMSE', 'largest RMSE rise',
        'mean RMSE'], cells))


if __name__ == '__main__':
    sys.exit(main())
