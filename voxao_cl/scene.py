"""`Scene`: a mesh's voxel grid, gradient volume and BVH kept on the device across frames.

A new camera costs only the per-pixel work (G-buffer, compaction, unprojection, AO)::

    scene = Scene(load_mesh('bunny.obj'), resolution=128)
    result = scene.render(scene.default_camera())
    result.visibility   # (H, W) float32, NaN on background
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from .ao import AOEstimator, AOSettings, GradientVolume, Unprojector, normals_from_positions
from .camera import Camera, check_near_far
from .errors import VoxaoError
from .denoise import denoise, pixel_footprint
from .hybrid import HybridEstimator, make_estimator
from .mesh import as_mesh
from .runtime import get_runtime

DEFAULT_RESOLUTION = 128
DEFAULT_RADIUS_FRACTION = 0.1  # of the bounding-box diagonal
FILLS = ('auto', 'solid', 'surface')


@dataclass
class AOResult:
    """One frame. visibility: (H, W) float32 in [0, 1], NaN on background.
    stats: grid size, pixels shaded, per-stage milliseconds (OpenCL profiling events)."""

    visibility: np.ndarray
    camera: Camera
    stats: dict = field(default_factory=dict)
    normals: np.ndarray = None
    object_id: np.ndarray = None  # (H, W) int32 object seen (Mesh.object_ids), -1 background

    @property
    def mask(self) -> np.ndarray:
        return np.isfinite(self.visibility)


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
    to :class:`voxao_cl.ao.AOSettings` (method, schedule, bins, bias).
    """

    def __init__(self, mesh, resolution=DEFAULT_RESOLUTION, radius=None, storage='auto',
                 solid=True, device=None, view=None, fill='auto', receive_only=(), **settings):
        from .bvh import BVH
        from .voxels import check_memory, grid_for_bounds, voxelize
        self.runtime = get_runtime(device)
        self.mesh = as_mesh(mesh)
        self.radius = (DEFAULT_RADIUS_FRACTION * self.mesh.diagonal if radius is None
                       else radius)
        self.settings = AOSettings(radius_world=self.radius, **settings)
        # everything the scene will hold, estimated before the BVH or the grid exist
        check_memory(grid_for_bounds(self.mesh.bounds, resolution)[2], solid,
                     len(self.mesh.faces), self.runtime, elements=True,
                     pyramid=self.settings.skip)
        t0 = time.perf_counter()
        self.bvh = BVH(self.mesh)
        t1 = time.perf_counter()
        # The grid covers the whole mesh, so no occluder lies outside it: no margin is needed
        # beyond the one-voxel border central differences read. A view-limited grid covers
        # what the given cameras see, grown by the AO radius.
        region = None if view is None else self.view_region(view, resolution)
        if fill not in FILLS:
            raise VoxaoError(f'unknown fill {fill!r}; use one of {", ".join(FILLS)}')
        self.fill = 'surface' if solid is False else fill
        self._region, self._storage, self._surface = region, storage, None
        self._casts = self.mesh.casting_faces(receive_only) if receive_only else None
        self.grid = voxelize(self.mesh, resolution, solid=self.fill != 'surface',
                             runtime=self.runtime, region=region, casts=self._casts)
        t2 = time.perf_counter()
        self.volume = GradientVolume(self.runtime, self.grid, storage, self.settings.stencil)
        t3 = time.perf_counter()
        self.estimator = make_estimator(self.runtime, self.volume, self.settings, self.bvh)
        self._stale_volumes = []
        self.air_carved_voxels = 0
        self.unprojector = Unprojector(self.runtime)
        self.setup_stats = {
            'device': self.runtime.name, 'device_platform': self.runtime.properties['platform'],
            'work_group_limit': self.runtime.work_group_limit, 'grid_dims': list(map(int, self.grid.dims)),
            'voxel_size': float(self.grid.voxel_size), 'resolution': int(resolution),
            'occupied_voxels': int(self.grid.occupancy.sum()), 'view_limited': region is not None,
            'fill': self.fill,
            'voxelize_wall_ms': 1e3 * (t2 - t1), 'normals_wall_ms': 1e3 * (t3 - t2),
            'bvh_build_ms': 1e3 * (t1 - t0), **{f'voxelize_{k}': v for k, v in
                                                 getattr(self.grid, 'stats', {}).items()},
            **self.volume.stats}
        if self.settings.skip:
            self.setup_stats.update(self.volume.pyramid.stats)

    def view_region(self, view, resolution) -> np.ndarray:
        """The world box (2, 3) that can influence the pixels of ``view`` (a Camera or a list):
        the visible surface points grown by the AO radius plus the receivers' lift."""
        from .gbuffer import render_gbuffer
        cameras = [view] if isinstance(view, Camera) else list(view)
        points = []
        for cam in cameras:
            gbuf = render_gbuffer(self.bvh, cam, runtime=self.runtime)
            points.append(gbuf.pos_world[gbuf.mask])
        points = np.concatenate(points)
        from .voxels import grid_for_bounds
        voxel = grid_for_bounds(self.mesh.bounds, resolution)[1]
        grow = self.radius + (self.settings.lift_vox + 2.0) * voxel
        if not len(points):  # nothing visible: a small corner of the grid, never shaded
            points = self.mesh.bounds[:1]
        return np.stack([points.min(axis=0) - grow, points.max(axis=0) + grow])

    def default_camera(self, width=512, height=512) -> Camera:
        return Camera.default_for_bounds(self.mesh.bounds, width, height)

    def with_settings(self, **changes) -> 'AOEstimator':
        """An estimator with other settings over the same gradient volume (no re-voxelizing)."""
        return make_estimator(self.runtime, self.volume, self.settings.replace(**changes),
                              self.bvh)

    def render(self, camera=None, estimator=None) -> AOResult:
        """AO of the mesh seen by ``camera``: G-buffer by primary rays, then the AO core."""
        from .gbuffer import render_gbuffer
        camera = camera or self.default_camera()
        check_frame_memory(camera, self.runtime)
        t0 = time.perf_counter()
        gbuf = render_gbuffer(self.bvh, camera, runtime=self.runtime)
        stats = {'gbuffer_ms': float(gbuf.stats.get('gbuffer_ms', np.nan))}
        stats['air_carved_voxels'] = self.carve_seen_air(camera, gbuf.pos_world, gbuf.mask)
        result = self._shade(camera, gbuf.distance, 'distance', gbuf.near, gbuf.far,
                             gbuf.normal_world, estimator, gbuf.pos_world)
        result.stats.update(stats)
        result.stats['frame_wall_ms'] = 1e3 * (time.perf_counter() - t0)
        result.object_id = gbuf.object_id
        return result

    def object_mask(self, result, key) -> np.ndarray:
        """(H, W) bool: the pixels of ``result`` (from :meth:`render`) that see object
        ``key`` (a name or id of ``self.mesh.object_names``)."""
        if result.object_id is None:
            raise VoxaoError('this result has no object ids (a depth buffer\'s); render it '
                             'with Scene.render')
        return result.object_id == self.mesh.object_index(key)

    def shade_depth(self, camera, depth, kind='window', near=None, far=None, normals=None,
                    estimator=None) -> AOResult:
        """AO for a depth buffer from the user's own renderer (kinds: window, reverse,
        linear, distance). Without ``normals`` (H, W, 3) they come from depth derivatives."""
        depth = np.asarray(depth, np.float32)
        if depth.shape != (camera.height, camera.width):
            raise VoxaoError(f'depth buffer is {depth.shape[::-1] if depth.ndim == 2 else depth.shape}'
                             f' but the camera is {camera.width}x{camera.height}; '
                             'pass a depth of shape (height, width)')
        if kind in ('window', 'reverse') and (near is None or far is None):
            raise VoxaoError(f'{kind} depth needs the near and far planes of its projection')
        if kind in ('window', 'reverse'):  # reverse-Z may have an infinite far plane
            check_near_far(near, far if kind == 'window' or np.isfinite(far) else 2.0 * near)
        check_frame_memory(camera, self.runtime)
        from .gbuffer import check_depth_foreground  # no foreground: name the likely cause
        check_depth_foreground(depth, kind, near, far)
        pos = _positions(camera, depth, kind, near, far)
        carved = self.carve_seen_air(camera, pos, np.isfinite(pos).all(axis=-1))
        if normals is None:
            normals = normals_from_positions(pos, camera.ray_origins())
        else:  # the user's normals, turned to face the camera
            from .gbuffer import facing_camera
            normals = facing_camera(camera, normals)
        result = self._shade(camera, depth, kind, near or 1.0, far or 2.0, normals, estimator,
                             pos)
        result.stats['air_carved_voxels'] = carved
        return result

    def carve_seen_air(self, camera, pos_world, mask) -> int:
        """With fill 'auto': carve the fill regions this view sees into back to air and
        rebuild the gradient volume, pyramid and estimator (once per region: later views see
        air there). pos_world (H, W, 3) world points, mask (H, W) foreground. Returns the
        voxels carved now."""
        from .freespace import fill_regions_seen, seed_points
        from .voxels import voxelize
        if self.fill != 'auto':
            return 0
        seeds = seed_points(camera, pos_world, mask, self.grid.voxel_size)
        seeds = self.grid.voxel_index(seeds[self.grid.occupied(seeds)])
        if not len(seeds):  # the usual outside view: every seed already in air
            return 0
        if self._surface is None:
            self._surface = voxelize(self.mesh, self.setup_stats['resolution'], solid=False,
                                     runtime=self.runtime, region=self._region,
                                     casts=self._casts).occupancy
        carve = fill_regions_seen(self.grid.occupancy, self._surface, seeds)
        carved = int(carve.sum())
        if carved:
            self.grid.occupancy[carve] = 0
            self._stale_volumes.append(self.volume)
            self.volume = GradientVolume(self.runtime, self.grid, self._storage,
                                         self.settings.stencil)
            self.estimator = make_estimator(self.runtime, self.volume, self.settings, self.bvh)
            self.air_carved_voxels += carved
            self.setup_stats.update(self.volume.stats, air_carved_voxels=self.air_carved_voxels,
                                    occupied_voxels=int(self.grid.occupancy.sum()))
            if self.settings.skip:
                self.setup_stats.update(self.volume.pyramid.stats)
        return carved

    def _shade(self, camera, depth, kind, near, far, normals, estimator,
               pos_world) -> AOResult:
        estimator = estimator or self.estimator
        if any(estimator.volume is v for v in self._stale_volumes):  # made before a carve
            estimator = make_estimator(self.runtime, self.volume, estimator.settings, self.bvh)
        normals = np.asarray(normals, np.float32)
        bad = ~np.isfinite(normals).all(-1) | (np.abs(normals).sum(-1) == 0)
        if bad.any():  # a pixel without a usable normal faces the camera
            normals = normals.copy()
            normals[bad] = -camera.ray_directions()[bad]
        pixel_list, pos, nrm, n, stats = self.unprojector.run(camera, depth, normals, self.grid,
                                                              kind, near, far)
        if isinstance(estimator, HybridEstimator):
            occlusion, ao_stats = estimator.run(pos, nrm, n, pixel_list,
                                                _max_eye_distance(camera, self.mesh))
        else:
            occlusion, ao_stats = estimator.run(pos, nrm, n)
        stats.update(ao_stats)
        if n == 0:  # an empty view is a defined result: all background, no work done
            stats.update({k: stats.get(k, 0) for k in EMPTY_VIEW_ZERO_STATS})
            stats['warning'] = ('no pixel of the view sees the mesh; the image is all '
                                'background (check --eye, --target and --fov)')
        visibility = np.full(camera.width * camera.height, np.nan, np.float32)
        if n:
            visibility[pixel_list.get()[:n]] = 1.0 - np.clip(occlusion.get()[:n], 0.0, 1.0)
        visibility = visibility.reshape(camera.height, camera.width)
        if n and isinstance(estimator, HybridEstimator) and estimator.settings.denoise_px:
            t0 = time.perf_counter()
            visibility = denoise(visibility, pos_world, normals,
                                 pixel_footprint(camera, pos_world), estimator.settings.denoise_px)
            stats['denoise_ms'] = 1e3 * (time.perf_counter() - t0)
        stats.update(method=estimator.settings.method, radius_world=float(self.radius),
                     **self.setup_stats)
        return AOResult(visibility, camera, stats, normals)


#: Work counters an AO run reports; an empty view reports them as 0.
EMPTY_VIEW_ZERO_STATS = ('voxel_lookups', 'far_terms', 'nodes_skipped_empty', 'nodes_visited',
                         'lookups_per_s')

#: Host bytes one pixel of a frame costs at most (G-buffer, float64 rays and positions,
#: unprojection and AO lists), and the largest per-pixel device buffer (float4).
FRAME_HOST_BYTES_PER_PIXEL = 400
FRAME_DEVICE_BYTES_PER_PIXEL = 16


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


def _max_eye_distance(camera, mesh) -> float:
    """The farthest the mesh's bounding box reaches from the eye (world units)."""
    corners = np.array(np.meshgrid(*mesh.bounds.T)).reshape(3, -1).T
    return float(np.linalg.norm(corners - camera.eye, axis=1).max())


def _positions(camera, depth, kind, near, far):
    return camera.unproject(depth, kind, near, far)


def render_ao(mesh, camera=None, resolution=DEFAULT_RESOLUTION, radius=None, **kwargs):
    """One call: voxelize ``mesh``, render ``camera`` (default view) and return an AOResult."""
    scene = Scene(mesh, resolution=resolution, radius=radius, **kwargs)
    return scene.render(camera)
