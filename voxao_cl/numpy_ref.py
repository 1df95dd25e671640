"""Plain numpy versions of the OpenCL estimators, written for clarity, used by the tests.

Each function mirrors one kernel (same maths, same bias, same bins) in float64, so a kernel
and its reference must agree to float32 rounding. No pyopencl here.
"""
from __future__ import annotations

import numpy as np

PI = np.pi


def unproject(pixels, depth_values, camera, origin_world, voxel_size, kind='distance',
              near=None, far=None) -> np.ndarray:
    """Continuous voxel coordinates (N, 3) of listed pixels (flat indices) and their depths."""
    from .camera import view_z_from_depth
    dirs = camera.ray_directions().reshape(-1, 3)[pixels]
    d = np.asarray(depth_values, np.float64)
    if kind == 'distance':
        t = d
    else:
        _, _, f = camera.basis()
        t = view_z_from_depth(d, kind, near, far) / (dirs @ f)
    pos = camera.eye + t[:, None] * dirs
    return (pos - np.asarray(origin_world)) / voxel_size


def gradient_volume(occ, stencil='central') -> np.ndarray:
    """Surface elements (nz, ny, nx, 3): outward normal times area in h^2 (normals.cl)."""
    occ = (np.asarray(occ) > 0).astype(np.float64)
    p = np.pad(occ, 2)
    core = (slice(2, -2),) * 3

    def shifted(array, axis, s):
        return np.roll(array, -s, axis=axis)

    grads = []
    for axis in (2, 1, 0):  # x, y, z of the (z, y, x) array
        diff = np.zeros_like(p)
        for s in (1, -1):
            q = shifted(p, axis, s)
            far = shifted(p, axis, 2 * s)
            weight = np.where((p == 0) & (far == 0), 2.0, 1.0) * q
            diff += 0.5 * s * weight
        if stencil == 'sobel':
            w = np.array([0.25, 0.5, 0.25])
            others = [a for a in (0, 1, 2) if a != axis]
            smooth = np.zeros_like(diff)
            for b in (-1, 0, 1):
                for c in (-1, 0, 1):
                    smooth += w[b + 1] * w[c + 1] * np.roll(np.roll(diff, -b, others[0]),
                                                            -c, others[1])
            diff = smooth
        grads.append(diff[core])
    return -np.stack(grads, axis=-1)


def tangent_frame(n):
    """Duff et al. 2017 orthonormal basis, as voxao_tangent_frame."""
    sign = 1.0 if n[2] >= 0 else -1.0
    a = -1.0 / (sign + n[2])
    c = n[0] * n[1] * a
    t = np.array([1.0 + sign * n[0] * n[0] * a, sign * c, -sign * n[0]])
    b = np.array([c, sign + n[1] * n[1] * a, -n[1]])
    return t, b


def occlusion(pos_voxel, normals, elements, radius_vox, method='binned', rings=4, sectors=8,
              lift=1.5, tangent_slab=0.5) -> np.ndarray:
    """Occlusion sums (N,) of ao.cl for receivers at continuous voxel coordinates.

    elements: (nz, ny, nx, 3) from :func:`gradient_volume` (or the kernel's output).
    """
    elements = np.asarray(elements, np.float64)
    nz, ny, nx, _ = elements.shape
    area = np.abs(elements).sum(axis=-1)
    z, y, x = np.nonzero(area >= 1e-4)
    centres = np.stack([x, y, z], axis=1) + 0.5
    vecs = elements[z, y, x]
    out = np.zeros(len(pos_voxel))
    for k, (p, n) in enumerate(zip(np.asarray(pos_voxel, np.float64),
                                   np.asarray(normals, np.float64))):
        xr = p + lift * n
        if not (np.all(np.isfinite(xr)) and np.all(np.isfinite(n)) and radius_vox > 0):
            continue
        d = centres - xr
        r2 = (d * d).sum(axis=1)
        keep = (r2 <= radius_vox ** 2) & (d @ n > tangent_slab)
        d, r2, v = d[keep], r2[keep], vecs[keep]
        psi = d / np.sqrt(r2)[:, None]
        cos_x = psi @ n
        cos_p_area = -(psi * v).sum(axis=1)
        ok = (cos_x > 0) & (cos_p_area > 0)
        f = cos_x[ok] * cos_p_area[ok] / (PI * r2[ok])
        if method == 'formfactor':
            out[k] = f.sum()
            continue
        t, b = tangent_frame(n)
        psi = psi[ok]
        rho2 = np.maximum(0.0, 1.0 - cos_x[ok] ** 2)
        ring = np.minimum((rho2 * rings).astype(int), rings - 1)
        phi = np.arctan2(psi @ b, psi @ t)
        sector = np.clip(((phi + PI) * (sectors / (2 * PI))).astype(int), 0, sectors - 1)
        bins = np.bincount(ring * sectors + sector, weights=f, minlength=rings * sectors)
        out[k] = np.minimum(bins, 1.0 / (rings * sectors)).sum()
    return out
