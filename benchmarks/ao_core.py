"""Accuracy and time per stage of the AO core on one view, side by side in one run.

    python benchmarks/ao_core.py MESH REF.npz [--resolutions 64,128,256] [--size 512]
        [--out results.md]

REF.npz is a converged ray-traced reference of the same view (keys V and se), e.g. from
`voxao reference MESH --samples 4096 --npy ref.npy --se-npy se.npy` (default camera, default
radius). Every configuration renders the same camera; stage times come from OpenCL
profiling events, AO times are the median of --repeats runs after one warm-up.
"""
import argparse
import json
import statistics
import sys

import numpy as np

from voxao_cl import load_mesh
from voxao_cl.metrics import compare
from voxao_cl.report import table, write_json, write_text
from voxao_cl.scene import Scene

CONFIGS = [  # (label, estimator settings)
    ('binned, item, full sum', dict(method='binned', schedule='item', skip=False, far_field=0)),
    ('binned, group, full sum', dict(method='binned', schedule='group', skip=False, far_field=0)),
    ('formfactor, item, full sum', dict(method='formfactor', schedule='item', skip=False,
                                        far_field=0)),
    ('binned, item, skip empty', dict(method='binned', schedule='item', skip=True, far_field=0)),
    ('binned, item, far field 2', dict(method='binned', schedule='item', skip=True,
                                       far_field=2.0)),
    ('binned, group, far field 2', dict(method='binned', schedule='group', skip=True,
                                        far_field=2.0)),
    ('formfactor, item, far field 2', dict(method='formfactor', schedule='item', skip=True,
                                           far_field=2.0)),
]


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument('mesh')
    p.add_argument('reference')
    p.add_argument('--resolutions', default='64,128,256')
    p.add_argument('--size', type=int, default=512)
    p.add_argument('--repeats', type=int, default=3)
    p.add_argument('--configs', default='', help='comma-separated indices into CONFIGS')
    p.add_argument('--out', help='write the Markdown table here')
    p.add_argument('--json', help='write all rows as JSON here')
    args = p.parse_args(argv)
    ref = np.load(args.reference)
    mesh = load_mesh(args.mesh)
    configs = CONFIGS if not args.configs else [CONFIGS[int(i)] for i in args.configs.split(',')]
    rows = []
    for resolution in (int(r) for r in args.resolutions.split(',')):
        scene = Scene(mesh, resolution=resolution)
        cam = scene.default_camera(args.size, args.size)
        setup = scene.setup_stats
        for label, settings in configs:
            est = scene.with_settings(**settings)
            runs = [scene.render(cam, est) for _ in range(args.repeats + 1)][1:]
            result = runs[-1]
            s = result.stats
            row = dict(resolution=resolution, config=label, grid=setup['grid_dims'],
                       device=setup['device'], pixels_shaded=s['pixels_shaded'],
                       radius_voxels=round(s['radius_voxels'], 1),
                       voxelize_ms=setup['voxelize_wall_ms'], normals_ms=setup['normals_ms'],
                       gbuffer_ms=statistics.median(r.stats['gbuffer_ms'] for r in runs),
                       unproject_ms=statistics.median(r.stats['compact_ms'] + r.stats['unproject_ms']
                                                      for r in runs),
                       ao_ms=statistics.median(r.stats['ao_ms'] for r in runs),
                       lookups_M=s['voxel_lookups'] / 1e6,
                       lookups_per_s_M=s['voxel_lookups'] / statistics.median(
                           r.stats['ao_ms'] for r in runs) / 1e3,
                       **compare(result.visibility, ref['V'], ref.get('se')))
            if settings.get('skip'):
                row['pyramid_ms'] = scene.volume.pyramid.build_ms
            rows.append(row)
            print(json.dumps({k: (round(v, 4) if isinstance(v, float) else v)
                              for k, v in row.items()}), flush=True)
    text = markdown(rows)
    print(text)
    if args.out:
        write_text(args.out, text)
    if args.json:
        write_json(args.json, rows)
    return 0


def markdown(rows):
    return '\n'.join(table(
        ['N', 'configuration', 'AO ms', 'lookups (M)', 'Mlookups/s', 'RMSE', 'bias', 'SSIM (fg)',
         'normals ms', 'G-buffer ms', 'unproject ms'],
        [[r['resolution'], r['config'], f"{r['ao_ms']:.0f}", f"{r['lookups_M']:.0f}",
          f"{r['lookups_per_s_M']:.0f}", f"{r['rmse']:.4f}", f"{r['bias']:+.4f}",
          f"{r['ssim']:.3f}", f"{r['normals_ms']:.1f}", f"{r['gbuffer_ms']:.1f}",
          f"{r['unproject_ms']:.2f}"] for r in rows])) + '\n'


if __name__ == '__main__':
    sys.exit(main())
