"""Visible-pixel compaction and sub-voxel unprojection of a depth buffer (cl/unproject.cl),
and normals from depth derivatives for buffers that come without them."""
from __future__ import annotations

import numpy as np

from .constants import DEPTH_KIND_IDS
from .errors import VoxaoError
from .runtime import event_ms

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
        """As :meth:`run_device` for host arrays, uploaded here: depth (H, W) float32 in the
        meaning of ``kind``; normals (H, W, 3) unit, facing the camera."""
        rt = self.runtime
        normal4 = np.zeros((camera.width * camera.height, 4), np.float32)
        normal4[:, :3] = np.asarray(normals, np.float32).reshape(-1, 3)
        depth_dev = rt.to_device(np.asarray(depth, np.float32).ravel())
        normal_dev = rt.to_device(normal4)
        out = self.run_device(camera, depth_dev, normal_dev, grid, kind, near, far)
        out[-1]['device_bytes_unproject'] += depth_dev.nbytes + normal_dev.nbytes
        return out

    def run_gbuffer(self, gbuffer, grid):
        """The receivers of a device :class:`voxao_cl.gbuffer.GBuffer` (its buffers read in
        place: nothing is uploaded)."""
        return self.run_device(gbuffer.camera, gbuffer.depth_dev, gbuffer.normal_dev, grid,
                               gbuffer.depth_kind, gbuffer.depth_near, gbuffer.depth_far)

    def run_device(self, camera, depth_dev, normal_dev, grid, kind='distance', near=1.0,
                   far=2.0):
        """Device arrays (pixel_list, pos_voxel, normal_list), count and stats.

        depth_dev: H*W float32 in the meaning of ``kind``; normal_dev: H*W float4 normals
        facing the camera (a pixel with none faces the eye). Positions are computed relative
        to the grid origin. Only the receiver count comes back to the host; the unprojection
        is enqueued behind it and not waited for (``stats['events']`` hold its event)."""
        rt, queue = self.runtime, self.runtime.queue
        if kind not in DEPTH_KIND_IDS:
            raise VoxaoError(f'unknown depth kind {kind!r}; use one of '
                             f'{", ".join(DEPTH_KIND_IDS)}')
        n_pix = camera.width * camera.height
        def defines_for(local):  # the compaction's local size is a compile-time constant
            return dict(VOXAO_DEPTH_KIND=DEPTH_KIND_IDS[kind], VOXAO_LOCAL_SIZE=local)
        pixel_list = cla.empty(queue, n_pix, np.int32)
        count = cla.zeros(queue, 1, np.int32)
        compact, c_local = rt.fitted_kernel('unproject.cl', 'voxao_compact_pixels',
                                            COMPACT_LOCAL_SIZE, defines_for)
        e1 = rt.launch(compact, n_pix, c_local, depth_dev.data, np.int32(n_pix),
                       pixel_list.data, count.data)
        n = int(rt.to_host(count, wait_for=[e1])[0])
        stats = {'compact_ms': event_ms(e1), 'pixels_shaded': n,
                 'pixels_skipped_background': n_pix - n, 'unproject_ms': 0.0, 'events': []}
        pos = cla.empty(queue, max(n, 1) * 4, np.float32)
        nrm = cla.empty(queue, max(n, 1) * 4, np.float32)
        if n:
            eye, right_s, up_s, forward = camera.kernel_frame()
            eye_grid = np.zeros(4, np.float32)
            eye_grid[:3] = camera.eye - grid.origin_world  # in float64, then float32
            unproject = rt.kernel('unproject.cl', 'voxao_unproject', **defines_for(c_local))
            u_local = rt.local_size(ITEM_LOCAL_SIZE, unproject)
            e2 = rt.launch(unproject, n, u_local, pixel_list.data, np.int32(n), depth_dev.data,
                           normal_dev.data, np.int32(camera.width), np.int32(camera.height),
                           eye_grid, right_s, up_s, forward, np.float32(grid.voxel_size),
                           np.float32(near), np.float32(far), pos.data, nrm.data)
            stats['events'].append(('unproject_ms', e2))
        stats['device_bytes_unproject'] = sum(a.nbytes for a in (pixel_list, count, pos, nrm))
        return pixel_list, pos, nrm, n, stats


def count_fill_seeds(runtime, gbuffer, grid, occupancy_dev, backoff_vox) -> int:
    """How many pixels of the device ``gbuffer`` may have their seen-air seed (see
    :func:`voxao_cl.freespace.seed_points`) in an occupied voxel of ``grid``
    (``occupancy_dev``: its occupancy as uchar, on the device). Conservative (0 means none
    does); only this count comes back to the host."""
    camera = gbuffer.camera
    kind = gbuffer.depth_kind
    kern = runtime.kernel('unproject.cl', 'voxao_count_fill_seeds',
                          VOXAO_DEPTH_KIND=DEPTH_KIND_IDS[kind])
    count = cla.zeros(runtime.queue, 1, np.int32)
    _, right_s, up_s, forward = camera.kernel_frame()
    eye_grid = np.zeros(4, np.float32)
    eye_grid[:3] = camera.eye - grid.origin_world
    dims4 = np.array(list(grid.dims) + [0], np.int32)
    local = runtime.local_shape((8, 8), kern)
    ev = runtime.launch(kern, (camera.width, camera.height), local, gbuffer.depth_dev.data,
                        np.int32(camera.width), np.int32(camera.height), eye_grid, right_s,
                        up_s, forward, np.float32(grid.voxel_size),
                        np.float32(gbuffer.depth_near), np.float32(gbuffer.depth_far),
                        np.float32(backoff_vox), occupancy_dev.data, dims4, count.data)
    return int(runtime.to_host(count, wait_for=[ev])[0])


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
