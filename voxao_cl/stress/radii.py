"""Extreme radii: below a voxel, the whole grid, and beyond int32 voxel counts."""
from __future__ import annotations

import numpy as np

from .checks import render_checked, runtime_for
from .core import case, row


@case('radii')
def case_radii(runtime=None, full=False, mesh_dir=None):
    """Radius below a voxel and beyond the whole grid: invariants, and the exact variants
    agree (a neighbourhood larger than the grid is clipped, not wrapped)."""
    from ..scene import Scene
    from ..shapes import demo_scene
    rt = runtime_for(runtime)
    mesh = demo_scene()
    res = 48 if full else 32
    voxel = float(mesh.bounds[1].__sub__(mesh.bounds[0]).max()) / res
    rows = []
    for label, radius in (('0.01 voxel', 0.01 * voxel), ('0.5 voxel', 0.5 * voxel),
                          ('grid extent', res * voxel), ('3 diagonals', 3 * mesh.diagonal)):
        scene = Scene(mesh, resolution=res, radius=radius, device=rt)
        cam = scene.default_camera(32, 32)
        base, mask, bad, _ = render_checked(scene, cam, scene.with_settings(skip=False,
                                                                            far_field=0.0))
        spread = 0.0
        for changes in (dict(far_field=0.0), dict(schedule='group', far_field=0.0),
                        dict(schedule='group', skip=False, far_field=0.0)):
            v, _, b, _ = render_checked(scene, cam, scene.with_settings(**changes))
            bad += b
            spread = max(spread, float(np.nanmax(np.abs(v - base))) if mask.any() else 0.0)
        rows.append(row(f'radii/{label}', spread, 1e-5,
                        f'{bad} invariant violations, min V {np.nanmin(base):.3f}',
                        ok=spread <= 1e-5 and bad == 0))
    # beyond the grid's reach every radius gives the same AO (clamped, no integer overflow)
    scene = Scene(mesh, resolution=res, radius=3 * mesh.diagonal, device=rt)
    cam = scene.default_camera(32, 32)
    base = scene.render(cam).visibility
    for label, radius_vox in (('1e9 voxels', 1e9), ('3e9 voxels (> 2^31)', 3e9),
                              ('1e30 voxels', 1e30)):
        far_scene = Scene(mesh, resolution=res, radius=radius_vox * voxel, device=rt)
        v = far_scene.render(cam).visibility
        d = float(np.nanmax(np.abs(v - base)))
        rows.append(row(f'radii/{label}', d, 1e-5, 'against R = 3 diagonals'))
    return rows
