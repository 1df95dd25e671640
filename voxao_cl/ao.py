"""The analytic AO sums over a :class:`~voxao_cl.gradient.GradientVolume` (cl/ao.cl).

:class:`AOEstimator` runs the form-factor or binned sum over each receiver's neighbourhood, one
work-item or one work-group per pixel, in chunks an interrupt can stop between. The stages it
reads live in their own modules: :mod:`voxao_cl.settings` (:class:`AOSettings`),
:mod:`voxao_cl.unproject` (receivers from a depth buffer), :mod:`voxao_cl.gradient` and
:mod:`voxao_cl.pyramid` (the elements); :class:`voxao_cl.scene.Scene` strings them together.
"""
from __future__ import annotations

import numpy as np

from .constants import METHOD_IDS
from .errors import VoxaoError
from .gradient import GradientVolume
from .pyramid import ElementPyramid
from .runtime import event_ms, round_up
# the stages' public names, importable from here as before the split
from .settings import METHODS, SCHEDULES, STENCILS, AOSettings  # noqa: F401
from .unproject import ITEM_LOCAL_SIZE, Unprojector, normals_from_positions  # noqa: F401

try:
    import pyopencl as cl
    import pyopencl.array as cla
except Exception:  # pragma: no cover - reported by runtime.get_runtime
    cl = cla = None

#: The AO kernels run in chunks of receivers: the first this many, later ones sized to take
#: about AO_CHUNK_MS each (an interrupt waits for the running chunk).
AO_FIRST_CHUNK = 256
AO_CHUNK_MS = 250.0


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


def work_totals(runtime, work, n) -> np.ndarray:
    """(4,) int64 sums over the first n receivers of a kernel's uint4 ``work`` counters
    (lookups, far terms, empty and visited nodes), reduced on the device (cl/denoise.cl
    voxao_sum_work): 32 bytes come back instead of 16 per receiver."""
    if not n:
        return np.zeros(4, np.int64)
    def defines_for(local):
        return dict(VOXAO_SUM_LOCAL=local)
    kern, local = runtime.fitted_kernel('denoise.cl', 'voxao_sum_work', SUM_LOCAL, defines_for)
    totals = cla.empty(runtime.queue, 4, np.uint64)
    event = runtime.launch(kern, local, local, work.data, np.int32(n), totals.data)
    return runtime.to_host(totals, wait_for=[event]).astype(np.int64)


#: wanted work-group size of the work-counter sum (a power of two; clipped to the device)
SUM_LOCAL = 64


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
        image, event = frame.scatter_device(occlusion, receivers)
        stats['device_bytes_ao'] += image.nbytes
        return frame.to_host(image, [event] if event else None), \
            {**receivers.stats, **stats}

    #: the mesh's BVH, where the estimator holds one (the hybrid): its elements may take the
    #: mesh's normals
    bvh = None

    @property
    def pyramid(self) -> ElementPyramid:
        """The volume's element pyramid with this estimator's element placement."""
        return self.volume.pyramid_for(*self.settings.pyramid_placement(self.bvh))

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

    def program_defines(self, local_size=ITEM_LOCAL_SIZE, start_level=0) -> dict:
        """The ``-D`` options of this estimator's AO build (storage, method, bins, lift, far
        field, pyramid): a kernel that reads the same volume the same way builds with them."""
        return self._defines(local_size, start_level)

    def _defines(self, local_size, start_level=0):
        s = self.settings
        return dict(VOXAO_STORAGE=self.volume.storage.define, VOXAO_METHOD=METHOD_IDS[s.method],
                    VOXAO_BIN_RINGS=s.rings, VOXAO_BIN_SECTORS=s.sectors,
                    VOXAO_LIFT=float(s.lift_vox), VOXAO_TANGENT_SLAB=float(s.tangent_slab_vox),
                    VOXAO_LOCAL_SIZE=local_size, VOXAO_FAR_KAPPA=float(s.far_field),
                    VOXAO_FACE_OFFSET=float(s.face_offset_vox),
                    VOXAO_ELEMENT_INSET=float(s.element_inset_vox),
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
        if self.settings.skip:
            pyramid = self.pyramid
            args += pyramid.kernel_args()

        def defines_for(local):  # one entry kernel; schedule and skipping are build options
            start = 0 if not self.settings.skip else \
                self.pyramid.start_level(self.radius_vox, 1 if schedule == 'item' else local)
            return dict(self._defines(local, start), VOXAO_SCHEDULE_GROUP=int(schedule == 'group'),
                        VOXAO_SKIP=int(bool(self.settings.skip)))
        if schedule == 'item':
            kern = rt.kernel('ao.cl', 'voxao_ao', **defines_for(ITEM_LOCAL_SIZE))
            local = rt.local_size(ITEM_LOCAL_SIZE, kern)
        else:
            kern, local = rt.fitted_kernel('ao.cl', 'voxao_ao', self.group_local_size(),
                                           defines_for)
            stats['group_size'] = local
        def launch(k0, m):
            sub = [sub_region(buf, k0, m, width) for buf, width in
                   ((pos_voxel.data, 16), (normal_list.data, 16), (occlusion.data, 4),
                    (work.data, 16))]
            chunk_args = [sub[0], sub[1], np.int32(m), *args[3:6], sub[2], sub[3], *args[8:]]
            items = m if schedule == 'item' else m * local  # a group per receiver
            return event_ms(rt.launch(kern, items, local, *chunk_args))
        run_in_chunks(rt, n, launch, stats)
        totals = work_totals(rt, work, n)
        stats.update(voxel_lookups=int(totals[0]), far_terms=int(totals[1]),
                     nodes_skipped_empty=int(totals[2]), nodes_visited=int(totals[3]))
        stats['lookups_per_s'] = stats['voxel_lookups'] / max(stats['ao_ms'] * 1e-3, 1e-12)
        return occlusion, stats

    def occlusion_voxel(self, pos_voxel, normals):
        """Occlusion sums (N,) float32 and stats for receivers at continuous voxel coordinates
        (N, 3) with unit normals (N, 3)."""
        n = len(pos_voxel)
        occ, stats = self.run(*self.receivers_on_device(pos_voxel, normals), n)
        return self.runtime.to_host(occ, n), stats

    def receivers_on_device(self, pos_voxel, normals):
        """(positions, normals) as padded float4 device arrays, from (N, 3) each."""
        out = []
        for a in (pos_voxel, normals):
            a4 = np.zeros((len(a), 4), np.float32)
            a4[:, :3] = a
            out.append(self.runtime.to_device(a4))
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
