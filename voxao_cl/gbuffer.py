"""The G-buffer every AO stage reads: per-pixel hit distance, world position, normal, face id.

Produced either by primary rays through the BVH (:func:`render_gbuffer`) or from a user's own
depth buffer (:func:`gbuffer_from_depth`). Lengths are in the mesh's world units; arrays are
(H, W[, 3]) with row 0 at the top, as :class:`voxao_cl.camera.Camera`.
"""
from __future__ import annotations

import os

import numpy as np

from .bvh import TRACE_FILE, as_bvh
from .camera import DEPTH_KINDS, Camera, check_near_far, depth_from_view_z, view_z_from_depth
# a user's depth files and their checks, importable from here as before
from .depthbuffer import (DEPTH_FILE_TYPES, check_depth_foreground,  # noqa: F401
                          check_depth_near_mesh, depth_foreground, explain_empty_depth,
                          load_depth_file)
from .errors import VoxaoError
from .frame_memory import check_frame_memory
from .runtime import event_ms
from .unproject import normals_from_positions

try:
    import pyopencl.array as cla
except Exception:  # pragma: no cover - reported by runtime.get_runtime
    cla = None

PRIMARY_LOCAL = (8, 8)


#: The host arrays a G-buffer makes on request (see :class:`GBuffer`), each from what it
#: holds: the device buffers of a traced frame, or the user's depth buffer.
HOST_FIELDS = ('mask', 'distance', 'pos_world', 'normal_world', 'tri_id', 'depth',
               'object_id')


class GBuffer:
    """Per-pixel surface data for one camera, kept on the device; host arrays on request.

    What the frame's stages read stays in device buffers (pyopencl arrays of H*W items,
    row-major):

    * ``depth_dev`` float32 depth in the meaning of ``depth_kind`` (the traced ray distance,
      +inf on background, or the user's buffer as given), read with the planes
      ``depth_near``/``depth_far`` (cl/unproject.cl's depth kinds);
    * ``normal_dev`` float4 world normals facing the camera (xyz; NaN or 0 where unknown:
      the stages then face the pixel to the eye);
    * ``tri_dev`` int32 face index, -1 on background (traced frames only).

    Host arrays (attributes, made on first access and kept; each copy from the device is
    counted in the runtime's ``bytes_to_host``):

    * ``camera``: the :class:`Camera` (H = camera.height, W = camera.width).
    * ``mask`` (H, W) bool: True where a surface is seen (foreground).
    * ``distance`` (H, W) float32: hit distance along the unit pixel ray, world units;
      +inf on background.
    * ``pos_world`` (H, W, 3) float64: ray origin + distance * ray (float64 on the host; the
      origin is the eye, or the pixel's point on the eye plane for an orthographic camera);
      NaN on background.
    * ``normal_world`` (H, W, 3) float32 unit geometric normals facing the camera
      (normal . ray < 0); NaN on background; None when unknown (estimate them later).
    * ``tri_id`` (H, W) int32 face index into the mesh, -1 on background; None when unknown.
    * ``near``, ``far``: the clip planes ``depth`` uses (world units, along forward).
    * ``depth`` (H, W) float32 OpenGL window depth in [0, 1]; 1.0 on background.
    * ``object_id`` (H, W) int32 object of the face seen (``Mesh.object_ids``), -1 on
      background; None when unknown.
    * ``stats``: timings and counts (``gbuffer_ms``: kernel time in milliseconds).

    A G-buffer made from host arrays (:func:`gbuffer_from_depth`, :meth:`load`) uploads its
    device buffers once, on the first :meth:`on_device`.
    """

    def __init__(self, camera, near, far, stats=None, runtime=None, depth_dev=None,
                 depth_kind='distance', depth_near=1.0, depth_far=2.0, normal_dev=None,
                 tri_dev=None, face_objects=None, depth_host=None, **host):
        self.camera, self.near, self.far = camera, float(near), float(far)
        self.stats = dict(stats or {})
        self.runtime = runtime
        self.depth_dev, self.normal_dev, self.tri_dev = depth_dev, normal_dev, tri_dev
        self.depth_kind = depth_kind
        self.depth_near = 1.0 if depth_near is None else depth_near
        self.depth_far = 2.0 if depth_far is None else depth_far
        self._depth_host = depth_host  # the user's depth (float32) to upload, if any
        self._face_objects = face_objects
        self._host = {}
        for name, value in host.items():
            if name not in HOST_FIELDS:
                raise TypeError(f'GBuffer has no field {name!r}')
            self._host[name] = value
        self.events = []  # kernel events whose profiles the stats read at the end
        #: (H, W, 3) host normals to shade with instead of ``normal_world`` (a scene's choice
        #: for a depth buffer), uploaded by :meth:`on_device`
        self.shade_normals = None
        #: (H, W, 3) host positions the seen-air carving seeds from, when not pos_world
        self.seed_pos_world = None

    # -- host arrays, lazily ---------------------------------------------------------------
    def __getattr__(self, name):
        if name in HOST_FIELDS:
            host = self.__dict__['_host']
            if name not in host:
                host[name] = getattr(self, '_make_' + name)()
            return host[name]
        raise AttributeError(name)

    def __setattr__(self, name, value):
        if name in HOST_FIELDS:
            self._host[name] = value
        else:
            object.__setattr__(self, name, value)

    def _download(self, array):
        return self.runtime.to_host(array).reshape(self.shape + array.shape[1:])

    def _make_tri_id(self):
        return None if self.tri_dev is None else self._download(self.tri_dev)

    def _make_mask(self):
        if self.tri_dev is not None:
            return self.tri_id >= 0
        return np.isfinite(self.distance)

    def _make_distance(self):  # a traced G-buffer's (one from host arrays holds its own)
        d = self._download(self.depth_dev)
        return np.where(self.tri_id >= 0, d, np.inf).astype(np.float32)

    def _make_pos_world(self):
        dist64 = np.where(self.mask, self.distance.astype(np.float64), np.nan)
        return self.camera.ray_origins() + dist64[..., None] * self.camera.ray_directions()

    def _make_normal_world(self):
        if self.normal_dev is None:
            return None
        n4 = self.runtime.to_host(self.normal_dev).reshape(self.shape + (4,))
        return np.ascontiguousarray(n4[..., :3])

    def _make_depth(self):
        dist64 = np.where(self.mask, self.distance.astype(np.float64), np.nan)
        _, _, f = self.camera.basis()
        z = dist64 * (self.camera.ray_directions() @ f)
        with np.errstate(invalid='ignore', divide='ignore'):
            depth = depth_from_view_z(z, 'window', self.near, self.far, self.camera.orthographic)
        return np.where(self.mask, depth, 1.0).astype(np.float32)

    def _make_object_id(self):
        if self._face_objects is None or self.tri_id is None:
            return None
        return self._face_objects(self.tri_id)

    def _base_normals(self) -> np.ndarray:
        """``shade_normals``, else ``normal_world``, else normals from the positions by depth
        derivatives (on the host: a depth buffer's positions are there already)."""
        for normals in (self.shade_normals, self.normal_world):
            if normals is not None:
                return normals
        return normals_from_positions(self.pos_world, self.camera.ray_origins())

    def facing_normals(self) -> np.ndarray:
        """(H, W, 3) float32 the normals the frame is shaded with: ``shade_normals`` or
        ``normal_world`` (or, when unknown, estimated from ``pos_world`` by depth
        derivatives), and the view direction
        back to the eye wherever a pixel has no usable one (background included)."""
        normals = self._base_normals()
        normals = np.array(normals, np.float32)
        bad = ~np.isfinite(normals).all(-1) | (np.abs(normals).sum(-1) == 0)
        normals[bad] = -self.camera.ray_directions()[bad]
        return normals

    # -- device buffers --------------------------------------------------------------------
    def on_device(self, runtime):
        """This G-buffer with its device buffers on ``runtime`` (uploaded now, once, when it
        was made from host arrays: the depth, and the normals, given or estimated on the
        host from depth derivatives)."""
        if self.depth_dev is not None:
            if self.runtime is not runtime:
                raise VoxaoError('this G-buffer lives on another device (Runtime); render it '
                                 'again with this scene')
            return self
        self.runtime = runtime
        if self._depth_host is None:  # loaded from a file: upload the ray distance
            self._depth_host, self.depth_kind = self.distance, 'distance'
        self.depth_dev = runtime.to_device(np.asarray(self._depth_host, np.float32).ravel())
        normals = self._base_normals()
        n4 = np.zeros(self.shape + (4,), np.float32)
        n4[..., :3] = normals
        self.normal_dev = runtime.to_device(n4.reshape(-1, 4))
        return self

    def device_bytes(self) -> int:
        """Bytes of the device buffers this G-buffer allocated (a traced one's include the
        kernel's hit positions, released after the launch)."""
        return int(self.stats.get('device_bytes_gbuffer') or
                   sum(a.nbytes for a in (self.depth_dev, self.normal_dev, self.tri_dev)
                       if a is not None))

    def kernel_ms(self) -> float:
        """Milliseconds of the primary-ray kernel (read from its event; 0 when none)."""
        return float(sum(event_ms(e) for e in self.events))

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
            return cls(camera, float(z['near_far'][0]), float(z['near_far'][1]),
                       mask=z['mask'], distance=z['distance'], pos_world=z['pos_world'],
                       normal_world=z['normal_world'] if 'normal_world' in z else None,
                       tri_id=z['tri_id'] if 'tri_id' in z else None, depth=z['depth'],
                       object_id=None)
        except (KeyError, ValueError, OSError) as exc:
            raise VoxaoError(f'{path}: not a voxao G-buffer file ({exc})') from None


def trace_primary_device(bvh, camera: Camera, runtime=None) -> dict:
    """Enqueue the primary-ray kernel; its outputs stay on the device: a dict of pyopencl
    arrays of H*W items, ``distance`` float32 (+inf on background), ``tri_id`` int32 (-1),
    ``normal`` float4 (NaN), ``pos`` float4 kernel hit positions relative to
    ``bvh.origin_world`` (xyz, NaN) and the ray distance (w), and ``event`` (not waited for)."""
    from .runtime import get_runtime, to_float4
    bvh = as_bvh(bvh)
    rt = get_runtime(runtime)
    nodes, tris = bvh.to_device(rt)
    w, h = camera.width, camera.height
    _, right_s, up_s, forward = camera.kernel_frame()
    eye = to_float4(bvh.to_local(camera.eye))
    n = w * h
    out = {'distance': cla.empty(rt.queue, n, np.float32),
           'tri_id': cla.empty(rt.queue, n, np.int32),
           'normal': cla.empty(rt.queue, (n, 4), np.float32),
           'pos': cla.empty(rt.queue, (n, 4), np.float32)}
    kern = rt.kernel(TRACE_FILE, 'voxao_primary')
    local = rt.local_shape(PRIMARY_LOCAL, kern)
    out['event'] = rt.launch(kern, (w, h), local, nodes, tris, np.int32(w), np.int32(h), eye,
                             right_s, up_s, forward, np.float32(0.0), np.float32(np.inf),
                             out['distance'].data, out['tri_id'].data, out['normal'].data,
                             out['pos'].data)
    return out


def trace_primary(bvh, camera: Camera, runtime=None) -> dict:
    """Run the primary-ray kernel; raw per-pixel outputs as a dict of (H, W[, 3]) host arrays:
    ``distance`` float32 (+inf on background), ``tri_id`` int32 (-1), ``normal`` float32
    (NaN), ``pos_local`` float32 kernel hit positions relative to ``bvh.origin_world`` (NaN),
    and ``ms`` the kernel time."""
    from .runtime import get_runtime
    rt = get_runtime(runtime)
    dev = trace_primary_device(bvh, camera, rt)
    h, w = camera.height, camera.width
    host = {k: rt.to_host(dev[k]) for k in ('distance', 'tri_id', 'normal', 'pos')}
    return {'distance': host['distance'].reshape(h, w), 'tri_id': host['tri_id'].reshape(h, w),
            'normal': np.ascontiguousarray(host['normal'].reshape(h, w, 4)[..., :3]),
            'pos_local': np.ascontiguousarray(host['pos'].reshape(h, w, 4)[..., :3]),
            'ms': event_ms(dev['event']),
            'device_bytes': sum(dev[k].nbytes for k in ('distance', 'tri_id', 'normal', 'pos'))}


def render_gbuffer(mesh_or_bvh, camera: Camera, runtime=None, near=None, far=None) -> GBuffer:
    """Primary rays through every pixel centre against the mesh (one work-item per pixel).

    ``mesh_or_bvh``: a :class:`~voxao_cl.bvh.BVH` or anything ``as_mesh`` accepts.
    ``near``/``far`` default to ``camera.near_far_for_bounds(mesh bounds)``; they only define
    ``depth`` (hits are not clipped). The outputs stay on the device (nothing waits for the
    kernel); ``stats['gbuffer_ms']`` (the kernel time) and the host arrays are read on first
    access.
    """
    if not isinstance(camera, Camera):
        raise VoxaoError(f'render_gbuffer needs a Camera, got {type(camera).__name__}')
    from .runtime import get_runtime
    rt = get_runtime(runtime)
    check_frame_memory(camera, rt)  # before the per-pixel buffers
    bvh = as_bvh(mesh_or_bvh)
    if near is None or far is None:
        n0, f0 = camera.near_far_for_bounds(bvh.bounds_world)
        near = n0 if near is None else near
        far = f0 if far is None else far
    check_near_far(near, far)
    dev = trace_primary_device(bvh, camera, rt)
    gb = GBuffer(camera, near, far, runtime=rt, depth_dev=dev['distance'],
                 normal_dev=dev['normal'], tri_dev=dev['tri_id'],
                 face_objects=getattr(bvh.mesh, 'face_objects', None),
                 stats={'rays': camera.width * camera.height,
                        'device_bytes_gbuffer': sum(dev[k].nbytes for k in
                                                    ('distance', 'tri_id', 'normal', 'pos'))})
    gb.events.append(dev['event'])  # the kernel's hit positions (dev['pos']) are not kept
    return _LazyStats.attach(gb)


class _LazyStats(dict):
    """A G-buffer's stats dict whose ``gbuffer_ms`` and ``foreground`` are read (the kernel
    event, the mask) only when asked for, so rendering never waits for the primary rays."""

    @classmethod
    def attach(cls, gb):
        stats = cls(gb.stats)
        stats.gbuffer = gb
        gb.stats = stats
        return gb

    def _fill(self, key):
        if key == 'gbuffer_ms' and key not in self.keys():
            dict.__setitem__(self, key, self.gbuffer.kernel_ms())
        if key == 'foreground' and key not in self.keys():
            dict.__setitem__(self, key, self.gbuffer.foreground_count)

    def __getitem__(self, key):
        self._fill(key)
        return dict.__getitem__(self, key)

    def get(self, key, default=None):
        self._fill(key)
        return dict.get(self, key, default)

    def __contains__(self, key):
        return key in ('gbuffer_ms', 'foreground') or dict.__contains__(self, key)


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

    The host arrays are made here (the depth is on the host already); the device buffers
    (the depth as given, float32, and the normals) are uploaded once, by :meth:`GBuffer.on_device`.
    """
    if not isinstance(camera, Camera):
        raise VoxaoError(f'gbuffer_from_depth needs a Camera, got {type(camera).__name__}')
    d = _checked_depth(camera, depth, kind)
    given_near, given_far = near, far
    if kind in ('window', 'reverse'):
        if near is None or (far is None and kind == 'window'):
            raise VoxaoError(f'{kind} depth needs the near and far planes it was rendered with')
        if far is None:
            far = np.inf
        check_near_far(near, far if np.isfinite(far) else near * 2)
    dirs = camera.ray_directions()
    fg, dist = _ray_distance(camera, d, kind, near, far, dirs)
    near, far = _planes_from_data(dist * (dirs @ camera.basis()[2]), fg, near, far)
    nrm = None if normals is None else _facing_normals(normals, dirs, fg)
    return GBuffer(camera, near, far,
                   stats={'source': f'depth:{kind}', 'foreground': int(fg.sum())},
                   depth_kind=kind, depth_host=np.asarray(d, np.float32),
                   depth_near=1.0 if given_near is None else given_near,
                   depth_far=2.0 if given_far is None else given_far,
                   mask=fg, distance=dist.astype(np.float32), normal_world=nrm, tri_id=None,
                   object_id=None,
                   # positions from the float64 distance (not the float32 copy kept)
                   pos_world=camera.ray_origins() + np.where(fg, dist, np.nan)[..., None] * dirs)


def _checked_depth(camera, depth, kind) -> np.ndarray:
    """The depth as (H, W) float64, or a VoxaoError naming what is wrong with it."""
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
    return d


def _ray_distance(camera, d, kind, near, far, dirs):
    """(foreground (H, W) bool, distance along each unit pixel ray (H, W) float64, inf on
    background) of depth ``d`` of ``kind``. Background: non-finite depths, window depth >= 1,
    other kinds <= 0, and anything that lands behind the eye."""
    finite = np.isfinite(d)
    cos = dirs @ camera.basis()[2]
    with np.errstate(invalid='ignore', divide='ignore'):
        fg = finite & ((d < 1.0) if kind == 'window' else (d > 0.0))
        if kind == 'distance':
            dist = d
        else:
            dist = view_z_from_depth(d, kind, near, far, camera.orthographic) / cos
        fg &= np.isfinite(dist) & (dist > 0)
    return fg, np.where(fg, dist, np.inf)


def _planes_from_data(view_z, fg, near, far) -> tuple:
    """Near and far planes: as given, else from the foreground's eye-space z (an infinite far
    plane too), always far > near."""
    if fg.any():
        z_fg = view_z[fg]
        if near is None:
            near = float(z_fg.min()) * 0.99
        if far is None or not np.isfinite(far):
            far = float(z_fg.max()) * 1.01 + 1e-6 * float(z_fg.max())
    else:
        near = 1.0 if near is None else near
        far = (near * 2.0) if (far is None or not np.isfinite(far)) else far
    if not (far > near):
        far = near * (1.0 + 1e-6) + 1e-12
    return near, far


def _facing_normals(normals, dirs, fg) -> np.ndarray:
    """User normals (H, W, 3) as float32 unit vectors facing the camera; NaN on background
    and where a normal is unusable."""
    nrm = np.asarray(normals, np.float64)
    if nrm.shape != fg.shape + (3,):
        raise VoxaoError(f'normals shape {nrm.shape} does not match the camera\'s '
                         f'{fg.shape + (3,)}')
    with np.errstate(invalid='ignore', divide='ignore'):
        nrm = nrm / np.linalg.norm(nrm, axis=-1, keepdims=True)
    nrm = np.where((nrm * dirs).sum(-1, keepdims=True) > 0, -nrm, nrm)
    nrm = np.where(fg[..., None] & np.isfinite(nrm).all(-1, keepdims=True), nrm, np.nan)
    return nrm.astype(np.float32)
