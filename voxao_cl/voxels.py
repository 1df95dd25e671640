"""Voxel grids: placement, OpenCL voxelization (surface + solid fill), device storages, binvox.

Conventions (shared with ``cl/common.h``):

* A grid has ``dims = (nx, ny, nz)`` cubic voxels of edge ``voxel_size`` (world units).
  ``origin_world`` is the world position of the *corner* of voxel (0, 0, 0); voxel (i, j, k)
  covers ``origin + [i, i+1) x [j, j+1) x [k, k+1) * voxel_size``.
* Host arrays are shaped ``(nz, ny, nx)`` in C order, so x varies fastest, exactly the
  linear layout of OpenCL buffers and images (``voxao_linear`` in ``common.h``).
* Kernels take ``grid_params`` = float32 (ox, oy, oz, voxel_size) and ``dims4`` = int32
  (nx, ny, nz, 0).

The device voxelizer works in grid-relative voxel units: the host subtracts the origin and
divides by the voxel size in float64, then converts to float32, so meshes far from the world
origin keep full precision.
"""
from __future__ import annotations

import os
import time
from dataclasses import dataclass, field

import numpy as np

from .constants import BOX_HALF_VOX, STORAGE_IDS
from .errors import VoxaoError
from .files import atomic_path
from .mesh import as_mesh
from .runtime import cl, event_ms, get_runtime, round_up

MAX_RESOLUTION = 2048
#: Half edge of the triangle/box test's box, in voxels (see voxao_cl/constants.py).
BOX_HALF = BOX_HALF_VOX
#: Fraction of physical host memory one grid (plus its working copies) may use.
HOST_MEMORY_FRACTION = 0.5
#: Work-group size of every 1D kernel here (PoCL recompiles per local size: keep it fixed).
LOCAL_SIZE = 64

STORAGE_DEFINES = STORAGE_IDS


# -- grid placement ----------------------------------------------------------------------------
def grid_for_bounds(bounds, resolution, margin_world=0.0):
    """Place a grid around an axis-aligned box.

    bounds: (2, 3) world min and max corners. resolution: voxels along the longest extent
    (1..2048). margin_world: empty space to keep around the box, world units (e.g. the AO
    radius, so occluders just outside the object are not lost).

    Returns ``(origin_world (3,) float64, voxel_size float, dims (nx, ny, nz) tuple of int)``.
    voxel_size = longest extent / resolution. Each side gets ceil(margin / voxel_size) + 1
    voxels of padding, and the origin is shifted by half a voxel more, so that faces lying on
    the bounding box (a floor at bbox min, the far face of the longest axis) pass through
    voxel *centres* rather than along voxel boundaries.
    """
    try:
        res_f = float(resolution)
    except (TypeError, ValueError):
        raise VoxaoError(f'voxel resolution must be an integer, got {resolution!r}') from None
    if not np.isfinite(res_f) or res_f != int(res_f):
        raise VoxaoError(f'voxel resolution must be an integer, got {resolution!r}')
    res = int(res_f)
    if res < 1 or res > MAX_RESOLUTION:
        raise VoxaoError(f'voxel resolution {res} is out of range; choose 1 to '
                         f'{MAX_RESOLUTION} voxels along the longest side')
    b = np.asarray(bounds, dtype=np.float64).reshape(2, 3)
    if not np.all(np.isfinite(b)) or np.any(b[1] < b[0]):
        raise VoxaoError(f'bounds must be finite (min, max) corners, got {b.tolist()}')
    try:
        margin = float(margin_world)
    except (TypeError, ValueError):
        raise VoxaoError(f'grid margin must be a number, got {margin_world!r}') from None
    if not np.isfinite(margin) or margin < 0:
        raise VoxaoError(f'grid margin must be finite and >= 0, got {margin_world!r}')
    extent = b[1] - b[0]
    longest = float(extent.max())
    if longest <= 0:
        raise VoxaoError('the bounds have zero size; nothing to voxelize')
    h = longest / res
    if margin / h > MAX_RESOLUTION:  # would be a grid no device holds (and overflow float32)
        raise VoxaoError(f'grid margin {margin:g} is {margin / h:.3g} voxels of {h:.3g}; at '
                         f'most {MAX_RESOLUTION} voxels per side fit: choose a smaller --margin')
    pad = int(np.ceil(margin / h - 1e-9)) + 1
    origin = b[0] - (pad + 0.5) * h
    dims = tuple(int(np.floor(pad + 0.5 + e / h + 1e-9)) + 1 + pad for e in extent)
    return origin, h, dims


def estimate_bytes(dims, solid=True, triangles=0) -> dict:
    """Memory a voxelization needs, in bytes: ``{'occupancy', 'crossings', 'triangles',
    'device_total', 'host'}`` (occupancy uint8 per voxel; crossings: the solid fill's signed
    8-bit count per voxel plus one int32 total per column, for the largest axis pass, padded
    to 4 counts a word; triangles 48 bytes each)."""
    nx, ny, nz = (int(d) for d in dims)
    occ = nx * ny * nz
    crossings = 0
    if solid:
        crossings = max(nb * nc * 4 * ((na + 1 + 3) // 4 + 1)
                        for na, nb, nc in ((nx, ny, nz), (ny, nx, nz), (nz, nx, ny)))
    tri = 48 * int(triangles)
    return {'occupancy': occ, 'crossings': crossings, 'triangles': tri,
            'device_total': occ + crossings + tri, 'host': 2 * occ}


def _physical_memory():
    try:
        return os.sysconf('SC_PAGE_SIZE') * os.sysconf('SC_PHYS_PAGES')
    except (ValueError, OSError, AttributeError):  # pragma: no cover - non-POSIX
        return None


#: Bytes per voxel of the AO stage's gradient volume (voxao_cl.ao.GradientVolume): a float16x4
#: element per voxel, kept twice on the device (the pyramid's source buffer and the storage
#: the AO kernels read) and once on the host.
ELEMENT_BYTES = 8
#: Bytes per voxel of the element pyramid (voxao_cl.ao.ElementPyramid): one node per 4^3
#: brick, 1/7 more for the coarser levels, each node 6 groups x 2 float4 and a uint32 count.
PYRAMID_BYTES_PER_VOXEL = (6 * 2 * 16 + 4) * 8.0 / 7.0 / 64.0
#: Host bytes per pixel of one frame (G-buffer, float64 rays and positions, unprojection and
#: AO lists) and of one orbit frame kept for the GIF (float32 AO, float32 normals, gray byte).
FRAME_BYTES_PER_PIXEL = 400
ORBIT_FRAME_BYTES_PER_PIXEL = 4 + 12 + 1


def check_memory(dims, solid=True, triangles=0, runtime=None, elements=False, pyramid=False,
                 frame_pixels=0, frames=0) -> dict:
    """Refuse (VoxaoError) a run that cannot fit the device's largest allocation, its global
    memory, or half the host's physical memory, by arithmetic, before anything is allocated.

    ``elements``: also count the AO stage's gradient volume (ELEMENT_BYTES per voxel, twice on
    the device and once on the host); ``pyramid``: its element pyramid; ``frame_pixels``: one
    frame of that many pixels; ``frames``: orbit frames kept until the GIF is written. On a
    CPU device (PoCL) device buffers live in host memory, so they count there as well.
    Returns :func:`estimate_bytes` plus ``elements``, ``pyramid``, ``frames`` (bytes).
    The message gives the estimate and its largest parts."""
    est = estimate_bytes(dims, solid, triangles)
    n_vox = int(np.prod([int(d) for d in dims]))
    if elements:
        est['elements'] = ELEMENT_BYTES * n_vox
        est['device_total'] = est['occupancy'] + 2 * est['elements'] + est['triangles']
        est['host'] += est['elements']
    if pyramid:
        est['pyramid'] = int(PYRAMID_BYTES_PER_VOXEL * n_vox)
        est['device_total'] += est['pyramid']
    est['frames'] = int(frame_pixels) * (FRAME_BYTES_PER_PIXEL
                                         + ORBIT_FRAME_BYTES_PER_PIXEL * int(frames))
    est['host'] += est['frames']
    if runtime is not None and runtime.is_cpu:  # one element copy: the storage reuses it
        est['host'] += est['device_total'] - est.get('elements', 0)
    shape = 'x'.join(str(int(d)) for d in dims)
    gib = 2.0 ** 30
    hint = 'choose a lower --resolution (or a smaller --margin)'
    if est['frames'] > 0.5 * est['host']:
        hint = 'choose a smaller --size or fewer --orbit views'
    parts = ', '.join(f'{name} {est[key] / gib:.1f}' for name, key in (
        ('occupancy', 'occupancy'), ('solid fill', 'parity'), ('gradient volume', 'elements'),
        ('pyramid', 'pyramid'), ('frames', 'frames')) if est.get(key, 0) >= 0.05 * gib)
    parts = f' ({parts} GiB)' if parts else ''
    phys = _physical_memory()
    if phys and est['host'] > HOST_MEMORY_FRACTION * phys:
        what = f'a {shape} grid' + (f' with {max(int(frames), 1)} frame(s) of {frame_pixels} '
                                    'pixels' if frame_pixels else '')
        raise VoxaoError(f'{what} needs {est["host"] / gib:.1f} GiB of host memory'
                         f'{parts}, more than half of this machine\'s {phys / gib:.1f} GiB; '
                         f'{hint}')
    if runtime is not None:
        props = runtime.properties
        biggest = max(est['occupancy'], est['crossings'], est['triangles'],
                      est.get('elements', 0))
        if biggest > props['max_alloc_bytes']:
            raise VoxaoError(f'a {shape} grid needs a {biggest / gib:.2f} GiB buffer but '
                             f'{runtime.name} allocates at most '
                             f'{props["max_alloc_bytes"] / gib:.2f} GiB at once; {hint}')
        if est['device_total'] > 0.9 * props['global_mem_bytes']:
            raise VoxaoError(f'a {shape} grid needs {est["device_total"] / gib:.2f} GiB of device '
                             f'memory{parts}, more than {runtime.name} has; {hint}')
    return est


# -- the grid ----------------------------------------------------------------------------------
@dataclass
class VoxelGrid:
    """An occupancy grid on the host.

    occupancy: (nz, ny, nx) uint8, values 0/1, C order (x fastest).
    origin_world: (3,) float64, world position of voxel (0,0,0)'s corner.
    voxel_size: edge of the cubic voxels, world units.
    solid: True when the interior is filled, False for a surface shell.
    stats: timings (ms, from OpenCL profiling events) and counts of the voxelization.
    """

    occupancy: np.ndarray
    origin_world: np.ndarray
    voxel_size: float
    solid: bool = True
    stats: dict = field(default_factory=dict)

    def __post_init__(self):
        occ = np.asarray(self.occupancy)
        if occ.ndim != 3:
            raise VoxaoError(f'occupancy must be a (nz, ny, nx) array, got shape {occ.shape}')
        self.occupancy = np.ascontiguousarray(occ, dtype=np.uint8)
        self.origin_world = np.asarray(self.origin_world, dtype=np.float64).reshape(3)
        self.voxel_size = float(self.voxel_size)
        if not (np.isfinite(self.voxel_size) and self.voxel_size > 0):
            raise VoxaoError(f'voxel size must be positive, got {self.voxel_size}')
        if not np.all(np.isfinite(self.origin_world)):
            raise VoxaoError('grid origin must be finite')

    # -- geometry ------------------------------------------------------------------------
    @property
    def dims(self):
        """(nx, ny, nz) voxel counts."""
        nz, ny, nx = self.occupancy.shape
        return (nx, ny, nz)

    @property
    def shape(self):
        """(nz, ny, nx), the numpy shape."""
        return self.occupancy.shape

    def world_to_voxel(self, p) -> np.ndarray:
        """(..., 3) world points -> (..., 3) continuous voxel coordinates (x, y, z order);
        floor() of them is the index (i, j, k) of the containing voxel."""
        return (np.asarray(p, dtype=np.float64) - self.origin_world) / self.voxel_size

    def voxel_to_world(self, v) -> np.ndarray:
        """(..., 3) continuous voxel coordinates -> (..., 3) world points."""
        return self.origin_world + np.asarray(v, dtype=np.float64) * self.voxel_size

    def voxel_index(self, p) -> np.ndarray:
        """(..., 3) world points -> (..., 3) int64 (i, j, k) voxel indices (may be outside)."""
        return np.floor(self.world_to_voxel(p)).astype(np.int64)

    def occupied(self, p) -> np.ndarray:
        """(...,) bool: is the voxel holding each world point (..., 3) set (False outside)."""
        idx = self.voxel_index(p)
        nx, ny, nz = self.dims
        ok = np.all((idx >= 0) & (idx < np.array([nx, ny, nz])), axis=-1)
        out = np.zeros(ok.shape, bool)
        i = idx[ok]
        out[ok] = self.occupancy[i[:, 2], i[:, 1], i[:, 0]] != 0
        return out

    def centers_world(self) -> np.ndarray:
        """(N, 3) float64 world centres of the set voxels, x-fastest order."""
        k, j, i = np.nonzero(self.occupancy)
        return self.voxel_to_world(np.stack([i, j, k], axis=1) + 0.5)

    @property
    def bounds_world(self) -> np.ndarray:
        """(2, 3) world corners of the whole grid."""
        return np.stack([self.origin_world,
                         self.origin_world + np.array(self.dims) * self.voxel_size])

    @property
    def count(self) -> int:
        """Number of set voxels."""
        return int(np.count_nonzero(self.occupancy))

    @property
    def nbytes(self) -> int:
        """Bytes of the host occupancy array (one per voxel)."""
        return int(self.occupancy.nbytes)

    @property
    def volume_world(self) -> float:
        """Set voxels times voxel_size^3 (world units cubed)."""
        return self.count * self.voxel_size ** 3

    @property
    def grid_params(self) -> np.ndarray:
        """float32 (4,): origin xyz and voxel size, the ``float4 grid`` of common.h."""
        return np.array([*self.origin_world, self.voxel_size], dtype=np.float32)

    @property
    def dims4(self) -> np.ndarray:
        """int32 (4,): nx, ny, nz, 0, the ``int4 dims`` of common.h."""
        return np.array([*self.dims, 0], dtype=np.int32)

    # -- binvox --------------------------------------------------------------------------
    def save_binvox(self, path) -> None:
        """Write a binvox file (https://www.patrickmin.com/binvox/binvox.html).

        Header ``dim nx ny nz`` (trimesh's reading of the dim line), ``translate`` = world
        corner of voxel 0 (origin_world), ``scale`` = voxel_size * max(dims) (binvox: the length
        the longest axis's voxels span). Data: run-length (value, count) byte pairs with y
        varying fastest, then z, then x (the spec's index = x*d*d + z*d + y). Written to a
        temporary file then moved into place, so a failed write leaves an old file intact.
        The grid is written cubic, d = max(dims), padded with empty voxels on the high side
        of the shorter axes, as the binvox tool writes them: readers (trimesh among them)
        derive one voxel size from ``scale`` and ``dim``, and a non-cubic header gives each
        axis its own. Reading such a file back gives the padded grid (same world placement).
        """
        from trimesh.exchange.binvox import binvox_bytes
        from trimesh.voxel.runlength import dense_to_rle
        path = os.fspath(path)
        d = max(self.dims)
        nz, ny, nx = self.occupancy.shape
        cube = np.zeros((d, d, d), np.uint8)  # (z, y, x)
        cube[:nz, :ny, :nx] = self.occupancy != 0
        xzy = np.ascontiguousarray(cube.transpose(2, 0, 1)).ravel()
        rle = dense_to_rle(xzy, dtype=np.uint8)
        scale = self.voxel_size * d
        data = binvox_bytes(rle, shape=(d, d, d), translate=tuple(float(t) for t in
                                                                 self.origin_world),
                            scale=repr(float(scale)))
        with atomic_path(path, '.binvox') as tmp:
            with open(tmp, 'wb') as f:
                f.write(data)

    @classmethod
    def load_binvox(cls, path, solid=True) -> 'VoxelGrid':
        """Read a binvox file written by :meth:`save_binvox` or the binvox tool (see there for
        the header and axis conventions), cubic or not (files this package wrote before it
        padded to cubes). voxel_size = scale / max(dims)."""
        from trimesh.exchange.binvox import parse_binvox
        from trimesh.voxel.runlength import rle_to_dense
        path = os.fspath(path)
        if not os.path.isfile(path):
            raise VoxaoError(f'binvox file not found: {path}')
        try:
            with open(path, 'rb') as f:
                parsed = parse_binvox(f)
        except (ValueError, OSError, UnicodeDecodeError) as exc:
            raise VoxaoError(f'{os.path.basename(path)}: not a readable binvox file '
                             f'({exc})') from None
        shape = tuple(int(s) for s in np.asarray(parsed.shape).ravel())
        if len(shape) != 3 or min(shape) < 1:
            raise VoxaoError(f'{os.path.basename(path)}: bad binvox dim {shape}')
        rle = np.asarray(parsed.rle_data, dtype=np.uint8)
        if rle.size % 2:
            rle = rle[:-1] if rle[-1] in (10, 13) else rle  # tolerate a trailing newline
        if rle.size % 2:
            raise VoxaoError(f'{os.path.basename(path)}: truncated binvox data')
        dense = rle_to_dense(rle, dtype=np.uint8)
        nx, ny, nz = shape
        if dense.size != nx * ny * nz:
            raise VoxaoError(f'{os.path.basename(path)}: binvox data holds {dense.size} voxels, '
                             f'the header says {nx}x{ny}x{nz}; the file is damaged')
        occ = (dense.reshape(nx, nz, ny).transpose(1, 2, 0) != 0).astype(np.uint8)
        scale = float(parsed.scale)
        if not (np.isfinite(scale) and scale > 0):
            raise VoxaoError(f'{os.path.basename(path)}: binvox scale must be positive')
        return cls(np.ascontiguousarray(occ), np.asarray(parsed.translate, np.float64),
                   scale / max(shape), solid=solid)


# -- host side of the voxelizer ----------------------------------------------------------------
def triangles_voxel(mesh, origin_world, voxel_size) -> np.ndarray:
    """(F, 3, 3) float32 triangle corners in grid-relative voxel units (float64 arithmetic,
    one final rounding), the exact input the device kernels see."""
    tris = as_mesh(mesh).triangles
    return ((tris - np.asarray(origin_world, np.float64)) / float(voxel_size)).astype(np.float32)


def voxelize_surface_numpy(tri_vox, dims) -> np.ndarray:
    """Numpy reference of the conservative surface voxelizer (slow; for tests).

    tri_vox: (F, 3, 3) float32 corners in voxel units (:func:`triangles_voxel`); dims:
    (nx, ny, nz). Returns (nz, ny, nx) uint8. Performs the same float32 operations in the same
    order as ``voxao_surface`` in cl/voxelize.cl, so the results are identical bit for bit.
    """
    f32 = np.float32
    hs = f32(BOX_HALF)
    nx, ny, nz = (int(d) for d in dims)
    dim = (nx, ny, nz)
    occ = np.zeros((nz, ny, nx), np.uint8)
    tri_vox = np.asarray(tri_vox, dtype=f32)
    for v in tri_vox:
        e = np.stack([v[1] - v[0], v[2] - v[1], v[0] - v[2]])
        n = np.array([e[0, 1] * e[1, 2] - e[0, 2] * e[1, 1],
                      e[0, 2] * e[1, 0] - e[0, 0] * e[1, 2],
                      e[0, 0] * e[1, 1] - e[0, 1] * e[1, 0]], dtype=f32)
        mn, mx = v.min(axis=0), v.max(axis=0)
        lo = [min(max(int(np.floor(mn[q])) - 1, 0), dim[q] - 1) for q in range(3)]
        hi = [min(max(int(np.floor(mx[q])) + 1, 0), dim[q] - 1) for q in range(3)]
        axes = [np.arange(lo[q], hi[q] + 1, dtype=f32) + f32(0.5) for q in range(3)]
        cz, cy, cx = np.meshgrid(axes[2], axes[1], axes[0], indexing='ij')
        centre = (cx, cy, cz)
        rel = [[v[k, q] - centre[q] for q in range(3)] for k in range(3)]  # rel[k][q]
        ok = np.ones(cx.shape, bool)
        for q in range(3):
            lo_q = np.minimum(rel[0][q], np.minimum(rel[1][q], rel[2][q]))
            hi_q = np.maximum(rel[0][q], np.maximum(rel[1][q], rel[2][q]))
            ok &= ~((lo_q > hs) | (hi_q < -hs))
        for k in range(3):
            for q in range(3):
                s1, s2 = (q + 1) % 3, (q + 2) % 3
                p = [e[k, s1] * rel[c][s2] - e[k, s2] * rel[c][s1] for c in range(3)]
                r = hs * (abs(e[k, s1]) + abs(e[k, s2]))
                p_lo = np.minimum(p[0], np.minimum(p[1], p[2]))
                p_hi = np.maximum(p[0], np.maximum(p[1], p[2]))
                ok &= ~((p_lo > r) | (p_hi < -r))
        s = (n[0] * rel[0][0] + n[1] * rel[0][1]) + n[2] * rel[0][2]
        r = hs * ((abs(n[0]) + abs(n[1])) + abs(n[2]))
        ok &= ~((s > r) | (s < -r))
        occ[lo[2]:hi[2] + 1, lo[1]:hi[1] + 1, lo[0]:hi[0] + 1] |= ok.astype(np.uint8)
    return occ


FILL_RULES = ('auto', 'winding', 'parity')


def orientation_defects(vertices, faces) -> int:
    """Edges where the faces' orientation is inconsistent: vertices (V, 3) (the float32 voxel
    coordinates the kernels see, so equal corners are merged exactly as the edge rule sees
    them), faces (F, 3) int -> the number of edges that more faces traverse one way than the
    other way plus one. 0 for a consistently oriented mesh, closed or open (an open edge is
    off by one), for any number of stacked or overlapping copies of one, and for faces glued
    back to back; a flipped face puts its three edges off by two. The solid fill uses nonzero
    winding only when this is 0."""
    faces = np.asarray(faces, np.int64).reshape(-1, 3)
    if not len(faces):
        return 0
    bits = np.ascontiguousarray(vertices, np.float32).reshape(-1, 3).view(np.uint32)
    order = np.lexsort(bits.T[::-1])
    fresh = np.ones(len(order), bool)
    fresh[1:] = np.any(bits[order[1:]] != bits[order[:-1]], axis=1)
    merged = np.empty(len(order), np.int64)
    merged[order] = np.cumsum(fresh) - 1
    vid = merged[faces]
    tail, head = vid.ravel(), vid[:, [1, 2, 0]].ravel()
    keep = tail != head                           # a repeated corner is no edge
    tail, head = tail[keep], head[keep]
    lo, hi = np.minimum(tail, head), np.maximum(tail, head)
    keys, inverse = np.unique(lo * (int(merged.max()) + 1) + hi, return_inverse=True)
    net = np.bincount(inverse.ravel(), weights=np.where(tail < head, 1.0, -1.0),
                      minlength=len(keys))
    return int(np.count_nonzero(np.abs(net) > 1.5))


def _launch(runtime, kernel, n_items, *args):
    local = runtime.local_size(LOCAL_SIZE, kernel)
    return kernel(runtime.queue, (round_up(max(n_items, 1), local),), (local,), *args)


def crop_to_region(origin_world, voxel_size, dims, region, align=8):
    """The part of a grid that covers a world box, on the same voxel lattice.

    region: (2, 3) world min/max corners. The lower index is aligned down to a multiple of
    ``align`` voxels (the pyramid's brick), so bricks of the crop are bricks of the full grid.
    Returns ``(index_offset (3,) int, dims (3,) int)``; dims may be 0 where the box misses.
    """
    r = np.asarray(region, np.float64).reshape(2, 3)
    if not np.all(np.isfinite(r)) or np.any(r[1] < r[0]):
        raise VoxaoError(f'a view region must be finite (min, max) corners, got {r.tolist()}')
    full = np.asarray(dims, int)
    lo = np.clip(np.floor((r[0] - origin_world) / voxel_size).astype(int), 0, full)
    lo = (lo // align) * align
    hi = np.clip(np.ceil((r[1] - origin_world) / voxel_size).astype(int) + 1, 0, full)
    return lo, np.maximum(hi - lo, 0)


def _solid_fill(rt, d_tri, ntri, dims, d_occ, rule):
    """Enqueue the three axis passes and the vote of the solid fill (see :func:`voxelize`)
    into d_occ, which holds the surface bit. Returns (events, counts (2,) uint32 = solid and
    inside voxels, bad (6,) uint32 = invalid columns per axis, then overflowed ones)."""
    ctx, queue, mf = rt.context, rt.queue, cl.mem_flags
    nx, ny, nz = dims
    dims4 = np.array([nx, ny, nz, 0], np.int32)
    defines = {'VOXAO_BOX_HALF': float(BOX_HALF)}
    k_cross = rt.kernel('voxelize.cl', 'voxao_crossings', **defines)
    k_scan = rt.kernel('voxelize.cl', 'voxao_crossing_scan', **defines)
    k_comb = rt.kernel('voxelize.cl', 'voxao_fill_combine', **defines)
    axes = ((nx, ny, nz), (ny, nx, nz), (nz, nx, ny))
    words = max(nb * nc * ((na + 1 + 3) // 4) for na, nb, nc in axes)
    d_cells = cl.Buffer(ctx, mf.READ_WRITE, size=4 * words)
    d_colsum = cl.Buffer(ctx, mf.READ_WRITE, size=4 * max(nb * nc for _, nb, nc in axes))
    bad = np.zeros(6, np.uint32)
    d_bad = cl.Buffer(ctx, mf.READ_WRITE | mf.COPY_HOST_PTR, hostbuf=bad)
    events = []
    for axis, (na, nb, nc) in enumerate(axes):
        nwords = (na + 1 + 3) // 4
        events.append(rt.fill_zero(d_cells, 4 * nb * nc * nwords, np.uint32(0)))
        events.append(rt.fill_zero(d_colsum, 4 * nb * nc, np.int32(0)))
        events.append(_launch(rt, k_cross, ntri, d_tri, np.int32(ntri), dims4,
                              np.int32(axis), d_cells, d_colsum))
        events.append(_launch(rt, k_scan, nb * nc, d_cells, d_colsum, dims4, np.int32(axis),
                              np.int32(nwords), np.int32(rule == 'winding'), d_occ, d_bad))
    counts = np.zeros(2, np.uint32)
    d_counts = cl.Buffer(ctx, mf.READ_WRITE | mf.COPY_HOST_PTR, hostbuf=counts)
    events.append(_launch(rt, k_comb, ny * nz, dims4, d_occ, d_counts))
    cl.enqueue_copy(queue, counts, d_counts)
    cl.enqueue_copy(queue, bad, d_bad)
    return events, counts, bad


def voxelize(mesh, resolution, margin_world=0.0, solid=True, runtime=None,
             region=None, casts=None, fill_rule='auto') -> VoxelGrid:
    """Voxelize a triangle mesh on the OpenCL device.

    region: optional (2, 3) world box; only the part of the grid covering it is voxelized
    (view-limited voxelization, :func:`crop_to_region`), on the lattice and at the voxel size of
    the full grid, so voxels inside it are the ones the full grid would have.
    casts: optional (F,) bool, the faces to voxelize (receive-only objects left out); the grid
    still covers the whole mesh, so its lattice does not depend on the choice.
    mesh: a :class:`voxao_cl.mesh.Mesh` or anything ``mesh.as_mesh`` accepts. resolution:
    voxels along the longest bbox side (1..2048); margin_world: padding in world units (see
    :func:`grid_for_bounds`). solid=False keeps only the surface shell.

    Surface: a voxel is set when a triangle overlaps its closed box (Akenine-Moller 13-axis
    separating-axis test, box dilated by 2^-10 voxel). Degenerate triangles are tested as the
    segment or point they are.
    Solid: signed crossings along x, y and z through the voxel centres, with a watertight
    edge rule so each crossing of a closed mesh counts once, each crossing adding the sign of
    its triangle's normal along the axis. ``fill_rule`` 'winding' (nonzero winding): a centre
    is inside where the winding number is nonzero, so overlapping closed parts fill as their
    union; a column whose signed crossings do not sum to zero (it went through a hole) is
    ignored for that axis. 'parity' (even-odd): inside where the crossing count before the
    centre is odd, a column with an odd count is ignored; overlapping closed parts cancel, so
    they fill as their XOR, but the orientation of the faces does not matter. 'auto' takes
    'winding' when the faces are consistently oriented (:func:`orientation_defects` is 0) and
    'parity' otherwise. A voxel is solid if it is a surface voxel or if a strict majority of
    its valid axes say its centre is inside (ties, e.g. one of two valid axes, and voxels with
    no valid axis count as outside).

    Returns a :class:`VoxelGrid` whose ``stats`` holds ``surface_ms``, ``fill_ms``,
    ``upload_ms``, ``download_ms`` (OpenCL profiling, ms), ``triangles``, ``voxels_set``,
    and for solid grids ``fill_rule`` ('winding' | 'parity', the rule used),
    ``orientation_defects`` and ``orientation_ms`` (None and ~0 unless 'auto' ran the check),
    ``inside_voxels`` (voxels whose centre the vote puts inside, a
    volume estimate: inside_voxels * voxel_size^3), ``odd_columns`` (columns per axis x, y, z
    the rule found invalid, i.e. that passed through a hole; 0 when closed) and
    ``overflow_columns`` (columns left out because more than 127 crossings of one sign fell
    between two voxel centres; 0 on any sane mesh).
    """
    rt = get_runtime(runtime)
    m = as_mesh(mesh)
    origin, h, dims = grid_for_bounds(m.bounds, resolution, margin_world)
    tri = triangles_voxel(m, origin, h)
    faces = m.faces
    if casts is not None:
        tri, faces = tri[np.asarray(casts, bool)], faces[np.asarray(casts, bool)]
        if not len(tri):
            raise VoxaoError('no face casts occlusion (every object is receive-only)')
    if fill_rule not in FILL_RULES:
        raise VoxaoError(f'unknown fill rule {fill_rule!r}; use one of {", ".join(FILL_RULES)}')
    rule = fill_rule
    # Exact duplicates of a face (same corners in any order): the parity fill and the surface
    # pass read each face once (a duplicate would cancel its twin in the parity fill and
    # hollow the solid out). The winding fill also reads the duplicates that face the same way
    # as the first of their corners (two copies of a part wind twice, and dropping some of the
    # faces of a near-duplicate copy would open it), but never the ones that face the other
    # way: a face glued back to back with its twin is a double-sided face, not a cancelled one.
    corners = np.ascontiguousarray(tri).view(np.dtype((np.void, 12))).reshape(-1, 3)
    _, first, group = np.unique(np.sort(corners, axis=1), axis=0, return_index=True,
                                return_inverse=True)
    perm = np.argsort(corners, axis=1, kind='stable')
    even = ((perm[:, 1] - perm[:, 0]) % 3 == 1) & ((perm[:, 2] - perm[:, 1]) % 3 == 1)
    unique = np.zeros(len(tri), bool)
    unique[first] = True
    same_way = even == even[first[group.ravel()]]
    duplicates = len(tri) - len(first)
    defects, t_orient = None, time.perf_counter()
    if solid and rule == 'auto':  # the corners of tri, vertex by vertex (same rounding)
        vert = ((m.vertices - origin) / h).astype(np.float32)
        defects = orientation_defects(vert, faces[same_way])
    orientation_ms = 1e3 * (time.perf_counter() - t_orient)
    if rule == 'auto':
        rule = 'winding' if defects == 0 else 'parity'
    extra = same_way & ~unique  # read by the winding fill only, after the unique faces
    tri = np.concatenate([tri[unique], tri[extra]])
    full_voxels = int(np.prod(dims))
    offset = np.zeros(3, int)
    if region is not None:  # view-limited: a crop of the same lattice
        offset, crop = crop_to_region(origin, h, dims, region)
        if crop.min() < 1:
            raise VoxaoError('the view region does not overlap the mesh; nothing to voxelize')
        origin, dims = origin + offset * h, tuple(int(d) for d in crop)
        tri = tri - offset.astype(np.float32)  # exact: shifts by whole voxels
    ntri_all = len(tri)
    ntri = len(first)  # the unique faces, first in tri
    ntri_fill = ntri_all if rule == 'winding' else ntri
    check_memory(dims, solid, ntri_all, rt)
    nx, ny, nz = dims
    dims4 = np.array([nx, ny, nz, 0], np.int32)
    ctx, queue = rt.context, rt.queue
    mf = cl.mem_flags
    tri4 = np.zeros((ntri_all, 3, 4), np.float32)
    tri4[:, :, :3] = tri
    d_tri = cl.Buffer(ctx, mf.READ_ONLY, size=max(tri4.nbytes, 16))
    ev_up = cl.enqueue_copy(queue, d_tri, tri4, is_blocking=False)
    n_vox = nx * ny * nz
    d_occ = cl.Buffer(ctx, mf.READ_WRITE, size=n_vox)
    ev_clear = rt.fill_zero(d_occ, n_vox)
    defines = {'VOXAO_BOX_HALF': float(BOX_HALF)}
    k_surf = rt.kernel('voxelize.cl', 'voxao_surface', **defines)
    ev_surf = _launch(rt, k_surf, ntri, d_tri, np.int32(ntri), dims4, d_occ)
    stats = {'triangles': ntri + duplicates, 'duplicate_triangles': duplicates,
             'dims': dims, 'resolution': int(resolution),
             'voxel_size': h, 'grid_bytes': n_vox, 'region_offset': offset.tolist(),
             'voxels_not_voxelized': full_voxels - n_vox}
    fill_events = []
    counts = None
    if solid:
        fill_events, counts, bad = _solid_fill(rt, d_tri, ntri_fill, dims, d_occ, rule)
        stats['fill_rule'] = rule
        stats['orientation_defects'] = defects
        stats['orientation_ms'] = orientation_ms  # host wall time of the check
        stats['odd_columns'] = tuple(int(c) for c in bad[:3])
        stats['overflow_columns'] = tuple(int(c) for c in bad[3:])
    occ = np.empty((nz, ny, nx), np.uint8)
    ev_down = cl.enqueue_copy(queue, occ, d_occ)
    stats['upload_ms'] = event_ms(ev_up)
    stats['surface_ms'] = event_ms(ev_clear) + event_ms(ev_surf)
    stats['fill_ms'] = sum(event_ms(e) for e in fill_events)
    stats['download_ms'] = event_ms(ev_down)
    grid = VoxelGrid(occ, origin, h, solid=bool(solid), stats=stats)
    stats['voxels_set'] = grid.count
    if counts is not None:
        stats['inside_voxels'] = int(counts[1])
        if int(counts[0]) != stats['voxels_set']:  # pragma: no cover - would be a kernel bug
            raise VoxaoError('voxelizer counts disagree; please report this as a bug')
    stats['triangles_per_s'] = ntri / max(stats['surface_ms'] * 1e-3, 1e-9)
    return grid


# -- device storage ----------------------------------------------------------------------------
class VolumeStorage:
    """A volume on the device as a 3D image, a 2D image array (one layer per z) or a buffer.

    Attributes: ``kind`` ('image3d' | 'image2d_array' | 'buffer'), ``mem`` (the cl.Image or
    cl.Buffer), ``define`` (VOXAO_STORAGE value for common.h: 0, 1, 2), ``dims4`` int32 (4,)
    (nx, ny, nz, 0), ``nbytes``, ``channels`` (1 for uint8 occupancy, 4 for float16x4),
    ``fallback_reason`` (why a requested image kind became a buffer, else None).
    Kernels read it with common.h's ``voxao_read_u8`` / ``voxao_read_h4``.
    """

    KINDS = ('image3d', 'image2d_array', 'buffer')

    def __init__(self, kind, mem, dims4, nbytes, channels, fallback_reason=None):
        self.kind = kind
        self.mem = mem
        self.dims4 = np.asarray(dims4, np.int32)
        self.nbytes = int(nbytes)
        self.channels = int(channels)
        self.fallback_reason = fallback_reason

    @property
    def define(self) -> int:
        return STORAGE_DEFINES[self.kind]

    @property
    def dims(self):
        return tuple(int(d) for d in self.dims4[:3])

    @staticmethod
    def _image_problem(runtime, kind, dims, channels, nbytes):
        """None when ``kind`` can hold this volume on the device, else the reason why not."""
        props = runtime.properties
        nx, ny, nz = dims
        if not props['image_support']:
            return f'{runtime.name} has no image support'
        if nbytes > props['max_alloc_bytes']:
            return f'{nbytes} bytes exceed the device\'s max allocation'
        if channels == 1:
            fmt = (cl.channel_order.R, cl.channel_type.UNSIGNED_INT8)
        else:
            fmt = (cl.channel_order.RGBA, cl.channel_type.HALF_FLOAT)
        if kind == 'image3d':
            mw, mh, md = props['max_image3d']
            if nx > mw or ny > mh or nz > md:
                return f'{nx}x{ny}x{nz} exceeds the max 3D image size {mw}x{mh}x{md}'
            mtype = cl.mem_object_type.IMAGE3D
        else:
            dev = runtime.device
            mw, mh = dev.image2d_max_width, dev.image2d_max_height
            layers = props['max_image_array_layers'] or 0
            if nx > mw or ny > mh:
                return f'{nx}x{ny} slices exceed the max 2D image size {mw}x{mh}'
            if nz > layers:
                return f'{nz} slices exceed the max image array size ({layers} layers)'
            mtype = cl.mem_object_type.IMAGE2D_ARRAY
        try:
            ok = runtime.supports_image_format(fmt[0], fmt[1], mtype)
        except cl.Error as exc:
            return f'image formats cannot be queried ({exc})'
        if not ok:
            name = 'CL_R/CL_UNSIGNED_INT8' if channels == 1 else 'CL_RGBA/CL_HALF_FLOAT'
            return f'{name} is not a supported {kind} format'
        return None

    @classmethod
    def choose_kind(cls, runtime, kind, dims, channels, nbytes):
        """(kind, fallback reason or None) a volume of ``dims`` (nx, ny, nz) gets on this device:
        'auto' is a buffer on CPU devices and an image3d on GPUs; an image kind the device
        cannot hold becomes a buffer, with the reason."""
        if kind not in cls.KINDS + ('auto',):
            raise VoxaoError(f'unknown volume storage {kind!r}; use one of '
                             'image3d, image2d_array, buffer, auto')
        if kind == 'auto':
            kind = 'buffer' if runtime.is_cpu else 'image3d'
            if kind == 'image3d' and cls._image_problem(runtime, kind, dims, channels, nbytes):
                kind = 'buffer'
        reason = None
        if kind != 'buffer':
            reason = cls._image_problem(runtime, kind, dims, channels, nbytes)
            if reason is not None:
                kind = 'buffer'
        return kind, reason

    @classmethod
    def upload(cls, runtime, array, kind='auto') -> 'VolumeStorage':
        """Copy a host volume to the device.

        array: (nz, ny, nx) uint8 occupancy, or (nz, ny, nx, 4) float16 (four half channels
        per voxel). kind: 'image3d', 'image2d_array', 'buffer' or 'auto' (image3d on GPUs,
        buffer on CPU devices, where buffers are several times faster). A forced image kind
        the device cannot hold falls back to 'buffer', with ``fallback_reason`` set.
        """
        rt = get_runtime(runtime)
        arr = np.asarray(array)
        if arr.ndim == 3 and arr.dtype == np.uint8:
            channels = 1
        elif arr.ndim == 4 and arr.shape[3] == 4 and arr.dtype == np.float16:
            channels = 4
        else:
            raise VoxaoError(f'a volume must be (nz, ny, nx) uint8 or (nz, ny, nx, 4) float16, '
                             f'got {arr.dtype} {arr.shape}')
        if min(arr.shape[:3]) < 1:
            raise VoxaoError(f'the volume is empty (shape {arr.shape})')
        arr = np.ascontiguousarray(arr)
        nz, ny, nx = arr.shape[:3]
        dims4 = np.array([nx, ny, nz, 0], np.int32)
        kind, reason = cls.choose_kind(rt, kind, (nx, ny, nz), channels, arr.nbytes)
        if arr.nbytes > rt.properties['max_alloc_bytes']:
            raise VoxaoError(f'the volume needs {arr.nbytes} bytes, more than {rt.name} '
                             'allocates at once; use a lower resolution')
        mf = cl.mem_flags
        flags = mf.READ_ONLY | mf.COPY_HOST_PTR
        if kind == 'buffer':
            mem = cl.Buffer(rt.context, flags, hostbuf=arr)
        else:
            if channels == 1:
                fmt = cl.ImageFormat(cl.channel_order.R, cl.channel_type.UNSIGNED_INT8)
            else:
                fmt = cl.ImageFormat(cl.channel_order.RGBA, cl.channel_type.HALF_FLOAT)
            mem = cl.create_image(rt.context, flags, fmt, shape=(nx, ny, nz),
                                  hostbuf=arr, is_array=(kind == 'image2d_array'))
        return cls(kind, mem, dims4, arr.nbytes, channels, reason)

    def read_back(self, runtime=None) -> np.ndarray:
        """Every voxel read on the device through voxao_read_u8 / voxao_read_h4: (nz, ny, nx)
        uint8, or (nz, ny, nx, 4) float32 (exact widening of the halves)."""
        rt = get_runtime(runtime)
        nx, ny, nz = self.dims
        name = 'voxao_copy_u8' if self.channels == 1 else 'voxao_copy_h4'
        kern = rt.kernel('voxelize.cl', name, VOXAO_STORAGE=self.define,
                         VOXAO_BOX_HALF=float(BOX_HALF))
        out = np.empty((nz, ny, nx) if self.channels == 1 else (nz, ny, nx, 4),
                       np.uint8 if self.channels == 1 else np.float32)
        d_out = cl.Buffer(rt.context, cl.mem_flags.WRITE_ONLY, size=out.nbytes)
        local = rt.local_shape((16, 4, 1), kern)
        glob = tuple(round_up(d, lsz) for d, lsz in zip((nx, ny, nz), local))
        kern(rt.queue, glob, local, self.mem, self.dims4, d_out)
        cl.enqueue_copy(rt.queue, out, d_out)
        return out

    def release(self):
        if self.mem is not None:
            self.mem.release()
            self.mem = None

    def __repr__(self):
        nx, ny, nz = self.dims
        extra = f', fallback: {self.fallback_reason}' if self.fallback_reason else ''
        return f'VolumeStorage({self.kind}, {nx}x{ny}x{nz}x{self.channels}{extra})'
