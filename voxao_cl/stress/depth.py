"""Depth precision: unprojecting window (24-bit, float32) and reverse-Z depth, near/far down
to 1e-6."""
from __future__ import annotations

import numpy as np

from .checks import runtime_for
from .core import case, row

DEPTH_RATIOS = (1e-1, 1e-2, 1e-3, 1e-4, 1e-5, 1e-6)
DEPTH_FORMATS = ('window24', 'window32', 'reverse32', 'reverse-inf')
DEPTH_BOUND = 0.05  # voxels


def quantized_depth(view_z, fmt, near, far):
    """(depth float32, kind, far plane) in ``fmt``: window depth quantized to 24 bits or
    stored as float32, reverse-Z float32 with a finite or infinite far plane."""
    from ..camera import depth_from_view_z
    with np.errstate(invalid='ignore', divide='ignore'):
        if fmt.startswith('window'):
            d = depth_from_view_z(view_z, 'window', near, far)
            d = np.where(np.isfinite(view_z), d, 1.0)
            if fmt == 'window24':
                d = np.round(d * (2 ** 24 - 1)) / (2 ** 24 - 1)
            return d.astype(np.float32), 'window', far
        f = far if fmt == 'reverse32' else np.inf
        d = depth_from_view_z(view_z, 'reverse', near, f)
        return np.where(np.isfinite(view_z), d, 0.0).astype(np.float32), 'reverse', f


def depth_row(view, fmt, ratio, rt):
    """The row of one depth format at near = ratio * far. ``view``: camera, G-buffer, grid,
    foreground pixel indices, their exact float64 voxel coordinates and the far plane."""
    from .. import numpy_ref
    from ..unproject import Unprojector
    cam, gbuf, grid, pix, exact, far = (view[k] for k in
                                        ('cam', 'gbuf', 'grid', 'pix', 'exact', 'far'))
    near = far * ratio
    depth, kind, f = quantized_depth(np.where(gbuf.mask, gbuf.view_z, np.inf), fmt, near, far)
    plist, pos, _, n, _ = Unprojector(rt).run(cam, depth, gbuf.normal_world, grid, kind,
                                              near, f)
    listed = np.sort(plist.get()[:n])
    order = np.argsort(plist.get()[:n])
    got = pos.get().reshape(-1, 4)[:n][order, :3]
    stored = depth.ravel()[pix].astype(np.float64)
    lost_expected = int((stored >= 1.0).sum() if kind == 'window' else (stored <= 0.0).sum())
    keep = np.isin(pix, listed)
    floor_pos = numpy_ref.unproject(pix[keep], stored[keep], cam, grid.origin_world,
                                    grid.voxel_size, kind, near, f)
    err = np.linalg.norm(got[np.isin(listed, pix)] - exact[keep], axis=1)
    floor = np.linalg.norm(floor_pos - exact[keep], axis=1)
    e, fl = float(err.max()), float(floor.max())
    lost = len(pix) - int(keep.sum())
    limit = fl > 0.5 * DEPTH_BOUND
    bound = 1.1 * fl + 0.01 if limit else DEPTH_BOUND
    note = f'floor {fl:.2g}'
    if limit:
        note += ' (format limit)'
    if lost:
        note += f'; {lost} px fall on the far plane'
    return row(f'depth/{fmt} n/f={ratio:g}', e, bound, note,
               ok=e <= bound and lost == lost_expected)


@case('depth')
def case_depth(runtime=None, full=False, mesh_dir=None):
    """World position error (voxels) of unprojecting quantized depth, near/far 1e-1..1e-6.

    ``floor`` is what the format itself allows: the float64 unprojection of the stored depth.
    Where it exceeds half the bound the format, not the kernel, is the limit: the row then
    passes when the kernel adds at most 10% + 0.01 voxel to it (noted 'format limit')."""
    from .. import numpy_ref
    from ..gbuffer import render_gbuffer
    from ..scene import Scene
    from ..shapes import demo_scene
    rt = runtime_for(runtime)
    res, px = (256, 128) if full else (128, 64)
    scene = Scene(demo_scene(), resolution=res, device=rt)
    cam = scene.default_camera(px, px)
    gbuf = render_gbuffer(scene.bvh, cam, runtime=rt)
    grid = scene.grid
    pix = np.flatnonzero(gbuf.mask.ravel())
    exact = numpy_ref.unproject(pix, gbuf.distance.ravel()[pix], cam, grid.origin_world,
                                grid.voxel_size)
    view = dict(cam=cam, gbuf=gbuf, grid=grid, pix=pix, exact=exact,
                far=float(gbuf.view_z[gbuf.mask].max()) * 1.01)
    return [depth_row(view, fmt, ratio, rt) for ratio in DEPTH_RATIOS for fmt in DEPTH_FORMATS]
