"""The AO core: visible-pixel compaction, unprojection, gradient volume, analytic AO.

Three stages, each a small class owning its kernels and buffers (silx/pyFAI style):

* :class:`GradientVolume` - central-difference surface elements of a voxel grid (normals.cl),
  kept on the device in the chosen storage (image3d, image2d_array or buffer);
* :class:`Unprojector` - foreground compaction and pixel -> voxel coordinates (unproject.cl);
* :class:`AOEstimator` - the form-factor sum over the neighbourhood (ao.cl), one work-item or
  one work-group per pixel.

:class:`voxao_cl.scene.Scene` strings them together per frame.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from .errors import VoxaoError
from .estimators import REGISTRY, VOXEL, names
from . import constants
from .constants import (BIN_RINGS, BIN_SECTORS, DEPTH_KIND_IDS, FACE_OFFSET_VOX, LIFT_VOX,
                        METHOD_IDS, MIN_ELEMENT_AREA)
from .runtime import event_ms, round_up

try:
    import pyopencl as cl
    import pyopencl.array as cla
except Exception:  # pragma: no cover - reported by runtime.get_runtime
    cl = cla = None

#: the voxel methods (they shade arbitrary points too: bakes, object-space AO); every method,
#: screen-space ones included, is in :data:`voxao_cl.estimators.REGISTRY`
METHODS = names(VOXEL)
SCHEDULES = ('auto', 'item', 'group')
STENCILS = ('central', 'sobel')
ITEM_LOCAL_SIZE = 64  # wanted sizes: Runtime.local_size clips them to the device and kernel
#: The AO kernels run in chunks of receivers: the first this many, later ones sized to take
#: about AO_CHUNK_MS each (an interrupt waits for the running chunk).
AO_FIRST_CHUNK = 256
AO_CHUNK_MS = 250.0
#: Largest magnitude of a float setting: it becomes a float32 literal of the kernel build,
#: and 1e6 voxels (or a kappa of 1e6) is already far beyond any grid.
MAX_SETTING = 1e6
COMPACT_LOCAL_SIZE = 64


@dataclass(frozen=True)
class AOSettings:
    """What the estimator computes. Lengths in world units unless the name says voxels.

    radius_world: AO radius R. method: a name of :data:`voxao_cl.estimators.REGISTRY`:
    'hybrid' (default: exact near field by short rays, voxel far field, see
    :mod:`voxao_cl.hybrid`), 'binned' (occlusion-aware voxel sum), 'formfactor' (the plain sum
    of the report), or the screen-space 'ssao' and 'gtao' (:mod:`voxao_cl.baselines`). rings x sectors: the direction bins of equal
    cosine-weighted measure. lift_vox: receiver offset along its normal, in voxels (adapted
    per receiver to the free space along the normal, see cl/ao.h); default 1.5 for the voxel
    methods and 0 for the hybrid, whose near field covers the receiver's own voxel band (a
    lifted receiver over-darkens creases, measured). tangent_slab_vox:
    elements closer than this to the lifted receiver's tangent plane are ignored.
    face_offset_vox: elements sit this far from their voxel centre, on the voxel face.
    stencil: 'central' differences or 'sobel' (smoothed across) for the gradient volume;
    default 'central' for the voxel methods and 'sobel' for the hybrid: its receivers on the
    true surface see voxel staircases edge-on, where unsmoothed risers count and treads do not
    (a 60-degree V-groove apex: V 0.34 with central, 0.49 with sobel; exact 0.5).
    schedule: 'auto', 'item' (work-item per pixel) or 'group' (work-group per pixel).
    group_size: work-items per pixel in the group schedule (power of two).
    skip: traverse the element pyramid, skipping empty and unreachable bricks (exact).
    far_field: Barnes-Hut opening parameter kappa; a brick farther than kappa times its size is
    summed as its group aggregates (0 = off, exact). Needs ``skip``.
    near_radius_vox, near_rays: the hybrid method's exact near field (cl/hybrid.cl): rays
    against the triangles out to this many voxels, ``near_rays`` per direction bin; the voxel
    sum covers the rest of the radius from the true surface point (no lift), starting
    ``near_overlap_vox`` inside the rays' reach: conservative voxels stand up to a voxel in
    front of the true surface, so an occluder just beyond the rays has its elements just
    inside them (the per-bin cap keeps the overlap from counting twice).
    denoise_px: the hybrid's edge-aware smoothing of its near-field noise, the half-width in
    pixels of the window (0 = off; see :mod:`voxao_cl.denoise`); images only, not points.
    far_stride: the hybrid's sparse far field in images: summed for one receiver per block
    of far_stride x far_stride pixels (and for receivers unlike their block's anchor), the
    others reuse its bins (1 = every pixel, the default: 2 halves the far-field time but
    raised the bunny's RMSE at 256x256 from 0.0149 to 0.0175, measured; see
    :func:`voxao_cl.hybrid.far_sources`).
    seed: the hybrid's per-pixel sample rotation. The hybrid always walks the pyramid (its
    empty-space skipping is exact); ``skip=False`` turns its far-field aggregates off.
    """

    radius_world: float
    method: str = 'hybrid'
    rings: int = BIN_RINGS
    sectors: int = BIN_SECTORS
    lift_vox: float = None
    tangent_slab_vox: float = 0.0
    stencil: str = None
    schedule: str = 'auto'
    group_size: int = 64
    face_offset_vox: float = FACE_OFFSET_VOX
    skip: bool = True
    far_field: float = 2.0
    near_radius_vox: float = 4.0
    near_overlap_vox: float = 1.0
    near_rays: int = 1
    denoise_px: int = 1
    seed: int = 0
    far_stride: int = 1

    def __post_init__(self):
        hybrid = self.method == 'hybrid'
        if self.lift_vox is None:
            object.__setattr__(self, 'lift_vox', 0.0 if hybrid else LIFT_VOX)
        if self.stencil is None:
            object.__setattr__(self, 'stencil', 'sobel' if hybrid else 'central')
        r = self.radius_world
        if not (isinstance(r, (int, float, np.floating, np.integer)) and not isinstance(r, bool)
                and np.isfinite(r) and r > 0):
            raise VoxaoError(f'AO radius must be a positive number, got {r!r}')
        for name, value, allowed in (('method', self.method, tuple(REGISTRY)),
                                     ('schedule', self.schedule, SCHEDULES),
                                     ('stencil', self.stencil, STENCILS)):
            if value not in allowed:
                raise VoxaoError(f'unknown {name} {value!r}; use one of {", ".join(allowed)}')
        for name in ('rings', 'sectors', 'group_size'):  # they become -D integer defines
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
                raise VoxaoError(f'{name} must be a whole number, got {value!r}')
        for name in ('lift_vox', 'tangent_slab_vox', 'face_offset_vox', 'far_field'):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float, np.integer,
                                                                 np.floating)):
                raise VoxaoError(f'{name} must be a number, got {value!r}')
            if not np.isfinite(value) or abs(value) > MAX_SETTING:  # a float32 -D literal
                raise VoxaoError(f'{name} must be finite and at most {MAX_SETTING:g}, got '
                                 f'{value!r}' + (' (0 gives the exact sum)'
                                                 if name == 'far_field' else ''))
        if not isinstance(self.skip, (bool, np.bool_)):
            raise VoxaoError(f'skip must be True or False, got {self.skip!r}')
        if self.rings < 1 or self.sectors < 1 or self.rings * self.sectors > 256:
            raise VoxaoError('bins must be at least 1x1 and at most 256 in all')
        if self.group_size < 1 or self.group_size & (self.group_size - 1):
            raise VoxaoError(f'group size must be a power of two, got {self.group_size}')
        if not (np.isfinite(self.far_field) and self.far_field >= 0):
            raise VoxaoError(f'far-field kappa must be >= 0 (0 turns it off), got {self.far_field}')
        if self.far_field > 0 and not self.skip and self.method != 'hybrid':
            raise VoxaoError('the far field needs the pyramid: use skip=True or far_field=0')
        if self.method == 'hybrid':
            if not (np.isfinite(self.near_radius_vox) and self.near_radius_vox > 0):
                raise VoxaoError('near_radius_vox must be a positive number of voxels')
            if not (isinstance(self.denoise_px, (int, np.integer)) and 0 <= self.denoise_px <= 8):
                raise VoxaoError(f'denoise_px must be a whole number from 0 to 8, got '
                                 f'{self.denoise_px!r}')
            if not (isinstance(self.far_stride, (int, np.integer)) and 1 <= self.far_stride <= 8):
                raise VoxaoError(f'far_stride must be a whole number from 1 to 8, got '
                                 f'{self.far_stride!r}')
            if not (isinstance(self.near_rays, (int, np.integer)) and 1 <= self.near_rays <= 64):
                raise VoxaoError(f'near_rays must be a whole number from 1 to 64, got '
                                 f'{self.near_rays!r}')
        if not (self.lift_vox >= 0 and self.tangent_slab_vox >= 0):
            raise VoxaoError('lift and tangent slab must be non-negative (in voxels)')

    def replace(self, **changes) -> 'AOSettings':
        """A copy with ``changes``; a new method brings its own default lift and stencil
        unless they are given too."""
        if changes.get('method', self.method) != self.method:
            changes.setdefault('lift_vox', None)
            changes.setdefault('stencil', None)
        return dataclasses.replace(self, **changes)


class GradientVolume:
    """Surface elements of a voxel grid on the device (see cl/normals.cl).

    ``elements_host`` (nz, ny, nx, 4) float16: outward normal times area in h^2, occupancy.
    ``storage``: the :class:`voxao_cl.voxels.VolumeStorage` the AO kernels read.
    """

    LOCAL = (8, 4, 2)

    def __init__(self, runtime, grid, storage='auto', stencil='central'):
        from .voxels import VolumeStorage, check_memory
        self.runtime = runtime
        self.grid = grid
        check_memory(grid.dims, False, 0, runtime, elements=True)  # before allocating
        occupancy = VolumeStorage.upload(runtime, grid.occupancy, storage)
        nx, ny, nz = grid.dims
        out = cla.empty(runtime.queue, nx * ny * nz * 4, np.float16)
        if runtime.is_simulator:  # Oclgrind may carry a released buffer's "uninitialised"
            runtime.fill_zero(out.data, out.nbytes)  # state into this one (docs/portability.md)
        kern = runtime.kernel('normals.cl', 'voxao_gradient_volume',
                              VOXAO_STORAGE=occupancy.define,
                              VOXAO_NORMAL_STENCIL=STENCILS.index(stencil))
        local = runtime.local_shape(self.LOCAL, kern)
        global_size = tuple(round_up(n, l) for n, l in zip((nx, ny, nz), local))
        evt = kern(runtime.queue, global_size, local, occupancy.mem,
                   np.asarray(occupancy.dims4, np.int32), out.data)
        self.normals_ms = event_ms(evt)
        self.elements_buffer = out  # the pyramid is built from this copy
        self.elements_host = out.get().reshape(nz, ny, nx, 4)
        kind, reason = VolumeStorage.choose_kind(runtime, storage, (nx, ny, nz), 4, out.nbytes)
        if kind == 'buffer':  # the kernel's output is already that buffer: no second copy
            self.storage = VolumeStorage('buffer', out.data, occupancy.dims4, out.nbytes, 4,
                                         reason)
        else:
            self.storage = VolumeStorage.upload(runtime, self.elements_host, kind)
        self.element_count = sum(  # slice by slice: no (nz, ny, nx, 3) float32 temporary
            int((np.abs(z[..., :3].astype(np.float32)).sum(axis=-1) >= MIN_ELEMENT_AREA).sum())
            for z in self.elements_host)
        self._pyramid = None

    @property
    def pyramid(self) -> 'ElementPyramid':
        """The element pyramid, built on first use and kept."""
        if self._pyramid is None:
            self._pyramid = ElementPyramid(self.runtime, self)
        return self._pyramid

    @property
    def stats(self) -> dict:
        return {'normals_ms': self.normals_ms, 'surface_elements': self.element_count,
                'storage': self.storage.kind, 'storage_fallback': self.storage.fallback_reason,
                'elements_bytes': int(self.storage.nbytes)}


class ElementPyramid:
    """Per-brick element counts and group aggregates, level by level (cl/pyramid.cl).

    Level 0 nodes are bricks of ``BRICK``^3 voxels, each further level 2x coarser, up to the
    level whose grid is at most 4 nodes along every axis. ``levels`` (L, 4) int32 rows are
    (nx, ny, nz, first node index); ``oct_vec``/``oct_pos`` hold GROUPS float4 per node, one
    per group of similarly facing elements (summed area-weighted normal and weight; centroid
    in voxel coordinates); ``count`` the elements.
    """

    BRICK, GROUPING, GROUPS = constants.BRICK_VOX, constants.GROUPING, constants.GROUPS
    MAX_LEVELS = 9  # the traversal stack in ao.cl holds 7 entries per level
    LOCAL = (4, 4, 4)

    def __init__(self, runtime, volume: GradientVolume):
        self.runtime = runtime
        queue = runtime.queue
        nx, ny, nz = volume.grid.dims
        dims = np.array([nx, ny, nz])
        level_dims = [-(-dims // self.BRICK)]
        while level_dims[-1].max() > 4 and len(level_dims) < self.MAX_LEVELS:
            level_dims.append(-(-level_dims[-1] // 2))
        offsets = np.cumsum([0] + [int(np.prod(d)) for d in level_dims])
        self.levels = np.array([[*d, off] for d, off in zip(level_dims, offsets)], np.int32)
        n_nodes = int(offsets[-1])
        self.oct_vec = cla.zeros(queue, n_nodes * self.GROUPS * 4, np.float32)
        self.oct_pos = cla.zeros(queue, n_nodes * self.GROUPS * 4, np.float32)
        self.count = cla.zeros(queue, n_nodes, np.uint32)
        self.levels_dev = cla.to_device(queue, self.levels)
        defines = dict(VOXAO_BRICK=self.BRICK, VOXAO_GROUPING=self.GROUPING,
                       VOXAO_GROUPS=self.GROUPS)
        bricks = runtime.kernel('pyramid.cl', 'voxao_pyramid_bricks', **defines)
        parents = runtime.kernel('pyramid.cl', 'voxao_pyramid_parents', **defines)
        self.local = (runtime.local_shape(self.LOCAL, bricks), runtime.local_shape(self.LOCAL, parents))
        events = [bricks(queue, self._global(level_dims[0], self.local[0]), self.local[0],
                         volume.elements_buffer.data, np.array([nx, ny, nz, 0], np.int32),
                         self.levels[0], self.oct_vec.data, self.oct_pos.data,
                         self.count.data)]
        for child, parent in zip(self.levels[:-1], self.levels[1:]):
            events.append(parents(queue, self._global(parent[:3], self.local[1]), self.local[1],
                                  child, parent,
                                  self.oct_vec.data, self.oct_pos.data, self.count.data))
        self.build_ms = sum(event_ms(e) for e in events)
        counts = self.count.get()
        self.bricks = int(np.prod(level_dims[0]))
        self.empty_bricks = int((counts[:self.bricks] == 0).sum())

    @staticmethod
    def _global(shape, local):
        return tuple(round_up(int(n), l) for n, l in zip(shape, local))

    def start_level(self, radius_vox: float, items: int) -> int:
        """The level whose nodes spread one pixel's neighbourhood over ``items`` work-items:
        the coarsest level that still gives each item at least two start nodes (the top level
        for one item per pixel)."""
        if items <= 1:
            return len(self.levels) - 1
        for level in range(len(self.levels) - 1, -1, -1):
            size = self.BRICK << level
            if (2.0 * radius_vox / size + 1.0) ** 3 >= 2 * items:
                return level
        return 0

    @property
    def stats(self) -> dict:
        return {'pyramid_ms': self.build_ms, 'pyramid_levels': len(self.levels),
                'bricks': self.bricks, 'bricks_empty': self.empty_bricks,
                'pyramid_bytes': int(self.oct_vec.nbytes * 2 + self.count.nbytes)}


class Unprojector:
    """Foreground compaction and unprojection of a depth buffer (see cl/unproject.cl)."""

    def __init__(self, runtime):
        self.runtime = runtime

    def run(self, camera, depth, normals, grid, kind='distance', near=1.0, far=2.0):
        """Device arrays (pixel_list, pos_voxel, normal_list), count and timings.

        depth: (H, W) float32 in the meaning of ``kind``; normals: (H, W, 3) unit, facing the
        camera. Positions are computed relative to the grid origin.
        """
        rt, queue = self.runtime, self.runtime.queue
        if kind not in DEPTH_KIND_IDS:
            raise VoxaoError(f'unknown depth kind {kind!r}; use one of '
                             f'{", ".join(DEPTH_KIND_IDS)}')
        n_pix = camera.width * camera.height
        def defines_for(local):  # the compaction's local size is a compile-time constant
            return dict(VOXAO_DEPTH_KIND=DEPTH_KIND_IDS[kind], VOXAO_LOCAL_SIZE=local)
        depth_dev = cla.to_device(queue, np.ascontiguousarray(depth, np.float32).ravel())
        normal4 = np.zeros((n_pix, 4), np.float32)
        normal4[:, :3] = np.asarray(normals, np.float32).reshape(-1, 3)
        normal_dev = cla.to_device(queue, normal4)
        pixel_list = cla.empty(queue, n_pix, np.int32)
        count = cla.zeros(queue, 1, np.int32)
        compact, c_local = rt.fitted_kernel('unproject.cl', 'voxao_compact_pixels',
                                            COMPACT_LOCAL_SIZE, defines_for)
        e1 = compact(queue, (round_up(n_pix, c_local),), (c_local,),
                     depth_dev.data, np.int32(n_pix), pixel_list.data, count.data)
        n = int(count.get()[0])
        stats = {'compact_ms': event_ms(e1), 'pixels_shaded': n,
                 'pixels_skipped_background': n_pix - n}
        pos = cla.empty(queue, max(n, 1) * 4, np.float32)
        nrm = cla.empty(queue, max(n, 1) * 4, np.float32)
        stats['unproject_ms'] = 0.0
        if n:
            eye, right_s, up_s, forward = camera.kernel_frame()
            eye_grid = np.zeros(4, np.float32)
            eye_grid[:3] = camera.eye - grid.origin_world  # in float64, then float32
            unproject = rt.kernel('unproject.cl', 'voxao_unproject', **defines_for(c_local))
            u_local = rt.local_size(ITEM_LOCAL_SIZE, unproject)
            e2 = unproject(queue, (round_up(n, u_local),), (u_local,),
                           pixel_list.data, np.int32(n), depth_dev.data, normal_dev.data,
                           np.int32(camera.width), np.int32(camera.height), eye_grid, right_s,
                           up_s, forward, np.float32(grid.voxel_size), np.float32(near),
                           np.float32(far), pos.data, nrm.data)
            stats['unproject_ms'] = event_ms(e2)
        stats['device_bytes_unproject'] = sum(a.nbytes for a in (depth_dev, normal_dev,
                                                                  pixel_list, count, pos, nrm))
        return pixel_list, pos, nrm, n, stats


def sub_region(buffer, first, count, width):
    """The part of ``buffer`` holding items [first, first + count) of ``width`` bytes each."""
    return buffer.get_sub_region(first * width, count * width)


def run_in_chunks(runtime, n, launch, stats):
    """Call ``launch(first, count)`` (it enqueues, waits and returns kernel milliseconds) over
    receivers [0, n) in chunks of about AO_CHUNK_MS each, so Ctrl-C (handled between
    launches) acts within a fraction of a second; each receiver's result is independent of
    the chunk. Chunks start on the device's base alignment for items of any width (the
    launches use sub-buffers). Adds ``ao_ms`` and ``ao_launches`` to ``stats``."""
    align = max(1, int(runtime.device.mem_base_addr_align) // 8)  # bytes, so items of >= 1 B
    chunk, first = round_up(AO_FIRST_CHUNK, align), 0
    stats['ao_launches'] = 0
    while first < n:
        count = min(chunk, n - first)
        ms = launch(first, count)
        stats['ao_ms'] += ms
        stats['ao_launches'] += 1
        first += count
        grow = min(8.0, max(0.25, AO_CHUNK_MS / max(ms, 1e-3)))
        chunk = round_up(int(count * grow), align)


class AOEstimator:
    """The analytic AO kernels over a :class:`GradientVolume` (see cl/ao.cl)."""

    def __init__(self, runtime, volume: GradientVolume, settings: AOSettings):
        self.runtime = runtime
        self.volume = volume
        self.settings = settings
        self.radius_vox = settings.radius_world / volume.grid.voxel_size
        # No element lies farther from a receiver than the grid's diagonal plus the lift, so a
        # larger radius changes nothing but overflows the kernels' integer voxel ranges
        # (beyond ~2^31 voxels); clamp it.
        reach = float(np.linalg.norm(volume.grid.dims)) + 2.0 * settings.lift_vox + 2.0
        self.radius_clamped = self.radius_vox > reach
        self.radius_vox = min(self.radius_vox, reach)

    @classmethod
    def for_scene(cls, inputs, settings: AOSettings) -> 'AOEstimator':
        """The estimator over a scene's :class:`voxao_cl.estimators.EstimatorInputs`."""
        return cls(inputs.runtime, inputs.volume, settings)

    def shade(self, frame):
        """(H, W) float32 visibility (NaN on background) and stats of a
        :class:`voxao_cl.estimators.Frame`: its receivers in the grid, summed here."""
        self.check_storage()
        receivers = frame.receivers()
        occlusion, stats = self.run_receivers(receivers, frame)
        return frame.scatter(occlusion, receivers), {**receivers.stats, **stats}

    def check_storage(self):
        """VoxaoError when the voxel storage was released: the kernels would read freed
        memory (a crash, not an error)."""
        if self.volume.storage.mem is None:
            raise VoxaoError('the voxel storage of this scene was released; build a new Scene')

    def run_receivers(self, receivers, frame):
        """Occlusion sums (device array) and stats of a frame's receivers."""
        return self.run(receivers.pos_voxel, receivers.normal_list, receivers.count)

    def choose_schedule(self, n_pixels: int) -> str:
        """'item' unless the device cannot be filled by one item per pixel.

        On a CPU device one item per pixel always wins (measured: groups 1.2-2.6x slower).
        On a GPU a work-group per pixel pays off when there are too few pixels to occupy the
        compute units, or when each neighbourhood is large enough to amortise the reduction.
        """
        s = self.settings.schedule
        if s != 'auto':
            return s
        if self.runtime.is_cpu:
            return 'item'
        units = int(self.runtime.properties['compute_units'])
        lookups = (4.0 / 3.0) * np.pi * self.radius_vox ** 3 / 2.0
        if n_pixels < 16 * units * ITEM_LOCAL_SIZE or lookups > 2.0 ** 17:
            return 'group'
        return 'item'

    def _defines(self, local_size, start_level=0):
        s = self.settings
        return dict(VOXAO_STORAGE=self.volume.storage.define, VOXAO_METHOD=METHOD_IDS[s.method],
                    VOXAO_BIN_RINGS=s.rings, VOXAO_BIN_SECTORS=s.sectors,
                    VOXAO_LIFT=float(s.lift_vox), VOXAO_TANGENT_SLAB=float(s.tangent_slab_vox),
                    VOXAO_LOCAL_SIZE=local_size, VOXAO_FAR_KAPPA=float(s.far_field),
                    VOXAO_FACE_OFFSET=float(s.face_offset_vox),
                    VOXAO_BRICK=ElementPyramid.BRICK, VOXAO_GROUPS=ElementPyramid.GROUPS,
                    VOXAO_START_LEVEL=start_level)

    def group_local_size(self) -> int:
        """The group schedule's work-items per pixel: ``group_size`` clipped to the device's
        work-group limit and to what its local memory holds (one float per bin and item, and
        four counters), so a large group on a GPU with 48 KiB never fails to launch."""
        bins = self.settings.rings * self.settings.sectors if self.settings.method == 'binned' \
            else 1
        local = self.runtime.local_size(self.settings.group_size)
        budget = int(self.runtime.properties['local_mem_bytes'])
        while local > 1 and 4 * (bins * local + 4) > budget:
            local //= 2
        return local

    def run(self, pos_voxel, normal_list, n):
        """Occlusion sums (n,) float32 (device array) for n listed receivers, and stats
        (kernel time, schedule, and the work done and skipped)."""
        rt, queue = self.runtime, self.runtime.queue
        self.check_storage()
        schedule = self.choose_schedule(n)
        occlusion = cla.zeros(queue, max(n, 1), np.float32)
        work = cla.zeros(queue, max(n, 1) * 4, np.uint32)
        stats = {'schedule': schedule, 'radius_voxels': float(self.radius_vox), 'ao_ms': 0.0,
                 'skip': bool(self.settings.skip), 'far_field': float(self.settings.far_field),
                 'device_bytes_ao': occlusion.nbytes + work.nbytes}
        if n == 0:
            return occlusion, stats
        storage = self.volume.storage
        args = [pos_voxel.data, normal_list.data, np.int32(n), storage.mem,
                np.asarray(storage.dims4, np.int32), np.float32(self.radius_vox),
                occlusion.data, work.data]
        name = 'voxao_ao_item' if schedule == 'item' else 'voxao_ao_group'
        if self.settings.skip:
            pyramid = self.volume.pyramid
            args += [pyramid.levels_dev.data, pyramid.oct_vec.data, pyramid.oct_pos.data,
                     pyramid.count.data]
            name = name.replace('voxao_ao_', 'voxao_ao_tree_')

        def defines_for(local):  # the group kernels are left out of the item build
            start = 0 if not self.settings.skip else \
                self.volume.pyramid.start_level(self.radius_vox, 1 if schedule == 'item' else local)
            return dict(self._defines(local, start), VOXAO_GROUP_KERNELS=int(schedule == 'group'))
        if schedule == 'item':
            kern = rt.kernel('ao.cl', name, **defines_for(ITEM_LOCAL_SIZE))
            local = rt.local_size(ITEM_LOCAL_SIZE, kern)
        else:
            kern, local = rt.fitted_kernel('ao.cl', name, self.group_local_size(), defines_for)
            stats['group_size'] = local
        def launch(k0, m):
            sub = [sub_region(buf, k0, m, width) for buf, width in
                   ((pos_voxel.data, 16), (normal_list.data, 16), (occlusion.data, 4),
                    (work.data, 16))]
            chunk_args = [sub[0], sub[1], np.int32(m), *args[3:6], sub[2], sub[3], *args[8:]]
            glob = round_up(m, local) if schedule == 'item' else m * local
            return event_ms(kern(queue, (glob,), (local,), *chunk_args))
        run_in_chunks(rt, n, launch, stats)
        totals = work.get().reshape(-1, 4)[:n].astype(np.int64).sum(axis=0)
        stats.update(voxel_lookups=int(totals[0]), far_terms=int(totals[1]),
                     nodes_skipped_empty=int(totals[2]), nodes_visited=int(totals[3]))
        stats['lookups_per_s'] = stats['voxel_lookups'] / max(stats['ao_ms'] * 1e-3, 1e-12)
        return occlusion, stats

    def occlusion_voxel(self, pos_voxel, normals):
        """Occlusion sums (N,) float32 and stats for receivers at continuous voxel coordinates
        (N, 3) with unit normals (N, 3)."""
        n = len(pos_voxel)
        occ, stats = self.run(*self.receivers_on_device(pos_voxel, normals), n)
        return occ.get()[:n], stats

    def receivers_on_device(self, pos_voxel, normals):
        """(positions, normals) as padded float4 device arrays, from (N, 3) each."""
        queue = self.runtime.queue
        out = []
        for a in (pos_voxel, normals):
            a4 = np.zeros((len(a), 4), np.float32)
            a4[:, :3] = a
            out.append(cla.to_device(queue, a4))
        return out

    def occlusion_at(self, points_world, normals_world) -> np.ndarray:
        """Occlusion sums (N,) float32 at arbitrary world points (N, 3) with normals (N, 3):
        object-space AO, and the way tests probe closed-form scenes."""
        self.check_storage()
        pts = np.asarray(points_world, np.float64).reshape(-1, 3)
        nrm = np.asarray(normals_world, np.float64).reshape(-1, 3)
        occ, self.last_stats = self.occlusion_voxel(
            self.volume.grid.world_to_voxel(pts), nrm / np.linalg.norm(nrm, axis=1, keepdims=True))
        return occ


def normals_from_positions(pos_world, eye) -> np.ndarray:
    """Per-pixel unit normals (H, W, 3) from a position buffer by depth derivatives.

    For a user depth buffer without normals: the cross product of the smaller of the forward
    and backward differences along each image axis (the smaller one stays on the same surface
    at depth edges), flipped to face the camera. NaN where no neighbour is valid.
    """
    p = np.asarray(pos_world, np.float64)

    def one_sided(axis):
        fwd = np.roll(p, -1, axis=axis) - p
        bwd = p - np.roll(p, 1, axis=axis)
        edge = [slice(None)] * 3
        edge[axis] = -1
        fwd[tuple(edge)] = np.nan
        edge[axis] = 0
        bwd[tuple(edge)] = np.nan
        fwd_len = np.where(np.isfinite(fwd).all(-1), np.linalg.norm(fwd, axis=-1), np.inf)
        bwd_len = np.where(np.isfinite(bwd).all(-1), np.linalg.norm(bwd, axis=-1), np.inf)
        return np.where((fwd_len <= bwd_len)[..., None], fwd, bwd)

    with np.errstate(invalid='ignore'):
        n = np.cross(one_sided(1), one_sided(0))
        length = np.linalg.norm(n, axis=-1, keepdims=True)
        n = n / length
        facing = ((np.asarray(eye) - p) * n).sum(-1, keepdims=True)
        n = np.where(facing < 0, -n, n)
    return n
