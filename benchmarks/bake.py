"""Baking AO onto meshes: accuracy and speed against ray tracing and libigl, in one run.

    python benchmarks/bake.py [--meshes ../shared/meshes] [--ref-samples 2048]
        [--texture-size 256] [--cache DIR] [--out benchmarks/results/bake.md]

* Vertex accuracy: the default bake (``bake_vertices(mesh)``: binned, N = 128, R = 0.1
  diagonal) of every mesh against a per-vertex ray-traced reference of the same definition
  (same points and normals, ``--ref-samples`` Sobol rays, seed 0; cached by mesh content).
  Also the RMSE over crease vertices (a face normal more than 30 degrees from the vertex
  normal) and the others, the count of "dark" vertices (reference V < 0.05: buried inside
  or under other geometry) with the RMSE without them (a diagnosis, not the target), and the
  reference's noise floor (root mean square standard error).
* Texture accuracy: ``bake_texture(spot)`` against per-texel ray tracing over covered texels.
* Speed, bunny: the voxel bake against the ray-traced bake (``method='reference'``, seed 1)
  at equal RMSE (log-log interpolation of the rays curve), and against
  ``igl.embree.ambient_occlusion(V, F, V, N, 64)`` (PyPI ``libigl``), whose error against our
  reference is reported too (its AO: uniform directions, no radius).
Times are wall-clock medians of ``--repeats`` end-to-end calls (mesh in, visibility out: BVH,
voxelization, gradient volume, pyramid and AO) after one warm-up, on the same device in the
same process. Targets: RMSE <= 0.02 per mesh and for the texture, >= 3x faster than the
ray-traced bake at equal RMSE, bunny to RMSE <= 0.02 in under a third of libigl's time.
"""
import argparse
import hashlib
import json
import os
import statistics
import sys
import time

import numpy as np

from voxao_cl import get_runtime, load_mesh
from voxao_cl.bake import (bake_texture, bake_vertices, rasterize_uv, texel_receivers,
                           textured_mesh, vertex_normals)
from voxao_cl.bench import equal_error_time
from voxao_cl.reference import reference_points

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
DEFAULT_MESHES = os.path.join(os.path.dirname(ROOT), 'shared', 'meshes')
CREASE_DEG = 30.0
DARK = 0.05  # reference visibility below this: a receiver buried in other geometry
TARGET_RMSE = 0.02
RT_SAMPLES = (4, 8, 16, 32, 64, 128, 256)
# voxel configurations tried for the fastest bake at RMSE <= 0.02 (the default first)
FAST_CONFIGS = [dict(resolution=128), dict(resolution=128, far_field=1.0),
                dict(resolution=112, far_field=1.0), dict(resolution=96),
                dict(resolution=96, far_field=1.0), dict(resolution=96, rings=2, sectors=4,
                                                         far_field=1.0)]


def rmse(a, b):
    return float(np.sqrt(np.mean((np.asarray(a, np.float64) - b) ** 2)))


def timed(fn, repeats):
    fn()  # warm-up: kernel builds, caches
    times, out = [], None
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times), out


def _digest(mesh, *extra):
    h = hashlib.sha1(mesh.vertices.tobytes() + mesh.faces.tobytes())
    h.update(repr(extra).encode())
    return h.hexdigest()[:16]


def reference(cache, key, points, normals, mesh, samples, rt):
    """Converged reference visibility and standard error at points (cached as .npz)."""
    path = os.path.join(cache, f'{key}.npz')
    if os.path.exists(path):
        z = np.load(path)
        return z['V'], z['se']
    res = reference_points(mesh, points, normals, samples=samples, seed=0, runtime=rt,
                           progress=sys.stderr.isatty())
    os.makedirs(cache, exist_ok=True)
    np.savez(path, V=res.visibility, se=res.std_error)
    return res.visibility, res.std_error


def vertex_reference(mesh, samples, rt, cache):
    normals, stats, used = vertex_normals(mesh)
    v, se = np.ones(len(mesh.vertices), np.float32), np.zeros(len(mesh.vertices), np.float32)
    rv, rse = reference(cache, 'v-' + _digest(mesh, samples), mesh.vertices[used],
                        normals[used], mesh, samples, rt)
    v[used], se[used] = rv, rse
    return v, se, normals, used


def crease_vertices(mesh, normals):
    """(V,) bool: some incident face normal is more than CREASE_DEG from the vertex normal."""
    fn = mesh.face_normals()
    cos = np.einsum('fkd,fd->fk', normals[mesh.faces], fn)
    worst = np.full(len(mesh.vertices), 1.0)
    np.minimum.at(worst, mesh.faces.ravel(), cos.ravel())
    return worst < np.cos(np.radians(CREASE_DEG))


def per_mesh(paths, args, rt):
    rows = []
    for path in paths:
        mesh = load_mesh(path)
        ref, se, normals, used = vertex_reference(mesh, args.ref_samples, rt, args.cache)
        t, vis = timed(lambda: bake_vertices(mesh, device=rt, progress=False,
                                             return_stats=True), args.repeats)
        vis, stats = vis
        crease = crease_vertices(mesh, normals) & used
        err = vis[used] - ref[used]
        dark = used & (ref < DARK)  # diagnosis: receivers inside or under other geometry
        rows.append(dict(mesh=mesh.name, vertices=len(mesh.vertices),
                         rmse=rmse(vis[used], ref[used]), bias=float(err.mean()),
                         p99_abs=float(np.percentile(np.abs(err), 99)),
                         crease_vertices=int(crease.sum()),
                         rmse_crease=rmse(vis[crease], ref[crease]) if crease.any() else None,
                         rmse_smooth=rmse(vis[used & ~crease], ref[used & ~crease]),
                         ref_noise=float(np.sqrt(np.mean(se[used] ** 2))),
                         dark_vertices=int(dark.sum()),
                         rmse_not_dark=rmse(vis[used & ~dark], ref[used & ~dark]),
                         time_s=t, ao_ms=stats['ao_ms'], setup_ms=stats['setup_ms'],
                         **{k: stats[k] for k in ('boundary_edges', 'nonmanifold_edges',
                                                  'degenerate_faces', 'normal_cancelled',
                                                  'normal_missing', 'unreferenced')}))
        print(json.dumps(rows[-1]), flush=True)
    return rows


def texture(path, args, rt):
    mesh, uv = textured_mesh(path)
    size = args.texture_size
    face, bary = rasterize_uv(mesh, uv, size)
    pts, nrm, _ = texel_receivers(mesh, face, bary)
    ref, se = reference(args.cache, f't{size}-' + _digest(mesh, args.ref_samples, uv.tobytes()),
                        pts, nrm, mesh, args.ref_samples, rt)
    t, (tex, stats) = timed(lambda: bake_texture(mesh, size=size, uv=uv, device=rt,
                                                 progress=False, return_stats=True),
                            args.repeats)
    covered = face >= 0
    return dict(mesh=mesh.name, size=size, texels_covered=int(covered.sum()),
                rmse=rmse(tex[covered], ref), bias=float((tex[covered] - ref).mean()),
                ref_noise=float(np.sqrt(np.mean(se ** 2))), time_s=t,
                ao_ms=stats['ao_ms'], texels_dilated=stats['texels_dilated'])


def speed(path, args, rt):
    mesh = load_mesh(path)
    ref, _, normals, used = vertex_reference(mesh, args.ref_samples, rt, args.cache)
    out = dict(mesh=mesh.name, vertices=len(mesh.vertices), voxel=[], raytrace=[])
    for cfg in FAST_CONFIGS:
        t, (vis, st) = timed(lambda: bake_vertices(mesh, device=rt, progress=False,
                                                   return_stats=True, **cfg), args.repeats)
        out['voxel'].append(dict(config=cfg, time_s=t, rmse=rmse(vis, ref),
                                 ao_ms=st['ao_ms'], setup_ms=st['setup_ms']))
        print(json.dumps(out['voxel'][-1]), flush=True)
    for spp in RT_SAMPLES:
        t, vis = timed(lambda: bake_vertices(mesh, method='reference', samples=spp, seed=1,
                                             device=rt, progress=False), args.repeats)
        out['raytrace'].append(dict(params=str(spp), time_s=t, time_ms=1e3 * t,
                                    rmse=rmse(vis, ref), error=rmse(vis, ref)))
        print(json.dumps(out['raytrace'][-1]), flush=True)
    default = out['voxel'][0]
    rt_ms, extrapolated = equal_error_time(out['raytrace'], default['rmse'])
    out['equal_rmse'] = dict(voxel_s=default['time_s'], rmse=default['rmse'],
                             raytrace_s=rt_ms / 1e3, extrapolated=extrapolated,
                             speedup=rt_ms / 1e3 / default['time_s'])
    good = [r for r in out['voxel'] if r['rmse'] <= TARGET_RMSE]
    out['fastest_at_target'] = min(good, key=lambda r: r['time_s']) if good else None
    try:
        import igl.embree
    except ImportError:
        out['libigl'] = None
        return out
    v, f = mesh.vertices, mesh.faces
    t, occ = timed(lambda: igl.embree.ambient_occlusion(v, f, v, normals, 64), args.repeats)
    out['libigl'] = dict(time_s=t, rays=64, rmse_vs_reference=rmse(1.0 - occ, ref),
                         bias_vs_reference=float((1.0 - occ - ref).mean()))
    if out['fastest_at_target']:
        out['libigl']['ratio'] = out['fastest_at_target']['time_s'] / t
    return out


def markdown(rows, tex, spd) -> str:
    ok = lambda good: 'met' if good else 'MISSED'  # noqa: E731
    lines = ['| mesh | vertices | RMSE | bias | p99 abs | crease vertices | RMSE crease | '
             'RMSE smooth | dark vertices | RMSE not dark | ref. noise | bake s | target |',
             '|' + ' --- |' * 13]
    for r in rows:
        rc = '-' if r['rmse_crease'] is None else f"{r['rmse_crease']:.4f}"
        lines.append(f"| {r['mesh']} | {r['vertices']} | {r['rmse']:.4f} | {r['bias']:+.4f} | "
                     f"{r['p99_abs']:.3f} | {r['crease_vertices']} | {rc} | "
                     f"{r['rmse_smooth']:.4f} | {r['dark_vertices']} | "
                     f"{r['rmse_not_dark']:.4f} | {r['ref_noise']:.4f} | {r['time_s']:.2f} | "
                     f"{ok(r['rmse'] <= TARGET_RMSE)} |")
    if tex:
        lines += ['', f"Texture ({tex['mesh']}, {tex['size']}x{tex['size']}, "
                  f"{tex['texels_covered']} covered texels): RMSE {tex['rmse']:.4f} (bias "
                  f"{tex['bias']:+.4f}, reference noise {tex['ref_noise']:.4f}), "
                  f"{tex['time_s']:.2f} s: {ok(tex['rmse'] <= TARGET_RMSE)}."]
    if spd:
        lines += ['', f"Speed on {spd['mesh']} ({spd['vertices']} vertices):", '',
                  '| bake | time s | RMSE |', '| --- | --- | --- |']
        for r in spd['voxel']:
            cfg = ', '.join(f'{k}={v}' for k, v in r['config'].items())
            lines.append(f"| voxel {cfg} | {r['time_s']:.3f} | {r['rmse']:.4f} |")
        for r in spd['raytrace']:
            lines.append(f"| ray traced {r['params']} rays | {r['time_s']:.3f} | "
                         f"{r['rmse']:.4f} |")
        e = spd['equal_rmse']
        lines += ['', f"At the default bake's RMSE {e['rmse']:.4f}: ray traced "
                  f"{e['raytrace_s']:.3f} s{' (extrapolated)' if e['extrapolated'] else ''}, "
                  f"voxel {e['voxel_s']:.3f} s: {e['speedup']:.2f}x "
                  f"({ok(e['speedup'] >= 3)} the 3x target)."]
        lib = spd.get('libigl')
        if lib:
            fast = spd['fastest_at_target']
            lines.append(f"libigl `igl.embree.ambient_occlusion`, 64 rays: {lib['time_s']:.3f} s, "
                         f"RMSE {lib['rmse_vs_reference']:.4f} against our reference (bias "
                         f"{lib['bias_vs_reference']:+.4f}; uniform directions, no radius).")
            if fast:
                lines.append(f"Fastest voxel bake at RMSE <= 0.02: {fast['time_s']:.3f} s = "
                             f"{lib['ratio']:.2f}x libigl's time "
                             f"({ok(lib['ratio'] < 1 / 3)} the < 1/3 target).")
            else:
                lines.append('No voxel configuration reached RMSE <= 0.02 (MISSED).')
    return '\n'.join(lines) + '\n'


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument('--meshes', default=DEFAULT_MESHES)
    p.add_argument('--only', help='comma-separated mesh file names')
    p.add_argument('--ref-samples', type=int, default=2048)
    p.add_argument('--texture-size', type=int, default=256)
    p.add_argument('--repeats', type=int, default=3)
    p.add_argument('--cache', default=os.path.join(os.path.expanduser('~'), '.cache', 'voxao',
                                                   'bake'))
    p.add_argument('--skip', default='', help='parts to skip: vertices,texture,speed')
    p.add_argument('--out', default=os.path.join(ROOT, 'benchmarks', 'results', 'bake.md'))
    args = p.parse_args(argv)
    rt = get_runtime()
    names = sorted(os.listdir(args.meshes)) if not args.only else args.only.split(',')
    paths = [os.path.join(args.meshes, n) for n in names if n.endswith('.obj')]
    skip = set(filter(None, args.skip.split(',')))
    rows = per_mesh(paths, args, rt) if 'vertices' not in skip else []
    spot = os.path.join(args.meshes, 'spot.obj')
    tex = texture(spot, args, rt) if 'texture' not in skip and os.path.exists(spot) else None
    if tex:
        print(json.dumps(tex), flush=True)
    bunny = os.path.join(args.meshes, 'stanford-bunny.obj')
    spd = speed(bunny, args, rt) if 'speed' not in skip and os.path.exists(bunny) else None
    text = (f'Device: {rt.name}; reference {args.ref_samples} rays per point.\n\n'
            + markdown(rows, tex, spd))
    print(text)
    with open(args.out, 'w') as fh:
        fh.write(text)
    with open(os.path.splitext(args.out)[0] + '.json', 'w') as fh:
        json.dump(dict(vertices=rows, texture=tex, speed=spd), fh, indent=1, default=str)


if __name__ == '__main__':
    main()
