"""Default render timings on one device against the CPU device, side by side in one run.

    python benchmarks/gpu_timing.py --device gpu [--mesh bunny.obj ...] [--out DIR]
        [--repeats 5] [--sizes 512x512,1920x1080]

For each mesh (the demo scene always, then every --mesh that exists) and each device (--device
and the CPU device, unless they are the same): scene setup (BVH, voxelize, gradient volume,
pyramid) wall time and kernel times, then the default view at each size: the first frame and
the median of --repeats more, with the AO kernel's own time (OpenCL profiling) and the
whole-frame wall time. Writes gpu_timing.json and gpu_timing.md under --out and prints the
table. Used by benchmarks/gpu_check.sh.
"""
import argparse
import os
import statistics
import sys
import time

import numpy as np

from voxao_cl import load_mesh
from voxao_cl.report import table, write_results
from voxao_cl.runtime import Runtime, choose_device, device_properties
from voxao_cl.scene import Scene
from voxao_cl.shapes import demo_scene


def parse_sizes(text):
    return [tuple(int(v) for v in s.lower().split('x')) for s in text.split(',') if s]


def time_mesh(label, mesh, runtime, sizes, repeats):
    t0 = time.perf_counter()
    scene = Scene(mesh, device=runtime)
    setup_ms = 1e3 * (time.perf_counter() - t0)
    s = scene.setup_stats
    row = {'mesh': label, 'device': runtime.name, 'platform': runtime.properties['platform'],
           'grid': 'x'.join(map(str, s['grid_dims'])), 'setup_wall_ms': setup_ms,
           'voxelize_wall_ms': s['voxelize_wall_ms'], 'normals_ms': s['normals_ms'],
           'frames': []}
    for width, height in sizes:
        cam = scene.default_camera(width, height)
        t1 = time.perf_counter()
        first = scene.render(cam)
        first_ms = 1e3 * (time.perf_counter() - t1)
        walls, ao = [], []
        for _ in range(repeats):
            t1 = time.perf_counter()
            res = scene.render(cam)
            walls.append(1e3 * (time.perf_counter() - t1))
            ao.append(res.stats['ao_ms'])
        st = first.stats
        row['frames'].append({
            'size': f'{width}x{height}', 'pixels_shaded': int(st['pixels_shaded']),
            'schedule': st['schedule'], 'storage': st['storage'],
            'pyramid_ms': st.get('pyramid_ms'), 'gbuffer_ms': st['gbuffer_ms'],
            'first_frame_ms': first_ms,
            'frame_wall_ms_median': statistics.median(walls) if walls else first_ms,
            'ao_ms_median': statistics.median(ao) if ao else st['ao_ms'],
            'mean_visibility': float(np.nanmean(first.visibility))})
    return row


def markdown(rows):
    return '\n'.join(table(
        ['mesh', 'device', 'grid', 'setup ms', 'size', 'schedule', 'storage',
         'AO kernel ms (median)', 'frame wall ms (median)', 'first frame ms', 'mean V'],
        [[r['mesh'], r['device'], r['grid'], f"{r['setup_wall_ms']:.0f}", f['size'],
          f['schedule'], f['storage'], f"{f['ao_ms_median']:.2f}",
          f"{f['frame_wall_ms_median']:.1f}", f"{f['first_frame_ms']:.0f}",
          f"{f['mean_visibility']:.4f}"] for r in rows for f in r['frames']]))


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    p.add_argument('--device', default='gpu')
    p.add_argument('--mesh', action='append', default=[])
    p.add_argument('--out', default=os.environ.get('OUT') or '.')
    p.add_argument('--repeats', type=int, default=5)
    p.add_argument('--sizes', default='512x512')
    args = p.parse_args(argv)
    sizes = parse_sizes(args.sizes)
    devices = [choose_device(args.device)]
    cpu = choose_device('cpu')
    if cpu != devices[0]:
        devices.append(cpu)
    meshes = [('demo', demo_scene())]
    for path in args.mesh:
        if os.path.exists(path):
            meshes.append((os.path.splitext(os.path.basename(path))[0], load_mesh(path)))
        else:
            print(f'gpu_timing: {path} not found, skipped', file=sys.stderr)
    rows = []
    for device in devices:
        runtime = Runtime(device)
        print(f'gpu_timing: timing on {device_properties(device)["name"]} '
              f'({device_properties(device)["platform"]})', file=sys.stderr)
        for label, mesh in meshes:
            rows.append(time_mesh(label, mesh, runtime, sizes, args.repeats))
    text = markdown(rows)
    write_results(args.out, 'gpu_timing', rows, text)
    print(text)
    return 0


if __name__ == '__main__':
    sys.exit(main())
