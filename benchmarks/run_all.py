"""Regenerate docs/benchmarks.md: the published time-against-error sweep.

    python benchmarks/run_all.py                 # the full sweep (about 15-20 min on 2 CPU cores)
    python benchmarks/run_all.py --from-json     # rewrite the page and figures from the
                                                 # last results (no measuring)

Two sweeps through :func:`voxao_cl.bench.run_sweep`, on the OpenCL device voxao picks
(PYOPENCL_CTX / --device):

1. the bunny and two other meshes of ../shared/meshes, ``--views`` orbit views each, every
   method (voxel estimators at N = 64, 128, 256; the full-sum and object-space variants at
   64 and 128 only, as they grow fastest), R = 0.1 x diagonal;
2. the bunny at R = 0.05 and 0.2 x diagonal (the radius sweep; no ray-traced curve).

Raw results go to benchmarks/results/ (results.json, .csv, .md), the figures to
docs/images/bench_pareto.png and bench_scaling.png, the page to docs/benchmarks.md. The
converged references are cached in --cache (default ~/.cache/voxao/refcache), so a rerun
measures only the methods.
"""
import argparse
import datetime
import json
import os
import pathlib
import sys
import time

from voxao_cl import bench

ROOT = pathlib.Path(__file__).resolve().parents[1]
MESH_DIR = ROOT.parent / 'shared' / 'meshes'
MESHES = ['stanford-bunny.obj', 'spot.obj', 'fandisk.obj']
METHODS = ['binned', 'formfactor', 'binned-exact', 'binned-full=64,128', 'ssao', 'gtao',
           'raytrace', 'objectspace=64,128']
RADIUS_METHODS = ['binned', 'formfactor', 'binned-exact', 'ssao', 'gtao']
RADII_SWEEP = [0.05, 0.2]
COMMAND = 'python benchmarks/run_all.py'


EMBREE_INTRO = (
    '## Against Embree on all cores\n\n'
    'From `python benchmarks/vs_embree.py` (its own run; `benchmarks/results/vs_embree.json`): '
    'the default estimator against Embree (embreex, one process per core, cosine-weighted '
    'stratified rays of length R from the same G-buffer points and normals as the reference, '
    'AO rays only) and against the project\'s OpenCL ray tracer (kernel time), each '
    'interpolated log-log along its time-against-RMSE curve at the estimator\'s RMSE. The '
    'estimator\'s "frame" time includes its G-buffer; "AO only" is near + far + denoise. '
    'Device memory: the measured sizes of the pyopencl buffers the scene holds '
    '(`stats[\'device_bytes_scene\']`) and a frame allocates (`device_bytes_frame`).\n\n')


LEVERS_INTRO = (
    '## The hybrid\'s frame, side by side\n\n'
    'From `python benchmarks/levers.py --out benchmarks/results --configs before:... after` '
    '(its own run; `benchmarks/results/levers.json`): the default estimator before and after '
    'the exact speed-ups of its kernels (occupancy bits per brick, no empty child pushed, one '
    'BVH descent per receiver), alternating in one process, on all nine scenes. '
    '[accuracy.md](accuracy.md) ("Cost") lists every lever tried, kept or not.\n\n')


def levers_section(results) -> str:
    """The levers.py tables, when its results exist."""
    md = results / 'levers.md'
    return '\n' + LEVERS_INTRO + md.read_text() if md.exists() else ''


def embree_section(results) -> str:
    """The vs_embree.py tables, when its results exist."""
    md = results / 'vs_embree.md'
    return '\n' + EMBREE_INTRO + md.read_text() if md.exists() else ''


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument('--size', default='384x384', help='WIDTHxHEIGHT (default 384x384)')
    p.add_argument('--views', type=int, default=2)
    p.add_argument('--repeats', type=int, default=3)
    p.add_argument('--ref-se', type=float, default=bench.DEFAULT_REF_SE)
    p.add_argument('--resolutions', default='64,128,256')
    p.add_argument('--cache', default=os.path.join(
        os.environ.get('XDG_CACHE_HOME', os.path.expanduser('~/.cache')), 'voxao', 'refcache'))
    p.add_argument('--results', default=str(ROOT / 'benchmarks' / 'results'))
    p.add_argument('--device')
    p.add_argument('--from-json', action='store_true',
                   help='no measuring: rebuild the page and figures from --results')
    args = p.parse_args(argv)
    results = pathlib.Path(args.results)
    if args.from_json:
        data = json.loads((results / 'results.json').read_text())
        rows, meta = data['rows'], data.get('meta', {})
    else:
        w, h = (int(v) for v in args.size.lower().split('x'))
        meshes = [str(MESH_DIR / m) for m in MESHES]
        missing = [m for m in meshes if not os.path.exists(m)]
        if missing:
            sys.exit(f'missing meshes: {", ".join(missing)}')
        res = [int(r) for r in args.resolutions.split(',')]
        common = dict(views=args.views, size=(w, h), repeats=args.repeats, ref_se=args.ref_se,
                      cache_dir=args.cache, device=args.device, resolutions=res)
        t0 = time.perf_counter()
        rows = bench.run_sweep(meshes, methods=METHODS, radii=[0.1], **common)
        t1 = time.perf_counter()
        rows += bench.run_sweep(meshes[:1], methods=RADIUS_METHODS, radii=RADII_SWEEP, **common)
        t2 = time.perf_counter()
        meta = dict(size=[w, h], views=args.views, repeats=args.repeats, ref_se=args.ref_se,
                    main_s=t1 - t0, radius_s=t2 - t1, date=datetime.date.today().isoformat(),
                    cpu_count=os.cpu_count())
    paths = bench.write_outputs(rows, str(results), figures=False)
    with open(paths['json']) as fh:
        data = json.load(fh)
    data['meta'] = meta
    with open(paths['json'], 'w') as fh:
        json.dump(data, fh, indent=1)
    images = ROOT / 'docs' / 'images'
    images.mkdir(parents=True, exist_ok=True)
    summary = bench.summarize(rows)
    bench.plot_pareto(summary, str(images / 'bench_pareto.png'))
    bench.plot_scaling(rows, str(images / 'bench_scaling.png'))
    page = render_page(rows, summary, meta)
    page += embree_section(results) + levers_section(results)
    (ROOT / 'docs' / 'benchmarks.md').write_text(page)
    print(f'wrote {ROOT / "docs" / "benchmarks.md"}, {images}/bench_*.png, {results}/results.*')
    return 0


def render_page(rows, summary, meta):
    dev = rows[0]['device'] if rows else '?'
    plat = rows[0].get('platform', '') if rows else ''
    w, h = meta.get('size', [rows[0]['width'], rows[0]['height']])
    meshes = list(dict.fromkeys(r['mesh'] for r in rows))
    best = summary.get('best') or {}
    os_rows = [r for r in rows if r['method'] == 'objectspace']
    minutes = (meta.get('main_s', 0) + meta.get('radius_s', 0)) / 60
    lines = [
        '# Benchmarks: run time against error', '',
        f'Regenerate with `{COMMAND}` (about {max(minutes, 1):.0f} minutes here; '
        '`--from-json` rewrites this page and the figures from `benchmarks/results/` without '
        'measuring). The same harness is `voxao bench MESH ... --out DIR` '
        '(see `voxao bench --help`).', '',
        '## Setup', '',
        f'* Device: **{dev}** ({plat}), an OpenCL **CPU** device with **2 cores shared with '
        'other jobs**: absolute times are noisy (a few tens of percent between runs); '
        'compare within a table, not across machines. No GPU was measured.',
        f'* Meshes: {", ".join(meshes)} (from `../shared/meshes/`); {meta.get("views", 2)} '
        f'orbit views of the default camera each (0 and 180 degrees about the up axis for 2 '
        f'views), {w}x{h} pixels. AO radius R = 0.1 x bounding-box diagonal unless stated.',
        f'* Times: OpenCL profiling events, median of up to {meta.get("repeats", 3)} timed runs '
        'after a warm-up (one run only when a run takes over 5 s). "time" is the method\'s '
        'own device time on top of the shared G-buffer: unprojection + AO kernels for the '
        'voxel estimators, the AO kernel for SSAO/GTAO, the AO ray kernels for ray tracing. '
        'One-off setup (voxelize, normals, pyramid, BVH) is in the per-stage table.',
        f'* Error: RMSE, bias (mean of method - reference) and foreground SSIM '
        '(`voxao_cl.metrics.compare`) against a converged ray-traced reference of the same '
        f'view (seed 0, run until the mean Bernoulli standard error is <= '
        f'{meta.get("ref_se", 0.004):g}; that bound is conservative, the Sobol sampler '
        'converges faster, so ray tracing at 1024 spp with another seed lands below it). '
        'The ray-traced curve uses seed 1.',
        '* Mlookups/s: voxel-element lookups of the AO kernel per second (the report\'s '
        'Mtex/s). Memory: an **estimate** of the device buffers held (voxel elements, their '
        'buffer copy and occupancy, pyramid, BVH, G-buffer and per-pixel lists), from their '
        'sizes, not a measured peak.',
        '* Methods: `binned` and `formfactor` (pyramid skipping, far field kappa 2), '
        '`binned-exact` (skipping, kappa 0), `binned-full` (no skipping); Crytek-style '
        '`ssao` (samples), `gtao` (slices x steps); `raytrace` (the reference renderer at '
        '4-1024 rays per pixel); `objectspace` (AO of every surface voxel).', '']
    if best:
        ext = (' (extrapolated along the end of the ray-traced curve)'
               if best.get('raytrace_extrapolated') else '')
        lines += ['## Result', '',
                  f"**Best default: `{best['method']}` at N = "
                  f"{best['config'].split('=')[-1]}** - on the Pareto front of all meshes, and "
                  'the voxel configuration there with the largest speed-up over ray tracing at '
                  f"equal RMSE: {best['time_ms']:.0f} ms per view for RMSE {best['error']:.4f}. "
                  f"Ray-traced AO (the project's own reference renderer, same device) needs "
                  f"{best['raytrace_equal_ms']:.0f} ms for that RMSE (log-log interpolation "
                  f"along its 4-1024 spp curve{ext}): a ratio of "
                  f"**{best['speedup_vs_raytrace']:.1f}x**.", '']
        per = []
        for m, info in summary.get('meshes', {}).items():
            b = info.get('best')
            if b:
                per.append(f"{m}: {b['method']} {b['config']}, {b['time_ms']:.0f} ms, RMSE "
                           f"{b['error']:.4f}, {b['speedup_vs_raytrace']:.1f}x"
                           f"{' (extrapolated)' if b['raytrace_extrapolated'] else ''}")
        if per:
            lines += ['Per mesh (best voxel configuration on that mesh\'s front): '
                      + '; '.join(per) + '.', '']
    if os_rows:
        main = [r for r in os_rows if r['radius_frac'] == summary['radius_frac']]
        txt = '; '.join(f"{r['mesh']} N={r['resolution']}: {r['points']} surface voxels, "
                        f"{r['cost_ratio']:.1f}x the cost of the visible pixels "
                        f"({r['visible_pixels']:.0f})" for r in main)
        lines += ['Object space vs visible pixels (binned, the report\'s experiment): ' + txt
                  + '. Object-space AO is view-independent (computed once for all views) but '
                  'its cost grows with the surface area in voxels (about N^2), while the '
                  'visible-pixel cost follows the image size.', '']
    lines += ['![time against RMSE](images/bench_pareto.png)', '',
              'Time per view (log) against RMSE (log) for each method, means over views; '
              'red circles and the grey staircase: the Pareto front. First panel: all meshes '
              'averaged.', '',
              '![time against resolution and radius](images/bench_scaling.png)', '',
              'AO kernel time against voxel resolution (all meshes, R = 0.1) and against the '
              'AO radius (bunny).', '',
              '## Tables', '', bench.markdown(rows, summary), '',
              '## Limitations', '',
              '* One CPU device (PoCL, 2 shared cores). On a GPU the ratios between methods '
              'change (the screen-space methods and ray tracing parallelise differently from '
              'the pyramid traversal); rerun this command there.',
              '* Few views (orbit positions at one elevation) and three meshes: the means hide '
              'per-view spread; the CSV has every row.',
              '* Memory is estimated from buffer sizes, not measured.',
              '* The best-default rule (largest speed-up over ray tracing at equal RMSE among '
              'the voxel configurations on the front) favours accuracy per unit time; the '
              'screen-space baselines can still be faster at their (higher) error.', '']
    return '\n'.join(lines) + '\n'


if __name__ == '__main__':
    sys.exit(main())
