"""Accumulation: tens of thousands of form-factor terms per receiver, float32 against float64,
and bitwise run-to-run stability."""
from __future__ import annotations

import numpy as np

from ..constants import MIN_ELEMENT_AREA
from .checks import blob_occupancy, device_sums, numpy_sums, runtime_for, surface_receivers
from .core import case, row


@case('accumulation')
def case_accumulation(runtime=None, full=False, mesh_dir=None):
    """Tens of thousands of form-factor terms per receiver: the float32 (Kahan + work-group
    tree) sums against float64 numpy, and bitwise run-to-run stability."""
    from ..gradient import GradientVolume
    from ..settings import AOSettings
    from ..voxels import VoxelGrid
    rt = runtime_for(runtime)
    shape, radius, count = ((96, 96, 96), 40.0, 24) if full else ((64, 64, 64), 26.0, 12)
    occ = blob_occupancy(shape, seed=1, holes=10)
    volume = GradientVolume(rt, VoxelGrid(occ, np.zeros(3), 1.0), 'buffer')
    pos, nrm = surface_receivers(occ, count, seed=2)
    # receivers in the tunnels see the most surface; the normal points into the cavity
    ref = numpy_sums(volume, AOSettings(radius, method='formfactor'), pos, nrm)
    el = volume.elements_host[..., :3].astype(np.float64)
    area = np.abs(el).sum(-1) >= MIN_ELEMENT_AREA
    zz, yy, xx = np.nonzero(area)
    centres = np.stack([xx, yy, zz], 1) + 0.5
    terms = [int((((centres - (p + 1.5 * n)) ** 2).sum(1) <= radius ** 2).sum())
             for p, n in zip(pos, nrm)]
    rows = []
    for sched, size in (('item', 64), ('group', 64), ('group', 256)):
        for skip in (False, True):
            s = AOSettings(radius, method='formfactor', schedule=sched, group_size=size,
                           skip=skip, far_field=0.0)
            runs = [device_sums(rt, volume, s, pos, nrm)[0] for _ in range(3)]
            rel = float((np.abs(runs[0] - ref) / np.maximum(ref, 1e-12)).max())
            label = f'{sched}{size if sched == "group" else ""}{" skip" if skip else ""}'
            rows.append(row(f'accumulation/{label} vs float64', rel, 1e-5,
                            f'{min(terms)}-{max(terms)} elements in range, relative'))
            unstable = sum(int((r.view(np.uint32) != runs[0].view(np.uint32)).sum())
                           for r in runs[1:])
            rows.append(row(f'accumulation/{label} bitwise stable', unstable, 0,
                            '3 runs, differing sums'))
    return rows
