"""Tiny distances: occluders touching the receiver, receivers exactly on voxel faces, edges and
corners, radii towards zero and grazing views."""
from __future__ import annotations

import numpy as np

from .checks import (device_sums, frame_violations, lift_is_free, numpy_sums, render_checked,
                     runtime_for)
from .core import case, row


def lattice_receivers():
    """Points exactly on voxel centres, faces, edges and corners of a box's neighbourhood, with
    axis, edge-diagonal and corner-diagonal normals (voxel coordinates)."""
    normals = np.concatenate([np.eye(3), -np.eye(3), [[1, 1, 0], [0, -1, 1], [1, 1, 1],
                                                       [-1, 1, -1]]]).astype(np.float64)
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    bases = []
    for at in ([3.0, 8.0, 8.0], [8.0, 3.0, 8.0], [8.0, 8.0, 3.0], [12.0, 8.0, 8.0]):
        for frac in ([0.5, 0.5, 0.5], [0, 0.5, 0.5], [0, 0, 0.5], [0, 0, 0]):
            bases.append(np.array(at) + frac)
    pos = np.repeat(np.array(bases), len(normals), axis=0)
    nrm = np.tile(normals, (len(bases), 1))
    return pos, nrm


def touching_occupancy():
    """16^3 occupancy: a box, a bar touching it (adjacent occluder, a crease) and a one-voxel
    sheet on top of the box."""
    occ = np.zeros((16, 16, 16), np.uint8)
    occ[4:12, 4:12, 4:12] = 1
    occ[8:10, 2:14, 12:14] = 1
    occ[4:12, 12, 4:12] = 1
    return occ


def lattice_rows(rt, volume, occ, pos, nrm):
    """On-lattice receivers: formfactor against float64, and item/group x skip agreement."""
    from ..settings import AOSettings
    rows = []
    for method in ('formfactor', 'binned'):
        sums = {}
        for sched in ('item', 'group'):
            for skip in (False, True):
                s = AOSettings(5.0, method=method, schedule=sched, skip=skip, far_field=0.0)
                sums[sched, skip] = device_sums(rt, volume, s, pos, nrm)[0]
        base = sums['item', False]
        if method == 'formfactor':
            free = lift_is_free(occ, pos, nrm)
            ref = numpy_sums(volume, AOSettings(5.0, method=method), pos[free], nrm[free])
            err = np.abs(base[free] - ref).max() / max(ref.max(), 1e-3)
            rows.append(row('tiny/on-lattice formfactor vs float64', err, 1e-5,
                            f'{int(free.sum())} receivers on centres/faces/edges/corners '
                            '(free lift), relative'))
        spread = max(np.abs(v - base).max() for v in sums.values())
        rows.append(row(f'tiny/on-lattice {method} variants', spread, 1e-5 * max(base.max(), 1e-3),
                        'item/group x skip agree'))
        bad = sum(int((~np.isfinite(v) | (v < 0) | (v > 1.0 + 1e-6 if method == 'binned'
                                                     else v < 0)).sum()) for v in sums.values())
        rows.append(row(f'tiny/on-lattice {method} finite', bad, 0))
    return rows


def small_radius_rows(rt, volume, occ, pos, nrm):
    """r -> 0: below a voxel nothing reaches the lifted receiver except real contact."""
    from ..settings import AOSettings
    free = lift_is_free(occ, pos, nrm)
    rows = []
    for r in (1e-6, 1e-3, 0.5):
        s = AOSettings(r, far_field=0.0)
        got = device_sums(rt, volume, s, pos[free], nrm[free])[0]
        ref = numpy_sums(volume, s, pos[free], nrm[free])
        err = float(np.abs(got - ref).max()) if np.isfinite(got).all() else np.inf
        rows.append(row(f'tiny/radius {r:g} voxel', err, 1e-5, f'max occlusion {got.max():.3g}'))
    return rows


def grazing_rows(rt, full):
    """Grazing views of a flat slab: geometric normals and derived ones."""
    from ..camera import Camera
    from ..gbuffer import render_gbuffer
    from ..scene import Scene
    from ..shapes import plane
    scene = Scene(plane(1.0, thickness=0.04), resolution=48 if not full else 96, radius=0.3,
                  device=rt)
    rows = []
    for deg in (1.0, 0.1, 0.01):
        a = np.radians(deg)
        cam = Camera((0.0, 2.5 * np.sin(a) + 1e-9, 2.5 * np.cos(a)), (0.0, 0.0, 0.0),
                     fov_deg=20, width=64, height=64)
        v, mask, bad, _ = render_checked(scene, cam)
        inner = mask & (np.abs(np.arange(64) - 32)[None, :] < 16)
        dark = float(1.0 - np.nanmin(v[inner])) if inner.any() else 0.0
        rows.append(row(f'tiny/grazing {deg:g} deg', bad, 0,
                        f'{int(mask.sum())} fg px, darkest interior {1 - dark:.3f}'))
        if mask.any():
            g = render_gbuffer(scene.bvh, cam, runtime=rt)
            derived = scene.shade_depth(cam, g.view_z.astype(np.float32), 'linear')
            rows.append(row(f'tiny/grazing {deg:g} deg derived normals',
                            frame_violations(derived.visibility, g.mask), 0))
    return rows


@case('tiny')
def case_tiny(runtime=None, full=False, mesh_dir=None):
    """Occluders adjacent to the receiver, points exactly on voxel faces/edges/corners, r -> 0
    and grazing views."""
    from ..gradient import GradientVolume
    from ..voxels import VoxelGrid
    rt = runtime_for(runtime)
    occ = touching_occupancy()
    volume = GradientVolume(rt, VoxelGrid(occ, np.zeros(3), 1.0), 'buffer')
    pos, nrm = lattice_receivers()
    return (lattice_rows(rt, volume, occ, pos, nrm) + small_radius_rows(rt, volume, occ, pos, nrm)
            + grazing_rows(rt, full))
