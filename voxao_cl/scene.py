"""`Scene`: a mesh's voxel grid, gradient volume and BVH kept on the device across frames.

A new camera costs only the per-pixel work (G-buffer, compaction, unprojection, AO)::

    scene = Scene(load_mesh('bunny.obj'), resolution=128)
    result = scene.render(scene.default_camera())
    result.visibility   # (H, W) float32, NaN on background
"""
from __future__ import annotations

import time
from concurrent.futures import ThreadPoolExecutor

import numpy as np

from . import estimators
from .gradient import GradientVolume
from .settings import AOSettings
from .unproject import Unprojector, normals_from_positions
from .camera import Camera, check_near_far
from .errors import VoxaoError
from .estimators import EstimatorInputs, Frame, Receivers
from .depthbuffer import depth_foreground, explain_empty_depth, points_inside
from .mesh import Mesh, as_mesh
from .frame_memory import (FRAME_DEVICE_BYTES_PER_PIXEL, FRAME_HOST_BYTES_PER_PIXEL,  # noqa: F401
                           check_frame_memory)
from .results import AOResult, FrameStats
from .runtime import event_ms, get_runtime

DEFAULT_RESOLUTION = 128
DEFAULT_RADIUS_FRACTION = 0.1  # of the bounding-box diagonal
FILLS = ('auto', 'solid', 'surface')


class Scene:
    """Voxelize once, shade many views.

    mesh: a :class:`voxao_cl.mesh.Mesh`, a trimesh object or a path. resolution: voxels along
    the bounding box's longest axis. radius: AO radius in world units (default 0.1 x the
    bounding-box diagonal). storage: 'auto', 'image3d', 'image2d_array' or 'buffer'.
    fill: 'auto' (solid fill, then every region of it a camera sees into is carved back to
    air, see :mod:`voxao_cl.freespace`), 'solid' (the fill as the mesh gives it) or 'surface'
    (the shell only); ``solid=False`` is the same as 'surface'.
    receive_only: objects (names or ids of ``Mesh.object_names``, e.g. a GLB's nodes) that
    are shaded but cast no occlusion: they are left out of the voxel grid. Other keywords go
    to :class:`voxao_cl.ao.AOSettings` (method, schedule, bins, bias); ``method`` is any
    name of :data:`voxao_cl.estimators.REGISTRY`, screen-space 'ssao' and 'gtao' included.
    """

    def __init__(self, mesh, resolution=DEFAULT_RESOLUTION, radius=None, storage='auto',
                 solid=True, device=None, view=None, fill='auto', receive_only=(), **settings):
        from .bvh import BVH
        from .voxels import check_memory, grid_for_bounds, voxelize
        self.runtime = get_runtime(device)
        self.mesh = as_mesh(mesh)
        # (2, 3) world box of the mesh as voxelized (once: Mesh.bounds scans every face)
        self.bounds_world = self.mesh.bounds
        diagonal = float(np.linalg.norm(self.bounds_world[1] - self.bounds_world[0]))
        self.radius = (DEFAULT_RADIUS_FRACTION * diagonal if radius is None
                       else radius)
        self.settings = AOSettings(radius_world=self.radius, **settings)
        casts = self.mesh.casting_faces(receive_only) if receive_only else None
        # everything the scene will hold, estimated before the BVH or the grid exist (with
        # receive-only objects, a second BVH of the casting faces)
        check_memory(grid_for_bounds(self.bounds_world, resolution)[2], solid,
                     len(self.mesh.faces) + (0 if casts is None else int(casts.sum())),
                     self.runtime, elements=True, pyramid=self.settings.skip)
        if fill not in FILLS:
            raise VoxaoError(f'unknown fill {fill!r}; use one of {", ".join(FILLS)}')
        self.fill = 'surface' if solid is False else fill
        self._storage = storage
        # The BVH (numpy, on the host) is built on a thread while the device voxelizes:
        # on this machine's 2 cores the bunny's setup went 281 -> 239 ms
        # (benchmarks/results/setup_cost_bvh_thread.json; the two steps alone 230 -> 155
        # ms). A view-limited grid needs the BVH first: it covers what the given cameras
        # see, grown by the AO radius. The whole-mesh grid needs no margin beyond the
        # one-voxel border central differences read, as no occluder lies outside it. The
        # thread makes no OpenCL call: Oclgrind's driver crashed when it made the BVH's
        # buffers there while this thread enqueued the voxelizer.
        with ThreadPoolExecutor(max_workers=1) as pool:
            building = pool.submit(BVH, self.mesh)
            region = None if view is None else self.view_region(view, resolution,
                                                                bvh=building.result())
            t1 = time.perf_counter()
            # fill 'auto' tells fill from surface when a view sees into the fill: the
            # voxelizer's own surface pass gives the shell, read back before the fill
            self.grid = voxelize(self.mesh, resolution, solid=self.fill != 'surface',
                                 runtime=self.runtime, region=region, casts=casts,
                                 keep_surface=self.fill == 'auto')
            voxelize_ms = 1e3 * (time.perf_counter() - t1)
            self.bvh = building.result()
        self._surface = self.grid.surface
        t2 = time.perf_counter()
        # what the estimators trace (the hybrid's near rays, its elements' normals): the
        # casting faces only; the G-buffer's BVH keeps every face, receive-only ones are seen
        self.casting_bvh = self.bvh if casts is None else BVH(Mesh(
            self.mesh.vertices, self.mesh.faces[casts], name=f'{self.mesh.name} (casting)'))
        # the builds' own time (the first overlaps the voxelizer)
        bvh_ms = self.bvh.build_ms + 1e3 * (time.perf_counter() - t2)
        t2 = time.perf_counter()
        self.volume = self._gradient_volume(storage)
        t3 = time.perf_counter()
        self.estimator = self._make_estimator(self.settings)
        self._stale_volumes = []
        self.air_carved_voxels = 0
        # seen-air seeds are tested on the device against the fill voxels (occupied, not
        # surface): uploaded with the scene
        self._seed_grid_dev = None
        if self.fill == 'auto':
            self._seed_grid()
        self.unprojector = Unprojector(self.runtime)
        self.setup_stats = {
            'device': self.runtime.name, 'device_platform': self.runtime.properties['platform'],
            'work_group_limit': self.runtime.work_group_limit, 'grid_dims': list(map(int, self.grid.dims)),
            'voxel_size': float(self.grid.voxel_size), 'resolution': int(resolution),
            'occupied_voxels': int(self.grid.occupancy.sum()), 'view_limited': region is not None,
            'fill': self.fill,
            'voxelize_wall_ms': voxelize_ms, 'normals_wall_ms': 1e3 * (t3 - t2),
            'bvh_build_ms': bvh_ms, **{f'voxelize_{k}': v for k, v in
                                                 getattr(self.grid, 'stats', {}).items()},
            **self.volume.stats}
        if self.settings.skip:
            self.setup_stats.update(self.volume.pyramid.stats)

    def view_region(self, view, resolution, bvh=None) -> np.ndarray:
        """The world box (2, 3) that can influence the pixels of ``view`` (a Camera or a list):
        the visible surface points grown by the AO radius plus the receivers' lift (seen
        through ``bvh``, default the scene's)."""
        from .gbuffer import render_gbuffer
        bvh = self.bvh if bvh is None else bvh
        cameras = [view] if isinstance(view, Camera) else list(view)
        points = []
        for cam in cameras:
            gbuf = render_gbuffer(bvh, cam, runtime=self.runtime)
            points.append(gbuf.pos_world[gbuf.mask])
        points = np.concatenate(points)
        from .voxels import grid_for_bounds
        voxel = grid_for_bounds(self.bounds_world, resolution)[1]
        grow = self.radius + (self.settings.lift_vox + 2.0) * voxel
        if not len(points):  # nothing visible: a small corner of the grid, never shaded
            points = self.bounds_world[:1]
        return np.stack([points.min(axis=0) - grow, points.max(axis=0) + grow])

    def device_bytes(self) -> int:
        """Bytes of the device buffers the scene holds across frames (measured sizes of the
        pyopencl buffers: the BVH and its clustered ones, the voxel elements and their storage, the pyramid, and with
        fill 'auto' the uchar voxels the seen-air test reads)."""
        held = list(self.bvh.to_device(self.runtime))
        if self.casting_bvh is not self.bvh:
            held += self.casting_bvh.to_device(self.runtime)
        held += self.casting_bvh.stacked_buffers(self.runtime)  # the hybrid's far_mesh_vox
        vol = self.volume
        held.append(vol.elements_buffer.data)
        if vol.storage.mem is not None and vol.storage.mem is not vol.elements_buffer.data:
            held.append(vol.storage.mem)
        for pyr in vol.pyramids:
            held += pyr.kernel_args()
        if self._seed_grid_dev is not None:  # the voxels seen-air seeds are tested against
            held.append(self._seed_grid_dev.data)
        return int(sum(m.size for m in held))

    def default_camera(self, width=512, height=512) -> Camera:
        return Camera.default_for_bounds(self.bounds_world, width, height)

    def with_settings(self, **changes):
        """An estimator with other settings (``method`` any registry name) over the same
        gradient volume and BVH (no re-voxelizing)."""
        return self._make_estimator(self.settings.replace(**changes))

    def _gradient_volume(self, storage) -> GradientVolume:
        """The grid's elements, placed for the scene's own estimator (its stencil, face
        offset, element inset and element normals)."""
        s = self.settings
        return GradientVolume(self.runtime, self.grid, storage, s.stencil,
                              placement=s.pyramid_placement(self.casting_bvh))

    def _make_estimator(self, settings):
        """The registry's estimator for ``settings.method`` over this scene's device data."""
        return estimators.build(EstimatorInputs(self.runtime, self.volume, self.casting_bvh),
                                settings)

    def render(self, camera=None, estimator=None) -> AOResult:
        """AO of the mesh seen by ``camera``: ``shade(render_gbuffer(...))``, the G-buffer by
        primary rays, kept on the device."""
        from .gbuffer import render_gbuffer
        camera = self.default_camera() if camera is None else camera
        if not isinstance(camera, Camera):
            raise VoxaoError(f'render needs a Camera, got {type(camera).__name__}')
        self._own_estimator(estimator)  # refused before the G-buffer is traced
        check_frame_memory(camera, self.runtime)
        t0, moved = time.perf_counter(), self.runtime.transfers()
        gbuf = render_gbuffer(self.bvh, camera, runtime=self.runtime)
        return self.shade(gbuf, estimator, _since=(t0, moved))

    def shade(self, gbuffer, estimator=None, _since=None) -> AOResult:
        """AO of a :class:`voxao_cl.gbuffer.GBuffer` (from :func:`render_gbuffer` or
        :func:`gbuffer_from_depth`): seen air carved, receivers unprojected from its device
        buffers, the estimator run; only the (H, W) AO image comes back to the host (and
        the G-buffer's host arrays a screen-space method asks for)."""
        t0, moved = _since or (time.perf_counter(), self.runtime.transfers())
        camera = gbuffer.camera
        self._own_estimator(estimator)  # refused before any work
        gbuffer.on_device(self.runtime)
        carved = self.carve_seen_air(camera, gbuffer)
        frame = self._frame(gbuffer)
        result = self._shade(frame, estimator)
        result.stats['air_carved_voxels'] = carved
        if gbuffer.tri_dev is not None:
            result.stats['gbuffer_ms'] = float(gbuffer.stats.get('gbuffer_ms', np.nan))
        result.stats['device_bytes_frame'] += gbuffer.device_bytes()
        to_device, to_host = self.runtime.transfers()
        result.stats['bytes_to_device'] = int(to_device - moved[0])
        result.stats['bytes_to_host'] = int(to_host - moved[1])
        result.stats['frame_wall_ms'] = 1e3 * (time.perf_counter() - t0)
        result.attach_gbuffer(gbuffer)
        return result

    def object_mask(self, result, key) -> np.ndarray:
        """(H, W) bool: the pixels of ``result`` (from :meth:`render`) that see object
        ``key`` (a name or id of ``self.mesh.object_names``)."""
        if result.object_id is None:
            raise VoxaoError('this result has no object ids (a depth buffer\'s); render it '
                             'with Scene.render')
        return result.object_id == self.mesh.object_index(key)

    def _own_estimator(self, estimator):
        """``estimator`` (default: the scene's), refused when it reads another scene's grid:
        its receivers would be placed in this grid but summed over that one."""
        if estimator is None:
            return self.estimator
        if not callable(getattr(estimator, 'shade', None)) or not hasattr(estimator, 'volume'):
            raise VoxaoError(f'estimator must come from scene.with_settings(...), got '
                             f'{type(estimator).__name__}')
        if any(estimator.volume is v for v in self._stale_volumes):
            # made before seen air was carved: the same settings over the carved grid
            return self._make_estimator(estimator.settings)
        if estimator.volume is not self.volume:
            raise VoxaoError('this estimator belongs to another Scene (another voxel grid); '
                             'make one for this scene with scene.with_settings(...)')
        return estimator

    def shade_depth(self, camera, depth, kind='window', near=None, far=None, normals=None,
                    estimator=None) -> AOResult:
        """AO for a depth buffer from the user's own renderer (kinds: window, reverse,
        linear, distance). Without ``normals`` (H, W, 3) they come from depth derivatives;
        given normals are normalised and flipped to face the camera.

        A buffer no kind could use is refused (VoxaoError) before any work: integer depth,
        window/reverse depth outside [0, 1], negative linear/distance depth, a buffer that
        looks like the other Z convention, or one without a single foreground pixel inside
        the scene's grid."""
        if not isinstance(camera, Camera):
            raise VoxaoError(f'shade_depth needs a Camera, got {type(camera).__name__}')
        estimator = self._own_estimator(estimator)
        depth = check_depth_buffer(camera, depth, kind, near, far)
        if kind in ('window', 'reverse') and (near is None or far is None):
            raise VoxaoError(f'{kind} depth needs the near and far planes of its projection')
        if kind in ('window', 'reverse'):  # reverse-Z may have an infinite far plane
            check_near_far(near, far if kind == 'window' or np.isfinite(far) else 2.0 * near)
        check_frame_memory(camera, self.runtime)
        t0, moved = time.perf_counter(), self.runtime.transfers()
        from .gbuffer import gbuffer_from_depth
        gbuf = gbuffer_from_depth(camera, depth, kind, near, far)
        # the buffer as validated (float32) and the planes as given are what is unprojected;
        # the host positions of every pixel (the grid check, carving, normals by derivatives)
        # come from them: the buffer is on the host already
        pos_world = _positions(camera, depth, kind, near, far)
        self._check_inside_grid(pos_world, depth, kind)
        gbuf.seed_pos_world = pos_world
        gbuf.shade_normals = (normals_from_positions(pos_world, camera.ray_origins())
                              if normals is None else camera_facing_normals(camera, normals))
        return self.shade(gbuf, estimator, _since=(t0, moved))

    def _check_inside_grid(self, pos_world, depth, kind):
        """Refuse a buffer whose every foreground pixel lands outside the grid (grown by the
        radius): then near/far or the camera are not those the buffer was rendered with."""
        lo, hi = self.grid.bounds_world
        count, frac = points_inside(pos_world, depth_foreground(depth, kind), lo, hi,
                                    self.radius)
        if count and frac == 0.0:
            raise VoxaoError(f'none of the {count} foreground pixels of the depth '
                             'buffer lands on the scene: pass the camera and the near/far '
                             'planes the buffer was rendered with (and check the depth kind)')

    def carve_seen_air(self, camera, gbuffer=None, mask=None) -> int:
        """With fill 'auto': carve the fill regions this view sees into back to air and
        rebuild the gradient volume, pyramid and estimator (once per region: later views see
        air there). ``gbuffer``: the frame's :class:`voxao_cl.gbuffer.GBuffer` (or, with
        ``mask``, world points (H, W, 3) and their (H, W) foreground). Whether any seed lands
        in the fill is decided on the device (one count comes back); only then do the
        positions come to the host. Returns the voxels carved now."""
        from .freespace import fill_regions_seen, seed_points
        if self.fill != 'auto':
            return 0
        if mask is not None:
            pos_world = gbuffer
        elif gbuffer.tri_dev is None:  # a depth buffer's: its positions are on the host
            pos_world = getattr(gbuffer, 'seed_pos_world', None)
            pos_world = gbuffer.pos_world if pos_world is None else pos_world
            mask = np.isfinite(pos_world).all(axis=-1)
        else:
            if not self._seeds_may_fill(camera, gbuffer):
                return 0  # the usual view: every seed in air or in the surface band
            pos_world, mask = gbuffer.pos_world, gbuffer.mask
        seeds = seed_points(camera, pos_world, mask, self.grid.voxel_size)
        seeds = self.grid.voxel_index(seeds[self.grid.occupied(seeds)])
        if not len(seeds):
            return 0
        carve = fill_regions_seen(self.grid.occupancy, self._surface, seeds)
        carved = int(carve.sum())
        if carved:
            self.grid.occupancy[carve] = 0
            self._seed_grid_dev = None  # uploaded again, carved, by the next frame
            self._stale_volumes.append(self.volume)
            self.volume = self._gradient_volume(self._storage)
            self.estimator = self._make_estimator(self.settings)
            self.air_carved_voxels += carved
            self.setup_stats.update(self.volume.stats, air_carved_voxels=self.air_carved_voxels,
                                    occupied_voxels=int(self.grid.occupancy.sum()))
            if self.settings.skip:
                self.setup_stats.update(self.volume.pyramid.stats)
        return carved

    def _seed_grid(self):
        """The uchar grid the device tests seeds against: the fill voxels (occupied, not on
        the surface shell)."""
        if self._seed_grid_dev is None:
            voxels = (self.grid.occupancy != 0) & (self._surface == 0)
            self._seed_grid_dev = self.runtime.to_device(voxels.astype(np.uint8).ravel())
        return self._seed_grid_dev

    def _seeds_may_fill(self, camera, gbuffer) -> bool:
        """Whether a seen-air seed of the device ``gbuffer`` (or the eye) may lie in a fill
        voxel, decided on the device (one count comes back; conservative)."""
        from .freespace import SEED_BACKOFF_VOX
        from .unproject import count_fill_seeds
        if self.grid.occupied(camera.eye[None, :])[0]:
            x, y, z = self.grid.voxel_index(camera.eye[None, :])[0]
            if self._surface[z, y, x] == 0:
                return True  # the eye itself is in the fill
        return count_fill_seeds(self.runtime, gbuffer, self.grid, self._seed_grid(),
                                SEED_BACKOFF_VOX) > 0

    def _frame(self, gbuffer) -> Frame:
        """The :class:`voxao_cl.estimators.Frame` every estimator shades: the device
        G-buffer, its receivers unprojected into this scene's grid on request."""
        camera = gbuffer.camera

        def unproject():
            return Receivers(*self.unprojector.run_gbuffer(gbuffer, self.grid))
        return Frame(camera, gbuffer, _max_eye_distance(camera, self.bounds_world), unproject,
                     self.runtime)

    def _shade(self, frame: Frame, estimator) -> AOResult:
        estimator = self._own_estimator(estimator)
        visibility, stats = estimator.shade(frame)
        if stats['pixels_shaded'] == 0:  # an empty view is a defined result: all background
            stats.update({k: stats.get(k, 0) for k in EMPTY_VIEW_ZERO_STATS})
            stats['warning'] = ('no pixel of the view sees the mesh; the image is all '
                                'background (check --eye, --target and --fov)')
        for key, event in stats.pop('events', ()):  # chained launches, read at the end
            stats[key] = stats.get(key, 0.0) + event_ms(event)
        stats = FrameStats.from_dict(stats, setup=self.setup_stats)
        stats.update(method=estimator.settings.method, radius_world=float(self.radius))
        # device buffers: held by the scene, and allocated for this frame (G-buffer added
        # by render)
        stats['device_bytes_scene'] = self.device_bytes()
        stats['device_bytes_frame'] = int(stats.get('device_bytes_unproject', 0)
                                          + stats.get('device_bytes_ao', 0))
        return AOResult(visibility, frame.camera, stats)


#: Work counters an AO run reports; an empty view reports them as 0.
EMPTY_VIEW_ZERO_STATS = ('voxel_lookups', 'far_terms', 'nodes_skipped_empty', 'nodes_visited',
                         'lookups_per_s')

def _max_eye_distance(camera, bounds_world) -> float:
    """The farthest the (2, 3) bounding box reaches from the eye (world units)."""
    corners = np.array(np.meshgrid(*bounds_world.T)).reshape(3, -1).T
    return float(np.linalg.norm(corners - camera.eye, axis=1).max())


#: Share of pixels exactly on the near plane above which a buffer is taken for the other
#: Z convention's background (0 in reverse-Z, 1 in window depth).
OTHER_CONVENTION_SHARE = 0.01


def check_depth_buffer(camera, depth, kind, near=None, far=None) -> np.ndarray:
    """The depth buffer as (H, W) float32, or a VoxaoError saying what is wrong with it."""
    from .camera import DEPTH_KINDS
    if kind not in DEPTH_KINDS:
        raise VoxaoError(f'unknown depth kind {kind!r}; use one of {", ".join(DEPTH_KINDS)}')
    try:
        raw = np.asarray(depth)
    except (TypeError, ValueError):
        raise VoxaoError('depth must be a float (H, W) array') from None
    if not np.issubdtype(raw.dtype, np.floating):
        raise VoxaoError(f'depth must be a float32/float64 array, got {raw.dtype}: an integer '
                         'or 8-bit image has lost the depth precision; read the renderer\'s '
                         'float depth buffer (or divide a 16/24-bit buffer by its maximum and '
                         'pass kind="window")')
    if raw.shape != (camera.height, camera.width):
        raise VoxaoError(f'depth buffer is {raw.shape[::-1] if raw.ndim == 2 else raw.shape}'
                         f' but the camera is {camera.width}x{camera.height}; '
                         'pass a depth of shape (height, width)')
    d = raw.astype(np.float32)
    finite = d[np.isfinite(d)]
    lo, hi = (float(finite.min()), float(finite.max())) if finite.size else (0.0, 0.0)
    if kind in ('window', 'reverse'):
        if lo < 0.0 or hi > 1.0:
            raise VoxaoError(f'{kind} depth must lie in [0, 1], got {lo:.4g} to {hi:.4g}; '
                             'pass kind="linear" or "distance" for depths in world units, '
                             'or (z + 1) / 2 for NDC z in [-1, 1]')
        near_plane = 0.0 if kind == 'window' else 1.0
        share = float(np.count_nonzero(finite == near_plane)) / d.size
        if share > OTHER_CONVENTION_SHARE:
            other = 'reverse' if kind == 'window' else 'window'
            raise VoxaoError(f'{100 * share:.0f}% of the pixels have {kind} depth exactly '
                             f'{near_plane:g} (the near plane): this looks like a {other} '
                             f'buffer, whose background is {near_plane:g}; pass kind="{other}"')
    elif lo < 0.0:
        raise VoxaoError(f'{int((finite < 0).sum())} pixels have negative {kind} depth (down to '
                         f'{lo:.4g}); {kind} depth is positive in front of the camera, '
                         'background NaN, inf or 0: pass -depth for an eye-space z that is '
                         'negative in front (OpenGL, PyVista)')
    if not depth_foreground(d, kind).any():
        raise VoxaoError(f'the depth buffer has no foreground pixel: '
                         f'{explain_empty_depth(d, kind, near, far)}')
    return d


def camera_facing_normals(camera, normals) -> np.ndarray:
    """User normals (H, W, 3) as float32 unit vectors facing the camera (NaN stays NaN: such
    pixels get the view direction later)."""
    try:
        n = np.asarray(normals, np.float64)
    except (TypeError, ValueError):
        raise VoxaoError('normals must be a float (H, W, 3) array') from None
    if n.shape != (camera.height, camera.width, 3):
        raise VoxaoError(f'normals have shape {n.shape}, the camera needs '
                         f'({camera.height}, {camera.width}, 3): one world-space normal per '
                         'pixel')
    with np.errstate(invalid='ignore', divide='ignore'):
        n = n / np.linalg.norm(n, axis=-1, keepdims=True)
        away = (n * camera.ray_directions()).sum(-1) > 0  # along the ray: seen from behind
    n[away] = -n[away]
    return n.astype(np.float32)


def _positions(camera, depth, kind, near, far):
    return camera.unproject(depth, kind, near, far)


def render_ao(mesh, camera=None, resolution=DEFAULT_RESOLUTION, radius=None, **kwargs):
    """One call: voxelize ``mesh``, render ``camera`` (default view) and return an AOResult."""
    scene = Scene(mesh, resolution=resolution, radius=radius, **kwargs)
    return scene.render(camera)
