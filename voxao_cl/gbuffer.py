"""The G-buffer every AO stage reads: per-pixel hit distance, world position, normal, face id.

Produced either by primary rays through the BVH (:func:`render_gbuffer`) or from a user's own
depth buffer (:func:`gbuffer_from_depth`). Lengths are in the mesh's world units; arrays are
(H, W[, 3]) with row 0 at the top, as :class:`voxao_cl.camera.Camera`.
"""
from __future__ import annotations

import os
from dataclasses import dataclass, field

import numpy as np

from .bvh import TRACE_FILE, as_bvh
from .camera import DEPTH_KINDS, Camera, check_near_far, depth_from_view_z, view_z_from_depth
from .errors import VoxaoError

PRIMARY_LOCAL = (8, 8)


@dataclass
class GBuffer:
    """Per-pixel surface data for one camera.

    * ``camera``: the :class:`Camera` (H = camera.height, W = camera.width).
    * ``mask`` (H, W) bool: True where a surface is seen (foreground).
    * ``distance`` (H, W) float32: hit distance along the unit pixel ray, world units;
      +inf on background.
    * ``pos_world`` (H, W, 3) float64: eye + distance * ray (computed in float64 on the
      host); NaN on background.
    * ``normal_world`` (H, W, 3) float32 unit geometric normals facing the camera
      (normal . ray < 0); NaN on background; None when unknown (estimate them later).
    * ``tri_id`` (H, W) int32 face index into the mesh, -1 on background; None when unknown.
    * ``near``, ``far``: the clip planes ``depth`` uses (world units, along forward).
    * ``depth`` (H, W) float32 OpenGL window depth in [0, 1]; 1.0 on background.
    * ``stats``: timings and counts (``gbuffer_ms``: kernel time in milliseconds).
    """

    camera: Camera
    mask: np.ndarray
    distance: np.ndarray
    pos_world: np.ndarray
    normal_world: np.ndarray | None
    tri_id: np.ndarray | None
    near: float
    far: float
    depth: np.ndarray
    stats: dict = field(default_factory=dict)

    @property
    def shape(self) -> tuple:
        return (self.camera.height, self.camera.width)

    @property
    def view_z(self) -> np.ndarray:
        """(H, W) float64 eye-space depth along the camera's forward axis; +inf on background."""
        _, _, f = self.camera.basis()
        cos = self.camera.ray_directions() @ f
        with np.errstate(invalid='ignore'):
            z = self.distance.astype(np.float64) * cos
        return np.where(self.mask, z, np.inf)

    @property
    def foreground_count(self) -> int:
        return int(self.mask.sum())

    # -- persistence ---------------------------------------------------------------------
    def save(self, path) -> None:
        """Write an ``.npz`` file (camera, arrays, near/far)."""
        c = self.camera
        arrays = dict(eye=c.eye, target=c.target, up=c.up,
                      cam=np.array([c.fov_deg, c.width, c.height], np.float64),
                      near_far=np.array([self.near, self.far], np.float64),
                      mask=self.mask, distance=self.distance, pos_world=self.pos_world,
                      depth=self.depth)
        if self.normal_world is not None:
            arrays['normal_world'] = self.normal_world
        if self.tri_id is not None:
            arrays['tri_id'] = self.tri_id
        np.savez_compressed(os.fspath(path), **arrays)

    @classmethod
    def load(cls, path) -> 'GBuffer':
        """Read a file written by :meth:`save`."""
        path = os.fspath(path)
        if not os.path.exists(path):
            raise VoxaoError(f'G-buffer file not found: {path}')
        try:
            z = np.load(path)
            fov, w, h = z['cam']
            camera = Camera(z['eye'], z['target'], z['up'], float(fov), int(w), int(h))
            return cls(camera=camera, mask=z['mask'], distance=z['distance'],
                       pos_world=z['pos_world'],
                       normal_world=z['normal_world'] if 'normal_world' in z else None,
                       tri_id=z['tri_id'] if 'tri_id' in z else None,
                       near=float(z['near_far'][0]), far=float(z['near_far'][1]),
                       depth=z['depth'])
        except (KeyError, ValueError, OSError) as exc:
            raise VoxaoError(f'{path}: not a voxao G-buffer file ({exc})') from None


def _finish(camera, mask, distance, normals, tri_id, near, far, stats=None) -> GBuffer:
    """Build the GBuffer fields derived from the distance (float64 positions, window depth)."""
    dirs = camera.ray_directions()
    dist64 = np.where(mask, distance.astype(np.float64), np.nan)
    pos = camera.eye + dist64[..., None] * dirs
    _, _, f = camera.basis()
    z = dist64 * (dirs @ f)
    with np.errstate(invalid='ignore', divide='ignore'):
        depth = depth_from_view_z(z, 'window', near, far)
    depth = np.where(mask, depth, 1.0).astype(np.float32)
    distance = np.where(mask, distance, np.inf).astype(np.float32)
    return GBuffer(camera=camera, mask=mask, distance=distance, pos_world=pos,
                   normal_world=normals, tri_id=tri_id, near=float(near), far=float(far),
                   depth=depth, stats=stats or {})


def trace_primary(bvh, camera: Camera, runtime=None) -> dict:
    """Run the primary-ray kernel; raw per-pixel outputs as a dict of (H, W[, 3]) arrays:
    ``distance`` float32 (+inf on background), ``tri_id`` int32 (-1), ``normal`` float32
    (NaN), ``pos_local`` float32 kernel hit positions relative to ``bvh.origin_world`` (NaN),
    and ``ms`` the kernel time."""
    import pyopencl as cl
    from .runtime import event_ms, get_runtime, round_up, to_float4
    bvh = as_bvh(bvh)
    rt = get_runtime(runtime)
    nodes, tris = bvh.to_device(rt)
    w, h = camera.width, camera.height
    _, right_s, up_s, forward = camera.kernel_frame()
    eye = to_float4(bvh.to_local(camera.eye))
    mf = cl.mem_flags
    n = w * h
    b_dist = cl.Buffer(rt.context, mf.WRITE_ONLY, 4 * n)
    b_tri = cl.Buffer(rt.context, mf.WRITE_ONLY, 4 * n)
    b_nrm = cl.Buffer(rt.context, mf.WRITE_ONLY, 16 * n)
    b_pos = cl.Buffer(rt.context, mf.WRITE_ONLY, 16 * n)
    kern = rt.kernel(TRACE_FILE, 'voxao_primary', **bvh.program_defines())
    lx, ly = rt.local_shape(PRIMARY_LOCAL, kern)
    kern.set_args(nodes, tris, np.int32(w), np.int32(h), eye, right_s, up_s, forward,
                  np.float32(0.0), np.float32(np.inf), b_dist, b_tri, b_nrm, b_pos)
    ev = cl.enqueue_nd_range_kernel(rt.queue, kern, (round_up(w, lx), round_up(h, ly)),
                                    (lx, ly))
    ms = event_ms(ev)
    dist = np.empty((h, w), np.float32)
    tri = np.empty((h, w), np.int32)
    nrm = np.empty((h, w, 4), np.float32)
    pos = np.empty((h, w, 4), np.float32)
    for host, buf in ((dist, b_dist), (tri, b_tri), (nrm, b_nrm), (pos, b_pos)):
        cl.enqueue_copy(rt.queue, host, buf)
    rt.queue.finish()
    return {'distance': dist, 'tri_id': tri, 'normal': np.ascontiguousarray(nrm[..., :3]),
            'pos_local': np.ascontiguousarray(pos[..., :3]), 'ms': ms}


def render_gbuffer(mesh_or_bvh, camera: Camera, runtime=None, near=None, far=None) -> GBuffer:
    """Primary rays through every pixel centre against the mesh (one work-item per pixel).

    ``mesh_or_bvh``: a :class:`~voxao_cl.bvh.BVH` or anything ``as_mesh`` accepts.
    ``near``/``far`` default to ``camera.near_far_for_bounds(mesh bounds)``; they only define
    ``depth`` (hits are not clipped). ``stats['gbuffer_ms']`` is the kernel time.
    """
    if not isinstance(camera, Camera):
        raise VoxaoError(f'render_gbuffer needs a Camera, got {type(camera).__name__}')
    from .runtime import get_runtime
    from .scene import check_frame_memory
    check_frame_memory(camera, get_runtime(runtime))  # before the per-pixel buffers
    bvh = as_bvh(mesh_or_bvh)
    if near is None or far is None:
        n0, f0 = camera.near_far_for_bounds(bvh.bounds_world)
        near = n0 if near is None else near
        far = f0 if far is None else far
    check_near_far(near, far)
    raw = trace_primary(bvh, camera, runtime)
    mask = raw['tri_id'] >= 0
    return _finish(camera, mask, raw['distance'], raw['normal'], raw['tri_id'], near, far,
                   stats={'gbuffer_ms': raw['ms'], 'rays': camera.width * camera.height,
                          'foreground': int(mask.sum())})


def gbuffer_from_depth(camera: Camera, depth, kind: str = 'window', near=None, far=None,
                       normals=None) -> GBuffer:
    """A G-buffer from a depth image of your own renderer, (H, W) = (height, width).

    ``kind``: ``'window'`` OpenGL window depth in [0, 1] (needs near/far), ``'reverse'``
    reverse-Z (needs near; far may be inf), ``'linear'`` eye-space z along forward, or
    ``'distance'`` along the unit pixel ray. Background: non-finite depths, window depth >= 1,
    reverse depth <= 0, linear/distance <= 0. ``normals`` (H, W, 3) world-space, optional
    (normalised and flipped to face the camera); None leaves ``normal_world`` None.
    For linear/distance depths without near/far, they are taken from the data; an infinite
    reverse-Z far plane is likewise replaced by one from the data (only ``depth`` uses it).
    """
    if not isinstance(camera, Camera):
        raise VoxaoError(f'gbuffer_from_depth needs a Camera, got {type(camera).__name__}')
    if kind not in DEPTH_KINDS:
        raise VoxaoError(f'unknown depth kind {kind!r}; use one of {", ".join(DEPTH_KINDS)}')
    try:
        d = np.asarray(depth, np.float64)
    except (TypeError, ValueError):
        raise VoxaoError('depth must be a numeric (H, W) array') from None
    shape = (camera.height, camera.width)
    if d.shape != shape:
        raise VoxaoError(f'depth shape {d.shape} does not match the camera\'s (height, width) '
                         f'{shape}')
    if kind in ('window', 'reverse'):
        if near is None or (far is None and kind == 'window'):
            raise VoxaoError(f'{kind} depth needs the near and far planes it was rendered with')
        if far is None:
            far = np.inf
        check_near_far(near, far if np.isfinite(far) else near * 2)
    finite = np.isfinite(d)
    with np.errstate(invalid='ignore'):
        if kind == 'window':
            fg = finite & (d < 1.0)
        elif kind == 'reverse':
            fg = finite & (d > 0.0)
        else:
            fg = finite & (d > 0.0)
    dirs = camera.ray_directions()
    _, _, f = camera.basis()
    cos = dirs @ f
    with np.errstate(invalid='ignore', divide='ignore'):
        if kind == 'distance':
            dist = d
        else:
            z = view_z_from_depth(d, kind, near, far)
            dist = z / cos
    fg &= np.isfinite(dist) & (dist > 0)
    dist = np.where(fg, dist, np.inf)
    if fg.any():
        z_fg = (dist * cos)[fg]
        if near is None:
            near = float(z_fg.min()) * 0.99
        if far is None or not np.isfinite(far):
            far = float(z_fg.max()) * 1.01 + 1e-6 * float(z_fg.max())
    else:
        near = 1.0 if near is None else near
        far = (near * 2.0) if (far is None or not np.isfinite(far)) else far
    if not (far > near):
        far = near * (1.0 + 1e-6) + 1e-12
    nrm = None
    if normals is not None:
        nrm = np.asarray(normals, np.float64)
        if nrm.shape != shape + (3,):
            raise VoxaoError(f'normals shape {nrm.shape} does not match the camera\'s '
                             f'{shape + (3,)}')
        length = np.linalg.norm(nrm, axis=-1, keepdims=True)
        with np.errstate(invalid='ignore', divide='ignore'):
            nrm = nrm / length
        nrm = np.where((nrm * dirs).sum(-1, keepdims=True) > 0, -nrm, nrm)
        nrm = np.where(fg[..., None] & np.isfinite(nrm).all(-1, keepdims=True), nrm, np.nan)
        nrm = nrm.astype(np.float32)
    # positions from the float64 distance (not the float32 copy kept in the G-buffer)
    gb = _finish(camera, fg, dist.astype(np.float32), nrm, None, near, far,
                 stats={'source': f'depth:{kind}', 'foreground': int(fg.sum())})
    gb.pos_world = camera.eye + np.where(fg, dist, np.nan)[..., None] * dirs
    return gb
