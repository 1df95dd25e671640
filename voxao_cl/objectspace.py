"""Object-space AO: the project's AO at points of the model itself, not at pixels.

    res = object_space_ao(scene)                        # every surface voxel of the model
    res.visibility, res.points_world, res.normals_world # (N,), (N, 3), (N, 3)
    res = object_space_ao(mesh, points_world, normals_world, radius=0.05)   # your points

Without points, the receivers are the surface voxels (:func:`voxao_cl.bake.surface_voxels`:
the centres of the voxels with a non-zero gradient element, their normals from the
elements), which is what ``voxao bench --methods objectspace`` times against shading the
visible pixels only. With points, any world points with normals are shaded; for a mesh's
vertices :func:`voxao_cl.bake.bake_vertices` is the better call (vertex normals from the
welded faces, buried receivers ray traced).
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from .errors import VoxaoError

#: the voxel method the surface voxels are shaded with unless told (the hybrid's exact near
#: field wants receivers on the true surface, and voxel centres are up to half a voxel off it)
DEFAULT_METHOD = 'binned'


@dataclass
class ObjectSpaceAO:
    """AO at N receivers.

    visibility: (N,) float32 in [0, 1], 1 - occlusion (1 = open sky within the radius).
    points_world: (N, 3) float64 receiver positions, world units. normals_world: (N, 3)
    float64 unit normals. stats: the AO kernel's numbers (``ao_ms`` kernel milliseconds,
    ``voxel_lookups``, ``schedule``, ...) plus ``points``, ``radius_world`` (world units),
    ``method`` and ``wall_ms`` (host milliseconds of the whole call).
    """
    visibility: np.ndarray
    points_world: np.ndarray
    normals_world: np.ndarray
    stats: dict = field(default_factory=dict)


def _scene_for(scene_or_mesh, radius, resolution, device):
    from .mesh import as_mesh
    from .scene import DEFAULT_RESOLUTION, Scene
    if isinstance(scene_or_mesh, Scene):
        res = scene_or_mesh.setup_stats['resolution']
        if resolution is not None and resolution != res:
            raise VoxaoError(f'the scene is voxelized at {res}; drop resolution={resolution} '
                             'or build a new Scene')
        return scene_or_mesh
    mesh = as_mesh(scene_or_mesh)
    return Scene(mesh, resolution=DEFAULT_RESOLUTION if resolution is None else resolution,
                 radius=radius, device=device)


def _receivers(scene, points_world, normals_world):
    from .bake import surface_voxels
    if points_world is None and normals_world is None:
        return surface_voxels(scene.volume)
    if points_world is None or normals_world is None:
        raise VoxaoError('give both points_world and normals_world, or neither (the '
                         'surface voxels)')
    pts = np.asarray(points_world, np.float64).reshape(-1, 3)
    nrm = np.asarray(normals_world, np.float64).reshape(-1, 3)
    if pts.shape != nrm.shape:
        raise VoxaoError(f'points_world {pts.shape} and normals_world {nrm.shape} must have '
                         'the same shape (N, 3)')
    length = np.linalg.norm(nrm, axis=1)
    if not (np.isfinite(pts).all() and np.isfinite(length).all() and (length > 0).all()):
        raise VoxaoError('points and normals must be finite, and every normal non-zero')
    return pts, nrm / length[:, None]


def object_space_ao(scene_or_mesh, points_world=None, normals_world=None, radius=None,
                    method=DEFAULT_METHOD, resolution=None, device=None,
                    **settings) -> ObjectSpaceAO:
    """AO at points of the model, on the scene's voxel grid (no camera, no G-buffer).

    scene_or_mesh: a :class:`~voxao_cl.scene.Scene` (its grid and elements are reused) or
    anything :func:`voxao_cl.mesh.as_mesh` accepts (a Scene is built at ``resolution``
    voxels along the longest axis, default 128, on ``device``).
    points_world, normals_world: (N, 3) receivers, world units, and their normals (any
    length, normalised here); both None: every surface voxel of the model.
    radius: AO radius, world units (default the scene's: 0.1 x the bounding-box diagonal).
    method: a voxel method of the registry ('binned', 'formfactor', 'hybrid').
    settings: other :class:`~voxao_cl.ao.AOSettings` fields (``far_field``, ``skip``,
    ``schedule``: by default the schedule suited to N receivers).
    Returns an :class:`ObjectSpaceAO`.
    """
    from .estimators import VOXEL, get, names
    if get(method).family != VOXEL:
        raise VoxaoError(f'{method!r} works in screen space and cannot shade points; use one '
                         f'of {", ".join(names(VOXEL))}')
    t0 = time.perf_counter()
    scene = _scene_for(scene_or_mesh, radius, resolution, device)
    radius_world = float(scene.radius if radius is None else radius)
    if not (np.isfinite(radius_world) and radius_world > 0):
        raise VoxaoError(f'radius must be a positive length in world units, got {radius}')
    pts, nrm = _receivers(scene, points_world, normals_world)
    chosen = dict(settings, method=method, radius_world=radius_world)
    if chosen.get('schedule', 'auto') == 'auto':
        chosen['schedule'] = scene.with_settings(**chosen).choose_schedule(len(pts))
    est = scene.with_settings(**chosen)
    if len(pts):
        occ = np.asarray(est.occlusion_at(pts, nrm), np.float64)
        stats = dict(est.last_stats)
    else:
        occ, stats = np.zeros(0), dict(ao_ms=0.0, voxel_lookups=0, schedule=chosen['schedule'])
    vis = (1.0 - np.clip(np.nan_to_num(occ, nan=0.0), 0.0, 1.0)).astype(np.float32)
    stats.update(points=len(pts), radius_world=radius_world, method=method,
                 wall_ms=1e3 * (time.perf_counter() - t0))
    return ObjectSpaceAO(vis, pts, nrm, stats)
