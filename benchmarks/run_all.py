"""Regenerate docs/benchmarks.md: the published time-against-error sweep.

    python benchmarks/run_all.py                 # the full sweep (about 15-20 min on 2 CPU cores)
    python benchmarks/run_all.py --from-json     # rewrite the page and figures from the
                                                 # last results (no measuring)

Two sweeps through :func:`voxao_cl.sweep.run_sweep`, on the OpenCL device voxao picks
(PYOPENCL_CTX / --device):

1. the bunny and two other meshes of ../shared/meshes, ``--views`` orbit views each, every
   method (voxel estimators at N = 64, 128, 256; the full-sum and object-space variants at
   64 and 128 only, as they grow fastest), R = 0.1 x diagonal;
2. the bunny at R = 0.05 and 0.2 x diagonal (the radius sweep; no ray-traced curve).

Raw results go to benchmarks/results/ (results.json, .csv, .md), the figures to
docs/images/bench_pareto.png and bench_scaling.png, the page to docs/benchmarks.md. The
prose of the page is written in docs/benchmarks.md itself: this script fills only its
``<!-- generated: NAME -->`` blocks. The converged references are cached in --cache (default ~/.cache/voxao/refcache), so a rerun
measures only the methods.
"""
import argparse
import datetime
import json
import os
import pathlib
import sys
import time

from voxao_cl.analysis import summarize
from voxao_cl.bench_report import markdown, plot_pareto, plot_scaling, write_outputs
from voxao_cl.refcache import DEFAULT_REF_SE
from voxao_cl.report import fill_sections, write_json, write_text
from voxao_cl.sweep import run_sweep

ROOT = pathlib.Path(__file__).resolve().parents[1]
MESH_DIR = ROOT.parent / 'shared' / 'meshes'
MESHES = ['stanford-bunny.obj', 'spot.obj', 'fandisk.obj']
METHODS = ['binned', 'formfactor', 'binned-exact', 'binned-full=64,128', 'ssao', 'gtao',
           'raytrace', 'objectspace=64,128']
RADIUS_METHODS = ['binned', 'formfactor', 'binned-exact', 'ssao', 'gtao']
RADII_SWEEP = [0.05, 0.2]
COMMAND = 'python benchmarks/run_all.py'


DOC = ROOT / 'docs' / 'benchmarks.md'


def embree_section(results):
    """The vs_embree.py tables, when its results exist (else the block is kept as it is)."""
    md = results / 'vs_embree.md'
    return {'embree': md.read_text()} if md.exists() else {}


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument('--size', default='384x384', help='WIDTHxHEIGHT (default 384x384)')
    p.add_argument('--views', type=int, default=2)
    p.add_argument('--repeats', type=int, default=3)
    p.add_argument('--ref-se', type=float, default=DEFAULT_REF_SE)
    p.add_argument('--resolutions', default='64,128,256')
    p.add_argument('--cache', default=os.path.join(
        os.environ.get('XDG_CACHE_HOME', os.path.expanduser('~/.cache')), 'voxao', 'refcache'))
    p.add_argument('--results', default=str(ROOT / 'benchmarks' / 'results'))
    p.add_argument('--device')
    p.add_argument('--page', default=str(DOC), help='where the filled page goes (default: '
                   'docs/benchmarks.md itself, whose prose is the template)')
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
        rows = run_sweep(meshes, methods=METHODS, radii=[0.1], **common)
        t1 = time.perf_counter()
        rows += run_sweep(meshes[:1], methods=RADIUS_METHODS, radii=RADII_SWEEP, **common)
        t2 = time.perf_counter()
        meta = dict(size=[w, h], views=args.views, repeats=args.repeats, ref_se=args.ref_se,
                    main_s=t1 - t0, radius_s=t2 - t1, date=datetime.date.today().isoformat(),
                    cpu_count=os.cpu_count())
    paths = write_outputs(rows, str(results), figures=False)
    data = json.loads(pathlib.Path(paths['json']).read_text())
    write_json(paths['json'], dict(data, meta=meta))
    images = ROOT / 'docs' / 'images'
    summary = summarize(rows)
    plot_pareto(summary, str(images / 'bench_pareto.png'))
    plot_scaling(rows, str(images / 'bench_scaling.png'))
    write_text(args.page, render_page(rows, summary, meta, results, DOC.read_text()))
    print(f'wrote {args.page}, {images}/bench_*.png, {results}/results.*')
    return 0


def regenerate_section(meta):
    minutes = (meta.get('main_s', 0) + meta.get('radius_s', 0)) / 60
    return (f'Regenerate with `{COMMAND}` (about {max(minutes, 1):.0f} minutes here; '
            '`--from-json` rewrites this page and the figures from `benchmarks/results/` without '
            'measuring). The same harness is `voxao bench MESH ... --out DIR` '
            '(see `voxao bench --help`).')


def setup_section(rows, meta):
    r0 = rows[0] if rows else {}
    w, h = meta.get('size', [r0.get('width'), r0.get('height')])
    meshes = list(dict.fromkeys(r['mesh'] for r in rows))
    kind = next((k for k in ('GPU', 'CPU', 'ACCELERATOR') if k in r0.get('device_type', '')),
                r0.get('device_type', '?'))
    return [
        f"* Device: **{r0.get('device', '?')}** ({r0.get('platform', '')}), an OpenCL "
        f"**{kind}** device; {meta.get('cpu_count', '?')} CPU cores on the host.",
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
        'The ray-traced curve uses seed 1.']


def _best_lines(summary):
    best = summary.get('best') or {}
    if not best:
        return []
    ext = (' (extrapolated along the end of the ray-traced curve)'
           if best.get('raytrace_extrapolated') else '')
    lines = [f"**Best default: `{best['method']}` at N = "
             f"{best['config'].split('=')[-1]}** - on the Pareto front of all meshes, and "
             'the voxel configuration there with the largest speed-up over ray tracing at '
             f"equal RMSE: {best['time_ms']:.0f} ms per view for RMSE {best['error']:.4f}. "
             f"Ray-traced AO (the project's own reference renderer, same device) needs "
             f"{best['raytrace_equal_ms']:.0f} ms for that RMSE (log-log interpolation "
             f"along its 4-1024 spp curve{ext}): a ratio of "
             f"**{best['speedup_vs_raytrace']:.1f}x**.", '']
    per = [f"{m}: {b['method']} {b['config']}, {b['time_ms']:.0f} ms, RMSE {b['error']:.4f}, "
           f"{b['speedup_vs_raytrace']:.1f}x{' (extrapolated)' if b['raytrace_extrapolated'] else ''}"
           for m, b in ((m, info.get('best')) for m, info in summary.get('meshes', {}).items())
           if b]
    if per:
        lines += ['Per mesh (best voxel configuration on that mesh\'s front): '
                  + '; '.join(per) + '.', '']
    return lines


def result_section(rows, summary):
    lines = _best_lines(summary)
    main = [r for r in rows if r['method'] == 'objectspace'
            and r['radius_frac'] == summary['radius_frac']]
    if main:
        txt = '; '.join(f"{r['mesh']} N={r['resolution']}: {r['points']} surface voxels, "
                        f"{r['cost_ratio']:.1f}x the cost of the visible pixels "
                        f"({r['visible_pixels']:.0f})" for r in main)
        lines += ['Object space vs visible pixels (binned, the report\'s experiment): ' + txt
                  + '. Object-space AO is view-independent (computed once for all views) but '
                  'its cost grows with the surface area in voxels (about N^2), while the '
                  'visible-pixel cost follows the image size.']
    return lines


def render_page(rows, summary, meta, results, template):
    """The page: ``template`` (docs/benchmarks.md, its prose written there) with its
    generated blocks filled from the sweep."""
    return fill_sections(template, {
        'regenerate': regenerate_section(meta), 'setup': setup_section(rows, meta),
        'result': result_section(rows, summary), 'tables': markdown(rows, summary),
        **embree_section(results)})


if __name__ == '__main__':
    sys.exit(main())
