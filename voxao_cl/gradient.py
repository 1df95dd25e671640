"""The gradient volume: oriented surface elements of a voxel grid, on the device.

:class:`GradientVolume` runs cl/normals.cl (central differences or a Sobel stencil) and keeps
the elements in the chosen storage (image3d, image2d_array or buffer); its
:attr:`~GradientVolume.pyramid` (:mod:`voxao_cl.pyramid`) lets the AO sums skip empty space.
"""
from __future__ import annotations

import numpy as np

from .constants import MIN_ELEMENT_AREA
from .pyramid import ElementPyramid
from .runtime import event_ms, round_up
from .settings import STENCILS

try:
    import pyopencl as cl
    import pyopencl.array as cla
except Exception:  # pragma: no cover - reported by runtime.get_runtime
    cl = cla = None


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
