"""Extreme cameras: the eye inside the geometry or on the grid boundary, looking at nothing,
fields of view of 0.01 and 179 degrees."""
from __future__ import annotations

from .checks import invariant_row, runtime_for
from .core import case


@case('camera')
def case_camera(runtime=None, full=False, mesh_dir=None):
    """Eye inside the geometry, looking at nothing, at the grid boundary, fov 0.01 and 179
    degrees: invariants."""
    from ..camera import Camera
    from ..scene import Scene
    from ..shapes import demo_scene
    rt = runtime_for(runtime)
    scene = Scene(demo_scene(), resolution=48 if full else 32, device=rt)
    px = 48 if full else 32
    lo, hi = scene.grid.bounds_world
    centre = scene.mesh.bounds.mean(0)
    views = {
        'inside the sphere': Camera((-0.55, 0.32, -0.15), (1.0, 0.3, 1.0), fov_deg=60,
                                    width=px, height=px),
        'inside the floor slab': Camera((0.0, -0.025, 0.0), (1.0, -0.025, 0.3), fov_deg=60,
                                        width=px, height=px),
        'looking at nothing': Camera((0.0, 0.5, 3.0), (0.0, 0.5, 10.0), width=px, height=px),
        'on the grid corner': Camera(lo, centre, width=px, height=px),
        'on the grid face': Camera((centre[0], centre[1], hi[2]), centre, width=px, height=px),
        'fov 0.01 deg': Camera((0.3, 0.4, 3.0), (0.45, 0.225, -0.45), fov_deg=0.01,
                               width=px, height=px),
        'fov 179 deg': Camera((0.3, 0.6, 1.0), centre, fov_deg=179.0, width=px, height=px),
    }
    rows = []
    for label, cam in views.items():
        for sched in ('item', 'group'):
            rows.append(invariant_row(f'camera/{label} {sched}', scene, cam,
                                      scene.with_settings(schedule=sched)))
    return rows
