"""The time-against-error sweep of ``voxao bench``: every AO method on the same device and
G-buffer, one row per (mesh, view, radius, method, configuration).

Each row holds per-stage times from the OpenCL profiling events (milliseconds; one-off
setup stages once per scene), host overhead (frame wall time minus its kernel times), the
median of ``repeats`` timed runs after a warm-up, the error metrics of
:func:`voxao_cl.metrics.compare` against the converged reference of
:mod:`voxao_cl.refcache`, voxel lookups per second, an estimate of the device memory held
(:mod:`voxao_cl.memory_model`) and the device name. Method names: see ``voxao bench --help``
(:mod:`voxao_cl.bench`).
"""
from __future__ import annotations

import os
import statistics
import time

import numpy as np

from . import estimators
from .errors import VoxaoError
from .memory_model import bvh_bytes, frame_bytes, volume_bytes
from .refcache import DEFAULT_REF_SE, cached_reference, mesh_hash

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
#: the ray-traced configurations' seed (the reference uses 0)
RAYTRACE_SEED = 1
WARMUP_SIZE = 32
#: after one timed run longer than this (seconds), further repeats are skipped
MAX_CONFIG_S = 5.0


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


def view_cameras(mesh, views, width, height):
    """``views`` orbit positions (equal angles about the up axis) of the default camera."""
    from .camera import Camera
    base = Camera.default_for_bounds(mesh.bounds, width, height)
    return [(360.0 * k / views, base.orbit(360.0 * k / views)) for k in range(views)]


def _small(camera, size=WARMUP_SIZE):
    from .camera import Camera
    return Camera(camera.eye, camera.target, camera.up, camera.fov_deg, size, size)


# -- timing helpers ----------------------------------------------------------------------------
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


def timed_calls(call, repeats, max_s=MAX_CONFIG_S, key='wall_ms'):
    """:func:`timed` over ``call()``, each result's ``stats[key]`` set to its wall time (ms)."""
    def one():
        t0 = time.perf_counter()
        res = call()
        res.stats[key] = 1e3 * (time.perf_counter() - t0)
        return res
    return timed(one, repeats, max_s)


def _median(values):
    values = [v for v in values if v is not None and np.isfinite(v)]
    return float(statistics.median(values)) if values else float('nan')


# -- the sweep ----------------------------------------------------------------------------------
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


def _load_meshes(meshes):
    """Mesh objects, named after their files; None: the built-in demo scene."""
    from .mesh import as_mesh, load_mesh
    from .shapes import demo_scene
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
    return loaded


def run_sweep(meshes=None, views=2, methods=DEFAULT_METHODS, resolutions=DEFAULT_RESOLUTIONS,
              radii=DEFAULT_RADII, size=(512, 512), repeats=3, ref_samples=None,
              ref_se=DEFAULT_REF_SE, cache_dir='refcache', device=None, log=print,
              max_config_s=MAX_CONFIG_S) -> list:
    """Measure every configuration; returns one dict per (mesh, view, radius, method, config).

    meshes: paths, :class:`~voxao_cl.mesh.Mesh` objects or None (the built-in demo scene).
    methods: names (see :mod:`voxao_cl.bench`) or a dict {name: params or None}.
    radii: AO radii as fractions of the bounding-box diagonal. size: (width, height).
    The reference: ``ref_se`` (mean standard error to reach, budget 32768 spp) or, when
    ``ref_se`` is None, ``ref_samples`` rays per pixel. ``log``: called with one progress
    line per configuration (None: silent).
    """
    from .runtime import get_runtime
    log = log or (lambda *a, **k: None)
    if ref_se is None and not ref_samples:
        raise VoxaoError('give the reference quality: ref_se or ref_samples')
    methods = parse_methods(list(methods)) if not isinstance(methods, dict) else methods
    resolutions = [int(r) for r in resolutions]
    radii = [float(r) for r in radii]
    rt = get_runtime(device)
    loaded = _load_meshes(meshes)
    plan = _plan(methods, resolutions)
    total = _count(plan, views, radii) * len(loaded)
    state = {'done': 0, 'total': total}
    rows = []
    for mesh in loaded:
        sweep = MeshSweep(mesh, rt, views, radii, size, log, state)
        sweep.prepare(cache_dir, ref_samples, ref_se)
        sweep.voxel_rows(plan, repeats, max_config_s)
        sweep.image_rows(plan, repeats, max_config_s)
        rows += sweep.rows
    return rows


class MeshSweep:
    """The rows of one mesh: its BVH, views, G-buffers and references, shared by every
    configuration measured on it."""

    def __init__(self, mesh, rt, views, radii, size, log, state):
        from .bvh import BVH
        self.mesh, self.rt, self.radii, self.log, self.state = mesh, rt, radii, log, state
        self.diag = mesh.diagonal
        self.digest = mesh_hash(mesh)
        t0 = time.perf_counter()
        self.bvh = BVH(mesh)
        self.bvh_ms = 1e3 * (time.perf_counter() - t0)
        self.cams = view_cameras(mesh, views, *size)
        self.base = dict(mesh=mesh.name, mesh_hash=self.digest[:12],
                         triangles=int(len(mesh.faces)), width=size[0], height=size[1],
                         device=rt.name, platform=rt.properties['platform'],
                         device_type=rt.properties['type'])
        self.ctx = {}
        self.rows = []

    def prepare(self, cache_dir, ref_samples, ref_se):
        """G-buffers and converged references, once per view and radius."""
        from .gbuffer import render_gbuffer
        for v, (_, cam) in enumerate(self.cams):
            gb = render_gbuffer(self.bvh, cam, runtime=self.rt)
            for frac in self.radii:
                V, se, info = cached_reference(cache_dir, self.mesh.name, self.digest, self.bvh,
                                               cam, frac * self.diag, gb, ref_samples, ref_se,
                                               self.rt, self.log)
                self.ctx[v, frac] = dict(gb=gb, V=V, se=se, info=info)

    def emit(self, row, v, frac, vis=None):
        """Complete a row (mesh, view, radius; errors when ``vis`` is given), keep it, log it."""
        row = {**self.base, 'view': v, 'view_angle': self.cams[v][0] if v is not None else None,
               'radius_frac': frac, 'radius_world': frac * self.diag, **row}
        if vis is not None:
            from .metrics import compare
            c = self.ctx[v, frac]
            row.update(compare(vis, c['V'], c['se'], require_overlap=False))
            row.update(c['info'])
        self.rows.append(row)
        self.state['done'] += 1
        err = f", RMSE {row['rmse']:.4f}" if 'rmse' in row else ''
        extra = f", ratio {row['cost_ratio']:.1f}x visible" if 'cost_ratio' in row else ''
        where = f'view {v}' if v is not None else 'all views'
        self.log(f"[{self.state['done']}/{self.state['total']}] {self.mesh.name} {where} "
                 f"R={frac:g} {row['method']} {row['config']}: {row['time_ms']:.1f} ms"
                 f"{err}{extra}", flush=True)
        return row

    def voxel_rows(self, plan, repeats, max_config_s):
        """The voxel methods and object space, one Scene per resolution."""
        from .scene import Scene
        voxel = [(n, p) for n, p in plan if n in VOXEL_METHODS]
        objectspace = dict(plan).get('objectspace', ())
        for res in sorted({r for n, p in plan if n in VOXEL_METHODS or n == 'objectspace'
                           for r in p}):
            scene = Scene(self.mesh, resolution=res, radius=max(self.radii) * self.diag,
                          device=self.rt)
            setup_row = _setup_row(scene, res, self.bvh_ms)
            visible_ao = {}
            for name, params in voxel:
                if res in params:
                    self._voxel_method(scene, name, setup_row, visible_ao, repeats,
                                       max_config_s)
            if res in objectspace:
                for frac in self.radii:
                    self._objectspace(scene, frac, setup_row, visible_ao.get(frac), repeats,
                                      max_config_s)
            del scene

    def _voxel_method(self, scene, name, setup_row, visible_ao, repeats, max_config_s):
        for v, (_, cam) in enumerate(self.cams):
            for frac in self.radii:
                row = voxel_config(scene, name, cam, frac * self.diag, repeats, max_config_s,
                                   self.ctx[v, frac]['gb'], self.bvh)
                row.update(setup_row)
                row = self.emit(row, v, frac, row.pop('_vis'))
                if name == 'binned':
                    visible_ao.setdefault(frac, []).append(row)

    def _objectspace(self, scene, frac, setup_row, vis_rows, repeats, max_config_s):
        """Every surface voxel, against shading the visible pixels only (binned)."""
        row = objectspace_config(scene, frac * self.diag, repeats, max_config_s)
        row.update(setup_row)
        vis_rows = vis_rows or [
            voxel_config(scene, 'binned', cam, frac * self.diag, 1, max_config_s,
                         self.ctx[v, frac]['gb'], self.bvh) for v, (_, cam) in enumerate(self.cams)]
        vis_ms = float(np.mean([r['ao_ms'] for r in vis_rows]))
        vis_px = float(np.mean([r['pixels_shaded'] for r in vis_rows]))
        row.update(visible_ao_ms=vis_ms, visible_pixels=vis_px,
                   cost_ratio=row['ao_ms'] / max(vis_ms, 1e-9),
                   point_ratio=row['points'] / max(vis_px, 1))
        self.emit(row, None, frac)

    def image_rows(self, plan, repeats, max_config_s):
        """The screen-space methods and the ray tracer on the shared G-buffers."""
        for name, params in plan:
            if name not in SCREEN_METHODS + ('raytrace',):
                continue
            for p in params:
                for v, _ in enumerate(self.cams):
                    for frac in self.radii:
                        gb = self.ctx[v, frac]['gb']
                        config = screen_config if name in SCREEN_METHODS else raytrace_config
                        row = config(name, p, gb, self.bvh, frac * self.diag, self.rt, repeats,
                                     max_config_s)
                        row['bvh_ms'] = self.bvh_ms
                        self.emit(row, v, frac, row.pop('_vis'))


def _setup_row(scene, res, bvh_ms):
    """The one-off stages of a Scene at resolution ``res`` (milliseconds)."""
    setup = scene.setup_stats
    return dict(resolution=res, grid_dims='x'.join(map(str, setup['grid_dims'])),
                voxelize_ms=setup['voxelize_wall_ms'],
                voxelize_kernel_ms=setup.get('voxelize_surface_ms', 0.0)
                + setup.get('voxelize_fill_ms', 0.0),
                normals_ms=setup['normals_ms'], normals_wall_ms=setup['normals_wall_ms'],
                bvh_ms=bvh_ms, surface_elements=setup['surface_elements'],
                storage=setup['storage'])


# -- one configuration --------------------------------------------------------------------------
def voxel_config(scene, name, cam, radius_world, repeats, max_config_s, gb, bvh):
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
    mem = volume_bytes(scene, skip) + bvh_bytes(bvh) + frame_bytes(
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




def objectspace_config(scene, radius_world, repeats, max_config_s):
    """Object-space AO (:func:`voxao_cl.objectspace.object_space_ao`) at every surface voxel,
    binned: a warm-up on 64 of them with the schedule of all, then timed runs."""
    from .bake import surface_voxels
    from .objectspace import object_space_ao
    settings = dict(VOXEL_METHODS['binned'])
    pts, nrm = surface_voxels(scene.volume)
    settings['schedule'] = scene.with_settings(**settings, radius_world=radius_world) \
        .choose_schedule(len(pts))
    object_space_ao(scene, pts[:64], nrm[:64], radius_world, **settings)  # warm-up

    def one():
        t0 = time.perf_counter()
        stats = object_space_ao(scene, pts, nrm, radius_world, **settings).stats
        return dict(stats, wall_ms=1e3 * (time.perf_counter() - t0))
    runs = timed(one, repeats, max_config_s)
    ao = _median([r['ao_ms'] for r in runs])
    n = len(pts)
    mem = volume_bytes(scene, True) + n * (16 + 16 + 4 + 16)
    return dict(method='objectspace', config=f"N={scene.setup_stats['resolution']}",
                params='', repeats=len(runs), time_ms=ao, ao_ms=ao,
                frame_ms=_median([r['wall_ms'] for r in runs]),
                host_ms=_median([r['wall_ms'] - r['ao_ms'] for r in runs]), points=n,
                pyramid_ms=scene.volume.pyramid.build_ms,
                voxel_lookups=runs[-1]['voxel_lookups'],
                mlookups_per_s=runs[-1]['voxel_lookups'] / max(ao * 1e-3, 1e-12) / 1e6,
                mem_bytes_est=mem)


def _gbuffer_bytes(gb, bvh):
    return bvh_bytes(bvh) + gb.camera.width * gb.camera.height * 40


def screen_config(name, p, gb, bvh, radius_world, rt, repeats, max_config_s):
    """A screen-space method of the registry with sweep parameter ``p`` on the G-buffer."""
    pixels = gb.camera.width * gb.camera.height
    entry = estimators.get(name)
    options = entry.sweep_options(p)
    runner, config = entry.resolve()(runtime=rt, **options), entry.sweep_label.format(**options)
    runner.run(gb, radius_world)  # warm-up

    runs = timed_calls(lambda: runner.run(gb, radius_world), repeats, max_config_s)
    ao = _median([r.stats['ao_ms'] for r in runs])
    gbuf = float(gb.stats.get('gbuffer_ms', float('nan')))
    wall = _median([r.stats['wall_ms'] for r in runs])
    return dict(method=name, config=config, params=str(p), repeats=len(runs), time_ms=ao,
                ao_ms=ao, gbuffer_ms=gbuf, frame_ms=wall + gbuf,
                host_ms=_median([r.stats['wall_ms'] - r.stats['ao_ms'] for r in runs]),
                pixels_shaded=int(gb.mask.sum()),
                mem_bytes_est=_gbuffer_bytes(gb, bvh) + pixels * (16 + 16 + 4),
                _vis=runs[-1].visibility)


def raytrace_config(name, p, gb, bvh, radius_world, rt, repeats, max_config_s):
    """The reference renderer at ``p`` rays per pixel (seed RAYTRACE_SEED) on the G-buffer."""
    from .reference import PER_ITEM, reference_points, reference_ao
    spp = int(p)
    fg = int(gb.mask.sum())
    if not getattr(rt, '_bench_rt_warm', False):  # builds the kernel once
        reference_points(bvh, gb.pos_world[gb.mask][:64], gb.normal_world[gb.mask][:64],
                         radius=radius_world, samples=PER_ITEM, runtime=rt)
        rt._bench_rt_warm = True

    runs = timed_calls(lambda: reference_ao(bvh, gb.camera, radius=radius_world, samples=spp,
                                            seed=RAYTRACE_SEED, runtime=rt, gbuffer=gb,
                                            progress=False),
                       repeats, max_config_s, key='call_ms')
    ms = _median([r.stats['ms'] for r in runs])
    gbuf = float(gb.stats.get('gbuffer_ms', float('nan')))
    call = _median([r.stats['call_ms'] for r in runs])
    return dict(method='raytrace', config=f'{spp} spp', params=str(spp), repeats=len(runs),
                time_ms=ms, ao_ms=ms, gbuffer_ms=gbuf, frame_ms=call + gbuf,
                host_ms=_median([r.stats['call_ms'] - r.stats['ms'] for r in runs]),
                pixels_shaded=fg, rays_per_s=runs[-1].stats['rays_per_s'],
                mem_bytes_est=_gbuffer_bytes(gb, bvh) + fg * (16 + 16) + 4 * min(
                    fg * -(-spp // PER_ITEM), 1 << 21),
                _vis=runs[-1].visibility)
