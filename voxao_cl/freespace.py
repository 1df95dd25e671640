"""Seen air: the solid fill must never fill space a camera looks through.

The solid fill decides inside from the mesh alone (winding or parity along voxel columns). A
closed room viewed from inside, a vehicle cabin or a camera inside any watertight object is
all "inside" to it, and the AO of every visible wall comes out black. The view knows better:
every primary ray crossed free space from the eye to its hit, so the voxels just in front of
each visible point are air. Each connected region of fill voxels (solid, not surface) that
holds such a point is carved back to air, as a whole: a room's air is one region, separated
by the surface voxels from the solid interiors of the furniture in it.
"""
from __future__ import annotations

import numpy as np

#: seeds sit this many voxels in front of the visible point, back along the pixel ray: past
#: the conservative surface band (up to about a voxel thick) on the camera's side
SEED_BACKOFF_VOX = 2.0


def seed_points(camera, pos_world, mask, voxel_size) -> np.ndarray:
    """(M, 3) world points known to be air: the eye, and each visible point moved
    ``SEED_BACKOFF_VOX`` voxels back towards its ray's origin (never past it).

    pos_world (H, W, 3) float64, mask (H, W) bool."""
    p = np.asarray(pos_world, np.float64)[mask]
    to_eye = camera.ray_origins()[mask] - p
    dist = np.linalg.norm(to_eye, axis=1, keepdims=True)
    step = np.minimum(SEED_BACKOFF_VOX * voxel_size, dist)
    with np.errstate(invalid='ignore', divide='ignore'):
        seeds = p + to_eye * (step / np.where(dist > 0, dist, 1.0))
    seeds = seeds[np.isfinite(seeds).all(axis=1)]
    return np.concatenate([camera.eye[None, :], seeds])


def fill_regions_seen(occupancy, surface, seed_index) -> np.ndarray:
    """Bool (nz, ny, nx): the fill voxels (occupied, not surface) in 6-connected regions that
    hold a seed voxel. seed_index: (M, 3) int (i, j, k) voxel indices, any (outside ignored)."""
    from scipy import ndimage
    fill = (occupancy != 0) & (surface == 0)
    nz, ny, nx = fill.shape
    idx = np.asarray(seed_index, np.int64).reshape(-1, 3)
    inside = np.all((idx >= 0) & (idx < np.array([nx, ny, nz])), axis=1)
    idx = idx[inside]
    hit = fill[idx[:, 2], idx[:, 1], idx[:, 0]]
    if not hit.any():
        return np.zeros_like(fill)
    labels, _ = ndimage.label(fill)
    seen = np.unique(labels[idx[hit, 2], idx[hit, 1], idx[hit, 0]])
    return np.isin(labels, seen[seen > 0])
