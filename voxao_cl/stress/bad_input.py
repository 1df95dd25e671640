"""Bad input at the Python API: one clear VoxaoError line, nothing else. (The CLI's bad-input
cases, with their damaged files and the faults that need patching, are in tests/stress/.)"""
from __future__ import annotations

import numpy as np

from .checks import runtime_for
from .core import case, expect_error


def api_cases(scene, cam, rt):
    """(label, call, expected message part) for bad arguments to Scene and its methods."""
    from ..camera import Camera
    from ..runtime import Runtime
    from ..scene import Scene
    from ..shapes import demo_scene
    depth = np.full((12, 16), 0.5, np.float32)
    return [
        ('missing kernel file', lambda: Runtime(context=rt.context).program('nope.cl'),
         'missing'),
        ('depth shape mismatch', lambda: scene.shade_depth(cam, depth.T, 'linear'),
         'camera is 16x12'),
        ('window depth without planes', lambda: scene.shade_depth(cam, depth, 'window'),
         'near and far'),
        ('window depth with near 0', lambda: scene.shade_depth(
            cam, depth, 'window', 0.0, 10.0, normals=np.zeros((12, 16, 3))), 'near'),
        ('unknown depth kind', lambda: scene.shade_depth(cam, depth, 'log', 1.0, 2.0,
                                                         normals=np.zeros((12, 16, 3))),
         'unknown depth kind'),
        ('radius 0', lambda: Scene(demo_scene(), resolution=8, radius=0.0, device=rt),
         'positive'),
        ('radius inf', lambda: Scene(demo_scene(), resolution=8, radius=np.inf, device=rt),
         'positive'),
        ('resolution 0', lambda: Scene(demo_scene(), resolution=0, device=rt), 'out of range'),
        ('resolution 2.5', lambda: Scene(demo_scene(), resolution=2.5, device=rt),
         'integer'),
        ('absurd frame', lambda: scene.render(Camera((0, 0, 5), (0, 0, 0), width=16384,
                                                     height=16384)), 'memory|allocates'),
        ('unknown storage', lambda: Scene(demo_scene(), resolution=8, storage='tape',
                                          device=rt), 'storage'),
        ('group size 3', lambda: scene.with_settings(schedule='group', group_size=3),
         'power of two'),
    ]


def api_misuse_cases(scene, cam, rt):
    """(label, call, expected message part) for Python API misuse: arrays of the wrong shape
    or type, objects of another scene, released storage, unusable depth buffers."""
    from ..camera import depth_from_view_z
    from ..gbuffer import render_gbuffer
    from ..mesh import Mesh
    from ..scene import Scene
    from ..shapes import demo_scene
    verts = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0]], float)
    other = Scene(demo_scene(), resolution=8, device=rt)
    released = Scene(demo_scene(), resolution=8, device=rt)
    released.volume.storage.release()
    gb = render_gbuffer(scene.bvh, cam, runtime=rt)
    near, far = cam.near_far_for_bounds(scene.mesh.bounds)
    z = (gb.pos_world - cam.eye) @ cam.basis()[2]
    window = np.where(gb.mask, depth_from_view_z(z, 'window', near, far), 1.0)
    reverse = np.where(gb.mask, depth_from_view_z(z, 'reverse', near, far), 0.0)
    linear = np.where(gb.mask, z, np.nan)
    shade = scene.shade_depth
    return [
        ('Mesh with quads', lambda: Mesh(verts, [[0, 1, 3, 2]]), r'shape \(F, 3\)'),
        ('Mesh with (n, 2) vertices', lambda: Mesh(verts[:, :2], [[0, 1, 2]]), r'\(V, 3\)'),
        ('Mesh with (n, 4) vertices', lambda: Mesh(np.zeros((4, 4)), [[0, 1, 2]]), r'\(V, 3\)'),
        ('Mesh with fractional indices', lambda: Mesh(verts, [[0, 1.5, 2]]), 'whole-number'),
        ('Mesh scaled 1e14', lambda: Mesh(verts * 1e14, [[0, 1, 2]]), 'rescale'),
        ('Mesh scaled 1e-14', lambda: Mesh(verts * 1e-14, [[0, 1, 2]]), 'rescale'),
        ('Scene(device=0)', lambda: Scene(demo_scene(), resolution=8, device=0),
         'device must be a spec'),
        ('rings=2.5', lambda: scene.with_settings(rings=2.5), 'whole number'),
        ('estimator of another scene', lambda: scene.render(cam, estimator=other.estimator),
         'another Scene'),
        ('render after releasing the storage', lambda: released.render(
            released.default_camera(16, 12)), 'released'),
        ('negative linear depth', lambda: shade(cam, -linear, 'linear'), 'negative'),
        ('window depth above 1', lambda: shade(cam, window * 2, 'window', near, far),
         r'\[0, 1\]'),
        ('uint8 depth', lambda: shade(cam, (window * 255).astype(np.uint8), 'window', near,
                                      far), 'float32'),
        ('reverse-Z passed as window', lambda: shade(cam, reverse, 'window', near, far),
         'kind="reverse"'),
        ('depth without foreground', lambda: shade(cam, np.ones_like(window), 'window', near,
                                                   far), 'no foreground'),
        ('depth with other near/far', lambda: shade(cam, window, 'window', 50 * near,
                                                    50 * far), 'near/far'),
        ('normals of the wrong shape', lambda: shade(cam, window, 'window', near, far,
                                                     normals=np.zeros((12, 16))),
         'normals have shape'),
    ]


@case('bad_input')
def case_bad_input(runtime=None, full=False, mesh_dir=None):
    """Bad input at the Python API: a VoxaoError with one clear line for each misuse."""
    from ..scene import Scene
    from ..shapes import demo_scene
    rt = runtime_for(runtime)
    scene = Scene(demo_scene(), resolution=16, device=rt)
    cam = scene.default_camera(16, 12)
    return [expect_error(f'bad_input/api {label}', fn, pattern)
            for label, fn, pattern in api_cases(scene, cam, rt) + api_misuse_cases(scene, cam, rt)]
