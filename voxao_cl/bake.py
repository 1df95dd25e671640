"""Baking AO onto meshes: visibility per vertex and AO texture maps (object space).

    vis = bake_vertices(mesh)                    # (V,) float32, hybrid method
    ref = bake_vertices(mesh, method='reference', samples=1024)   # the check
    mesh, uv = textured_mesh('spot.obj')         # UVs from the file (or unwrap=True)
    tex = bake_texture(mesh, uv=uv, size=1024)   # (size, size) float32, NaN off the charts

Both bakes evaluate the project's AO definition (cosine-weighted, radius R; see
:mod:`voxao_cl.reference`) at surface points with a normal, through one *estimator*: a
function ``occlusion(points_world (N, 3), normals_world (N, 3)) -> (N,) occlusion in [0, 1]``.
:func:`make_estimator` builds it for a method name ('hybrid', the default, 'binned',
'formfactor' or any other method the :class:`~voxao_cl.scene.Scene` knows; 'reference' for
ray tracing); pass your own as ``estimator=`` to bake with anything else.

Receivers:

* vertices: the vertex itself (it lies on the true surface) with the area-weighted normal of
  its faces, computed over vertices welded by position (so UV seams do not split a normal);
  the hybrid evaluates it on the true surface, 'binned' and 'formfactor' lift it off its
  voxel band (cl/ao.cl), the ray tracer offsets the origin by 1e-5 diagonals along the
  normal;
* texels: the point of the triangle the texel centre falls in (barycentric, from the UV
  charts), with that triangle's geometric normal: the texel lies on the face's plane, so no
  ray of its hemisphere starts below its own face;
* buried receivers (the hybrid; see :func:`buried_receivers`): those with solid voxels in
  front of them within the near field's reach are ray traced over the whole radius.

Robustness: a vertex whose face normals cancel (two-sided sheets, folds) takes the normal of
its largest face; one with only degenerate faces points away from the mesh centre; a vertex
no face uses gets visibility 1. Each case is counted in the stats, as are open (boundary) and
non-manifold edges and degenerate faces.
"""
from __future__ import annotations

import os
import sys
import time

import numpy as np

from .constants import MIN_ELEMENT_AREA
from .errors import VoxaoError
from .mesh import Mesh, as_mesh

REFERENCE = 'reference'
#: rays per point of a reference bake unless told
DEFAULT_SAMPLES = 256
#: points per estimator call (the progress bar advances per chunk)
CHUNK_POINTS = 1 << 16
#: points above which the progress bar shows by default (on a terminal)
PROGRESS_MIN_POINTS = 1 << 17
#: a vertex normal shorter than this fraction of its faces' summed areas has cancelled
CANCEL_FRACTION = 1e-6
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


# -- receivers ---------------------------------------------------------------------------------
def weld_vertices(vertices) -> np.ndarray:
    """(V,) int64 id of each vertex's position class (equal coordinates, equal id)."""
    _, inverse = np.unique(np.asarray(vertices, np.float64), axis=0, return_inverse=True)
    return inverse.reshape(-1)


def vertex_normals(mesh) -> tuple:
    """(normals (V, 3) float64 unit, stats dict, used (V,) bool): area-weighted normals.

    The sum of the (unnormalised) cross products of a vertex's faces, over vertices welded
    by position. Fallbacks, counted in the stats: ``normal_cancelled`` (the sum vanished:
    the largest face's normal), ``normal_missing`` (only degenerate faces: away from the
    centre of the mesh); ``unreferenced`` vertices get (0, 0, 1) and no AO.
    """
    mesh = as_mesh(mesh)
    v, f = mesh.vertices, mesh.faces
    weld = weld_vertices(v)
    n_weld = int(weld.max()) + 1
    wf = weld[f]                                                    # (F, 3) welded corners
    cross = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    area2 = np.linalg.norm(cross, axis=1)
    degenerate = area2 <= 1e-12 * mesh.diagonal ** 2
    corners = wf.ravel()
    sums = np.stack([np.bincount(corners, np.repeat(cross[:, k], 3), n_weld)
                     for k in range(3)], axis=1)
    total = np.bincount(corners, np.repeat(area2, 3), n_weld)
    used = np.bincount(corners, minlength=n_weld) > 0
    length = np.linalg.norm(sums, axis=1)
    ok = used & (total > 0) & (length > CANCEL_FRACTION * total)
    normals = np.zeros((n_weld, 3))
    normals[ok] = sums[ok] / length[ok, None]

    cancelled = used & ~ok & (total > 0)
    if cancelled.any():  # the largest incident face decides
        order = np.lexsort((np.repeat(area2, 3), corners))         # by vertex, then area
        last = np.r_[corners[order][1:] != corners[order][:-1], True]
        best_face = order[last] // 3
        best_vertex = corners[order][last]
        pick = cancelled[best_vertex]
        unit = cross[best_face[pick]] / area2[best_face[pick], None]
        normals[best_vertex[pick]] = unit
    missing = used & (total <= 0)
    if missing.any():  # only degenerate faces: point away from the mesh centre
        centre = mesh.bounds.mean(axis=0)
        away = mesh.vertices[_first_of_class(weld, n_weld)[missing]] - centre
        away_len = np.linalg.norm(away, axis=1, keepdims=True)
        away = np.where(away_len > 0, away / np.where(away_len > 0, away_len, 1), [0, 0, 1])
        normals[missing] = away
    normals[~used] = (0.0, 0.0, 1.0)
    stats = dict(vertices=len(v), welded_vertices=n_weld,
                 unreferenced=int((~used[weld]).sum()),
                 normal_cancelled=int(cancelled[weld].sum()),
                 normal_missing=int(missing[weld].sum()),
                 degenerate_faces=int(degenerate.sum()), **edge_stats(wf))
    return normals[weld], stats, used[weld]


def _first_of_class(weld, n_weld):
    first = np.full(n_weld, -1, np.int64)
    first[weld[::-1]] = np.arange(len(weld))[::-1]
    return first


def edge_stats(welded_faces) -> dict:
    """Counts of open (boundary: one face) and non-manifold (three or more faces) edges of
    faces (F, 3) given in welded vertex ids."""
    e = np.sort(welded_faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)
    e = e[e[:, 0] != e[:, 1]]                                      # collapsed edges
    _, counts = np.unique(e, axis=0, return_counts=True)
    return dict(boundary_edges=int((counts == 1).sum()),
                nonmanifold_edges=int((counts > 2).sum()))


def surface_voxels(volume):
    """World centres (N, 3) and unit normals (N, 3) of the voxels with a non-zero gradient
    element (object-space AO on the voxel surface itself, as ``voxao bench`` measures it)."""
    el = volume.elements_host[..., :3].astype(np.float32)
    area = np.abs(el).sum(axis=-1)
    k, j, i = np.nonzero(area >= MIN_ELEMENT_AREA)
    pts = volume.grid.voxel_to_world(np.stack([i, j, k], axis=1) + 0.5)
    nrm = el[k, j, i].astype(np.float64)
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    return pts, nrm


# -- estimators --------------------------------------------------------------------------------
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
    from .scene import DEFAULT_RESOLUTION, Scene
    scene = mesh_or_scene if isinstance(mesh_or_scene, Scene) else None
    mesh = scene.mesh if scene is not None else as_mesh(mesh_or_scene)
    if radius is None:
        radius = scene.radius if scene is not None else 0.1 * mesh.diagonal
    info = dict(method=method, radius_world=float(radius))
    if method == REFERENCE:
        if settings or resolution is not None or buried_samples is not None:
            unknown = sorted(settings) + (['resolution'] if resolution is not None else []) \
                + (['buried_samples'] if buried_samples is not None else [])
            raise VoxaoError(f"the reference method takes samples and seed, not "
                             f"{', '.join(unknown)}")
        return _reference_estimator(scene.bvh if scene is not None else mesh, radius,
                                    DEFAULT_SAMPLES if samples is None else samples, seed,
                                    device if scene is None else scene.runtime, info)
    if samples is not None:
        raise VoxaoError(f'samples are for the reference method; {method!r} takes a '
                         'resolution')
    from .estimators import VOXEL, get, names
    if get(method).family != VOXEL:  # screen-space methods shade a G-buffer, not points
        raise VoxaoError(f'{method!r} works in screen space and cannot shade points; bake '
                         f'with one of {", ".join(names(VOXEL) + (REFERENCE,))}')
    t0 = time.perf_counter()
    if scene is None:
        scene = Scene(mesh, resolution=DEFAULT_RESOLUTION if resolution is None else resolution,
                      radius=radius, device=device, method=method, **settings)
    elif resolution is not None and resolution != scene.setup_stats['resolution']:
        raise VoxaoError(f"the scene is voxelized at {scene.setup_stats['resolution']}; "
                         f'drop resolution={resolution} or build a new Scene')
    info['setup_ms'] = 1e3 * (time.perf_counter() - t0)
    est = scene.with_settings(radius_world=float(radius), method=method, **settings)
    est = scene.with_settings(radius_world=float(radius), method=method,
                              schedule=settings.get('schedule') or est.choose_schedule(points),
                              **{k: v for k, v in settings.items() if k != 'schedule'})
    info.update(resolution=int(scene.setup_stats['resolution']),
                grid_dims=list(scene.setup_stats['grid_dims']), device=scene.runtime.name,
                ao_ms=0.0)
    if buried_samples is None:
        buried_samples = BURIED_SAMPLES if method == 'hybrid' else 0
    if isinstance(buried_samples, bool) or not isinstance(buried_samples, (int, np.integer)) \
            or buried_samples < 0:
        raise VoxaoError(f'buried_samples must be a whole number of rays >= 0 (0 = off), got '
                         f'{buried_samples!r}')
    traced = None
    if buried_samples:
        # seeded apart from a reference bake at the same seed, so checks stay independent
        traced, _ = _reference_estimator(scene.bvh, radius, buried_samples,
                                         seed + BURIED_SEED_OFFSET, scene.runtime, {})
        info.update(buried=0, buried_samples=int(buried_samples), buried_ms=0.0)
    reach_vox = float(est.settings.near_radius_vox) if method == 'hybrid' else BURIED_REACH_VOX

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
    return occlusion, info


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
    from .bvh import as_bvh
    from .reference import reference_points
    bvh = as_bvh(bvh_or_mesh)
    info.update(samples=int(samples), seed=int(seed), rays=0, max_se=0.0)

    def occlusion(points_world, normals_world):
        res = reference_points(bvh, points_world, normals_world, radius=radius,
                               samples=samples, seed=seed, runtime=device)
        info['rays'] += res.stats['rays']
        info['max_se'] = max(info['max_se'], res.stats['max_se'])
        return 1.0 - res.visibility
    return occlusion, info


def _evaluate(estimator, points, normals, progress, label):
    """Visibility (N,) float32 = 1 - clip(occlusion), chunk by chunk (progress bar), the
    points taken in Morton order."""
    from .bvh import morton_codes
    n = len(points)
    out = np.ones(n, np.float32)
    if n == 0:
        return out
    # neighbours in space, neighbours in the work list: 20% faster voxel AO on the bunny
    # than the file's vertex order (2x faster than a random one)
    order = np.argsort(morton_codes(points, points.min(axis=0), points.max(axis=0)),
                       kind='stable')
    points, normals = points[order], normals[order]
    chunks = range(0, n, CHUNK_POINTS)
    if progress is None:
        progress = sys.stderr.isatty() and n >= PROGRESS_MIN_POINTS
    bar = None
    if progress and n:
        from tqdm import tqdm
        bar = tqdm(total=n, unit='pt', unit_scale=True, desc=label, leave=False,
                   dynamic_ncols=True)
    try:
        for k0 in chunks:
            k1 = min(n, k0 + CHUNK_POINTS)
            occ = np.asarray(estimator(points[k0:k1], normals[k0:k1]), np.float64)
            if occ.shape != (k1 - k0,):
                raise VoxaoError(f'the estimator returned shape {occ.shape} for '
                                 f'{k1 - k0} points; it must return one occlusion per point')
            out[k0:k1] = 1.0 - np.clip(np.nan_to_num(occ, nan=0.0), 0.0, 1.0)
            if bar is not None:
                bar.update(k1 - k0)
    finally:
        if bar is not None:
            bar.close()
    result = np.empty(n, np.float32)
    result[order] = out
    return result


def _setup(mesh, method, radius, resolution, samples, seed, device, estimator, points,
           settings):
    from .scene import Scene
    scene = mesh if isinstance(mesh, Scene) else None
    base = scene.mesh if scene is not None else as_mesh(mesh)
    if estimator is not None:
        if not callable(estimator):
            raise VoxaoError('estimator must be a function (points, normals) -> occlusion')
        return base, estimator, dict(method=getattr(estimator, '__name__', 'custom'))
    est, info = make_estimator(scene if scene is not None else base, method, radius,
                               resolution, samples, seed, device, points, **settings)
    return base, est, info


# -- per vertex --------------------------------------------------------------------------------
def bake_vertices(mesh, radius=None, method='hybrid', resolution=None, samples=None, seed=0,
                  device=None, estimator=None, progress=None, return_stats=False,
                  **settings):
    """Visibility (V,) float32 in [0, 1] at every vertex of ``mesh``.

    mesh: a :class:`~voxao_cl.scene.Scene` (its grid and BVH are reused) or anything
    :func:`voxao_cl.mesh.as_mesh` accepts. radius: AO radius, world units (default 0.1 x
    the bounding-box diagonal, or the scene's). method / resolution / samples / seed /
    settings: see :func:`make_estimator`; ``estimator`` replaces them with your own function.
    progress: a tqdm bar (None: on a terminal for long bakes). return_stats: also return a
    dict (robustness counts, timings, the method's settings).
    """
    t0 = time.perf_counter()
    base = mesh.mesh if hasattr(mesh, 'estimator') else as_mesh(mesh)
    normals, stats, used = vertex_normals(base)
    base, est, info = _setup(mesh, method, radius, resolution, samples, seed, device,
                             estimator, int(used.sum()), settings)
    vis = np.ones(len(base.vertices), np.float32)
    vis[used] = _evaluate(est, base.vertices[used], normals[used], progress, 'bake vertices')
    stats.update(info, wall_ms=1e3 * (time.perf_counter() - t0))
    return (vis, stats) if return_stats else vis


# -- texture -----------------------------------------------------------------------------------
def textured_mesh(obj, unwrap=False, uv=None):
    """(Mesh, uv (V, 2) float64) for a texture bake.

    obj: a path, a trimesh object, a :class:`~voxao_cl.mesh.Mesh` or a ``Scene`` (then give
    ``uv``, one row per vertex). Without UVs, ``unwrap=True`` makes an atlas with xatlas
    (``pip install 'voxao_cl[unwrap]'``); the unwrapped mesh has new (split) vertices.
    UVs follow the OBJ convention: v = 0 at the bottom of the image.
    """
    import trimesh
    if hasattr(obj, 'estimator'):  # a Scene
        obj = obj.mesh
    name = getattr(obj, 'name', 'mesh')
    if isinstance(obj, (str, os.PathLike)):
        name = os.path.basename(os.fspath(obj))
        as_mesh(obj)  # the loader's checks and messages
        obj = trimesh.load(os.fspath(obj), process=False)
    if isinstance(obj, trimesh.Scene):
        parts = [g for g in obj.dump() if isinstance(g, trimesh.Trimesh) and len(g.faces)]
        obj = parts[0] if len(parts) == 1 else trimesh.util.concatenate(parts)
    if isinstance(obj, Mesh):
        tm = obj.to_trimesh()
    elif isinstance(obj, tuple):
        tm = as_mesh(obj).to_trimesh()
    else:
        tm = obj
    if uv is None:
        uv = getattr(getattr(tm, 'visual', None), 'uv', None)
    if uv is not None and len(uv) != len(tm.vertices):
        raise VoxaoError(f'{name}: {len(uv)} UVs for {len(tm.vertices)} vertices; give one '
                         'UV per vertex')
    if uv is None or len(uv) == 0:
        if not unwrap:
            raise VoxaoError(f'{name} has no UV coordinates; bake with unwrap=True '
                             "(--unwrap; needs xatlas: pip install 'voxao_cl[unwrap]') or "
                             'give a mesh with UVs')
        tm = _unwrap(tm, name)
        uv = tm.visual.uv
    uv = np.asarray(uv, np.float64)
    if not np.isfinite(uv).all():
        raise VoxaoError(f'{name}: some UV coordinates are NaN or infinite; repair them')
    return Mesh(np.asarray(tm.vertices), np.asarray(tm.faces), name=name), uv


def _unwrap(tm, name):
    try:
        import xatlas  # noqa: F401  (trimesh's unwrap imports it)
    except ImportError:
        raise VoxaoError("unwrapping needs xatlas: pip install 'voxao_cl[unwrap]' (or "
                         'pip install xatlas), or give a mesh with UVs') from None
    import trimesh
    plain = trimesh.Trimesh(np.asarray(tm.vertices), np.asarray(tm.faces), process=False)
    return plain.unwrap()


def rasterize_uv(mesh, uv, size, chunk_texels=1 << 22):
    """Which face covers each texel centre, and where: (face (size, size) int64, -1 where
    none; bary (size, size, 3) float64 barycentric weights of its corners).

    Texel (row j, column i) has its centre at uv = ((i + 0.5) / size, 1 - (j + 0.5) / size).
    Texels on an edge shared by two faces go to one of them; faces of zero UV area cover
    nothing. Vectorised over faces: each face tests the texels of its UV bounding box.
    """
    mesh = as_mesh(mesh)
    size = int(size)
    tri = np.asarray(uv, np.float64)[mesh.faces]                     # (F, 3, 2)
    px = np.stack([tri[..., 0] * size - 0.5, (1.0 - tri[..., 1]) * size - 0.5], axis=-1)
    lo = np.clip(np.ceil(px.min(axis=1) - 1e-9), 0, size - 1).astype(np.int64)
    hi = np.clip(np.floor(px.max(axis=1) + 1e-9), 0, size - 1).astype(np.int64)
    inside_box = (px.max(axis=1) >= -1e-9).all(1) & (px.min(axis=1) <= size - 1 + 1e-9).all(1)
    w = np.where(inside_box, hi[:, 0] - lo[:, 0] + 1, 0)
    h = np.where(inside_box, hi[:, 1] - lo[:, 1] + 1, 0)
    count = np.maximum(w, 0) * np.maximum(h, 0)
    face_of = np.full(size * size, -1, np.int64)
    bary_of = np.zeros((size * size, 3))
    a, b, c = px[:, 0], px[:, 1], px[:, 2]
    denom = (b[:, 1] - c[:, 1]) * (a[:, 0] - c[:, 0]) + (c[:, 0] - b[:, 0]) * (a[:, 1] - c[:, 1])
    valid = np.abs(denom) > 1e-12
    ends = np.cumsum(count)
    start = 0
    while start < len(count):  # chunks of about chunk_texels candidate texels
        stop = int(np.searchsorted(ends, (ends[start - 1] if start else 0) + chunk_texels,
                                   side='right'))
        stop = max(stop, start + 1)
        faces = np.arange(start, stop)
        cnt = count[faces]
        fid = np.repeat(faces, cnt)
        if len(fid):
            offset = np.arange(len(fid)) - np.repeat(np.cumsum(cnt) - cnt, cnt)
            x = lo[fid, 0] + offset % np.maximum(w[fid], 1)
            y = lo[fid, 1] + offset // np.maximum(w[fid], 1)
            d = np.where(valid[fid], denom[fid], 1.0)
            l0 = ((b[fid, 1] - c[fid, 1]) * (x - c[fid, 0])
                  + (c[fid, 0] - b[fid, 0]) * (y - c[fid, 1])) / d
            l1 = ((c[fid, 1] - a[fid, 1]) * (x - c[fid, 0])
                  + (a[fid, 0] - c[fid, 0]) * (y - c[fid, 1])) / d
            l2 = 1.0 - l0 - l1
            tol = -1e-9
            hit = valid[fid] & (l0 >= tol) & (l1 >= tol) & (l2 >= tol)
            idx = y[hit] * size + x[hit]
            face_of[idx] = fid[hit]
            bary_of[idx] = np.clip(np.stack([l0[hit], l1[hit], l2[hit]], axis=1), 0.0, 1.0)
        start = stop
    bary_of /= np.maximum(bary_of.sum(axis=1, keepdims=True), 1e-300)
    return face_of.reshape(size, size), bary_of.reshape(size, size, 3)


def texel_receivers(mesh, face, bary, smooth=False):
    """World points (M, 3) and unit normals (M, 3) of the covered texels (face >= 0), in
    row-major texel order, and how many fell on degenerate faces (those take the
    interpolated vertex normal). Normals: the face's geometric normal, or with ``smooth``
    the interpolated area-weighted vertex normal (no facets in the map; on convex parts its
    hemisphere dips slightly under the face's own plane)."""
    mesh = as_mesh(mesh)
    covered = face >= 0
    fid = face[covered]
    w = bary[covered]
    corners = mesh.vertices[mesh.faces[fid]]                        # (M, 3, 3)
    pts = np.einsum('mk,mkd->md', w, corners)
    fn = mesh.face_normals()[fid]
    degenerate = np.linalg.norm(fn, axis=1) == 0
    redo = np.ones(len(fid), bool) if smooth else degenerate
    if redo.any():
        vn = vertex_normals(mesh)[0]
        interp = np.einsum('mk,mkd->md', w[redo], vn[mesh.faces[fid[redo]]])
        length = np.linalg.norm(interp, axis=1, keepdims=True)
        fn[redo] = np.where(length > 0, interp / np.where(length > 0, length, 1), [0, 0, 1])
    return pts, fn, int(degenerate.sum())


def dilate(texture, covered, margin):
    """Copy each covered texel's value to the uncovered texels within ``margin`` texels
    (nearest covered texel wins), so filtering and mip-maps do not pull in the background.
    Returns the new (size, size) array (NaN beyond the margin) and the texels filled."""
    from scipy.ndimage import distance_transform_edt
    out = np.array(texture, np.float32)
    if margin <= 0 or covered.all() or not covered.any():
        return out, 0
    dist, (iy, ix) = distance_transform_edt(~covered, return_indices=True)
    fill = ~covered & (dist <= margin)
    out[fill] = out[iy[fill], ix[fill]]
    return out, int(fill.sum())


def default_margin(size) -> int:
    """Texels of dilation: 2 at 256, 8 at 1024 (enough for the first few mip levels)."""
    return max(2, int(size) // 128)


def bake_texture(mesh, size=1024, margin=None, unwrap=False, uv=None, radius=None,
                 method='hybrid', resolution=None, samples=None, seed=0, device=None,
                 estimator=None, progress=None, return_stats=False, smooth_normals=False,
                 **settings):
    """AO texture (size, size) float32: visibility per texel, NaN off the charts + margin.

    mesh: a mesh with UVs (a path or a trimesh object), or a ``Mesh`` / ``Scene`` with
    ``uv`` (V, 2); ``unwrap=True`` makes UVs with xatlas when there are none (then bake the
    returned mesh's vertices from :func:`textured_mesh` for exports). margin: texels of
    border dilation (default :func:`default_margin`). Row 0 is the top of the image (v = 1).
    smooth_normals: texel hemispheres around the interpolated vertex normal instead of the
    face's geometric normal (see :func:`texel_receivers`). Other arguments as for
    :func:`bake_vertices`.
    """
    t0 = time.perf_counter()
    size = _check_size(size)
    margin = default_margin(size) if margin is None else int(margin)
    if margin < 0:
        raise VoxaoError(f'margin must be >= 0 texels, got {margin}')
    target = mesh
    geometry, uv = textured_mesh(mesh, unwrap=unwrap, uv=uv)
    if hasattr(mesh, 'estimator') and len(geometry.vertices) != len(mesh.mesh.vertices):
        raise VoxaoError('the UVs do not match the scene mesh\'s vertices')
    if not hasattr(mesh, 'estimator'):
        target = geometry
    face, bary = rasterize_uv(geometry, uv, size)
    pts, nrm, degenerate = texel_receivers(geometry, face, bary, smooth_normals)
    _, est, info = _setup(target, method, radius, resolution, samples, seed, device,
                          estimator, len(pts), settings)
    covered = face >= 0
    tex = np.full((size, size), np.nan, np.float32)
    tex[covered] = _evaluate(est, pts, nrm, progress, f'bake {size}x{size}')
    tex, filled = dilate(tex, covered, margin)
    stats = dict(info, size=size, margin=margin, texels_covered=int(covered.sum()),
                 texels_dilated=filled, texels_degenerate_face=degenerate,
                 wall_ms=1e3 * (time.perf_counter() - t0))
    return (tex, stats) if return_stats else tex


def _check_size(size):
    try:
        value = int(size)
    except (TypeError, ValueError):
        raise VoxaoError(f'texture size must be a whole number, got {size!r}') from None
    if value != size or not 1 <= value <= 16384:
        raise VoxaoError(f'texture size must be between 1 and 16384 texels, got {size!r}')
    return value



# -- preview -----------------------------------------------------------------------------------
def preview(mesh, visibility=None, uv=None, texture=None, camera=None, runtime=None):
    """The baked AO seen by ``camera`` (default view, 512x512): (H, W) float32, NaN on
    background. Primary rays find each pixel's triangle; the AO is the vertex visibility
    (V,) interpolated barycentrically, or the ``texture`` sampled (nearest texel) at the
    interpolated ``uv`` (V, 2)."""
    from .camera import Camera
    from .gbuffer import render_gbuffer
    mesh = as_mesh(mesh)
    if (visibility is None) == (texture is None):
        raise VoxaoError('give the vertex visibility or a texture (with uv), not both')
    camera = camera or Camera.default_for_bounds(mesh.bounds, 512, 512)
    gbuf = render_gbuffer(mesh, camera, runtime=runtime)
    mask = gbuf.mask & (gbuf.tri_id >= 0)
    tri = mesh.vertices[mesh.faces[gbuf.tri_id[mask]]]             # (M, 3, 3)
    bary = _barycentric(tri, gbuf.pos_world[mask])
    out = np.full(gbuf.shape, np.nan, np.float32)
    corners = mesh.faces[gbuf.tri_id[mask]]
    if texture is None:
        out[mask] = (bary * np.asarray(visibility, np.float64)[corners]).sum(1)
    else:
        tex = np.asarray(texture, np.float32)
        t = np.einsum('mk,mkd->md', bary, np.asarray(uv, np.float64)[corners])
        size_y, size_x = tex.shape
        i = np.clip((t[:, 0] * size_x).astype(np.int64), 0, size_x - 1)
        j = np.clip(((1.0 - t[:, 1]) * size_y).astype(np.int64), 0, size_y - 1)
        out[mask] = tex[j, i]
    return out


def _barycentric(tri, p):
    """(M, 3) barycentric weights of points p (M, 3) in triangles (M, 3, 3), clipped to the
    triangle (points found by float32 rays lie within rounding of it)."""
    e0, e1, d = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0], p - tri[:, 0]
    d00, d01, d11 = (e0 * e0).sum(1), (e0 * e1).sum(1), (e1 * e1).sum(1)
    d20, d21 = (d * e0).sum(1), (d * e1).sum(1)
    den = d00 * d11 - d01 ** 2
    den = np.where(np.abs(den) > 0, den, 1.0)
    b1 = (d11 * d20 - d01 * d21) / den
    b2 = (d00 * d21 - d01 * d20) / den
    w = np.clip(np.column_stack([1.0 - b1 - b2, b1, b2]), 0.0, 1.0)
    return w / np.maximum(w.sum(1, keepdims=True), 1e-300)

# -- `voxao bake` ------------------------------------------------------------------------------
HELP = 'bake AO onto a mesh: per-vertex colours and an AO texture (PLY, GLB, OBJ)'


def add_arguments(p):
    from .ao import METHODS
    p.add_argument('mesh', help='OBJ/PLY/STL/OFF/GLB file')
    p.add_argument('--out', required=True, help='output mesh: .ply (float ao + RGBA colours), '
                   '.glb (COLOR_0, occlusionTexture) or .obj (vertex colours, MTL + texture)')
    p.add_argument('--texture', type=int, metavar='SIZE',
                   help='also bake a SIZExSIZE AO texture from the mesh\'s UVs')
    p.add_argument('--texture-out', help='texture PNG path (default OUT_ao.png; GLB embeds '
                   'it and writes a PNG only when this is given)')
    p.add_argument('--margin', type=int, help='texture border dilation in texels (default '
                   'SIZE/128, at least 2)')
    p.add_argument('--unwrap', action='store_true', help='make UVs with xatlas when the mesh '
                   "has none (pip install 'voxao_cl[unwrap]')")
    p.add_argument('--method', choices=tuple(METHODS) + (REFERENCE,), default='hybrid',
                   help="voxel method, or 'reference' (ray traced, --samples rays per point)")
    p.add_argument('--radius', type=float, help='AO radius in world units (default 0.1 x '
                   'bounding-box diagonal)')
    p.add_argument('--resolution', type=int, help='voxels along the longest axis (default 128)')
    p.add_argument('--samples', type=int, help=f'rays per point for --method reference '
                   f'(default {DEFAULT_SAMPLES})')
    p.add_argument('--device', help='OpenCL device (as for render)')
    p.add_argument('--json', help='write the bake statistics as JSON')
    p.add_argument('--no-progress', action='store_true', help='no progress bar')


def run(args) -> int:
    from .export import FORMATS, export
    from .files import write_json
    from .runtime import get_runtime
    from .scene import Scene
    ext = os.path.splitext(args.out)[1].lower()
    if ext not in FORMATS:
        raise VoxaoError(f'--out must end in {", ".join(FORMATS)}, got {args.out}')
    if args.radius is not None and not (np.isfinite(args.radius) and args.radius > 0):
        raise VoxaoError(f'--radius must be a positive number, got {args.radius}')
    for flag, value in (('--resolution', args.resolution), ('--samples', args.samples),
                        ('--texture', args.texture)):
        if value is not None and value <= 0:
            raise VoxaoError(f'{flag} must be positive, got {value}')
    if args.method == REFERENCE and args.resolution is not None:
        raise VoxaoError('--resolution is for the voxel methods; the reference takes --samples')
    if args.method != REFERENCE and args.samples is not None:
        raise VoxaoError('--samples is for --method reference')
    if args.texture_out and not args.texture:
        raise VoxaoError('--texture-out needs --texture SIZE')
    if args.texture_out and not args.texture_out.lower().endswith('.png'):
        raise VoxaoError(f'--texture-out must be a .png file, got {args.texture_out}')
    uv = None
    if args.texture:
        _check_size(args.texture)
        mesh, uv = textured_mesh(args.mesh, unwrap=args.unwrap)
    else:
        mesh = as_mesh(args.mesh)
    progress = False if args.no_progress else None
    common = dict(method=args.method, progress=progress, return_stats=True)
    if args.method == REFERENCE:
        target = mesh
        common.update(radius=args.radius, samples=args.samples, device=get_runtime(args.device))
    else:  # one grid for both bakes
        target = Scene(mesh, resolution=args.resolution or 128, radius=args.radius,
                       device=args.device, method=args.method)
    vis, stats = bake_vertices(target, **common)
    texture = None
    if args.texture:
        texture, tstats = bake_texture(target, size=args.texture, margin=args.margin, uv=uv,
                                       **common)
        stats['texture'] = tstats
    written = export(args.out, mesh, vis, uv, texture, args.texture_out)
    odd = {k: stats[k] for k in ('unreferenced', 'normal_cancelled', 'normal_missing',
                                 'degenerate_faces', 'boundary_edges', 'nonmanifold_edges')
           if stats[k]}
    print(f"{', '.join(written)}: {stats['vertices']} vertices, method {stats['method']}, "
          f"radius {stats['radius_world']:.4g}, mean AO {float(vis.mean()):.3f}, "
          f"{stats['wall_ms'] / 1e3:.2f} s" + (f"; texture {args.texture}^2, "
                                              f"{stats['texture']['texels_covered']} texels "
                                              f"covered, {stats['texture']['wall_ms'] / 1e3:.2f} s"
                                              if texture is not None else ''))
    if odd:
        print('  ' + ', '.join(f'{k.replace("_", " ")}: {v}' for k, v in odd.items()))
    if args.json:
        write_json(args.json, stats)
    return 0
