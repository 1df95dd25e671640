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

Python API: :func:`run_sweep` (rows), :func:`write_outputs`, :func:`pareto_front`,
:func:`equal_error_time`.
"""
from __future__ import annotations

import csv
import hashlib
import json
import math
import os
import statistics
import time

import numpy as np

from . import estimators
from .errors import VoxaoError

HELP = 'benchmark every AO method: time against error, Pareto front, figures'

VOXEL_METHODS = {  # name -> AOSettings changes: every registry voxel method, and variants
    **{name: dict(method=name, skip=True, far_field=2.0)
       for name in estimators.names(estimators.VOXEL)},
    'binned-exact': dict(method='binned', skip=True, far_field=0.0),
    'binned-full': dict(method='binned', skip=False, far_field=0.0),
}
#: the registry's screen-space methods: their sweeps are their registry entries'
SCREEN_METHODS = estimators.names(estimators.SCREEN)
DEFAULT_PARAMS = {**{name: list(estimators.get(name).sweep) for name in SCREEN_METHODS},
                  'raytrace': [4, 8, 16, 32, 64, 128, 256, 512, 1024]}
ALL_METHODS = tuple(VOXEL_METHODS) + SCREEN_METHODS + ('raytrace', 'objectspace')
DEFAULT_METHODS = ALL_METHODS
IMAGE_METHODS = tuple(VOXEL_METHODS) + SCREEN_METHODS + ('raytrace',)
DEFAULT_RESOLUTIONS = (64, 128, 256)
DEFAULT_RADII = (0.1,)
DEFAULT_REF_SE = 0.004
REF_BUDGET = 1 << 15
REF_SEED, RAYTRACE_SEED = 0, 1
WARMUP_SIZE = 32
#: after one timed run longer than this (seconds), further repeats are skipped
MAX_CONFIG_S = 5.0

CSV_FIRST = ['mesh', 'view', 'radius_frac', 'method', 'config', 'resolution', 'time_ms',
             'rmse', 'bias', 'ssim', 'mlookups_per_s', 'frame_ms', 'host_ms', 'mem_bytes_est']


# -- configuration ------------------------------------------------------------------------------
def parse_methods(items) -> dict:
    """``['binned', 'ssao=8,16', 'gtao,raytrace']`` -> ``{name: params or None}`` (ordered)."""
    out = {}
    for item in ([items] if isinstance(items, str) else items):
        parts = [item] if '=' in item else [p for p in item.split(',') if p.strip()]
        for part in parts:
            name, _, params = part.partition('=')
            name = name.strip()
            if name not in ALL_METHODS:
                raise VoxaoError(f'unknown bench method {name!r}; use some of '
                                 f'{", ".join(ALL_METHODS)}')
            values = None
            if params:
                values = [p.strip() for p in params.split(',') if p.strip()]
                if name in SCREEN_METHODS:  # checked against the entry's sweep parameters
                    for v in values:
                        estimators.get(name).sweep_options(v)
                else:
                    try:
                        values = [int(v) for v in values]
                    except ValueError:
                        raise VoxaoError(f'{name}={params}: expected whole numbers') from None
            out[name] = values
    if not out:
        raise VoxaoError('no bench method given')
    return out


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


def mesh_hash(mesh) -> str:
    """sha1 of the mesh's vertices and faces (float64 / int64 bytes)."""
    h = hashlib.sha1()
    h.update(np.ascontiguousarray(mesh.vertices, np.float64).tobytes())
    h.update(np.ascontiguousarray(mesh.faces, np.int64).tobytes())
    return h.hexdigest()


def view_cameras(mesh, views, width, height):
    """``views`` orbit positions (equal angles about the up axis) of the default camera."""
    from .camera import Camera
    base = Camera.default_for_bounds(mesh.bounds, width, height)
    return [(360.0 * k / views, base.orbit(360.0 * k / views)) for k in range(views)]


def _small(camera, size=WARMUP_SIZE):
    from .camera import Camera
    return Camera(camera.eye, camera.target, camera.up, camera.fov_deg, size, size)


# -- the converged reference, cached -------------------------------------------------------------
def _camera_key(camera):
    return '|'.join(f'{x:.9g}' for x in (*camera.eye, *camera.target, *camera.up,
                                         camera.fov_deg)) + f'|{camera.width}x{camera.height}'


def reference_path(cache_dir, mesh_name, digest, camera, radius_world):
    key = hashlib.sha1(f'{digest}|{_camera_key(camera)}|{radius_world:.9g}'.encode()).hexdigest()
    safe = ''.join(c if c.isalnum() or c in '-_' else '_' for c in mesh_name)[:40]
    return os.path.join(cache_dir, f'{safe}_{camera.width}x{camera.height}_{key[:16]}.npz')


def _good_enough(z, ref_samples, ref_se):
    if ref_se is not None:
        return float(z['mean_se']) <= ref_se * 1.0001
    return int(z['samples']) >= ref_samples


def cached_reference(cache_dir, mesh_name, digest, bvh, camera, radius_world, gbuffer,
                     ref_samples=None, ref_se=DEFAULT_REF_SE, runtime=None, log=print):
    """(V, se, info) of the converged reference for this view: from the cache when an entry
    at least as converged exists, else computed (seed 0) and stored."""
    from .reference import reference_ao
    path = reference_path(cache_dir, mesh_name, digest, camera, radius_world)
    if os.path.exists(path):
        entry = read_cache_entry(path, camera, log)
        if entry is not None and _good_enough(entry, ref_samples, ref_se):
            return entry['V'], entry['se'], {'ref_samples': int(entry['samples']),
                                             'ref_mean_se': float(entry['mean_se']),
                                             'ref_cached': True}
    t0 = time.perf_counter()
    budget = REF_BUDGET if ref_se is not None else int(ref_samples)
    res = reference_ao(bvh, camera, radius=radius_world, samples=max(budget, ref_samples or 0),
                       target_se=ref_se, seed=REF_SEED, runtime=runtime, gbuffer=gbuffer,
                       progress=False)
    os.makedirs(cache_dir, exist_ok=True)
    tmp = path + '.tmp.npz'
    np.savez_compressed(tmp, V=res.visibility, se=res.std_error, samples=res.samples,
                        mean_se=res.stats['mean_se'], seed=REF_SEED, radius=radius_world,
                        ms=res.stats['ms'], eye=camera.eye, target=camera.target)
    os.replace(tmp, path)
    log(f'  reference {os.path.basename(path)}: {res.samples} spp, mean se '
        f'{res.stats["mean_se"]:.4f}, {time.perf_counter() - t0:.1f} s')
    return res.visibility, res.std_error, {'ref_samples': int(res.samples),
                                           'ref_mean_se': float(res.stats['mean_se']),
                                           'ref_cached': False}


CACHE_KEYS = ('V', 'se', 'samples', 'mean_se')


def read_cache_entry(path, camera, log=print):
    """The arrays of one cached reference as a dict, or None (after removing the file) when
    the entry is damaged: truncated or not a zip, keys missing, or images of the wrong shape
    (an interrupted or foreign write must not break every later run)."""
    shape = (camera.height, camera.width)
    try:
        with np.load(path, allow_pickle=False) as z:
            entry = {k: z[k] for k in CACHE_KEYS}
        problem = None
        if entry['V'].shape != shape or entry['se'].shape != shape:
            problem = f'images are {entry["V"].shape}, the view is {shape}'
        elif not (np.isfinite(float(entry['mean_se'])) and int(entry['samples']) > 0):
            problem = 'no valid sample count or standard error'
    except Exception as exc:  # noqa: BLE001 - zipfile, numpy and OS errors all mean damaged
        problem = f'{type(exc).__name__}: {str(exc).strip().splitlines()[0] if str(exc) else ""}'
    if problem is None:
        return entry
    log(f'  reference cache entry {path} is damaged ({problem}); recomputing it')
    try:
        os.remove(path)
    except OSError:
        pass
    return None


def seed_reference(cache_dir, mesh, camera, radius_world, npz_path) -> str:
    """Put an existing converged reference (.npz with V and se) into the cache for this
    mesh, camera and radius; its sample count is taken from the file or inferred from
    se^2 = p (1 - p) / S. Returns the cache path."""
    with np.load(npz_path) as z:
        V, se = z['V'].astype(np.float32), z['se'].astype(np.float32)
        if 'samples' in z.files:
            samples = int(z['samples'])
        else:
            p = 1.0 - V.astype(np.float64)
            ok = np.isfinite(se) & (se > 0)
            samples = int(np.median(p[ok] * (1 - p[ok]) / se[ok] ** 2)) if ok.any() else 0
    if V.shape != (camera.height, camera.width):
        raise VoxaoError(f'{npz_path}: reference is {V.shape}, camera is '
                         f'{(camera.height, camera.width)}')
    path = reference_path(cache_dir, mesh.name, mesh_hash(mesh), camera, radius_world)
    os.makedirs(cache_dir, exist_ok=True)
    np.savez_compressed(path, V=V, se=se, samples=samples,
                        mean_se=float(np.nanmean(se)), seed=REF_SEED, radius=radius_world,
                        ms=float('nan'), eye=camera.eye, target=camera.target)
    return path


# -- timing helpers ------------------------------------------------------------------------------
def timed(fn, repeats, max_s=MAX_CONFIG_S):
    """Call fn() up to ``repeats`` times (fewer once one call took more than ``max_s``);
    returns the list of results."""
    out = []
    for _ in range(max(1, repeats)):
        t0 = time.perf_counter()
        out.append(fn())
        if time.perf_counter() - t0 > max_s:
            break
    return out


def _median(values):
    values = [v for v in values if v is not None and np.isfinite(v)]
    return float(statistics.median(values)) if values else float('nan')


def _bvh_bytes(bvh):
    return int(bvh.node_count * 64 + bvh.triangle_count * 48)


def _frame_bytes(pixels, shaded):
    # G-buffer (distance, tri id, normal4, position4) + unprojection (depth, normal4,
    # pixel list, position4, normal4 per shaded) + AO (occlusion, work counters)
    return int(pixels * (4 + 4 + 16 + 16) + pixels * (4 + 16 + 4) + shaded * (16 + 16 + 4 + 16))


def _volume_bytes(scene, skip):
    vol = scene.volume
    nx, ny, nz = scene.grid.dims
    total = nx * ny * nz  # occupancy upload while the elements are built
    total += int(vol.elements_buffer.nbytes) + int(vol.storage.nbytes)
    if skip:
        total += int(vol.pyramid.stats['pyramid_bytes'])
    return int(total)


# -- the sweep -----------------------------------------------------------------------------------
def _plan(methods, resolutions):
    """(name, params) per method in order; voxel methods' params are their resolutions."""
    plan = []
    for name, params in methods.items():
        if name in VOXEL_METHODS or name == 'objectspace':
            res = [r for r in (params or resolutions)]
            plan.append((name, res))
        else:
            plan.append((name, params or DEFAULT_PARAMS[name]))
    return plan


def _count(plan, views, radii):
    n = 0
    for name, params in plan:
        per = len(params) * len(radii)
        n += per if name == 'objectspace' else per * views
    return n


def run_sweep(meshes=None, views=2, methods=DEFAULT_METHODS, resolutions=DEFAULT_RESOLUTIONS,
              radii=DEFAULT_RADII, size=(512, 512), repeats=3, ref_samples=None,
              ref_se=DEFAULT_REF_SE, cache_dir='refcache', device=None, log=print,
              max_config_s=MAX_CONFIG_S) -> list:
    """Measure every configuration; returns one dict per (mesh, view, radius, method, config).

    meshes: paths, :class:`~voxao_cl.mesh.Mesh` objects or None (the built-in demo scene).
    methods: names (see the module docstring) or a dict {name: params or None}.
    radii: AO radii as fractions of the bounding-box diagonal. size: (width, height).
    The reference: ``ref_se`` (mean standard error to reach, budget 32768 spp) or, when
    ``ref_se`` is None, ``ref_samples`` rays per pixel. ``log``: called with one progress
    line per configuration (None: silent).
    """
    from .mesh import as_mesh, load_mesh
    from .runtime import get_runtime
    from .scenes import demo_scene
    log = log or (lambda *a, **k: None)
    if ref_se is None and not ref_samples:
        raise VoxaoError('give the reference quality: ref_se or ref_samples')
    methods = parse_methods(list(methods)) if not isinstance(methods, dict) else methods
    resolutions = [int(r) for r in resolutions]
    radii = [float(r) for r in radii]
    rt = get_runtime(device)
    loaded = []
    for m in (meshes or [None]):
        if m is None:
            loaded.append(demo_scene())
        elif isinstance(m, (str, os.PathLike)):
            mesh = load_mesh(m)
            mesh.name = os.path.splitext(os.path.basename(os.fspath(m)))[0]
            loaded.append(mesh)
        else:
            loaded.append(as_mesh(m))
    plan = _plan(methods, resolutions)
    total = _count(plan, views, radii) * len(loaded)
    state = {'done': 0, 'total': total}
    rows = []
    for mesh in loaded:
        rows += _sweep_mesh(mesh, rt, plan, views, radii, size, repeats, ref_samples, ref_se,
                            cache_dir, log, state, max_config_s)
    return rows


def _sweep_mesh(mesh, rt, plan, views, radii, size, repeats, ref_samples, ref_se, cache_dir,
                log, state, max_config_s):
    from .bvh import BVH
    from .gbuffer import render_gbuffer
    width, height = size
    digest = mesh_hash(mesh)
    diag = mesh.diagonal
    t0 = time.perf_counter()
    bvh = BVH(mesh)
    bvh_ms = 1e3 * (time.perf_counter() - t0)
    cams = view_cameras(mesh, views, width, height)
    base = dict(mesh=mesh.name, mesh_hash=digest[:12], triangles=int(len(mesh.faces)),
                width=width, height=height, device=rt.name,
                platform=rt.properties['platform'], device_type=rt.properties['type'])
    # G-buffers and references, once per view and radius
    ctx = {}
    for v, (angle, cam) in enumerate(cams):
        gb = render_gbuffer(bvh, cam, runtime=rt)
        for frac in radii:
            V, se, info = cached_reference(cache_dir, mesh.name, digest, bvh, cam, frac * diag,
                                           gb, ref_samples, ref_se, rt, log)
            ctx[v, frac] = dict(gb=gb, V=V, se=se, info=info)
    rows = []

    def emit(row, v, frac, vis=None):
        row = {**base, 'view': v, 'view_angle': cams[v][0] if v is not None else None,
               'radius_frac': frac, 'radius_world': frac * diag, **row}
        if vis is not None:
            from .metrics import compare
            c = ctx[v, frac]
            row.update(compare(vis, c['V'], c['se'], require_overlap=False))
            row.update(c['info'])
        rows.append(row)
        state['done'] += 1
        err = f", RMSE {row['rmse']:.4f}" if 'rmse' in row else ''
        extra = f", ratio {row['cost_ratio']:.1f}x visible" if 'cost_ratio' in row else ''
        where = f'view {v}' if v is not None else 'all views'
        log(f"[{state['done']}/{state['total']}] {mesh.name} {where} R={frac:g} "
            f"{row['method']} {row['config']}: {row['time_ms']:.1f} ms{err}{extra}", flush=True)
        return row

    names = [n for n, _ in plan]
    voxel = [(n, p) for n, p in plan if n in VOXEL_METHODS]
    all_res = sorted({r for n, p in plan if n in VOXEL_METHODS or n == 'objectspace'
                      for r in p})
    for res in all_res:
        from .scene import Scene
        scene = Scene(mesh, resolution=res, radius=max(radii) * diag, device=rt)
        setup = scene.setup_stats
        setup_row = dict(resolution=res, grid_dims='x'.join(map(str, setup['grid_dims'])),
                         voxelize_ms=setup['voxelize_wall_ms'],
                         voxelize_kernel_ms=setup.get('voxelize_surface_ms', 0.0)
                         + setup.get('voxelize_fill_ms', 0.0),
                         normals_ms=setup['normals_ms'], normals_wall_ms=setup['normals_wall_ms'],
                         bvh_ms=bvh_ms, surface_elements=setup['surface_elements'],
                         storage=setup['storage'])
        visible_ao = {}
        for name, params in voxel:
            if res not in params:
                continue
            for v, (angle, cam) in enumerate(cams):
                for frac in radii:
                    row = _voxel_config(scene, name, cam, frac * diag, repeats, max_config_s,
                                        ctx[v, frac]['gb'], bvh)
                    row.update(setup_row)
                    row = emit(row, v, frac, row.pop('_vis'))
                    if name == 'binned':
                        visible_ao.setdefault(frac, []).append(row)
        if 'objectspace' in names and res in dict(plan)['objectspace']:
            for frac in radii:
                row = _objectspace(scene, frac * diag, repeats, max_config_s)
                row.update(setup_row)
                vis_rows = visible_ao.get(frac) or [
                    _voxel_config(scene, 'binned', cam, frac * diag, 1, max_config_s,
                                  ctx[v, frac]['gb'], bvh) for v, (_, cam) in enumerate(cams)]
                vis_ms = float(np.mean([r['ao_ms'] for r in vis_rows]))
                vis_px = float(np.mean([r['pixels_shaded'] for r in vis_rows]))
                row.update(visible_ao_ms=vis_ms, visible_pixels=vis_px,
                           cost_ratio=row['ao_ms'] / max(vis_ms, 1e-9),
                           point_ratio=row['points'] / max(vis_px, 1))
                emit(row, None, frac)
        del scene
    for name, params in plan:
        if name not in SCREEN_METHODS + ('raytrace',):
            continue
        for p in params:
            for v, (angle, cam) in enumerate(cams):
                for frac in radii:
                    c = ctx[v, frac]
                    row = _screen_or_rt(name, p, c['gb'], bvh, frac * diag, rt, repeats,
                                        max_config_s)
                    row['bvh_ms'] = bvh_ms
                    emit(row, v, frac, row.pop('_vis'))
    return rows


def _voxel_config(scene, name, cam, radius_world, repeats, max_config_s, gb, bvh):
    settings = dict(VOXEL_METHODS[name], radius_world=radius_world)
    est = scene.with_settings(**settings)
    schedule = est.choose_schedule(int(gb.mask.sum()))
    est = scene.with_settings(**settings, schedule=schedule)
    scene.render(_small(cam), est)   # warm-up: builds the kernels (and the pyramid)
    runs = timed(lambda: scene.render(cam, est), repeats, max_config_s)
    s = [r.stats for r in runs]
    ao = _median([x['ao_ms'] for x in s])
    unproj = _median([x['compact_ms'] + x['unproject_ms'] for x in s])
    gbuf = _median([x['gbuffer_ms'] for x in s])
    frame = _median([x['frame_wall_ms'] for x in s])
    host = _median([x['frame_wall_ms'] - x['gbuffer_ms'] - x['compact_ms'] - x['unproject_ms']
                    - x['ao_ms'] for x in s])
    last = s[-1]
    skip = settings['skip']
    mem = _volume_bytes(scene, skip) + _bvh_bytes(bvh) + _frame_bytes(
        cam.width * cam.height, last['pixels_shaded'])
    return dict(method=name, config=f"N={scene.setup_stats['resolution']}", params='',
                repeats=len(runs), time_ms=unproj + ao, ao_ms=ao, unproject_ms=unproj,
                gbuffer_ms=gbuf, frame_ms=frame, host_ms=host,
                pyramid_ms=scene.volume.pyramid.build_ms if skip else 0.0,
                pixels_shaded=last['pixels_shaded'], radius_voxels=last['radius_voxels'],
                schedule=last['schedule'], voxel_lookups=last['voxel_lookups'],
                far_terms=last.get('far_terms', 0),
                nodes_skipped_empty=last.get('nodes_skipped_empty', 0),
                mlookups_per_s=last['voxel_lookups'] / max(ao * 1e-3, 1e-12) / 1e6,
                mem_bytes_est=mem, _vis=runs[-1].visibility)


def _objectspace(scene, radius_world, repeats, max_config_s):
    from .bake import surface_voxels
    est = scene.with_settings(**VOXEL_METHODS['binned'], radius_world=radius_world)
    pts, nrm = surface_voxels(scene.volume)
    est = scene.with_settings(**VOXEL_METHODS['binned'], radius_world=radius_world,
                              schedule=est.choose_schedule(len(pts)))
    est.occlusion_at(pts[:64], nrm[:64])  # warm-up

    def one():
        t0 = time.perf_counter()
        est.occlusion_at(pts, nrm)
        return dict(est.last_stats, wall_ms=1e3 * (time.perf_counter() - t0))
    runs = timed(one, repeats, max_config_s)
    ao = _median([r['ao_ms'] for r in runs])
    n = len(pts)
    mem = _volume_bytes(scene, True) + n * (16 + 16 + 4 + 16)
    return dict(method='objectspace', config=f"N={scene.setup_stats['resolution']}",
                params='', repeats=len(runs), time_ms=ao, ao_ms=ao,
                frame_ms=_median([r['wall_ms'] for r in runs]),
                host_ms=_median([r['wall_ms'] - r['ao_ms'] for r in runs]), points=n,
                pyramid_ms=scene.volume.pyramid.build_ms,
                voxel_lookups=runs[-1]['voxel_lookups'],
                mlookups_per_s=runs[-1]['voxel_lookups'] / max(ao * 1e-3, 1e-12) / 1e6,
                mem_bytes_est=mem)


def _screen_or_rt(name, p, gb, bvh, radius_world, rt, repeats, max_config_s):
    pixels = gb.camera.width * gb.camera.height
    fg = int(gb.mask.sum())
    gbuffer_bytes = _bvh_bytes(bvh) + pixels * 40
    if name in SCREEN_METHODS:
        entry = estimators.get(name)
        options = entry.sweep_options(p)
        runner, config = entry.resolve()(runtime=rt, **options), entry.sweep_label.format(**options)
        runner.run(gb, radius_world)  # warm-up

        def one():
            t0 = time.perf_counter()
            res = runner.run(gb, radius_world)
            res.stats['wall_ms'] = 1e3 * (time.perf_counter() - t0)
            return res
        runs = timed(one, repeats, max_config_s)
        ao = _median([r.stats['ao_ms'] for r in runs])
        gbuf = float(gb.stats.get('gbuffer_ms', float('nan')))
        wall = _median([r.stats['wall_ms'] for r in runs])
        return dict(method=name, config=config, params=str(p), repeats=len(runs), time_ms=ao,
                    ao_ms=ao, gbuffer_ms=gbuf, frame_ms=wall + gbuf,
                    host_ms=_median([r.stats['wall_ms'] - r.stats['ao_ms'] for r in runs]),
                    pixels_shaded=fg, mem_bytes_est=gbuffer_bytes + pixels * (16 + 16 + 4),
                    _vis=runs[-1].visibility)
    from .reference import PER_ITEM, reference_points, reference_ao
    spp = int(p)
    if not getattr(rt, '_bench_rt_warm', False):  # builds the kernel once
        reference_points(bvh, gb.pos_world[gb.mask][:64], gb.normal_world[gb.mask][:64],
                         radius=radius_world, samples=PER_ITEM, runtime=rt)
        rt._bench_rt_warm = True

    def one():
        t0 = time.perf_counter()
        res = reference_ao(bvh, gb.camera, radius=radius_world, samples=spp,
                           seed=RAYTRACE_SEED, runtime=rt, gbuffer=gb, progress=False)
        res.stats['call_ms'] = 1e3 * (time.perf_counter() - t0)
        return res
    runs = timed(one, repeats, max_config_s)
    ms = _median([r.stats['ms'] for r in runs])
    gbuf = float(gb.stats.get('gbuffer_ms', float('nan')))
    call = _median([r.stats['call_ms'] for r in runs])
    return dict(method='raytrace', config=f'{spp} spp', params=str(spp), repeats=len(runs),
                time_ms=ms, ao_ms=ms, gbuffer_ms=gbuf, frame_ms=call + gbuf,
                host_ms=_median([r.stats['call_ms'] - r.stats['ms'] for r in runs]),
                pixels_shaded=fg, rays_per_s=runs[-1].stats['rays_per_s'],
                mem_bytes_est=gbuffer_bytes + fg * (16 + 16) + 4 * min(
                    fg * -(-spp // PER_ITEM), 1 << 21),
                _vis=runs[-1].visibility)


# -- analysis ------------------------------------------------------------------------------------
def aggregate(rows, error='rmse', key=('method', 'config')) -> list:
    """Mean over the rows sharing ``key`` (e.g. over views and meshes) of time, error and
    the other numbers; one dict per key, in first-seen order."""
    groups = {}
    for r in rows:
        if r['method'] == 'objectspace' or error not in r:
            continue
        groups.setdefault(tuple(r.get(k) for k in key), []).append(r)
    out = []
    for k, rs in groups.items():
        a = dict(zip(key, k))
        a.setdefault('method', rs[0]['method'])
        a.setdefault('config', rs[0]['config'])
        a['resolution'] = rs[0].get('resolution')
        a['params'] = rs[0].get('params')
        a['n'] = len(rs)
        for f in ('time_ms', error, 'rmse', 'bias', 'ssim', 'mlookups_per_s', 'frame_ms',
                  'host_ms', 'mem_bytes_est', 'rmse_corrected', 'noise_floor', 'gbuffer_ms',
                  'unproject_ms', 'ao_ms'):
            vals = [r[f] for r in rs if isinstance(r.get(f), (int, float))
                    and np.isfinite(r[f])]
            a[f] = float(np.mean(vals)) if vals else float('nan')
        a['error'] = a[error]
        out.append(a)
    return out


def pareto_front(points) -> list:
    """The points (dicts with time_ms and error) no other point beats on both, by time."""
    pts = sorted((p for p in points if np.isfinite(p['time_ms']) and np.isfinite(p['error'])),
                 key=lambda p: (p['time_ms'], p['error']))
    front, best = [], float('inf')
    for p in pts:
        if p['error'] < best:
            front.append(p)
            best = p['error']
    return front


def _spp(p):
    try:
        return int(str(p.get('params') or p['config'].split()[0]))
    except (ValueError, KeyError):
        return 0


def equal_error_time(curve, error):
    """Time the ray-traced curve (dicts with time_ms, error) needs for ``error``: log-log
    interpolation between its neighbouring points; outside its range, extrapolated along the
    end segment. Returns (time_ms, extrapolated)."""
    pts = sorted((p for p in curve if p['time_ms'] > 0 and p['error'] > 0), key=_spp)
    if len(pts) < 2 or not (error > 0):
        return float('nan'), True
    le = np.log([p['error'] for p in pts])
    lt = np.log([p['time_ms'] for p in pts])
    target = math.log(error)
    for i in range(len(pts) - 1):
        lo, hi = sorted((le[i], le[i + 1]))
        if lo <= target <= hi and le[i] != le[i + 1]:
            w = (target - le[i]) / (le[i + 1] - le[i])
            return float(math.exp(lt[i] + w * (lt[i + 1] - lt[i]))), False
    i = 0 if target > le[0] else len(pts) - 2
    if le[i] == le[i + 1]:
        return float('nan'), True
    slope = (lt[i + 1] - lt[i]) / (le[i + 1] - le[i])
    j = i if target > le[0] else i + 1
    return float(math.exp(lt[j] + slope * (target - le[j]))), True


def summarize(rows, error='rmse', radius=None) -> dict:
    """Pareto front, best default and its ratio to ray tracing at equal error, per mesh and
    over all meshes (at ``radius``, default the most common radius fraction)."""
    if radius is None:
        fracs = [r['radius_frac'] for r in rows]
        radius = max(set(fracs), key=fracs.count) if fracs else None
    sel = [r for r in rows if r['radius_frac'] == radius]
    out = {'radius_frac': radius, 'error': error, 'meshes': {}}
    groups = {'all': sel}
    for m in dict.fromkeys(r['mesh'] for r in sel):
        groups[m] = [r for r in sel if r['mesh'] == m]
    for label, rs in groups.items():
        agg = aggregate(rs, error)
        front = pareto_front(agg)
        curve = [a for a in agg if a['method'] == 'raytrace']
        for a in agg:
            t, extra = equal_error_time(curve, a['error']) if curve else (float('nan'), True)
            a['raytrace_equal_ms'] = t
            a['raytrace_extrapolated'] = extra
            a['speedup_vs_raytrace'] = t / a['time_ms'] if a['time_ms'] > 0 else float('nan')
        candidates = [a for a in front if a['method'] in VOXEL_METHODS]
        best = max(candidates, key=lambda a: (a['speedup_vs_raytrace']
                                              if np.isfinite(a['speedup_vs_raytrace'])
                                              else -1)) if candidates else None
        os_rows = [r for r in rows if r['method'] == 'objectspace' and r['radius_frac'] == radius
                   and (label == 'all' or r['mesh'] == label)]
        info = {'aggregate': agg, 'front': [(a['method'], a['config']) for a in front],
                'best': best and {k: best[k] for k in ('method', 'config', 'time_ms', 'error',
                                                       'raytrace_equal_ms', 'raytrace_extrapolated',
                                                       'speedup_vs_raytrace')},
                'objectspace': [{k: r[k] for k in ('mesh', 'config', 'points', 'ao_ms',
                                                   'visible_ao_ms', 'visible_pixels',
                                                   'cost_ratio', 'point_ratio')}
                                for r in os_rows]}
        if label == 'all':
            out.update(info)
        else:
            out['meshes'][label] = info
    return out


# -- outputs -------------------------------------------------------------------------------------
def _clean(v):
    if isinstance(v, np.generic):
        v = v.item()
    if isinstance(v, float) and not np.isfinite(v):
        return None
    if isinstance(v, dict):
        return {k: _clean(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_clean(x) for x in v]
    return v


def _fmt(v, spec):
    return '-' if v is None or (isinstance(v, float) and not np.isfinite(v)) else format(v, spec)


def markdown(rows, summary, error='rmse') -> str:
    """The report: summary, one time/error table per mesh (means over views), setup stages,
    object space, radius sweep."""
    dev = rows[0]['device'] if rows else '?'
    plat = rows[0].get('platform', '') if rows else ''
    views = sorted({r['view'] for r in rows if r['view'] is not None})
    lines = [f'Device: {dev} ({plat}). Image {rows[0]["width"]}x{rows[0]["height"]}, '
             f'{len(views)} view(s) per mesh; times are medians of repeats after a warm-up, '
             f'averaged over views; errors against a converged ray-traced reference '
             f'(mean standard error <= {max(r.get("ref_mean_se", 0) or 0 for r in rows):.4f}).'
             if rows else 'No rows.', '']
    best = summary.get('best')
    if best and not np.isfinite(best['speedup_vs_raytrace']):
        lines += [f"**Best default**: `{best['method']} {best['config']}`, "
                  f"{best['time_ms']:.1f} ms, {error} {best['error']:.4f}; "
                  f"{speedup_text(best)}.", '']
    elif best:
        tag = ' (extrapolated beyond the ray-traced curve)' if best['raytrace_extrapolated'] else ''
        lines += [f"**Best default** (voxel configuration on the Pareto front of all meshes at "
                  f"R = {summary['radius_frac']:g} x diagonal with the largest speed-up over ray "
                  f"tracing at equal {error}): `{best['method']} {best['config']}`, "
                  f"{best['time_ms']:.1f} ms, {error} {best['error']:.4f}; ray-traced AO needs "
                  f"{best['raytrace_equal_ms']:.0f} ms for the same {error}{tag}: "
                  f"**{best['speedup_vs_raytrace']:.1f}x** faster.", '']
    lines += ["Pareto front (all meshes): " + ', '.join(f'{m} {c}' for m, c in
                                                        summary.get('front', [])), '']
    head = ('| method | config | time ms | RMSE | bias | SSIM | Mlookups/s | frame ms | '
            'mem MiB (est.) | ray-traced ms at equal RMSE | speed-up |\n' + '|---' * 11 + '|')
    tables = [('all meshes', summary)] + list(summary.get('meshes', {}).items())
    for label, info in (tables[1:] if len(tables) == 2 else tables):
        front = set(info.get('front', []))
        lines += [f'### {label} (R = {summary["radius_frac"]:g} x diagonal)', '', head]
        for a in info.get('aggregate', []):
            star = ' *' if (a['method'], a['config']) in front else ''
            lines.append(
                f"| {a['method']}{star} | {a['config']} | {_fmt(a['time_ms'], '.1f')} | "
                f"{_fmt(a['rmse'], '.4f')} | {_fmt(a['bias'], '+.4f')} | {_fmt(a['ssim'], '.3f')} | "
                f"{_fmt(a['mlookups_per_s'], '.0f')} | {_fmt(a['frame_ms'], '.0f')} | "
                f"{_fmt(a['mem_bytes_est'] / 2**20, '.1f')} | "
                f"{_fmt(a['raytrace_equal_ms'], '.0f')}{'~' if a['raytrace_extrapolated'] else ''}"
                f" | {_fmt(a['speedup_vs_raytrace'], '.2f')} |")
        lines.append('')
    lines += ['`*` on the Pareto front; `~` extrapolated along the end of the ray-traced curve. '
              'time = the method\'s own device time on top of the shared G-buffer (voxel: '
              'unprojection + AO kernels; ray-traced: AO ray kernels); frame = wall time of the '
              'whole frame (G-buffer, host work, transfers).', '']
    setups = {}
    for r in rows:
        if r.get('resolution') and 'voxelize_ms' in r:
            setups.setdefault((r['mesh'], r['resolution']), r)
    if setups:
        lines += ['### Per-stage times (ms)', '',
                  '| mesh | N | grid | voxelize (wall) | voxelize kernels | normals | pyramid | '
                  'BVH (host) | G-buffer | unprojection | AO (binned) | host overhead |',
                  '|---' * 12 + '|']
        for (mesh, res), r in setups.items():
            b = [x for x in rows if x['mesh'] == mesh and x.get('resolution') == res
                 and x['method'] == 'binned' and x['radius_frac'] == summary['radius_frac']]
            b = b or [r]
            lines.append(
                f"| {mesh} | {res} | {r['grid_dims']} | {r['voxelize_ms']:.0f} | "
                f"{r['voxelize_kernel_ms']:.0f} | {r['normals_ms']:.0f} | "
                f"{_fmt(max(x.get('pyramid_ms', 0) for x in rows if x['mesh'] == mesh and x.get('resolution') == res), '.1f')} | "
                f"{r['bvh_ms']:.0f} | {_fmt(float(np.mean([x.get('gbuffer_ms', np.nan) for x in b])), '.1f')} | "
                f"{_fmt(float(np.mean([x.get('unproject_ms', np.nan) for x in b])), '.2f')} | "
                f"{_fmt(float(np.mean([x.get('ao_ms', np.nan) for x in b])), '.0f')} | "
                f"{_fmt(float(np.mean([x.get('host_ms', np.nan) for x in b])), '.0f')} |")
        lines.append('')
    os_rows = [r for r in rows if r['method'] == 'objectspace']
    if os_rows:
        lines += ['### Object space (every surface voxel) vs visible pixels only (binned)', '',
                  '| mesh | R | N | surface voxels | AO ms | visible pixels (mean) | '
                  'visible AO ms (mean) | cost ratio | point ratio |', '|---' * 9 + '|']
        for r in os_rows:
            lines.append(f"| {r['mesh']} | {r['radius_frac']:g} | {r['resolution']} | "
                         f"{r['points']} | {r['ao_ms']:.0f} | {r['visible_pixels']:.0f} | "
                         f"{r['visible_ao_ms']:.0f} | {r['cost_ratio']:.1f} | "
                         f"{r['point_ratio']:.1f} |")
        lines.append('')
    fracs = sorted({r['radius_frac'] for r in rows})
    if len(fracs) > 1:
        lines += ['### Radius sweep', '', '| mesh | method | config | ' + ' | '.join(
            f'R={f:g}: ms / RMSE' for f in fracs) + ' |', '|---' * (3 + len(fracs)) + '|']
        swept = [m for m in dict.fromkeys(r['mesh'] for r in rows)
                 if len({r['radius_frac'] for r in rows if r['mesh'] == m}) > 1]
        for m in swept:
            agg = aggregate([r for r in rows if r['mesh'] == m], error,
                            key=('method', 'config', 'radius_frac'))
            table = {}
            for a in agg:
                table.setdefault((a['method'], a['config']), {})[a['radius_frac']] = a
            for (meth, conf), byr in table.items():
                cells = [f"{_fmt(byr[f]['time_ms'], '.1f')} / {_fmt(byr[f]['rmse'], '.4f')}"
                         if f in byr else '-' for f in fracs]
                lines.append(f'| {m} | {meth} | {conf} | ' + ' | '.join(cells) + ' |')
        lines.append('')
    return '\n'.join(lines)


METHOD_STYLE = {'binned': ('C0', 'o'), 'formfactor': ('C1', 's'), 'binned-exact': ('C2', '^'),
                'binned-full': ('C3', 'v'), 'ssao': ('C4', 'D'), 'gtao': ('C5', 'P'),
                'raytrace': ('k', 'x')}


def plot_pareto(summary, path, error='rmse'):
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    panels = [('all meshes', summary)] + list(summary.get('meshes', {}).items())
    if len(panels) == 2:  # one mesh: its panel is the whole
        panels = panels[1:]
    cols = min(len(panels), 2)
    rows_n = -(-len(panels) // cols)
    fig, axes = plt.subplots(rows_n, cols, figsize=(5.2 * cols, 3.9 * rows_n), squeeze=False,
                             dpi=80)
    for ax, (label, info) in zip(axes.ravel(), panels):
        agg = info.get('aggregate', [])
        for meth in dict.fromkeys(a['method'] for a in agg):
            pts = sorted((a for a in agg if a['method'] == meth), key=lambda a: a['time_ms'])
            color, marker = METHOD_STYLE.get(meth, ('0.5', '.'))
            ax.plot([a['time_ms'] for a in pts], [a['error'] for a in pts], marker=marker,
                    color=color, ms=4, lw=1, label=meth)
        front = pareto_front(agg)
        ax.step([a['time_ms'] for a in front], [a['error'] for a in front], where='post',
                color='0.3', lw=2.5, alpha=0.35, label='Pareto front')
        ax.scatter([a['time_ms'] for a in front], [a['error'] for a in front], s=70,
                   facecolors='none', edgecolors='r', zorder=5)
        best = info.get('best')
        if best:
            ax.annotate(f"{best['method']} {best['config']}", (best['time_ms'], best['error']),
                        textcoords='offset points', xytext=(6, 6), fontsize=7, color='r')
        ax.set_xscale('log')
        ax.set_yscale('log')
        ax.set_xlabel('time per view, ms (log)')
        ax.set_ylabel(f'{error} vs converged reference')
        ax.set_title(label, fontsize=9)
        ax.grid(True, which='both', alpha=0.25)
    for ax in axes.ravel()[len(panels):]:
        ax.set_axis_off()
    axes.ravel()[0].legend(fontsize=7, loc='best')
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def plot_scaling(rows, path):
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(10, 3.8), dpi=80)
    fracs = [r['radius_frac'] for r in rows]
    default = max(set(fracs), key=fracs.count) if fracs else None
    vox = [r for r in rows if r['method'] in VOXEL_METHODS or r['method'] == 'objectspace']
    for meth in dict.fromkeys(r['method'] for r in vox):
        color, marker = METHOD_STYLE.get(meth, ('0.5', '*'))
        rs = [r for r in vox if r['method'] == meth and r['radius_frac'] == default]
        res = sorted({r['resolution'] for r in rs})
        t = [np.mean([r['ao_ms'] for r in rs if r['resolution'] == n]) for n in res]
        a1.plot(res, t, marker=marker, color=color,
                label='objectspace (all surface voxels)' if meth == 'objectspace' else meth)
    a1.set_xscale('log', base=2)
    a1.set_yscale('log')
    a1.set_xlabel('voxel resolution N (longest axis)')
    a1.set_ylabel('AO kernel ms per view (mean)')
    a1.set_title(f'cost vs resolution (R = {default:g} x diag, all meshes)', fontsize=9)
    a1.grid(True, which='both', alpha=0.25)
    a1.legend(fontsize=7)
    swept = [m for m in dict.fromkeys(r['mesh'] for r in rows)
             if len({r['radius_frac'] for r in rows if r['mesh'] == m}) > 1]
    styles = ['-', '--', ':', '-.']
    for mesh in swept[:1]:
        for meth in dict.fromkeys(r['method'] for r in rows if r['mesh'] == mesh):
            if meth in ('raytrace',):
                continue
            color, marker = METHOD_STYLE.get(meth, ('0.5', '*'))
            rs = [r for r in rows if r['mesh'] == mesh and r['method'] == meth]
            confs = list(dict.fromkeys(r['config'] for r in rs))
            if meth in SCREEN_METHODS and len(confs) > 1:
                confs = [confs[len(confs) // 2]]  # the middle setting only
            for k, conf in enumerate(confs):
                cr = [r for r in rs if r['config'] == conf]
                fs = sorted({r['radius_frac'] for r in cr})
                if len(fs) < 2:
                    continue
                t = [np.mean([r['time_ms'] for r in cr if r['radius_frac'] == f]) for f in fs]
                a2.plot(fs, t, marker=marker, color=color, ls=styles[k % len(styles)],
                        label=f'{meth} {conf}', ms=4)
        a2.set_title(f'cost vs radius ({mesh})', fontsize=9)
    a2.set_xscale('log')
    a2.set_yscale('log')
    a2.set_xlabel('AO radius R / bounding-box diagonal')
    a2.set_ylabel('time per view, ms')
    a2.grid(True, which='both', alpha=0.25)
    if a2.lines:
        a2.legend(fontsize=6, ncol=2)
    else:
        a2.text(0.5, 0.5, 'one radius only', ha='center', transform=a2.transAxes)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def write_outputs(rows, out_dir, error='rmse', figures=True, prefix='') -> dict:
    """results.json, results.csv, results.md and (with matplotlib) the two figures in
    ``out_dir``; returns {kind: path}."""
    os.makedirs(out_dir, exist_ok=True)
    summary = summarize(rows, error)
    paths = {k: os.path.join(out_dir, f'{prefix}results.{k}') for k in ('json', 'csv', 'md')}
    with open(paths['json'], 'w') as fh:
        json.dump(_clean({'rows': rows, 'summary': summary}), fh, indent=1)
    cols = CSV_FIRST + sorted({k for r in rows for k in r} - set(CSV_FIRST))
    with open(paths['csv'], 'w', newline='') as fh:
        w = csv.DictWriter(fh, cols)
        w.writeheader()
        for r in rows:
            w.writerow({k: ('' if _clean(r.get(k)) is None else r.get(k)) for k in cols})
    with open(paths['md'], 'w') as fh:
        fh.write(markdown(rows, summary, error) + '\n')
    if figures and figures_available():
        paths['pareto'] = os.path.join(out_dir, f'{prefix}bench_pareto.png')
        paths['scaling'] = os.path.join(out_dir, f'{prefix}bench_scaling.png')
        plot_pareto(summary, paths['pareto'], error)
        plot_scaling(rows, paths['scaling'])
    return paths


FIGURES = ('bench_pareto.png', 'bench_scaling.png')
FIGURES_HINT = 'install matplotlib (`pip install ".[plot]"`) to get them'


def figures_available() -> bool:
    """Is matplotlib importable (the figures need it; the tables do not)?"""
    try:
        import matplotlib  # noqa: F401
    except ImportError:
        return False
    return True


def speedup_text(best) -> str:
    """'12.3x faster than ray-traced AO at equal RMSE', or why there is no such ratio."""
    ratio = best.get('speedup_vs_raytrace')
    if ratio is None or not np.isfinite(ratio):
        return 'no speed-up against ray-traced AO (no ray-traced curve to compare with: add ' \
               'raytrace to --methods)'
    return (f"{ratio:.1f}x faster than ray-traced AO at equal RMSE"
            f"{' (extrapolated)' if best['raytrace_extrapolated'] else ''}")


# -- command line --------------------------------------------------------------------------------
QUICK = dict(views=1, methods=['binned', 'formfactor', 'ssao=8,16', 'gtao=2x4,4x8',
                               'raytrace=4,16,64', 'objectspace'],
             resolutions='32,64', size=(64, 64), repeats=1, ref_samples=256)


def add_arguments(p):
    from .cli import _positive_float, _positive_int, _size
    p.add_argument('meshes', nargs='*', metavar='MESH',
                   help='mesh files (default: the built-in demo scene)')
    p.add_argument('--views', type=_positive_int, default=None,
                   help='orbit positions of the default camera per mesh (default 2)')
    p.add_argument('--methods', nargs='+', default=None,
                   help=f'methods, spaces or commas between them (default all: '
                   f'{" ".join(ALL_METHODS)}); NAME=a,b sets its list (resolutions of a voxel '
                   'method, SSAO samples, GTAO SLICESxSTEPS, ray-traced spp)')
    p.add_argument('--resolutions', default=None,
                   help='voxel resolutions (default 64,128,256)')
    p.add_argument('--radii', default='0.1',
                   help='AO radii as fractions of the bounding-box diagonal (default 0.1)')
    p.add_argument('--size', type=_size, default=None, help='WIDTHxHEIGHT (512x512)')
    p.add_argument('--repeats', type=_positive_int, default=None,
                   help='timed runs per configuration after the warm-up; the median is kept '
                   f'(fewer when one run takes over {MAX_CONFIG_S:g} s)')
    g = p.add_mutually_exclusive_group()
    g.add_argument('--ref-samples', type=_positive_int,
                   help='rays per pixel of the converged reference')
    g.add_argument('--ref-se', type=_positive_float,
                   help=f'mean standard error the reference must reach (default '
                   f'{DEFAULT_REF_SE:g})')
    p.add_argument('--cache', help='reference cache folder (default OUT/refcache)')
    p.add_argument('--out', default='bench', help='output folder (default ./bench)')
    p.add_argument('--device', help='OpenCL device (as for render)')
    p.add_argument('--quick', action='store_true',
                   help='a tiny sweep in seconds: 64x64, one view, resolutions 32,64, a few '
                   'methods, a 256-spp reference (explicit flags still win)')
    p.add_argument('--no-figures', action='store_true', help='skip the matplotlib figures')


def run(args) -> int:
    defaults = dict(QUICK) if args.quick else dict(
        views=2, methods=list(DEFAULT_METHODS), resolutions=DEFAULT_RESOLUTIONS,
        size=(512, 512), repeats=3, ref_samples=None)

    def pick(name):  # explicit flags win over --quick
        value = getattr(args, name)
        return defaults[name] if value is None else value
    views, methods, size, repeats = pick('views'), pick('methods'), pick('size'), pick('repeats')
    resolutions = _number_list(pick('resolutions'), int, 'resolutions')
    radii = _number_list(args.radii, float, 'radii')
    if args.ref_se:
        ref_samples, ref_se = None, args.ref_se
    else:
        ref_samples = args.ref_samples or defaults['ref_samples']
        ref_se = None if ref_samples else DEFAULT_REF_SE
    cache = args.cache or os.path.join(args.out, 'refcache')
    figures = not args.no_figures and figures_available()
    if not args.no_figures and not figures:  # said before the sweep, not after it
        print(f'matplotlib is not installed: the figures ({", ".join(FIGURES)}) will be '
              f'skipped; {FIGURES_HINT}')
    t0 = time.perf_counter()
    rows = run_sweep(args.meshes or None, views=views, methods=methods,
                     resolutions=resolutions, radii=radii, size=size, repeats=repeats,
                     ref_samples=ref_samples, ref_se=ref_se, cache_dir=cache,
                     device=args.device)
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
