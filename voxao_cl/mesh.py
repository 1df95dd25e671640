"""Load, flatten and validate triangle meshes (numpy in, numpy out, world units kept)."""
from __future__ import annotations

import importlib
import os
import sys
from dataclasses import dataclass

import numpy as np

from .errors import VoxaoError
from .files import signals_held


def import_trimesh():
    """The trimesh module, imported with interrupts held back (acted on right after it).
    Why: trimesh's ``__init__`` wraps some of its imports in ``except BaseException``, so a
    Ctrl-C or SIGTERM during the import (about 0.4 s) was swallowed: the run went on, or
    failed later with a TypeError, instead of stopping at once and cleaning up."""
    if 'trimesh' not in sys.modules:
        with signals_held():
            importlib.import_module('trimesh')
    return sys.modules['trimesh']


SUPPORTED = ('.obj', '.ply', '.stl', '.off', '.glb', '.gltf')
#: The bounding-box diagonals (world units) every stage handles. Measured on the demo scene
#: (diagonal 3.6) scaled by 10^k: images agree to 4e-6 from 1e-12 to 1e12 and break at 1e+-13
#: (absolute epsilons in float32 stages), so two decades of margin are kept.
MIN_DIAGONAL, MAX_DIAGONAL = 1e-10, 1e10


#: Mesh.clustered's pull of a cell's point towards its vertices' mean, against the planes of
#: their faces (per unit of their area): small, so a cell's point follows the surface's
#: planes, yet enough to fix it where they are parallel
CLUSTER_PULL = 1e-2


@dataclass
class Mesh:
    """A triangle soup in the mesh's own world units.

    vertices: (V, 3) float64; faces: (F, 3) int64 indices into vertices.
    object_ids: optional (F,) int32, the object each face belongs to (0..K-1; a scene's
    geometries in order), with ``object_names`` (K,) naming them. None: one object.
    """

    vertices: np.ndarray
    faces: np.ndarray
    name: str = 'mesh'
    object_ids: np.ndarray = None
    object_names: tuple = None

    def __post_init__(self):
        self.vertices = np.ascontiguousarray(
            _as_array(self.vertices, 'vertices', self.name, '(V, 3) x, y, z'), np.float64)
        self.faces = _as_faces(_as_array(self.faces, 'faces', self.name,
                                         '(F, 3) triangle indices; split quads first, e.g. '
                                         'with trimesh'), self.name)
        if self.object_ids is not None:
            ids = np.ascontiguousarray(self.object_ids, dtype=np.int32).reshape(-1)
            if len(ids) != len(self.faces) or (len(ids) and ids.min() < 0):
                raise VoxaoError(f'{self.name}: object_ids must give a non-negative id for '
                                 f'each of the {len(self.faces)} faces')
            self.object_ids = ids
            count = int(ids.max()) + 1 if len(ids) else 0
            names = self.object_names
            self.object_names = tuple(names) if names is not None else \
                tuple(f'object{k}' for k in range(count))
            if len(self.object_names) < count:
                raise VoxaoError(f'{self.name}: {count} object ids but only '
                                 f'{len(self.object_names)} object names')
        validate(self)

    # -- objects ---------------------------------------------------------------------------
    def object_index(self, key) -> int:
        """The id of an object given by name or id."""
        names = self.object_names or ('mesh',)
        if isinstance(key, (int, np.integer)) and 0 <= key < len(names):
            return int(key)
        if key in names:
            return names.index(key)
        raise VoxaoError(f'{self.name}: no object {key!r}; objects: {", ".join(names)}')

    def face_objects(self, faces) -> np.ndarray:
        """Object id per face index (any shape, int); -1 where the face index is negative."""
        faces = np.asarray(faces)
        ids = self.object_ids if self.object_ids is not None else \
            np.zeros(len(self.faces), np.int32)
        return np.where(faces >= 0, ids[np.clip(faces, 0, len(ids) - 1)], -1).astype(np.int32)

    def casting_faces(self, receive_only=()) -> np.ndarray:
        """(F,) bool: the faces that cast occlusion (those not in a receive-only object)."""
        keep = np.ones(len(self.faces), bool)
        for key in receive_only or ():
            keep &= self.face_objects(np.arange(len(self.faces))) != self.object_index(key)
        return keep

    @property
    def triangles(self) -> np.ndarray:
        """(F, 3, 3) float64 corner positions."""
        return self.vertices[self.faces]

    @property
    def bounds(self) -> np.ndarray:
        """(2, 3) float64 min and max corner of the used vertices."""
        used = np.zeros(len(self.vertices), bool)
        used[self.faces.ravel()] = True  # a mask, not np.unique: no sort of every index
        used = self.vertices[used]
        return np.stack([used.min(axis=0), used.max(axis=0)])

    @property
    def diagonal(self) -> float:
        b = self.bounds
        return float(np.linalg.norm(b[1] - b[0]))

    def _face_crosses(self) -> np.ndarray:
        """(F, 3) float64 (v1 - v0) x (v2 - v0): twice each face's area times its normal."""
        t = self.triangles
        return np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0])

    def face_normals(self) -> np.ndarray:
        """(F, 3) unit geometric normals (zero for degenerate triangles)."""
        n = self._face_crosses()
        length = np.linalg.norm(n, axis=1, keepdims=True)
        return np.divide(n, length, out=np.zeros_like(n), where=length > 0)

    def area(self) -> float:
        """The faces' total area, world units squared."""
        return float(0.5 * np.linalg.norm(self._face_crosses(), axis=1).sum())

    def clustered(self, cell_world: float):
        """This mesh with its vertices merged per cube of side ``cell_world`` (world units; a
        grid from the vertices' minimum corner) and facing (the main axis of their normal,
        and its sign), by vertex clustering (Rossignac & Borrel 1993): each cluster's
        vertices become one point (:meth:`_cluster_points`); the faces whose corners fall
        into fewer than three clusters, and repeats of a face, are dropped. A coarse stand-in for
        rays that only ask whether they hit: every corner moves by at most a cube's
        diagonal, and the surface keeps its cover (a thin part keeps both its sides).
        Returns a :class:`Mesh` (no objects), or None when no face is left."""
        v = self.vertices
        cube = np.floor((v - v.min(axis=0)) / float(cell_world)).astype(np.int64)
        dims = cube.max(axis=0) + 1
        key = (cube[:, 0] * dims[1] + cube[:, 1]) * dims[2] + cube[:, 2]
        # ... and per facing (the vertex normal's main axis and its sign): the two sides of
        # a part thinner than a cube stay apart, where one point between them would move
        # both surfaces by half its thickness (the demo's walls: the hits near R lost)
        cross = self._face_crosses()
        normal = _corner_sums(self.faces, cross, len(v))
        axis = np.abs(normal).argmax(axis=1)
        facing = 2 * axis + (normal[np.arange(len(v)), axis] > 0)
        cells, inverse = np.unique(key * 6 + facing, return_inverse=True)
        inverse = inverse.reshape(-1)
        rep = self._cluster_points(inverse, len(cells), float(cell_world), cross)
        f = inverse[self.faces]
        f = f[(f[:, 0] != f[:, 1]) & (f[:, 1] != f[:, 2]) & (f[:, 2] != f[:, 0])]
        if not len(f):
            return None
        _, first = np.unique(np.sort(f, axis=1), axis=0, return_index=True)
        return Mesh(rep, f[np.sort(first)], name=f'{self.name} clustered')

    def _cluster_points(self, cell_of, n_cells, cell_world, cross) -> np.ndarray:
        """(n_cells, 3): each cell's point for :meth:`clustered`, where the squared distances
        to the planes of its vertices' faces (area-weighted: Garland & Heckbert's quadrics)
        plus CLUSTER_PULL x their weight x the squared distance to the vertices' mean are
        least. Why not the mean alone: it cuts every convex edge and fills every concave one
        by up to a cube, the surface's quadric keeps the cell's point on it. cross: (F, 3)
        :meth:`_face_crosses`, as :meth:`clustered` computed them."""
        v, faces = self.vertices, self.faces
        area2 = np.linalg.norm(cross, axis=1)
        n = np.divide(cross, area2[:, None], out=np.zeros_like(cross), where=area2[:, None] > 0)
        d = -(n * v[faces[:, 0]]).sum(1)
        quad = np.concatenate([(area2[:, None, None] * n[:, :, None] * n[:, None, :]).reshape(
            -1, 9), area2[:, None] * n * d[:, None], area2[:, None]], axis=1)  # A, b, weight
        per_cell = _corner_sums(cell_of[faces], quad, n_cells)
        count = np.bincount(cell_of, minlength=n_cells)
        mean = np.stack([np.bincount(cell_of, weights=v[:, a], minlength=n_cells)
                         for a in range(3)], axis=1) / np.maximum(count, 1)[:, None]
        pull = CLUSTER_PULL * per_cell[:, 12]  # as A's eigenvalues: its faces' area
        a = per_cell[:, :9].reshape(-1, 3, 3) + pull[:, None, None] * np.eye(3)
        rhs = pull[:, None] * mean - per_cell[:, 9:12]
        ok = pull > 0
        point = mean.copy()
        point[ok] = np.linalg.solve(a[ok], rhs[ok][:, :, None])[:, :, 0]
        # where the planes meet far off (a sharp corner's near-parallel faces): the mean
        off = np.linalg.norm(point - mean, axis=1) > cell_world
        point[off] = mean[off]
        return point

    def to_trimesh(self):
        trimesh = import_trimesh()
        return trimesh.Trimesh(self.vertices, self.faces, process=False)

    @classmethod
    def from_trimesh(cls, geometry, name='mesh') -> 'Mesh':
        """From a ``trimesh.Trimesh`` or a ``trimesh.Scene`` (flattened with its transforms)."""
        trimesh = import_trimesh()
        if isinstance(geometry, trimesh.Scene):
            parts = geometry.dump()
            parts = [p for p in parts if isinstance(p, trimesh.Trimesh) and len(p.faces)]
            if not parts:
                raise VoxaoError(f'{name}: the scene holds no triangles; give a mesh with faces')
            # one object per scene node, in order (ids kept for per-object masks/exclusion)
            ids = np.repeat(np.arange(len(parts), dtype=np.int32), [len(p.faces) for p in parts])
            names = [str(p.metadata.get('node') or p.metadata.get('name') or f'object{k}')
                     for k, p in enumerate(parts)]
            merged = trimesh.util.concatenate(parts)
            return cls(np.asarray(merged.vertices), np.asarray(merged.faces), name=name,
                       object_ids=ids, object_names=tuple(names))
        if not isinstance(geometry, trimesh.Trimesh):
            raise VoxaoError(f'{name}: not a triangle mesh ({type(geometry).__name__}); '
                             'give a file with faces (OBJ, PLY, STL, OFF, GLB)')
        return cls(np.asarray(geometry.vertices), np.asarray(geometry.faces), name=name)


def _corner_sums(corners, per_face, n) -> np.ndarray:
    """(n, k): per_face (F, k) summed into each of the (F, 3) corner indices (< n) of its
    face (np.bincount per column, where np.add.at is slow)."""
    return np.stack([sum(np.bincount(corners[:, c], weights=per_face[:, j], minlength=n)
                         for c in range(3)) for j in range(per_face.shape[1])], axis=1)


def _as_array(value, what, name, layout) -> np.ndarray:
    """A (N, 3) numeric array, refused (VoxaoError) rather than reshaped when it is not one:
    a flat or (N, 4) array would silently become other triangles."""
    try:
        arr = np.asarray(value)
    except (TypeError, ValueError):
        raise VoxaoError(f'{name}: {what} must be a numeric array {layout}') from None
    if arr.dtype == object or not (np.issubdtype(arr.dtype, np.number)
                                   or arr.dtype == np.bool_):
        raise VoxaoError(f'{name}: {what} must be a numeric array {layout}, got dtype '
                         f'{arr.dtype}')
    if np.issubdtype(arr.dtype, np.complexfloating):
        raise VoxaoError(f'{name}: {what} must be real numbers, got dtype {arr.dtype}')
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise VoxaoError(f'{name}: {what} must have shape {layout}, got {arr.shape}')
    return arr


def _as_faces(arr, name) -> np.ndarray:
    """(F, 3) int64 indices; float indices are accepted only when they are whole numbers."""
    if arr.dtype == np.bool_:
        raise VoxaoError(f'{name}: faces must be integer vertex indices, got booleans')
    if not np.issubdtype(arr.dtype, np.integer):
        finite = np.isfinite(arr).all()
        if not finite or not np.array_equal(arr, np.round(arr)):
            raise VoxaoError(f'{name}: faces must be whole-number vertex indices, got '
                             f'fractional or non-finite values (dtype {arr.dtype})')
        if arr.size and np.abs(arr).max() >= 2.0 ** 62:
            raise VoxaoError(f'{name}: face indices point outside the vertex list; repair '
                             'the file')
    return np.ascontiguousarray(arr, dtype=np.int64)


def validate(mesh: Mesh) -> None:
    """Refuse what no stage can use: no faces, bad indices, non-finite coordinates, zero size."""
    name = mesh.name
    if len(mesh.faces) == 0 or len(mesh.vertices) == 0:
        raise VoxaoError(f'{name}: the mesh is empty (no triangles); give a mesh with faces')
    if mesh.faces.min() < 0 or mesh.faces.max() >= len(mesh.vertices):
        raise VoxaoError(f'{name}: face indices point outside the vertex list; repair the file')
    used = mesh.vertices[np.unique(mesh.faces)]
    if not np.all(np.isfinite(used)):
        bad = int((~np.isfinite(used)).any(axis=1).sum())
        raise VoxaoError(f'{name}: {bad} vertices are NaN or infinite; repair or remove them')
    extent = used.max(axis=0) - used.min(axis=0)
    if extent.max() <= 0:
        raise VoxaoError(f'{name}: all vertices coincide (zero-size mesh); nothing to shade')
    with np.errstate(over='ignore'):
        diagonal = float(np.linalg.norm(extent))
    if not (MIN_DIAGONAL <= diagonal <= MAX_DIAGONAL):
        raise VoxaoError(f'{name}: the mesh is {diagonal:.3g} world units across, outside the '
                         f'supported {MIN_DIAGONAL:g} to {MAX_DIAGONAL:g}; rescale it (for '
                         'example to metres or millimetres) before loading')


def load_mesh(path) -> Mesh:
    """Read OBJ, PLY, STL, OFF, GLB/GLTF through trimesh; scenes are flattened."""
    trimesh = import_trimesh()
    path = os.fspath(path)
    name = os.path.basename(path)
    if not os.path.exists(path):
        raise VoxaoError(f'mesh file not found: {path}')
    if os.path.isdir(path):
        raise VoxaoError(f'{path} is a folder; give a mesh file')
    ext = os.path.splitext(path)[1].lower()
    if ext not in SUPPORTED:
        raise VoxaoError(f'{name}: unsupported mesh format {ext or "(none)"}; '
                         f'use one of {", ".join(SUPPORTED)}')
    if ext == '.stl':
        _check_binary_stl(path, name)
    try:
        geometry = trimesh.load(path, process=False)
    except Exception as exc:  # trimesh raises many types for bad files
        raise VoxaoError(f'{name}: cannot read the mesh ({type(exc).__name__}: '
                         f'{str(exc).splitlines()[0] if str(exc) else "no detail"})') from None
    return Mesh.from_trimesh(geometry, name=name)


def _check_binary_stl(path, name) -> None:
    """A binary STL is an 80-byte header, a uint32 triangle count and 50 bytes per triangle;
    a truncated one would otherwise be parsed as (empty) ASCII STL."""
    size = os.path.getsize(path)
    with open(path, 'rb') as fh:
        start = fh.read(4096)
    text = start.lstrip()[:5].lower() == b'solid' and b'\0' not in start
    if len(start) < 84 or text:
        return  # ASCII STL (or too short to be binary): trimesh reports its own problems
    head = start[:84]
    count = int.from_bytes(head[80:84], 'little')
    expected = 84 + 50 * count
    if size < expected:
        raise VoxaoError(f'{name}: truncated binary STL: the header announces {count} '
                         f'triangles ({expected} bytes) but the file has {size} bytes; '
                         're-export or re-download it')


def as_mesh(obj, name='mesh') -> Mesh:
    """Accept a Mesh, a trimesh object, a path, a (vertices, faces) pair, a PyVista
    ``PolyData`` or an Open3D ``TriangleMesh`` (legacy or tensor). The last two are
    recognised by their attributes, so neither package is needed to import voxao_cl."""
    if isinstance(obj, Mesh):
        return obj
    if isinstance(obj, (str, os.PathLike)):
        return load_mesh(obj)
    if isinstance(obj, tuple) and len(obj) == 2:
        return Mesh(obj[0], obj[1], name=name)
    adapted = _from_pyvista(obj, name) or _from_open3d(obj, name)
    if adapted is not None:
        return adapted
    return Mesh.from_trimesh(obj, name=name)


def _from_pyvista(obj, name):
    """PyVista ``PolyData``: ``points`` (N, 3) and the flat VTK cell array ``faces``
    ([n, i0, ..., i(n-1), n, ...]); polygons are fanned into triangles, lines and vertices
    (cells with n < 3) dropped."""
    if not (hasattr(obj, 'points') and hasattr(obj, 'faces') and hasattr(obj, 'n_points')):
        return None
    cells = np.asarray(obj.faces, np.int64).ravel()
    if len(cells) and len(cells) % 4 == 0 and np.all(cells[::4] == 3):  # all triangles
        return Mesh(np.asarray(obj.points, np.float64), cells.reshape(-1, 4)[:, 1:], name=name)
    tris, k = [], 0
    while k < len(cells):
        n = int(cells[k])
        if n <= 0 or k + 1 + n > len(cells):
            raise VoxaoError(f'{name}: malformed PyVista face array at offset {k}')
        poly = cells[k + 1:k + 1 + n]
        tris.extend((poly[0], poly[m], poly[m + 1]) for m in range(1, n - 1))
        k += 1 + n
    if not tris:
        raise VoxaoError(f'{name}: the PyVista mesh has no polygons (only points or lines); '
                         'extract its surface first (mesh.extract_surface())')
    return Mesh(np.asarray(obj.points, np.float64), np.asarray(tris, np.int64), name=name)


def _from_open3d(obj, name):
    """Open3D ``geometry.TriangleMesh`` (``vertices``/``triangles``) or
    ``t.geometry.TriangleMesh`` (``vertex.positions``/``triangle.indices``)."""
    if hasattr(obj, 'triangles') and hasattr(obj, 'vertices') and \
            hasattr(obj, 'has_triangles'):
        return Mesh(np.asarray(obj.vertices), np.asarray(obj.triangles), name=name)
    vertex, triangle = getattr(obj, 'vertex', None), getattr(obj, 'triangle', None)
    if vertex is not None and triangle is not None and hasattr(vertex, 'positions'):
        def host(t):
            return t.numpy() if hasattr(t, 'numpy') else np.asarray(t)
        return Mesh(host(vertex.positions), host(triangle.indices), name=name)
    return None
