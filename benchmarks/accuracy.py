"""Accuracy of the AO estimators on every mesh, at the default view, against the reference.

For each mesh in ../shared/meshes (and the built-in demo scene): the default camera, R = 0.1 x
the bounding-box diagonal, a converged ray-traced reference (cached), then every configuration
in --configs and GTAO 8x16. Per configuration it reports RMSE, foreground SSIM, the mean
signed error on crease pixels (reference below 0.7), the fraction of pixels more than 0.2 too
bright, and the AO kernel time, measured side by side in one run.

    python benchmarks/accuracy.py [--size 512] [--configs default binned128 ...] [--out DIR]
        [--meshes NAME ...] [--mesh-dir DIR]
        [--images]  # signed-error images per mesh and configuration (needs matplotlib)

Writes DIR/accuracy.json and DIR/accuracy.md (default: benchmarks/results/).
"""
from __future__ import annotations

import argparse
import os
import re
import sys
import time

import numpy as np

import voxao_cl as vx
from voxao_cl.baselines import GTAO
from voxao_cl.refcache import bench_reference
from voxao_cl.gbuffer import render_gbuffer
from voxao_cl.metrics import compare
from voxao_cl.report import save_figure, subplots, table, write_results
from voxao_cl.shapes import demo_scene

HERE = os.path.dirname(os.path.abspath(__file__))
MESH_DIR = os.path.join(HERE, '..', '..', 'shared', 'meshes')
CREASE_BELOW = 0.7     # reference visibility below which a pixel counts as a crease
BRIGHT_BY = 0.2        # a pixel this much too bright is a bright seam
CONFIGS = {            # name -> Scene keywords (resolution plus AOSettings)
    'default': {},
    'binned128': dict(resolution=128, method='binned'),
}


def parse_config(text):
    """NAME or NAME:key=value,key=value (values as Python literals; a tuple's commas in
    parentheses or brackets stay in its value: near_grid=(4,1))."""
    name, _, rest = text.partition(':')
    if not rest:
        return name, CONFIGS[name]
    kw = {}
    for item in re.split(r',(?![^()\[\]]*[)\]])', rest):
        k, _, v = item.partition('=')
        try:
            kw[k] = eval(v, {}, {})  # numbers and strings from the command line
        except Exception:
            kw[k] = v
    return name, kw


def meshes(names=None, mesh_dir=MESH_DIR):
    out = [('demo', demo_scene())]
    if os.path.isdir(mesh_dir):
        for f in sorted(os.listdir(mesh_dir)):
            out.append((os.path.splitext(f)[0], vx.load_mesh(os.path.join(mesh_dir, f))))
    return [m for m in out if not names or m[0] in names]


def metrics(test, ref, se):
    m = compare(test, ref, se)
    fg = np.isfinite(test) & np.isfinite(ref)
    d = (test - ref)[fg]
    crease = (ref[fg] < CREASE_BELOW)
    return dict(rmse=m['rmse'], ssim=m['ssim'], bias=m['bias'],
                crease_bias=float(d[crease].mean()) if crease.any() else 0.0,
                crease_pixels=int(crease.sum()),
                bright_frac=float((d > BRIGHT_BY).mean()), noise_floor=m.get('noise_floor'))


def run_mesh(name, mesh, configs, size, cache, ref_se, image_dir, log):
    rt = vx.get_runtime()
    bvh = vx.BVH(mesh)
    cam = vx.Camera.default_for_bounds(mesh.bounds, size, size)
    radius = 0.1 * bvh.diagonal
    gb = render_gbuffer(bvh, cam, runtime=rt)
    ref, se, info = bench_reference(cache, name, mesh, bvh, cam, radius, gb, ref_se=ref_se,
                                    runtime=rt, log=log)
    rows = []
    gtao = GTAO(slices=8, steps=16, runtime=rt)
    gtao.run(gb, radius)
    res = gtao.run(gb, radius)
    rows.append(dict(mesh=name, config='gtao8x16', ao_ms=res.stats['ao_ms'],
                     **metrics(res.visibility, ref, se)))
    for cname, kw in configs:
        kw = dict(kw)
        t0 = time.perf_counter()
        scene = vx.Scene(mesh, **kw)
        setup_ms = 1e3 * (time.perf_counter() - t0)
        scene.render(vx.Camera.default_for_bounds(mesh.bounds, 32, 32))  # builds kernels
        r = scene.render(cam)
        rows.append(dict(mesh=name, config=cname, ao_ms=r.stats['ao_ms'],
                         frame_ms=r.stats['frame_wall_ms'], setup_ms=setup_ms,
                         method=r.stats['method'], resolution=scene.setup_stats['resolution'],
                         **metrics(r.visibility, ref, se)))
        if image_dir:
            save_signed_error(os.path.join(image_dir, f'{name}_{cname}.png'),
                              r.visibility, ref)
    for row in rows:
        log(f"  {name:16s} {row['config']:14s} rmse {row['rmse']:.4f} ssim {row['ssim']:.3f} "
            f"crease {row['crease_bias']:+.3f} bright {100 * row['bright_frac']:.2f}% "
            f"ao {row['ao_ms']:.0f} ms")
    return rows, info


def save_signed_error(path, test, ref):
    fig, ax = subplots(1, 3, panel=(3.0, 3.2))
    for a, img, title, cmap, lim in ((ax[0], ref, 'reference', 'gray', (0, 1)),
                                     (ax[1], test, 'estimate', 'gray', (0, 1)),
                                     (ax[2], test - ref, 'estimate - reference', 'RdBu_r',
                                      (-0.3, 0.3))):
        a.imshow(np.ma.masked_invalid(img), cmap=cmap, vmin=lim[0], vmax=lim[1])
        a.set_title(title, fontsize=9)
        a.axis('off')
    save_figure(fig, path, dpi=80)


def markdown(rows):
    lines = table(['mesh', 'config', 'RMSE', 'SSIM', 'crease bias', '>0.2 too bright', 'AO ms'],
                  [[r['mesh'], r['config'], f"{r['rmse']:.4f}", f"{r['ssim']:.3f}",
                    f"{r['crease_bias']:+.3f}", f"{100 * r['bright_frac']:.2f}%",
                    f"{r['ao_ms']:.0f}"] for r in rows])
    worst = {}
    for r in rows:
        w = worst.setdefault(r['config'], r)
        if r['rmse'] > w['rmse']:
            worst[r['config']] = r
    lines += ['', *table(['config', 'worst mesh', 'worst RMSE', 'mean RMSE'], [
        [c, w['mesh'], f"{w['rmse']:.4f}",
         f"{np.mean([r['rmse'] for r in rows if r['config'] == c]):.4f}"]
        for c, w in worst.items()])]
    return '\n'.join(lines) + '\n'


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument('--size', type=int, default=512)
    p.add_argument('--configs', nargs='+', default=['default', 'binned128'])
    p.add_argument('--meshes', nargs='*')
    p.add_argument('--mesh-dir', default=MESH_DIR, help='default: ../shared/meshes')
    p.add_argument('--cache', default=os.path.expanduser('~/.cache/voxao/refcache'))
    p.add_argument('--ref-se', type=float, default=None,
                   help='stop the references at this mean standard error (default: '
                        'voxao_cl.refcache.BENCH_REF_SAMPLES rays per pixel)')
    p.add_argument('--out', default=os.path.join(HERE, 'results'))
    p.add_argument('--images', action='store_true')
    a = p.parse_args(argv)
    configs = [parse_config(c) for c in a.configs]
    os.makedirs(a.out, exist_ok=True)
    image_dir = os.path.join(a.out, 'accuracy_images') if a.images else None
    if image_dir:
        os.makedirs(image_dir, exist_ok=True)
    rows = []
    device = vx.get_runtime().name
    for name, mesh in meshes(a.meshes, a.mesh_dir):
        r, _ = run_mesh(name, mesh, configs, a.size, a.cache, a.ref_se, image_dir,
                        lambda s: print(s, flush=True))
        rows += r
    md = markdown(rows)
    write_results(a.out, 'accuracy', dict(device=device, size=a.size, configs=dict(configs),
                                          rows=rows),
                  f'Device: {device}; {a.size}x{a.size}, default views, R = 0.1 diagonal.\n\n' + md)
    print(md)
    return 0


if __name__ == '__main__':
    sys.exit(main())
