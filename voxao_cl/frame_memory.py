"""Whether a frame of a given size fits the host and the device, checked before anything is
allocated. Read by :mod:`voxao_cl.gbuffer` and :mod:`voxao_cl.scene` (a module of its own so
neither imports the other for it)."""
from __future__ import annotations

from .constants import BIN_RINGS, BIN_SECTORS, HYBRID_BIN_RINGS, HYBRID_BIN_SECTORS
from .errors import VoxaoError

#: Host bytes one pixel of a frame costs at most (G-buffer, float64 rays and positions,
#: unprojection and AO lists), and the largest per-pixel device buffer: the hybrid's sparse
#: far field keeps a float per direction bin and receiver (at the default bins).
FRAME_HOST_BYTES_PER_PIXEL = 400
FRAME_DEVICE_BYTES_PER_PIXEL = 4 * max(BIN_RINGS * BIN_SECTORS,
                                       HYBRID_BIN_RINGS * HYBRID_BIN_SECTORS)


def check_frame_memory(camera, runtime=None):
    """Refuse (VoxaoError) an image size whose frame cannot fit half the host's memory or the
    device's largest allocation, before anything is allocated."""
    from .voxels import HOST_MEMORY_FRACTION, _physical_memory
    n_pix = int(camera.width) * int(camera.height)
    size = f'{camera.width}x{camera.height}'
    gib = 2.0 ** 30
    phys = _physical_memory()
    need = FRAME_HOST_BYTES_PER_PIXEL * n_pix
    if phys and need > HOST_MEMORY_FRACTION * phys:
        raise VoxaoError(f'a {size} frame needs about {need / gib:.1f} GiB of host memory, more '
                         f'than half of this machine\'s {phys / gib:.1f} GiB; choose a smaller '
                         '--size')
    if runtime is not None:
        limit = runtime.properties['max_alloc_bytes']
        if FRAME_DEVICE_BYTES_PER_PIXEL * n_pix > limit:
            raise VoxaoError(f'a {size} frame needs {FRAME_DEVICE_BYTES_PER_PIXEL * n_pix / gib:.2f}'
                             f' GiB buffers but {runtime.name} allocates at most '
                             f'{limit / gib:.2f} GiB at once; choose a smaller --size')
