"""Variants agree: every schedule x storage x work-group size x skip/far-field."""
from __future__ import annotations

import numpy as np

from .checks import render_checked, runtime_for
from .core import case, row

GROUP_SIZES = (1, 16, 64, 256, 1024)
FAR_FIELD_RMSE = 0.005  # issue 7: the far field's RMSE vs the reference may exceed the exact's by this


def variant_spread(scene, cam, ref, methods, base, worst):
    """Render every schedule x group size x skip/far-field variant of ``scene`` in ``methods``;
    the first of each method becomes ``base[method]``. ``worst`` (exact, far, count) is
    updated in place: largest exact-variant difference, largest far-field RMSE excess over
    the base's, number of variants."""
    from ..metrics import rmse
    for method in methods:
        for sched, size in [('item', 64)] + [('group', g) for g in GROUP_SIZES]:
            for skip, far in ((False, 0.0), (True, 0.0), (True, 2.0)):
                est = scene.with_settings(method=method, schedule=sched, group_size=size,
                                          skip=skip, far_field=far)
                v, mask, bad, _ = render_checked(scene, cam, est)
                worst['count'] += 1
                if bad:
                    worst['exact'] = np.inf
                if method not in base:
                    base[method] = v
                    continue
                d = np.abs(v - base[method])[mask]
                if far == 0.0:
                    worst['exact'] = max(worst['exact'], float(d.max()))
                else:
                    worst['far'] = max(worst['far'], rmse(v, ref) - rmse(base[method], ref))


@case('variants')
def case_variants(runtime=None, full=False, mesh_dir=None):
    """Every schedule x storage x work-group size x skip/far-field: exact variants agree to
    1e-5; against a ray-traced reference the far field's RMSE is at most 0.005 above the exact
    sum's."""
    from ..reference import reference_ao
    from ..scene import Scene
    from ..shapes import demo_scene
    rt = runtime_for(runtime)
    res, px = (64, 48) if full else (40, 32)
    methods = ('binned',) if not full else ('binned', 'formfactor')
    mesh = demo_scene()
    rows = []
    for radius in (None, 1.2):
        base = {}   # per method: buffer / item / no skip
        worst, ref = dict(exact=0.0, far=-np.inf, count=0), None
        for storage in ('buffer', 'image3d', 'image2d_array'):
            scene = Scene(mesh, resolution=res, radius=radius, storage=storage, device=rt)
            cam = scene.default_camera(px, px)
            if ref is None:
                ref = reference_ao(scene.bvh, cam, radius=scene.radius, samples=512,
                                   runtime=rt, progress=False).visibility
            variant_spread(scene, cam, ref, methods, base, worst)
        r = f'{scene.estimator.radius_vox:.0f} voxels'
        rows.append(row(f'variants/exact, radius {r}', worst['exact'], 1e-5,
                        f'{worst["count"]} variants vs buffer/item/no-skip'))
        rows.append(row(f'variants/far field RMSE - exact RMSE, radius {r}', worst['far'],
                        FAR_FIELD_RMSE, 'both against a 512-sample ray-traced reference'))
    return rows
