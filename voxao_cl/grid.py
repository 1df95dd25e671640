"""Voxel grids on the host: placement around a box, memory checks before allocating, binvox.

Conventions (shared with ``cl/common.h``):

* A grid has ``dims = (nx, ny, nz)`` cubic voxels of edge ``voxel_size`` (world units).
  ``origin_world`` is the world position of the *corner* of voxel (0, 0, 0); voxel (i, j, k)
  covers ``origin + [i, i+1) x [j, j+1) x [k, k+1) * voxel_size``.
* Host arrays are shaped ``(nz, ny, nx)`` in C order, so x varies fastest, exactly the
  linear layout of OpenCL buffers and images (``voxao_linear`` in ``common.h``).
* Kernels take ``grid_params`` = float32 (ox, oy, oz, voxel_size) and ``dims4`` = int32
  (nx, ny, nz, 0).
"""
from __future__ import annotations

import os
from dataclasses import dataclass, field

import numpy as np

from .errors import VoxaoError
from .files import atomic_path

MAX_RESOLUTION = 2048
#: Fraction of physical host memory one grid (plus its working copies) may use.
HOST_MEMORY_FRACTION = 0.5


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


#: Bytes per voxel of the AO stage's gradient volume (voxao_cl.gradient.GradientVolume): a float16x4
#: element per voxel, kept twice on the device (the pyramid's source buffer and the storage
#: the AO kernels read) and once on the host.
ELEMENT_BYTES = 8
#: Bytes per voxel of the element pyramid (voxao_cl.pyramid.ElementPyramid): one node per 4^3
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
    est = _budget(dims, solid, triangles, runtime, elements, pyramid, frame_pixels, frames)
    shape = 'x'.join(str(int(d)) for d in dims)
    gib = 2.0 ** 30
    hint = 'choose a lower --resolution (or a smaller --margin)'
    if est['frames'] > 0.5 * est['host']:
        hint = 'choose a smaller --size or fewer --orbit views'
    parts = ', '.join(f'{name} {est[key] / gib:.1f}' for name, key in (
        ('occupancy', 'occupancy'), ('solid fill', 'crossings'), ('gradient volume', 'elements'),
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


def _budget(dims, solid, triangles, runtime, elements, pyramid, frame_pixels, frames) -> dict:
    """The byte counts of :func:`check_memory` (see there for the arguments)."""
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
    surface: None, or (nz, ny, nx) uint8 the surface shell of a solid grid, as
    ``voxelize(..., solid=False)`` gives it (``voxelize(keep_surface=True)`` keeps the
    surface pass's own result, so the shell costs no second voxelization).
    """

    occupancy: np.ndarray
    origin_world: np.ndarray
    voxel_size: float
    solid: bool = True
    stats: dict = field(default_factory=dict)
    surface: np.ndarray | None = None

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
