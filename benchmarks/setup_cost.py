"""Scene setup cost (voxelization, gradient volume, pyramid) and the first frame (issue 11).

Each measurement runs in a fresh process: load the mesh, build every kernel once with a warm-up
scene (a box with the mesh's bounds, so its grid and kernels are the timed scene's), then time
``Scene(mesh, resolution=N)`` (wall, and each part's ``*_ms`` / ``*_wall_ms`` from
``setup_stats``), the first render, and the median of later renders. ``--baseline DIR``
puts another checkout's package first on the path (a folder holding ``voxao_cl/`` with its
``cl/`` linked in), and the two are run alternately, round after round, so both see the same
load on a shared machine.

    python benchmarks/setup_cost.py [--mesh stanford-bunny] [--resolutions 128 256]
        [--rounds 2] [--frames 2] [--size 512] [--baseline /tmp/base] [--out FILE.json]
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
MESH_DIR = os.path.join(HERE, '..', '..', 'shared', 'meshes')


def bounds_box(mesh):
    """A 12-triangle box filling ``mesh``'s bounding box."""
    import trimesh
    lo, hi = mesh.bounds
    box = trimesh.creation.box(extents=hi - lo)
    box.apply_translation((lo + hi) / 2)
    return box


def measure(mesh_name, resolution, frames, size):
    """One process's numbers: setup wall, its parts, first render and later renders (ms)."""
    import voxao_cl as vx
    mesh = vx.load_mesh(os.path.join(MESH_DIR, mesh_name + '.obj'))
    # the warm-up builds every program the timed scene's setup and frames use: a box with the
    # mesh's bounds at the same resolution has its grid, so its kernels take the same defines
    # (the radius in voxels, the pyramid's start level). (Until the ninth round it was the mesh
    # at N = 16, whose hybrid program had other defines: the timed first frame then paid 32 ms
    # to build its own.)
    warm = vx.Scene(bounds_box(mesh), resolution=resolution)
    cam = warm.default_camera(size, size)
    warm.render(cam)
    t0 = time.perf_counter()
    scene = vx.Scene(mesh, resolution=resolution)
    setup = 1e3 * (time.perf_counter() - t0)
    first = scene.render(cam)
    first_ms = 1e3 * (time.perf_counter() - t0)
    later = [scene.render(cam) for _ in range(frames)]
    parts = {k: float(v) for k, v in scene.setup_stats.items()
             if k.endswith('_ms') and isinstance(v, (int, float))}
    later_ms = statistics.median(r.stats['frame_wall_ms'] for r in later)
    return dict(package=os.path.dirname(vx.__file__), resolution=resolution, setup_ms=setup,
                first_frame_ms=first_ms, first_render_ms=first.stats['frame_wall_ms'],
                later_frame_ms=later_ms, ratio=first_ms / later_ms, parts=parts)


def run_one(args, resolution, baseline):
    env = dict(os.environ)
    if baseline:
        env['PYTHONPATH'] = baseline + os.pathsep + env.get('PYTHONPATH', '')
    cmd = [sys.executable, __file__, '--child', str(resolution), '--mesh', args.mesh,
           '--frames', str(args.frames), '--size', str(args.size)]
    out = subprocess.run(cmd, env=env, check=True, capture_output=True, text=True).stdout
    return json.loads(out.strip().splitlines()[-1])


def summary(rows):
    keys = sorted({k for r in rows for k in r['parts']})
    med = {k: statistics.median(r['parts'].get(k, float('nan')) for r in rows) for k in keys}
    top = {k: statistics.median(r[k] for r in rows)
           for k in ('setup_ms', 'first_frame_ms', 'later_frame_ms', 'ratio')}
    return {**top, 'parts': med}


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument('--mesh', default='stanford-bunny')
    p.add_argument('--resolutions', type=int, nargs='+', default=[128, 256])
    p.add_argument('--rounds', type=int, default=2)
    p.add_argument('--frames', type=int, default=2)
    p.add_argument('--size', type=int, default=512)
    p.add_argument('--baseline', default=None)
    p.add_argument('--out', default=None)
    p.add_argument('--child', type=int, default=None, help=argparse.SUPPRESS)
    a = p.parse_args(argv)
    if a.child is not None:
        print(json.dumps(measure(a.mesh, a.child, a.frames, a.size)))
        return
    variants = [('new', None)] + ([('baseline', a.baseline)] if a.baseline else [])
    rows = {(name, n): [] for name, _ in variants for n in a.resolutions}
    for rnd in range(a.rounds):
        for n in a.resolutions:
            for name, path in (variants if rnd % 2 == 0 else variants[::-1]):
                row = run_one(a, n, path)
                rows[name, n].append(row)
                print(f'round {rnd} N={n} {name}: setup {row["setup_ms"]:.0f} ms, first '
                      f'{row["first_frame_ms"]:.0f} ms, later {row["later_frame_ms"]:.0f} ms '
                      f'({row["ratio"]:.2f}x)', flush=True)
    result = {f'{name}_N{n}': summary(r) for (name, n), r in rows.items()}
    result['raw'] = {f'{name}_N{n}': r for (name, n), r in rows.items()}
    text = json.dumps(result, indent=1)
    if a.out:
        with open(a.out, 'w') as f:
            f.write(text)
    for key, s in result.items():
        if key == 'raw':
            continue
        print(key, {k: round(v, 1) for k, v in s.items() if k != 'parts'})
        print('   ', {k: round(v, 1) for k, v in s['parts'].items()})


if __name__ == '__main__':
    main()
