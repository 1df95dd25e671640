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
    * ``pos_world`` (H, W, 3) float64: ray origin + distance * ray (computed in float64 on
      the host; the origin is the eye, or the pixel's point on the eye plane for an
      orthographic camera); NaN on background.
    * ``normal_world`` (H, W, 3) float32 unit geometric normals facing the camera
      (normal . ray < 0); NaN on background; None when unknown (estimate them later).
    * ``tri_id`` (H, W) int32 face index into the mesh, -1 on background; None when unknown.
    * ``near``, ``far``: the clip planes ``depth`` uses (world units, along forward).
    * ``depth`` (H, W) float32 OpenGL window depth in [0, 1]; 1.0 on background.
    * ``object_id`` (H, W) int32 object of the face seen (``Mesh.object_ids``), -1 on
      background; None when unknown.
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
    object_id: np.ndarray = None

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
                      intrinsics=np.asarray(c.pixel_mapping(), np.float64),
                      ortho_height=np.float64(np.nan if c.ortho_height is None
                                              else c.ortho_height),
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
            ortho = float(z['ortho_height']) if 'ortho_height' in z else np.nan
            camera = Camera(z['eye'], z['target'], z['up'], float(fov), int(w), int(h),
                            intrinsics=z['intrinsics'] if 'intrinsics' in z else None,
                            ortho_height=ortho if np.isfinite(ortho) else None)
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
    pos = camera.ray_origins() + dist64[..., None] * dirs
    _, _, f = camera.basis()
    z = dist64 * (dirs @ f)
    with np.errstate(invalid='ignore', divide='ignore'):
        depth = depth_from_view_z(z, 'window', near, far, camera.orthographic)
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
            'pos_local': np.ascontiguousarray(pos[..., :3]), 'ms': ms,
            'device_bytes': sum(b.size for b in (b_dist, b_tri, b_nrm, b_pos))}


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
    gb = _finish(camera, mask, raw['distance'], raw['normal'], raw['tri_id'], near, far,
                 stats={'gbuffer_ms': raw['ms'], 'rays': camera.width * camera.height,
                        'device_bytes_gbuffer': raw['device_bytes'],
                        'foreground': int(mask.sum())})
    if hasattr(bvh.mesh, 'face_objects'):
        gb.object_id = bvh.mesh.face_objects(raw['tri_id'])
    return gb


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
            z = view_z_from_depth(d, kind, near, far, camera.orthographic)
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
    gb.pos_world = camera.ray_origins() + np.where(fg, dist, np.nan)[..., None] * dirs
    return gb


# -- depth buffers from files and what is wrong with an empty one ---------------------------
DEPTH_FILE_TYPES = ('.npy', '.exr', '.png')


def load_depth_file(path, kind='window', png_scale=None) -> np.ndarray:
    """A depth image (H, W) float64 from ``.npy`` (2-D numeric), ``.exr`` (first channel;
    needs the ``OpenEXR`` package) or ``.png`` (8/16-bit grey). A PNG holds integers: for
    window/reverse depth they are normalised by the type's maximum (65535 or 255); for
    linear/distance depth they are multiplied by ``png_scale`` world units (default 1; e.g.
    0.001 for millimetre depth maps) and 0 means no data."""
    path = os.fspath(path)
    if not os.path.exists(path):
        raise VoxaoError(f'depth file not found: {path}')
    ext = os.path.splitext(path)[1].lower()
    if ext not in DEPTH_FILE_TYPES:
        raise VoxaoError(f'{path}: unsupported depth file type {ext or "(none)"}; use one of '
                         f'{", ".join(DEPTH_FILE_TYPES)}')
    try:
        if ext == '.npy':
            d = np.load(path, allow_pickle=False)
        elif ext == '.exr':
            d = _read_exr(path)
        else:
            import imageio.v3 as iio
            raw = iio.imread(path)
            if raw.ndim == 3:
                raw = raw[..., 0]
            if not np.issubdtype(raw.dtype, np.integer):
                raise ValueError(f'PNG of type {raw.dtype}')
            if kind in ('window', 'reverse'):
                d = raw.astype(np.float64) / np.iinfo(raw.dtype).max
            else:
                d = np.where(raw > 0, raw.astype(np.float64) * (png_scale or 1.0), np.inf)
    except VoxaoError:
        raise
    except Exception as exc:  # numpy, imageio and OpenEXR raise many types for bad files
        raise VoxaoError(f'{path}: cannot read the depth buffer ({type(exc).__name__}: '
                         f'{str(exc).splitlines()[0] if str(exc) else "no detail"})') from None
    d = np.asarray(d)
    if d.ndim == 3 and d.shape[2] == 1:
        d = d[..., 0]
    if d.ndim != 2 or not np.issubdtype(d.dtype, np.number):
        raise VoxaoError(f'{path}: a depth buffer must be a numeric (H, W) array, got '
                         f'{d.shape} {d.dtype}')
    return d.astype(np.float64)


def _read_exr(path) -> np.ndarray:
    try:
        import OpenEXR
    except ImportError:
        raise VoxaoError('reading .exr depth needs the OpenEXR package: '
                         '`pip install OpenEXR`, or save the buffer as .npy') from None
    with OpenEXR.File(path) as f:
        channels = f.channels()
        name = next((c for c in ('Z', 'Y', 'R', 'depth', 'D') if c in channels),
                    sorted(channels)[0])
        d = np.asarray(channels[name].pixels)
    return d[..., 0] if d.ndim == 3 else d


def depth_foreground(depth, kind: str) -> np.ndarray:
    """(H, W) bool: the pixels ``kind`` reads as surface (the rule of ``cl/unproject.cl``)."""
    d = np.asarray(depth, np.float64)
    with np.errstate(invalid='ignore'):
        if kind == 'window':
            return np.isfinite(d) & (d >= 0.0) & (d < 1.0)
        if kind == 'reverse':
            return np.isfinite(d) & (d > 0.0) & (d <= 1.0)
        return np.isfinite(d) & (d > 0.0)


def explain_empty_depth(depth, kind: str, near=None, far=None) -> str:
    """Why a depth buffer in which no pixel is foreground is probably so: one sentence naming
    the likely cause (sign, kind, near/far) and what to do."""
    d = np.asarray(depth, np.float64)
    finite = d[np.isfinite(d)]
    if not finite.size:
        return ('the depth buffer holds no finite value (all NaN or infinite); foreground '
                f'{kind} depth is finite' + (' and positive in front of the camera'
                                             if kind in ('linear', 'distance') else ''))
    lo, hi = float(finite.min()), float(finite.max())
    span = f'its values span [{lo:.6g}, {hi:.6g}]'
    if kind in ('linear', 'distance'):
        if hi <= 0 and lo < 0:
            return (f'no pixel has a positive {kind} depth ({span}): the buffer looks like '
                    'OpenGL/PyVista eye-space z, which is negative in front of the camera; '
                    'negate it')
        return f'no pixel has a positive {kind} depth ({span}); is it a depth buffer at all?'
    if kind == 'window':
        if lo >= 1.0 and hi > 1.0:
            return (f'no pixel is a window depth in [0, 1) ({span}): for eye-space or ray '
                    'distances use --depth-kind linear or distance')
        if lo >= 1.0:
            return (f'every pixel is at the far plane (window depth 1, {span}): the buffer is '
                    'empty, or it is reverse-Z (use --depth-kind reverse)')
        if hi < 0:
            return (f'every window depth is negative ({span}): clip-space z in [-1, 1]? map '
                    'it with (z + 1) / 2, or negate an eye-space z and use --depth-kind linear')
    if kind == 'reverse':
        if hi <= 0 and lo < 0:
            return (f'every reverse-Z depth is negative ({span}): a sign flip? negate it, or '
                    'for eye-space z use --depth-kind linear')
        if hi <= 0:
            return ('every pixel is at reverse-Z\'s far plane (depth 0): the buffer is empty, '
                    'or it is a forward depth (use --depth-kind window)')
        if lo > 1.0:
            return (f'no pixel is a reverse-Z depth in (0, 1] ({span}): for eye-space or ray '
                    'distances use --depth-kind linear or distance')
    return (f'no pixel reads as foreground for --depth-kind {kind} ({span}); check the kind '
            f'and the near/far planes ({near}, {far})')


def check_depth_foreground(depth, kind: str, near=None, far=None) -> np.ndarray:
    """The foreground mask of a depth buffer; VoxaoError naming the likely cause when no
    pixel is foreground (instead of a silent all-background image)."""
    fg = depth_foreground(depth, kind)
    if not fg.any():
        raise VoxaoError(explain_empty_depth(depth, kind, near, far))
    return fg


def check_depth_near_mesh(pos_world, mask, bounds, min_fraction=0.5, what='depth buffer'):
    """VoxaoError when fewer than ``min_fraction`` of the foreground points lie within the
    mesh's box grown by a tenth of its diagonal: wrong near/far, kind or camera."""
    bounds = np.asarray(bounds, np.float64)
    grow = 0.1 * float(np.linalg.norm(bounds[1] - bounds[0]))
    p = np.asarray(pos_world, np.float64)[np.asarray(mask, bool)]
    inside = np.all((p >= bounds[0] - grow) & (p <= bounds[1] + grow), axis=-1)
    frac = float(inside.mean()) if len(p) else 0.0
    if frac < min_fraction:
        raise VoxaoError(f'only {100 * frac:.1f}% of the {what}\'s surface points lie near the '
                         'mesh: check --near/--far (the planes it was rendered with), '
                         '--depth-kind and the camera (it must be the one that rendered it)')
    return frac
