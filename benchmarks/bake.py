"""Baking AO onto meshes: accuracy and speed against ray tracing and libigl, in one run.

    python benchmarks/bake.py [--meshes ../shared/meshes] [--ref-samples 2048]
        [--texture-size 256] [--cache DIR] [--out benchmarks/results/bake.md]

* Vertex accuracy: the default bake (``bake_vertices(mesh)``: hybrid, N = 128, R = 0.1
  diagonal, buried receivers traced) of every mesh against a per-vertex ray-traced reference
  of the same definition (same points and normals, ``--ref-samples`` Sobol rays, seed 0;
  cached by mesh content), with the old voxel method ('binned') beside it for comparison.
  Also the RMSE over crease vertices (a face normal more than 30 degrees from the vertex
  normal) and the others, the count of "dark" vertices (reference V < 0.05: buried inside
  or under other geometry) with the RMSE without them (a diagnosis, not the target), and the
  reference's noise floor (root mean square standard error).
* Texture accuracy: ``bake_texture(spot)`` against per-texel ray tracing over covered texels.
* Speed, bunny: the default bake against the ray-traced bake (``method='reference'``, seed 1)
  at equal RMSE (log-log interpolation of the rays curve), and against
  ``igl.embree.ambient_occlusion(V, F, V, N, 64)`` (PyPI ``libigl``), whose error against our
  reference is reported too (its AO: uniform directions, no radius).
Times are wall-clock medians of ``--repeats`` end-to-end calls (mesh in, visibility out: BVH,
voxelization, gradient volume, pyramid and AO) after one warm-up, on the same device in the
same process; the speed comparisons run round-robin (one call of each in turn). Targets:
RMSE <= 0.02 per mesh and for the texture, >= 3x faster than the ray-traced bake at equal
RMSE, bunny to RMSE <= 0.02 in under a third of libigl's time.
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
from voxao_cl.analysis import equal_error_time
from voxao_cl.reference import reference_points
from voxao_cl.report import fmt, table, verdict, write_json, write_text

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
DEFAULT_MESHES = os.path.join(os.path.dirname(ROOT), 'shared', 'meshes')
CREASE_DEG = 30.0
DARK = 0.05  # reference visibility below this: a receiver buried in other geometry
TARGET_RMSE = 0.02
RT_SAMPLES = (4, 8, 16, 32, 64, 128, 256)
# bake configurations tried for the fastest bake at RMSE <= 0.02 (the default first; the
# hybrid unless a method is named)
FAST_CONFIGS = [dict(), dict(far_field=1.0), dict(resolution=96), dict(resolution=64),
                dict(resolution=64, far_field=1.0), dict(resolution=64, rings=2, sectors=8),
                dict(buried_samples=0), dict(method='binned'),
                dict(method='binned', resolution=96, far_field=1.0)]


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
        t_binned, binned = timed(lambda: bake_vertices(mesh, method='binned', device=rt,
                                                       progress=False), args.repeats)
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
                         traced_vertices=int(stats.get('buried', 0)),
                         time_s=t, ao_ms=stats['ao_ms'], setup_ms=stats['setup_ms'],
                         buried_ms=stats.get('buried_ms', 0.0),
                         rmse_binned=rmse(binned[used], ref[used]), time_binned_s=t_binned,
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
    t_binned, binned = timed(lambda: bake_texture(mesh, size=size, uv=uv, device=rt,
                                                  method='binned', progress=False),
                             args.repeats)
    return dict(mesh=mesh.name, size=size, texels_covered=int(covered.sum()),
                rmse=rmse(tex[covered], ref), bias=float((tex[covered] - ref).mean()),
                ref_noise=float(np.sqrt(np.mean(se ** 2))), time_s=t,
                ao_ms=stats['ao_ms'], texels_dilated=stats['texels_dilated'],
                texels_traced=int(stats.get('buried', 0)),
                rmse_binned=rmse(binned[covered], ref), time_binned_s=t_binned)


def timed_interleaved(fns, repeats):
    """Median wall times and last results of several calls, timed round-robin (each warmed up
    once first), so drifting load on a shared machine hits all of them alike."""
    outs = [fn() for fn in fns]
    times = [[] for _ in fns]
    for _ in range(repeats):
        for k, fn in enumerate(fns):
            t0 = time.perf_counter()
            outs[k] = fn()
            times[k].append(time.perf_counter() - t0)
    return [statistics.median(t) for t in times], outs


def speed(path, args, rt):
    mesh = load_mesh(path)
    ref, _, normals, used = vertex_reference(mesh, args.ref_samples, rt, args.cache)
    out = dict(mesh=mesh.name, vertices=len(mesh.vertices), bake=[], raytrace=[])
    fns = [lambda cfg=cfg: bake_vertices(mesh, device=rt, progress=False, return_stats=True,
                                         **cfg) for cfg in FAST_CONFIGS]
    fns += [lambda spp=spp: bake_vertices(mesh, method='reference', samples=spp, seed=1,
                                          device=rt, progress=False) for spp in RT_SAMPLES]
    try:
        import igl.embree
        v, f = mesh.vertices, mesh.faces
        fns.append(lambda: igl.embree.ambient_occlusion(v, f, v, normals, 64))
    except ImportError:
        igl = None
    times, results = timed_interleaved(fns, args.repeats)
    for cfg, t, (vis, st) in zip(FAST_CONFIGS, times, results):
        out['bake'].append(dict(config=cfg, time_s=t, rmse=rmse(vis, ref),
                                ao_ms=st['ao_ms'], setup_ms=st['setup_ms'],
                                traced=int(st.get('buried', 0)),
                                buried_ms=st.get('buried_ms', 0.0)))
        print(json.dumps(out['bake'][-1]), flush=True)
    k0 = len(FAST_CONFIGS)
    for spp, t, vis in zip(RT_SAMPLES, times[k0:], results[k0:]):
        out['raytrace'].append(dict(params=str(spp), time_s=t, time_ms=1e3 * t,
                                    rmse=rmse(vis, ref), error=rmse(vis, ref)))
        print(json.dumps(out['raytrace'][-1]), flush=True)
    default = out['bake'][0]
    rt_ms, extrapolated = equal_error_time(out['raytrace'], default['rmse'])
    out['equal_rmse'] = dict(bake_s=default['time_s'], rmse=default['rmse'],
                             raytrace_s=rt_ms / 1e3, extrapolated=extrapolated,
                             speedup=rt_ms / 1e3 / default['time_s'])
    best = max(out['bake'], key=lambda r: equal_error_time(out['raytrace'], r['rmse'])[0]
               / 1e3 / r['time_s'])
    best_ms, best_extra = equal_error_time(out['raytrace'], best['rmse'])
    out['best_equal_rmse'] = dict(config=best['config'], bake_s=best['time_s'],
                                  rmse=best['rmse'], raytrace_s=best_ms / 1e3,
                                  extrapolated=best_extra,
                                  speedup=best_ms / 1e3 / best['time_s'])
    good = [r for r in out['bake'] if r['rmse'] <= TARGET_RMSE]
    out['fastest_at_target'] = min(good, key=lambda r: r['time_s']) if good else None
    if igl is None:
        out['libigl'] = None
        return out
    t, occ = times[-1], results[-1]
    out['libigl'] = dict(time_s=t, rays=64, rmse_vs_reference=rmse(1.0 - occ, ref),
                         bias_vs_reference=float((1.0 - occ - ref).mean()))
    if out['fastest_at_target']:
        out['libigl']['ratio'] = out['fastest_at_target']['time_s'] / t
    return out


def _config(cfg):
    cfg = dict(cfg)
    method = cfg.pop('method', 'hybrid')
    return method + ''.join(f', {k}={v}' for k, v in cfg.items())


def ok(good):
    return verdict(good, 'met', 'MISSED')


VERTEX_HEADER = ['mesh', 'vertices', 'RMSE', 'bias', 'p99 abs', 'RMSE crease (n)', 'RMSE smooth',
                 'dark vertices', 'traced vertices', 'ref. noise', 'bake s', 'target',
                 'binned RMSE', 'binned s']


def _vertex_row(r):
    return [r['mesh'], r['vertices'], f"{r['rmse']:.4f}", f"{r['bias']:+.4f}",
            f"{r['p99_abs']:.3f}", f"{fmt(r['rmse_crease'], '.4f')} ({r['crease_vertices']})",
            f"{r['rmse_smooth']:.4f}", r['dark_vertices'], r['traced_vertices'],
            f"{r['ref_noise']:.4f}", f"{r['time_s']:.2f}", ok(r['rmse'] <= TARGET_RMSE),
            f"{r['rmse_binned']:.4f}", f"{r['time_binned_s']:.2f}"]


def _texture_lines(tex):
    return ['', f"Texture ({tex['mesh']}, {tex['size']}x{tex['size']}, "
            f"{tex['texels_covered']} covered texels, {tex['texels_traced']} traced): "
            f"RMSE {tex['rmse']:.4f} (bias {tex['bias']:+.4f}, reference noise "
            f"{tex['ref_noise']:.4f}), {tex['time_s']:.2f} s: "
            f"{ok(tex['rmse'] <= TARGET_RMSE)}. Binned: RMSE {tex['rmse_binned']:.4f}, "
            f"{tex['time_binned_s']:.2f} s."]


def _speed_lines(spd):
    cells = [[_config(r['config']), f"{r['time_s']:.3f}", f"{r['rmse']:.4f}", r['traced']]
             for r in spd['bake']]
    cells += [[f"ray traced {r['params']} rays", f"{r['time_s']:.3f}", f"{r['rmse']:.4f}", 'all']
              for r in spd['raytrace']]
    lines = ['', f"Speed on {spd['mesh']} ({spd['vertices']} vertices):", '',
             *table(['bake', 'time s', 'RMSE', 'traced vertices'], cells)]
    for key, what in (('equal_rmse', "the default bake's"), ('best_equal_rmse', 'the best')):
        e = spd[key]
        where = f" ({_config(e['config'])})" if 'config' in e else ''
        lines += ['', f"At {what} RMSE {e['rmse']:.4f}{where}: ray traced "
                  f"{e['raytrace_s']:.3f} s{' (extrapolated)' if e['extrapolated'] else ''}, "
                  f"bake {e['bake_s']:.3f} s: {e['speedup']:.2f}x "
                  f"({ok(e['speedup'] >= 3)} the 3x target)."]
    return lines + _libigl_lines(spd)


def _libigl_lines(spd):
    lib = spd.get('libigl')
    if not lib:
        return []
    fast = spd['fastest_at_target']
    lines = ['', f"libigl `igl.embree.ambient_occlusion`, 64 rays: "
             f"{lib['time_s']:.3f} s, RMSE {lib['rmse_vs_reference']:.4f} against our "
             f"reference (bias {lib['bias_vs_reference']:+.4f}; uniform directions, "
             "no radius)."]
    if fast:
        lines.append(f"Fastest bake at RMSE <= 0.02 ({_config(fast['config'])}, RMSE "
                     f"{fast['rmse']:.4f}): {fast['time_s']:.3f} s = "
                     f"{lib['ratio']:.2f}x libigl's time "
                     f"({ok(lib['ratio'] < 1 / 3)} the < 1/3 target).")
    else:
        lines.append('No bake configuration reached RMSE <= 0.02 (MISSED).')
    return lines


def markdown(rows, tex, spd) -> str:
    lines = table(VERTEX_HEADER, [_vertex_row(r) for r in rows])
    lines += _texture_lines(tex) if tex else []
    lines += _speed_lines(spd) if spd else []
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
    write_text(args.out, text)
    write_json(os.path.splitext(args.out)[0] + '.json', dict(vertices=rows, texture=tex,
                                                             speed=spd))


if __name__ == '__main__':
    main()
