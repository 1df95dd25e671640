"""The receivers of a bake: where on the surface AO is evaluated, and with which normal.

* vertices (:func:`vertex_normals`): area-weighted normals over vertices welded by position,
  with the fallbacks and mesh-health counts :mod:`voxao_cl.bake` reports;
* texels (:func:`textured_mesh`, :func:`rasterize_uv`, :func:`texel_receivers`): the point
  of the triangle each texel centre falls in, from the UV charts, and :func:`dilate` for the
  border of the charts;
* voxels (:func:`surface_voxels`): the centres of the voxels with a gradient element.
"""
from __future__ import annotations

import os

import numpy as np

from .constants import MIN_ELEMENT_AREA
from .errors import VoxaoError
from .mesh import Mesh, as_mesh, import_trimesh

#: a vertex normal shorter than this fraction of its faces' summed areas has cancelled
CANCEL_FRACTION = 1e-6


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



def textured_mesh(obj, unwrap=False, uv=None):
    """(Mesh, uv (V, 2) float64) for a texture bake.

    obj: a path, a trimesh object, a :class:`~voxao_cl.mesh.Mesh` or a ``Scene`` (then give
    ``uv``, one row per vertex). Without UVs, ``unwrap=True`` makes an atlas with xatlas
    (``pip install 'voxao_cl[unwrap]'``); the unwrapped mesh has new (split) vertices.
    UVs follow the OBJ convention: v = 0 at the bottom of the image.
    """
    trimesh = import_trimesh()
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
    trimesh = import_trimesh()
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
