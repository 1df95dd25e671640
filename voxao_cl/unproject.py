"""Visible-pixel compaction and sub-voxel unprojection of a depth buffer (cl/unproject.cl),
and normals from depth derivatives for buffers that come without them."""
from __future__ import annotations

import numpy as np

from .constants import DEPTH_KIND_IDS
from .errors import VoxaoError
from .runtime import event_ms, round_up

try:
    import pyopencl as cl
    import pyopencl.array as cla
except Exception:  # pragma: no cover - reported by runtime.get_runtime
    cl = cla = None

COMPACT_LOCAL_SIZE = 64
ITEM_LOCAL_SIZE = 64  # wanted sizes: Runtime.local_size clips them to the device and kernel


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
