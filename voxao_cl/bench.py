"""`voxao bench`: run time against error for every AO method, on the same device and G-buffer.

    voxao bench [MESH ...] [--views K] [--methods ...] [--resolutions 64,128,256]
                [--radii 0.1] [--size 512x512] [--repeats 3] [--ref-se 0.004 | --ref-samples S]
                [--cache DIR] [--out DIR] [--quick]

Without MESH the built-in demo scene is measured. Every (mesh, view, radius, method,
configuration) becomes one row: per-stage times from the OpenCL profiling events the API
returns (voxelize, normals, pyramid, BVH, G-buffer, unprojection, AO; one-off setup stages
once per scene), host overhead (frame wall time minus its kernel times), the median of
``--repeats`` timed runs after a warm-up; the error metrics of
:func:`voxao_cl.metrics.compare` against a converged ray-traced reference (cached on disk by
mesh content, view, radius and image size); voxel lookups per second; an estimate of the
device memory held; the device name.

Methods (``--methods``, names separated by spaces or commas; ``NAME=a,b`` sets a method's
own parameter list):

* ``hybrid`` (the default estimator: exact near field, voxel far field), ``binned``,
  ``formfactor``: the voxel estimators (far field kappa 2) at each resolution;
  ``binned-exact`` (pyramid skipping on, far field 0) and ``binned-full`` (no skipping: the
  whole neighbourhood). ``NAME=64,128`` restricts a voxel method to those resolutions.
* ``ssao`` (samples, default 8,16,32) and ``gtao`` (slices x steps, default 2x4,4x8,8x16):
  the screen-space methods, each with the sweep of its registry entry.

The voxel and screen-space methods are those of :data:`voxao_cl.estimators.REGISTRY`.
* ``raytrace``: the project's reference renderer at 4, 8, ..., 1024 rays per pixel (seed 1,
  the converged reference uses seed 0).
* ``objectspace``: AO for every surface voxel of the model (centres of voxels with a
  non-zero gradient element, normals from the elements) against the visible pixels only.

Outputs in ``--out``: results.json, results.csv, results.md and the figures
bench_pareto.png (time against RMSE, Pareto front marked) and bench_scaling.png (AO time
against voxel resolution and against radius).

Python API, one module per job: :func:`voxao_cl.sweep.run_sweep` (rows),
:mod:`voxao_cl.refcache` (the cached reference), :mod:`voxao_cl.analysis`
(:func:`~voxao_cl.analysis.pareto_front`, :func:`~voxao_cl.analysis.equal_error_time`,
:func:`~voxao_cl.analysis.summarize`), :func:`voxao_cl.bench_report.write_outputs`;
object-space AO is :func:`voxao_cl.object_space_ao`. This module is the command only.
"""
from __future__ import annotations

import os
import time

from .analysis import summarize
from . import argtypes
from .bench_report import FIGURES, speedup_text, write_outputs
from .errors import VoxaoError
from .refcache import DEFAULT_REF_SE
from .report import FIGURES_HINT, figures_available
from .sweep import (ALL_METHODS, DEFAULT_METHODS, DEFAULT_RESOLUTIONS, MAX_CONFIG_S,
                    run_sweep)

HELP = 'benchmark every AO method: time against error, Pareto front, figures'


def _number_list(text, kind, what):
    if isinstance(text, (list, tuple)):
        return [kind(v) for v in text]
    try:
        values = [kind(v) for v in str(text).split(',') if v.strip()]
    except ValueError:
        raise VoxaoError(f'--{what}: expected comma-separated numbers, got {text!r}') from None
    if not values or any(not (v > 0) for v in values):
        raise VoxaoError(f'--{what}: expected positive numbers, got {text!r}')
    return values


# -- command line --------------------------------------------------------------------------------
QUICK = dict(views=1, methods=['binned', 'formfactor', 'ssao=8,16', 'gtao=2x4,4x8',
                               'raytrace=4,16,64', 'objectspace'],
             resolutions='32,64', size=(64, 64), repeats=1, ref_samples=256)


def add_arguments(p):
    p.add_argument('meshes', nargs='*', metavar='MESH',
                   help='mesh files (default: the built-in demo scene)')
    p.add_argument('--views', type=argtypes.positive_int, default=None,
                   help='orbit positions of the default camera per mesh (default 2)')
    p.add_argument('--methods', nargs='+', default=None,
                   help=f'methods, spaces or commas between them (default all: '
                   f'{" ".join(ALL_METHODS)}); NAME=a,b sets its list (resolutions of a voxel '
                   'method, SSAO samples, GTAO SLICESxSTEPS, ray-traced spp)')
    p.add_argument('--resolutions', default=None,
                   help='voxel resolutions (default 64,128,256)')
    p.add_argument('--radii', default='0.1',
                   help='AO radii as fractions of the bounding-box diagonal (default 0.1)')
    p.add_argument('--size', type=argtypes.size, default=None, help='WIDTHxHEIGHT (512x512)')
    p.add_argument('--repeats', type=argtypes.positive_int, default=None,
                   help='timed runs per configuration after the warm-up; the median is kept '
                   f'(fewer when one run takes over {MAX_CONFIG_S:g} s)')
    g = p.add_mutually_exclusive_group()
    g.add_argument('--ref-samples', type=argtypes.positive_int,
                   help='rays per pixel of the converged reference')
    g.add_argument('--ref-se', type=argtypes.positive_float,
                   help=f'mean standard error the reference must reach (default '
                   f'{DEFAULT_REF_SE:g})')
    p.add_argument('--cache', help='reference cache folder (default OUT/refcache)')
    p.add_argument('--out', default='bench', help='output folder (default ./bench)')
    p.add_argument('--device', help='OpenCL device (as for render)')
    p.add_argument('--quick', action='store_true',
                   help='a tiny sweep in seconds: 64x64, one view, resolutions 32,64, a few '
                   'methods, a 256-spp reference (explicit flags still win)')
    p.add_argument('--no-figures', action='store_true', help='skip the matplotlib figures')


def _sweep_options(args) -> dict:
    """run_sweep's keyword arguments from the flags (explicit flags win over --quick)."""
    defaults = dict(QUICK) if args.quick else dict(
        views=2, methods=list(DEFAULT_METHODS), resolutions=DEFAULT_RESOLUTIONS,
        size=(512, 512), repeats=3, ref_samples=None)

    def pick(name):
        value = getattr(args, name)
        return defaults[name] if value is None else value
    opts = dict(views=pick('views'), methods=pick('methods'), size=pick('size'),
                repeats=pick('repeats'),
                resolutions=_number_list(pick('resolutions'), int, 'resolutions'),
                radii=_number_list(args.radii, float, 'radii'),
                cache_dir=args.cache or os.path.join(args.out, 'refcache'), device=args.device)
    if args.ref_se:
        opts.update(ref_samples=None, ref_se=args.ref_se)
    else:
        ref_samples = args.ref_samples or defaults['ref_samples']
        opts.update(ref_samples=ref_samples, ref_se=None if ref_samples else DEFAULT_REF_SE)
    return opts


def run(args) -> int:
    options = _sweep_options(args)
    figures = not args.no_figures and figures_available()
    if not args.no_figures and not figures:  # said before the sweep, not after it
        print(f'matplotlib is not installed: the figures ({", ".join(FIGURES)}) will be '
              f'skipped; {FIGURES_HINT}')
    t0 = time.perf_counter()
    rows = run_sweep(args.meshes or None, **options)
    paths = write_outputs(rows, args.out, figures=figures)
    s = summarize(rows)
    print(f'{len(rows)} configurations in {time.perf_counter() - t0:.0f} s on {rows[0]["device"]}'
          if rows else 'no configurations')
    if s.get('best'):
        b = s['best']
        print(f"best default: {b['method']} {b['config']} ({b['time_ms']:.1f} ms, RMSE "
              f"{b['error']:.4f}), {speedup_text(b)}")
    print('wrote ' + ', '.join(paths.values()))
    if not figures and not args.no_figures:
        print(f'skipped the figures {", ".join(FIGURES)}: matplotlib is not installed; '
              f'{FIGURES_HINT}')
    return 0
