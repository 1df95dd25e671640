"""Cost of the default estimator against the AO radius, in interleaved rounds.

benchmarks/vs_embree.py measures the radius sweep once per radius (medians of its repeats,
one radius after the other), so a burst of load on the shared cores lands on one radius and
moves one step's ratio by tens of percent. Here every round renders each radius once, in
turn, and each radius reports the median over the rounds of its AO time (near rays + far
field + denoise, as vs_embree.py counts it), so the load hits them alike.

    python benchmarks/radius.py [--mesh stanford-bunny] [--rounds 7] [--size 512]
        [--radii 5,10,20,40,80] [--out FILE.json]

The issue-11 target: the AO time grows at most 1.5x per doubling of the radius (in voxels).
"""
from __future__ import annotations

import argparse
import json
import os
import sys

import numpy as np

import voxao_cl as vx

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from accuracy import MESH_DIR, meshes  # noqa: E402


def sweep(mesh, radii_vox, rounds, size):
    """[{radius_vox, ao_ms, near_ms, far_ms, ratio_to_previous}] for one mesh."""
    scene = vx.Scene(mesh)
    camera = vx.Camera.default_for_bounds(mesh.bounds, size, size)
    estimators = [scene.with_settings(radius_world=r * scene.grid.voxel_size) for r in radii_vox]
    for est in estimators:  # warm-up: kernels built, pyramids made
        scene.render(camera, est)
    times = np.zeros((rounds, len(radii_vox), 3))
    for k in range(rounds):
        for i, est in enumerate(estimators):
            s = scene.render(camera, est).stats
            times[k, i] = (s['near_ms'] + s['far_ms'] + s.get('denoise_ms', 0.0), s['near_ms'],
                           s['far_ms'])  # no denoise_ms with the denoise off
    med = np.median(times, axis=0)
    rows = []
    for i, r in enumerate(radii_vox):
        row = dict(radius_vox=r, ao_ms=float(med[i, 0]), near_ms=float(med[i, 1]),
                   far_ms=float(med[i, 2]))
        if i:
            row['ratio_to_previous'] = float(med[i, 0] / med[i - 1, 0])
        rows.append(row)
    return rows


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument('--mesh', default='stanford-bunny')
    p.add_argument('--mesh-dir', default=MESH_DIR)
    p.add_argument('--rounds', type=int, default=7)
    p.add_argument('--size', type=int, default=512)
    p.add_argument('--radii', default='5,10,20,40,80', help='radii in voxels')
    p.add_argument('--out', default=None, help='write the rows as JSON here')
    args = p.parse_args(argv)
    radii = [float(v) for v in args.radii.split(',')]
    (name, mesh), = meshes([args.mesh], args.mesh_dir)
    rows = sweep(mesh, radii, args.rounds, args.size)
    print(f'{name}, {args.size}x{args.size}, medians of {args.rounds} interleaved rounds on '
          f'{vx.get_runtime().name}')
    print('| radius voxels | AO ms | near ms | far ms | x previous |\n|---|---|---|---|---|')
    for row in rows:
        ratio = f"{row['ratio_to_previous']:.2f}" if 'ratio_to_previous' in row else '-'
        print(f"| {row['radius_vox']:g} | {row['ao_ms']:.0f} | {row['near_ms']:.0f} | "
              f"{row['far_ms']:.0f} | {ratio} |")
    if args.out:
        with open(args.out, 'w') as f:
            json.dump(dict(mesh=name, size=args.size, rounds=args.rounds, rows=rows), f, indent=1)


if __name__ == '__main__':
    main()
