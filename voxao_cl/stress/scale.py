"""Scale: the same scene at 1e-4 and 1e4 times its size and 1e5 away from the origin."""
from __future__ import annotations

import numpy as np

from .checks import render_checked, runtime_for, transformed
from .core import case, row

SCALES = ((1.0, 0.0), (1e-4, 0.0), (1e4, 0.0), (1.0, 1e5), (1e-4, 1e5), (1e4, 1e5))


def measure_scaled(base_mesh, cam0, scale, shift, res, rt):
    """What one scaled and shifted copy of the scene gives, in the base scene's units:
    visibility, mask, hit distance, unprojected voxel coordinates, reference visibility."""
    from ..unproject import Unprojector
    from ..camera import Camera
    from ..gbuffer import render_gbuffer
    from ..reference import reference_points
    from ..scene import Scene
    offset = shift * np.array([1.0, -0.5, 1.0 / 3.0])
    mesh = transformed(base_mesh, scale, offset)
    cam = Camera(cam0.eye * scale + offset, cam0.target * scale + offset, cam0.up,
                 cam0.fov_deg, cam0.width, cam0.height)
    scene = Scene(mesh, resolution=res, device=rt)
    gbuf = render_gbuffer(scene.bvh, cam, runtime=rt)
    vis, mask, bad, _ = render_checked(scene, cam)
    plist, pos, _, n, _ = Unprojector(rt).run(cam, gbuf.distance, gbuf.normal_world,
                                              scene.grid, 'distance')
    order = np.argsort(plist.get()[:n])  # the compaction's group order is not fixed
    pos = pos.get().reshape(-1, 4)[:n, :3][order]
    # reference probes: surface points of the view
    pts = gbuf.pos_world[gbuf.mask][::7]
    nrm = gbuf.normal_world[gbuf.mask][::7]
    ref = reference_points(scene.bvh, pts, nrm, radius=scene.radius, samples=128,
                           runtime=rt).visibility
    return dict(vis=vis, mask=mask, bad=bad, dist=gbuf.distance / scale, pos=pos, ref=ref,
                voxel=scene.grid.voxel_size / scale, tri=gbuf.tri_id)


def compare_scaled(tag, here, base):
    """Rows of one scaled copy against the unscaled base."""
    mask, vis, bad = here['mask'], here['vis'], here['bad']
    both = mask & base['mask']
    mismatch = int((mask != base['mask']).sum())
    # a ray through a shared edge may hit the other triangle after rounding: another normal
    # is another input, so AO is compared where the hit triangle is the same
    same_tri = both & (here['tri'] == base['tri'])
    other = int(both.sum() - same_tri.sum())
    d_ao = float(np.nanmax(np.abs(vis - base['vis'])[same_tri])) if same_tri.any() else 0.0
    rows = [row(f'scale/ao {tag}', d_ao, 1e-3,
                f'{mismatch} silhouette px differ, {other} hit the neighbouring '
                f'triangle; {bad} invariant violations',
                ok=d_ao <= 1e-3 and bad == 0 and mismatch + other <= 0.005 * both.sum())]
    d_g = np.abs(here['dist'][both] - base['dist'][both]).max() / base['voxel']
    rows.append(row(f'scale/gbuffer {tag}', d_g, 1e-3, 'hit distance, voxels'))
    pos, ref = here['pos'], here['ref']
    d_p = float(np.abs(pos - base['pos']).max()) if len(pos) == len(base['pos']) else np.inf
    rows.append(row(f'scale/unproject {tag}', d_p, 1e-3, 'voxel coordinates'))
    d_r = float(np.abs(ref - base['ref']).max()) if len(ref) == len(base['ref']) else 1.0
    rows.append(row(f'scale/reference {tag}', d_r, 2.0 / 128,
                    f'{len(ref)} points x 128 rays; bound = two ray flips'))
    return rows


@case('scale')
def case_scale(runtime=None, full=False, mesh_dir=None):
    """The same scene scaled by 1e-4 and 1e4 and moved 1e5 away: G-buffer, unprojection, AO
    and the ray-traced reference must not depend on the units."""
    from ..camera import Camera
    from ..shapes import demo_scene
    rt = runtime_for(runtime)
    res, px = (64, 96) if full else (32, 48)
    base_mesh = demo_scene()
    cam0 = Camera.default_for_bounds(base_mesh.bounds, px, px)
    rows, base = [], None
    for scale, shift in SCALES:
        here = measure_scaled(base_mesh, cam0, scale, shift, res, rt)
        if base is None:
            base = here
            rows.append(row('scale/invariants x1', here['bad'], 0,
                            f'{int(here["mask"].sum())} fg px'))
            continue
        rows += compare_scaled(f'x{scale:g}+{shift:g}', here, base)
    return rows
