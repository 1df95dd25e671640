"""When the hybrid's rays may pass over back faces (cl/hybrid.cl voxao_cull_receiver).

Why it holds: let the faces bound solids whose normals point out of them, so that the
winding number w (how many solids hold a point) is never below 0. A ray from a point with
w = 0 (outside every solid) then first meets a face as it enters a solid, a face whose
normal faces the ray's origin; a face turned away (a back face) only ever lies behind a
front face on the same ray. Whether a ray hits within its reach is then decided by the front
faces alone, and the back faces' cells need no test. For the shells beyond the near rays,
a ray still open there has met nothing nearer, so its first hit there is a front face too;
they ask clustered meshes (voxao_cl.mesh.Mesh.clustered), whose faces keep their winding and
lie within a cube of the true ones, so there it holds up to a cube at the seams between the
shells (which overlap by that much).

When w = 0 at a receiver's ray origin: the eye lies outside every solid (an even count of
crossings on each of three rays, :func:`eye_outside`), and nothing lies between the origin
and the eye (one ray in the kernel); for points (``occlusion_at``, bakes) a point along the
receiver's normal beyond the mesh's bounding ball stands in for the eye. A mesh that is not
closed is closed here by a fan over
each boundary loop from the loop's centre (its *cap*); the segment to the eye must cross no
cap, and the rays' reach must keep clear of every cap, so that no cap could change what the
rays meet. Meshes with an edge on three or more faces, with neighbouring faces wound
against each other, with a part (its holes capped) whose normals point in, or with more
than MAX_CAP_TRIANGLES boundary edges are never culled (:attr:`Closure.ok` False). What is
not tested: that no part passes through itself turned inside out (a negative winding
number); the ``cull_back_faces`` setting turns culling off for such a mesh.
"""
from __future__ import annotations

import dataclasses

import numpy as np
import scipy.sparse
import scipy.sparse.csgraph

#: Boundary edges beyond this many: no culling (every receiver tests every cap triangle, one
#: per boundary edge; a mesh with that many is a triangle soup rather than a closed surface
#: with a few holes).
MAX_CAP_TRIANGLES = 1024
#: The three rays of the eye's parity test: fixed, far from the axes and from each other, so
#: no ray of an axis-aligned model runs along a face or through its edges.
_PARITY_DIRS = np.array([[0.5377, 0.2357, 0.8097], [-0.6913, 0.5729, 0.4403],
                         [0.3119, -0.8613, 0.4011]])


@dataclasses.dataclass(frozen=True)
class Closure:
    """A mesh's closure for culling. ok: may its back faces be passed over (the mesh
    edge-manifold, consistently wound, each part with its caps of positive volume, at most
    MAX_CAP_TRIANGLES boundary edges); reason: why not, when not. holes: (L, 4) float64
    centre (world) and radius of the ball that holds each boundary loop and its cap; caps:
    (C, 3, 3) float64 the caps' fan triangles, one per boundary edge, wound to close the
    loops."""

    ok: bool
    reason: str
    holes: np.ndarray
    caps: np.ndarray
    #: the parity test's corners and edges (v0, v1 - v0, v2 - v0), each (F + C, 3), of the
    #: mesh's faces and the caps: made once, for every frame's :func:`eye_outside`
    corner_edges: tuple = ()


def _refuse(reason: str) -> Closure:
    return Closure(False, reason, np.zeros((0, 4)), np.zeros((0, 3, 3)))


def closure(vertices, faces) -> Closure:
    """The :class:`Closure` of a triangle mesh: vertices (V, 3) float world units, faces
    (F, 3) int. Vertices at the same position count as one (a texture seam is not a hole);
    faces with two corners there are left out."""
    v = np.asarray(vertices, np.float64) + 0.0  # -0.0 as 0.0, for the bytes' compare
    if not len(faces):
        return _refuse('no faces')
    # one row per position: unique over the rows' bytes (np.unique(axis=0) sorts far slower)
    rows = np.ascontiguousarray(v).view(np.dtype((np.void, 24))).reshape(-1)
    _, first, merged = np.unique(rows, return_index=True, return_inverse=True)
    pos = v[first]
    f = merged.reshape(-1)[np.asarray(faces, np.int64)]
    f = f[(f[:, 0] != f[:, 1]) & (f[:, 1] != f[:, 2]) & (f[:, 2] != f[:, 0])]
    if not len(f):
        return _refuse('no faces with three corners')
    n = len(pos)
    directed = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    key = directed[:, 0] * n + directed[:, 1]
    order = np.sort(key)
    if np.any(order[1:] == order[:-1]):
        return _refuse('an edge is on more than two faces, or two faces are wound against '
                       'each other')
    # boundary edges: those whose reverse no face holds
    reverse = directed[:, 1] * n + directed[:, 0]
    at = np.minimum(np.searchsorted(order, reverse), len(order) - 1)
    boundary = directed[order[at] != reverse]
    if len(boundary) > MAX_CAP_TRIANGLES:
        return _refuse(f'{len(boundary)} boundary edges (at most {MAX_CAP_TRIANGLES})')
    parts = _components(n, directed)
    loops = _components(n, boundary) if len(boundary) else np.zeros(n, np.int64)
    holes, caps, cap_part = [], [], []
    for loop in np.unique(loops[boundary[:, 0]]) if len(boundary) else ():
        edges = boundary[loops[boundary[:, 0]] == loop]
        corners = pos[np.unique(edges)]
        centre = corners.mean(axis=0)
        holes.append(np.append(centre, np.linalg.norm(corners - centre, axis=1).max()))
        # edge a -> b of a face: the cap's b -> a closes it
        caps.append(np.stack([pos[edges[:, 1]], pos[edges[:, 0]],
                              np.broadcast_to(centre, (len(edges), 3))], axis=1))
        cap_part.append(np.full(len(edges), parts[edges[0, 0]]))
    caps = np.concatenate(caps) if caps else np.zeros((0, 3, 3))
    tri = np.concatenate([pos[f], caps])
    part = np.concatenate([parts[f[:, 0]]] + cap_part)
    if np.any(_part_volumes(tri, part) <= 0.0):
        return _refuse('a part has inward normals (or no volume)')
    corner_edges = (tri[:, 0], tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    return Closure(True, '', np.asarray(holes).reshape(-1, 4), caps, corner_edges)


def _components(n: int, edges) -> np.ndarray:
    """(n,) int64 connected-component label of each of n vertices over edges (E, 2)."""
    graph = scipy.sparse.coo_matrix((np.ones(len(edges)), (edges[:, 0], edges[:, 1])),
                                    shape=(n, n))
    return scipy.sparse.csgraph.connected_components(graph, directed=False)[1].astype(np.int64)


def _part_volumes(tri, part) -> np.ndarray:
    """Signed volume of each part's triangles tri (T, 3, 3), about the part's own centre
    (fewer digits lost far from the origin)."""
    labels, part = np.unique(part, return_inverse=True)
    centre = np.stack([np.bincount(part, weights=tri[:, :, a].mean(axis=1)) for a in range(3)],
                      axis=1) / np.bincount(part)[:, None]
    t = tri - centre[part][:, None, :]
    six = np.einsum('ij,ij->i', t[:, 0], np.cross(t[:, 1], t[:, 2]))
    return np.bincount(part, weights=six, minlength=len(labels)) / 6.0


def eye_outside(closure_: Closure, eye) -> bool:
    """Does ``eye`` (3,) world lie outside every solid that the mesh's faces and the
    closure's caps bound? An even count of crossings on each of three rays (Moller-Trumbore
    in float64); False when any is odd, when a ray passes within rounding of a face's edge
    (the count is then not to be trusted), or when the closure is not ok."""
    if not closure_.ok:
        return False
    v0, e1, e2 = closure_.corner_edges
    s = np.asarray(eye, np.float64) - v0
    scale = np.abs(e1).max() + np.abs(e2).max()
    tol = 1e-9  # in barycentric coordinates
    for d in _PARITY_DIRS / np.linalg.norm(_PARITY_DIRS, axis=1, keepdims=True):
        p = np.cross(d, e2)
        det = np.einsum('ij,ij->i', e1, p)
        ok = np.abs(det) > 1e-12 * scale * scale
        inv = np.divide(1.0, det, out=np.zeros_like(det), where=ok)
        u = np.einsum('ij,ij->i', s, p) * inv
        q = np.cross(s, e1)
        w = (q @ d) * inv
        ahead = ok & (np.einsum('ij,ij->i', e2, q) * inv > 0)
        inside = (u >= 0) & (w >= 0) & (u + w <= 1)
        near_edge = (u > -tol) & (w > -tol) & (u + w < 1 + tol) & ~(
            (u > tol) & (w > tol) & (u + w < 1 - tol))
        if np.any(ahead & near_edge) or int(np.count_nonzero(ahead & inside)) % 2:
            return False
    return True
