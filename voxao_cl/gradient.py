"""The gradient volume: oriented surface elements of a voxel grid, on the device.

:class:`GradientVolume` runs cl/normals.cl (central differences, or the Sobel stencil as two
separable passes) and keeps the elements in the chosen storage (image3d, image2d_array or
buffer); its :attr:`~GradientVolume.pyramid` (:mod:`voxao_cl.pyramid`) lets the AO sums skip
empty space. The elements stay on the device: they are counted there, copied into an image
there, and read back to the host only when :attr:`~GradientVolume.elements_host` is asked for.
"""
from __future__ import annotations

import time

import numpy as np

from .constants import FACE_OFFSET_VOX
from .pyramid import ElementPyramid
from .runtime import event_ms
from .settings import STENCILS

try:
    import pyopencl as cl
    import pyopencl.array as cla
except Exception:  # pragma: no cover - reported by runtime.get_runtime
    cl = cla = None


class GradientVolume:
    """Surface elements of a voxel grid on the device (see cl/normals.cl).

    ``elements_buffer`` (nz*ny*nx*4,) float16 device array: outward normal times area in h^2,
    occupancy; ``elements_host`` the same as a (nz, ny, nx, 4) host array (read back on first
    use). ``storage``: the :class:`voxao_cl.storage.VolumeStorage` the AO kernels read.
    ``element_count``: voxels whose |e| sum reaches MIN_ELEMENT_AREA (counted on the device).
    ``direct``: the one-pass kernel that reads the occupancy storage voxel by voxel with bounds
    checks (the Sobel stencil as 27 differences), kept for the tests that compare it with the
    default: the occupancy in a padded buffer, central differences in one pass and the Sobel
    stencil in three separable passes (steps, [1 2 1] along one axis across each component,
    then along the other), the same elements bit for bit. ``placement``: the
    :meth:`pyramid_for` arguments of :attr:`pyramid` (the scene's estimator's,
    :meth:`voxao_cl.settings.AOSettings.pyramid_placement`); another estimator over the same
    volume asks :meth:`pyramid_for` its own.
    """

    LOCAL = (8, 4, 2)

    def __init__(self, runtime, grid, storage='auto', stencil='central', direct=False,
                 placement=(FACE_OFFSET_VOX, 0.0, None, 0.0)):
        from .grid import check_memory
        t0 = time.perf_counter()
        self.runtime = runtime
        self.grid = grid
        check_memory(grid.dims, False, 0, runtime, elements=True)  # before allocating
        nx, ny, nz = grid.dims
        out = cla.empty(runtime.queue, nx * ny * nz * 4, np.float16)
        if runtime.is_simulator:  # Oclgrind may carry a released buffer's "uninitialised"
            runtime.fill_zero(out.data, out.nbytes)  # state into this one (docs/portability.md)
        count = cla.zeros(runtime.queue, 1, np.uint32)
        events = self._run(storage, out, count, STENCILS.index(stencil), direct)
        self.elements_buffer = out  # the pyramid is built from this copy
        self.storage = self._storage_for(out, storage)
        self.element_count = int(count.get()[0])
        self.normals_ms = sum(event_ms(e) for e in events)
        self._elements_host = None
        self._pyramids = {}
        self.placement = tuple(placement)
        self.wall_ms = 1e3 * (time.perf_counter() - t0)

    def _run(self, storage, out, count, stencil_id, direct):
        """Enqueue the gradient kernel(s) into ``out`` (float16) and ``count``; returns
        the kernels' events."""
        rt, (nx, ny, nz) = self.runtime, self.grid.dims
        dims4 = np.array([nx, ny, nz, 0], np.int32)
        if not direct:
            return self._run_padded(dims4, out, count, stencil_id)
        from .storage import VolumeStorage
        occupancy = VolumeStorage.upload(rt, self.grid.occupancy, storage)
        kern = rt.kernel('normals.cl', 'voxao_gradient_volume', VOXAO_STORAGE=occupancy.define,
                         VOXAO_NORMAL_STENCIL=stencil_id)
        events = [rt.launch(kern, (nx, ny, nz), rt.local_shape(self.LOCAL, kern),
                            occupancy.mem, dims4, out.data, count.data)]
        occupancy.release()
        return events

    def _run_padded(self, dims4, out, count, stencil_id):
        """The occupancy written into a buffer padded by 3 empty voxels a side (a rectangular
        copy, no host temporary), then central differences in one pass, or the separable
        Sobel (cl/normals.cl): steps, smoothing along one axis and along the other, in
        one-voxel padded char4 volumes. Returns the kernels' events."""
        rt, occ, mf = self.runtime, self.grid.occupancy, cl.mem_flags
        odims, pdims = (dims4 + np.array([p, p, p, 0], np.int32) for p in (6, 2))
        padded = cl.Buffer(rt.context, mf.READ_ONLY, size=int(np.prod(odims[:3])))
        ev_zero = rt.fill_zero(padded, int(np.prod(odims[:3])))
        ev_copy = cl.enqueue_copy(
            rt.queue, padded, occ, buffer_origin=(3, 3, 3), host_origin=(0, 0, 0),
            region=tuple(int(d) for d in dims4[:3]),
            buffer_pitches=(int(odims[0]), int(odims[0] * odims[1])),
            host_pitches=(int(dims4[0]), int(dims4[0] * dims4[1])), wait_for=[ev_zero],
            is_blocking=False)
        k_out = rt.kernel('normals.cl', 'voxao_gradient_elements',
                          VOXAO_NORMAL_STENCIL=stencil_id)
        if stencil_id == 0:
            events = [rt.launch(k_out, dims4[:3], rt.local_shape(self.LOCAL, k_out), padded,
                                odims, dims4, out.data, count.data, wait_for=[ev_copy])]
            padded.release()
            return events
        events = [ev_copy]  # the kernels' events follow; normals_ms counts only those
        steps, smooth = (cl.Buffer(rt.context, mf.READ_WRITE, size=4 * int(np.prod(pdims[:3])))
                         for _ in range(2))
        k_steps, k_smooth = (rt.kernel('normals.cl', name) for name in (
            'voxao_gradient_steps', 'voxao_gradient_smooth1'))
        events.append(rt.launch(k_steps, pdims[:3], rt.local_shape(self.LOCAL, k_steps),
                                padded, odims, pdims, steps, wait_for=events[-1:]))
        events.append(rt.launch(k_smooth, pdims[:3], rt.local_shape(self.LOCAL, k_smooth),
                                steps, pdims, smooth, wait_for=events[-1:]))
        events.append(rt.launch(k_out, dims4[:3], rt.local_shape(self.LOCAL, k_out),
                                smooth, pdims, dims4, out.data, count.data,
                                wait_for=events[-1:]))
        for buf in (padded, steps, smooth):
            buf.release()
        return events[1:]

    def _storage_for(self, out, storage):
        """The storage the AO kernels read: the kernel's output buffer itself, or an image
        filled from it on the device (no host round trip)."""
        from .storage import VolumeStorage
        kind, reason = VolumeStorage.choose_kind(self.runtime, storage, self.grid.dims, 4,
                                                 out.nbytes)
        if kind == 'buffer':  # the kernel's output is already that buffer: no second copy
            return VolumeStorage('buffer', out.data, np.array([*self.grid.dims, 0], np.int32),
                                 out.nbytes, 4, reason)
        return VolumeStorage.from_buffer(self.runtime, out.data, self.grid.dims, kind, reason)

    @property
    def elements_host(self) -> np.ndarray:
        """(nz, ny, nx, 4) float16 host copy of the elements, read back once on first use."""
        if self._elements_host is None:
            nx, ny, nz = self.grid.dims
            self._elements_host = self.elements_buffer.get().reshape(nz, ny, nx, 4)
        return self._elements_host

    @property
    def pyramid(self) -> 'ElementPyramid':
        """The element pyramid of the volume's own ``placement``, built on first use and
        kept."""
        return self.pyramid_for(*self.placement)

    def pyramid_for(self, face_offset_vox: float, inset_vox: float, normals_bvh=None,
                    fold_area: float = 0.0) -> 'ElementPyramid':
        """The element pyramid whose elements sit ``face_offset_vox`` from their voxel
        centres and ``inset_vox`` back along their normals (cl/common.h,
        voxao_element_position), with the mesh's normals when ``normals_bvh`` is the mesh's
        BVH and the elements below ``fold_area`` folded into their bricks' lists; built on
        first use and kept: one per placement asked for."""
        key = (float(face_offset_vox), float(inset_vox), normals_bvh, float(fold_area))
        if key not in self._pyramids:
            self._pyramids[key] = ElementPyramid(self.runtime, self, *key)
        return self._pyramids[key]

    @property
    def pyramids(self) -> list:
        """The pyramids built so far."""
        return list(self._pyramids.values())

    @property
    def stats(self) -> dict:
        return {'normals_ms': self.normals_ms, 'surface_elements': self.element_count,
                'storage': self.storage.kind, 'storage_fallback': self.storage.fallback_reason,
                'elements_bytes': int(self.storage.nbytes)}
