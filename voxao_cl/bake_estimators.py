"""Estimators for bakes: occlusion at arbitrary surface points for a method name.

An estimator is a function ``occlusion(points_world (N, 3), normals_world (N, 3)) -> (N,)
occlusion in [0, 1]``. :func:`make_estimator` builds one over a Scene's voxels (any voxel
method of the registry; the hybrid with its buried receivers ray traced, see
:func:`buried_receivers`) or over the mesh's BVH by ray tracing ('reference').
"""
from __future__ import annotations

import time

import numpy as np

from .errors import VoxaoError
from .mesh import as_mesh

REFERENCE = 'reference'
#: rays per point of a reference bake unless told
DEFAULT_SAMPLES = 256
#: rays per buried receiver (traced over the whole radius, see buried_receivers)
BURIED_SAMPLES = 256
#: the buried test looks along the normal from here (voxels: past the receiver's own band)
BURIED_START_VOX = 1.5
#: ... out to the hybrid's near reach, or this far for the other voxel methods
BURIED_REACH_VOX = 4.0
#: tilted probe directions of the buried test, their angle from the normal and first step
BURIED_TILTS = 6
BURIED_TILT_DEG = 45.0
BURIED_TILT_START_VOX = 2.5
#: seed offset of the buried receivers' rays from the bake's seed
BURIED_SEED_OFFSET = 0x5EED


def make_estimator(mesh_or_scene, method='hybrid', radius=None, resolution=None, samples=None,
                   seed=0, device=None, points=0, buried_samples=None, **settings):
    """(occlusion function, info dict) for a method name.

    mesh_or_scene: a :class:`~voxao_cl.scene.Scene` (its grid, BVH and radius are reused) or
    anything :func:`voxao_cl.mesh.as_mesh` accepts. method: 'reference' (ray traced,
    ``samples`` rays per point, ``seed``), or a voxel method of :class:`~voxao_cl.ao.AOSettings`
    (``resolution`` voxels along the longest axis, other ``settings`` as for ``Scene``).
    points: how many receivers will be asked (picks the voxel schedule). buried_samples:
    rays per receiver traced over the whole radius where the voxels cannot see (see
    :func:`buried_receivers`; default BURIED_SAMPLES for the hybrid, 0 = off, the voxel
    estimate everywhere).
    The function maps (points_world (N, 3), normals_world (N, 3)) to occlusion (N,) float32.
    """
    from .scene import Scene
    scene = mesh_or_scene if isinstance(mesh_or_scene, Scene) else None
    mesh = scene.mesh if scene is not None else as_mesh(mesh_or_scene)
    if radius is None:
        radius = scene.radius if scene is not None else 0.1 * mesh.diagonal
    info = dict(method=method, radius_world=float(radius))
    if method == REFERENCE:
        _check_reference_options(settings, resolution, buried_samples)
        # a scene's receive-only objects cast nothing: its casting faces are the occluders
        return _reference_estimator(scene.casting_bvh if scene is not None else mesh, radius,
                                    DEFAULT_SAMPLES if samples is None else samples, seed,
                                    device if scene is None else scene.runtime, info)
    _check_voxel_method(method, samples)
    t0 = time.perf_counter()
    scene = _voxel_scene(scene, mesh, method, radius, resolution, device, settings)
    info['setup_ms'] = 1e3 * (time.perf_counter() - t0)
    est = _voxel_estimator(scene, method, radius, points, settings)
    info.update(resolution=int(scene.setup_stats['resolution']),
                grid_dims=list(scene.setup_stats['grid_dims']), device=scene.runtime.name,
                ao_ms=0.0)
    buried_samples = _check_buried_samples(method, buried_samples)
    traced = None
    # rays over the whole radius (the hybrid's default on coarse meshes) ask no voxel, so no
    # receiver is buried from them
    if buried_samples and not (method == 'hybrid' and est.covers_radius):
        # seeded apart from a reference bake at the same seed, so checks stay independent
        traced, _ = _reference_estimator(scene.casting_bvh, radius, buried_samples,
                                         seed + BURIED_SEED_OFFSET, scene.runtime, {})
        info.update(buried=0, buried_samples=int(buried_samples), buried_ms=0.0)
    reach_vox = est.near_radius_vox if method == 'hybrid' else BURIED_REACH_VOX
    return _voxel_occlusion(scene, est, traced, reach_vox, info), info


def _check_reference_options(settings, resolution, buried_samples):
    if settings or resolution is not None or buried_samples is not None:
        unknown = sorted(settings) + (['resolution'] if resolution is not None else []) \
            + (['buried_samples'] if buried_samples is not None else [])
        raise VoxaoError(f"the reference method takes samples and seed, not "
                         f"{', '.join(unknown)}")


def _check_voxel_method(method, samples):
    if samples is not None:
        raise VoxaoError(f'samples are for the reference method; {method!r} takes a '
                         'resolution')
    from .estimators import VOXEL, get, names
    if get(method).family != VOXEL:  # screen-space methods shade a G-buffer, not points
        raise VoxaoError(f'{method!r} works in screen space and cannot shade points; bake '
                         f'with one of {", ".join(names(VOXEL) + (REFERENCE,))}')


def _voxel_scene(scene, mesh, method, radius, resolution, device, settings):
    """The given Scene (its resolution checked), or a new one of ``mesh``."""
    from .scene import DEFAULT_RESOLUTION, Scene
    if scene is None:
        return Scene(mesh, resolution=DEFAULT_RESOLUTION if resolution is None else resolution,
                     radius=radius, device=device, method=method, **settings)
    if resolution is not None and resolution != scene.setup_stats['resolution']:
        raise VoxaoError(f"the scene is voxelized at {scene.setup_stats['resolution']}; "
                         f'drop resolution={resolution} or build a new Scene')
    return scene


def _voxel_estimator(scene, method, radius, points, settings):
    """The scene's estimator for ``method`` and ``settings``, built once. Without a schedule
    in ``settings`` it takes the one chosen for all ``points`` receivers of the bake, so
    every chunk runs the same kernel (a per-chunk choice could switch on the last chunk)."""
    est = scene.with_settings(radius_world=float(radius), method=method, **settings)
    if not settings.get('schedule'):
        est.settings = est.settings.replace(schedule=est.choose_schedule(points))
    return est


def _check_buried_samples(method, buried_samples):
    """The rays per buried receiver: the method's default, or the checked given number."""
    if buried_samples is None:
        return BURIED_SAMPLES if method == 'hybrid' else 0
    if isinstance(buried_samples, bool) or not isinstance(buried_samples, (int, np.integer)) \
            or buried_samples < 0:
        raise VoxaoError(f'buried_samples must be a whole number of rays >= 0 (0 = off), got '
                         f'{buried_samples!r}')
    return buried_samples


def _voxel_occlusion(scene, est, traced, reach_vox, info):
    """The occlusion function of a voxel estimate: ``est`` where the voxels see the
    receiver, ``traced`` (when given) for the buried ones; timings added to ``info``."""
    def occlusion(points_world, normals_world):
        occ = np.zeros(len(points_world), np.float32)
        buried = (buried_receivers(scene.grid, points_world, normals_world, reach_vox)
                  if traced is not None else np.zeros(len(occ), bool))
        if not buried.all():
            occ[~buried] = est.occlusion_at(points_world[~buried], normals_world[~buried])
            info['ao_ms'] += est.last_stats['ao_ms']
        if buried.any():
            t0 = time.perf_counter()
            occ[buried] = traced(points_world[buried], normals_world[buried])
            info['buried'] += int(buried.sum())
            info['buried_ms'] += 1e3 * (time.perf_counter() - t0)
        return occ
    occlusion.scene = scene
    return occlusion


def buried_receivers(grid, points_world, normals_world, reach_vox) -> np.ndarray:
    """(N,) bool: receivers that meet a solid voxel beyond their own surface band within
    ``reach_vox`` voxels: along the normal from 1.5 voxels, and along BURIED_TILTS directions
    BURIED_TILT_DEG from it (the median angle of cosine-weighted rays) from 2.5 voxels (where
    such a ray has cleared the conservative band of a flat surface).

    Such a receiver sits inside or under another part (a spout inside the body, eyes set into
    a head), in a slit or tube narrower than a few voxels, or in a tight crease. The voxel far
    field is wrong there: the solid fill has no elements inside it, so a buried receiver sees
    open sky (measured: teapot and suzanne vertices with reference V 0.0-0.2 baked as 1.0),
    and a voxel or two of conservative fill decides how much of a narrow gap is open. Their
    whole radius is traced instead.
    """
    p = np.asarray(points_world, np.float64)
    n = np.asarray(normals_world, np.float64)
    n = n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)
    dirs, starts = [n], [BURIED_START_VOX]
    if BURIED_TILTS:
        helper = np.where(np.abs(n[:, :1]) < 0.9, [[1.0, 0.0, 0.0]], [[0.0, 1.0, 0.0]])
        t = np.cross(n, helper)
        t /= np.linalg.norm(t, axis=1, keepdims=True)
        b = np.cross(n, t)
        tilt = np.radians(BURIED_TILT_DEG)
        for phi in 2 * np.pi * np.arange(BURIED_TILTS) / BURIED_TILTS:
            dirs.append(np.cos(tilt) * n + np.sin(tilt) * (np.cos(phi) * t + np.sin(phi) * b))
            starts.append(BURIED_TILT_START_VOX)
    out = np.zeros(len(p), bool)
    for d, start in zip(dirs, starts):
        for k in np.arange(start, reach_vox + 1e-9, 0.5):
            out |= grid.occupied(p + d * (k * grid.voxel_size))
    return out


def _reference_estimator(bvh_or_mesh, radius, samples, seed, device, info):
    from .bvh import TRACE_LEAF_SIZE, as_bvh
    from .reference import reference_points
    bvh = as_bvh(bvh_or_mesh, leaf_size=TRACE_LEAF_SIZE)  # it only traces reference rays
    info.update(samples=int(samples), seed=int(seed), rays=0, max_se=0.0)

    def occlusion(points_world, normals_world):
        res = reference_points(bvh, points_world, normals_world, radius=radius,
                               samples=samples, seed=seed, runtime=device)
        info['rays'] += res.stats['rays']
        info['max_se'] = max(info['max_se'], res.stats['max_se'])
        return 1.0 - res.visibility
    return occlusion, info
