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
from .camera import Camera, check_near_far, view_z_from_depth
from .errors import VoxaoError
from .mesh import as_mesh
from .runtime import get_runtime

DEFAULT_RESOLUTION = 128
DEFAULT_RADIUS_FRACTION = 0.1  # of the bounding-box diagonal


@dataclass
class AOResult:
    """One frame. visibility: (H, W) float32 in [0, 1], NaN on background.
    stats: grid size, pixels shaded, per-stage milliseconds (OpenCL profiling events)."""

    visibility: np.ndarray
    camera: Camera
    stats: dict = field(default_factory=dict)
    normals: np.ndarray = None

    @property
    def mask(self) -> np.ndarray:
        return np.isfinite(self.visibility)


class Scene:
    """Voxelize once, shade many views.

    mesh: a :class:`voxao_cl.mesh.Mesh`, a trimesh object or a path. resolution: voxels along
    the bounding box's longest axis. radius: AO radius in world units (default 0.1 x the
    bounding-box diagonal). storage: 'auto', 'image3d', 'image2d_array' or 'buffer'. Other
    keywords go to :class:`voxao_cl.ao.AOSettings` (method, schedule, bins, bias).
    """

    def __init__(self, mesh, resolution=DEFAULT_RESOLUTION, radius=None, storage='auto',
                 solid=True, device=None, view=None, **settings):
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
        self.grid = voxelize(self.mesh, resolution, solid=solid, runtime=self.runtime,
                             region=region)
        t2 = time.perf_counter()
        self.volume = GradientVolume(self.runtime, self.grid, storage, self.settings.stencil)
        t3 = time.perf_counter()
        self.estimator = AOEstimator(self.runtime, self.volume, self.settings)
        self.unprojector = Unprojector(self.runtime)
        self.setup_stats = {
            'device': self.runtime.name, 'grid_dims': list(map(int, self.grid.dims)),
            'voxel_size': float(self.grid.voxel_size), 'resolution': int(resolution),
            'occupied_voxels': int(self.grid.occupancy.sum()), 'view_limited': region is not None,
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
        return AOEstimator(self.runtime, self.volume, self.settings.replace(**changes))

    def render(self, camera=None, estimator=None) -> AOResult:
        """AO of the mesh seen by ``camera``: G-buffer by primary rays, then the AO core."""
        from .gbuffer import render_gbuffer
        camera = camera or self.default_camera()
        check_frame_memory(camera, self.runtime)
        t0 = time.perf_counter()
        gbuf = render_gbuffer(self.bvh, camera, runtime=self.runtime)
        stats = {'gbuffer_ms': float(gbuf.stats.get('gbuffer_ms', np.nan))}
        result = self._shade(camera, gbuf.distance, 'distance', gbuf.near, gbuf.far,
                             gbuf.normal_world, estimator)
        result.stats.update(stats)
        result.stats['frame_wall_ms'] = 1e3 * (time.perf_counter() - t0)
        return result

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
        if normals is None:
            normals = normals_from_positions(_positions(camera, depth, kind, near, far),
                                             camera.eye)
        return self._shade(camera, depth, kind, near or 1.0, far or 2.0, normals, estimator)

    def _shade(self, camera, depth, kind, near, far, normals, estimator) -> AOResult:
        estimator = estimator or self.estimator
        normals = np.asarray(normals, np.float32)
        bad = ~np.isfinite(normals).all(-1) | (np.abs(normals).sum(-1) == 0)
        if bad.any():  # a pixel without a usable normal faces the camera
            normals = normals.copy()
            normals[bad] = -camera.ray_directions()[bad]
        pixel_list, pos, nrm, n, stats = self.unprojector.run(camera, depth, normals, self.grid,
                                                              kind, near, far)
        occlusion, ao_stats = estimator.run(pos, nrm, n)
        stats.update(ao_stats)
        if n == 0:  # an empty view is a defined result: all background, no work done
            stats.update({k: stats.get(k, 0) for k in EMPTY_VIEW_ZERO_STATS})
            stats['warning'] = ('no pixel of the view sees the mesh; the image is all '
                                'background (check --eye, --target and --fov)')
        visibility = np.full(camera.width * camera.height, np.nan, np.float32)
        if n:
            visibility[pixel_list.get()[:n]] = 1.0 - np.clip(occlusion.get()[:n], 0.0, 1.0)
        stats.update(method=estimator.settings.method, radius_world=float(self.radius),
                     **self.setup_stats)
        return AOResult(visibility.reshape(camera.height, camera.width), camera, stats, normals)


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


def _positions(camera, depth, kind, near, far):
    dirs = camera.ray_directions()
    if kind == 'distance':
        t = depth.astype(np.float64)
    else:
        _, _, f = camera.basis()
        t = view_z_from_depth(depth, kind, near, far) / (dirs @ f)
    return camera.eye + t[..., None] * dirs


def render_ao(mesh, camera=None, resolution=DEFAULT_RESOLUTION, radius=None, **kwargs):
    """One call: voxelize ``mesh``, render ``camera`` (default view) and return an AOResult."""
    scene = Scene(mesh, resolution=resolution, radius=radius, **kwargs)
    return scene.render(camera)
