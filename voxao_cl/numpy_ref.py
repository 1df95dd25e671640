"""Plain numpy versions of the OpenCL estimators, written for clarity, used by the tests.

Each function mirrors one kernel (same maths, same bias, same bins) in float64, so a kernel
and its reference must agree to float32 rounding. No pyopencl here.
"""
from __future__ import annotations

import numpy as np

from .constants import (BIN_RINGS, BIN_SECTORS, FACE_OFFSET_VOX, LIFT_ESCAPE, LIFT_MAX_VOX,
                        LIFT_STEP_VOX, LIFT_VOX, MIN_ELEMENT_AREA)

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
        t = view_z_from_depth(d, kind, near, far, camera.orthographic) / (dirs @ f)
    pos = camera.ray_origins().reshape(-1, 3)[pixels] + t[:, None] * dirs
    return (pos - np.asarray(origin_world)) / voxel_size


def gradient_volume(occ, stencil='central') -> np.ndarray:
    """Surface elements (nz, ny, nx, 4) of normals.cl: outward normal times area in h^2, and
    the occupancy."""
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
    return np.concatenate([-np.stack(grads, axis=-1), occ[..., None]], axis=-1)


def tangent_frame(n):
    """Duff et al. 2017 orthonormal basis, as voxao_tangent_frame."""
    sign = 1.0 if n[2] >= 0 else -1.0
    a = -1.0 / (sign + n[2])
    c = n[0] * n[1] * a
    t = np.array([1.0 + sign * n[0] * n[0] * a, sign * c, -sign * n[0]])
    b = np.array([c, sign + n[1] * n[1] * a, -n[1]])
    return t, b


def _free(occupancy, p) -> bool:
    """voxao_free: is the voxel holding p empty (outside the grid counts as empty)?"""
    nz, ny, nx = occupancy.shape
    if np.any(p < 0) or p[0] >= nx or p[1] >= ny or p[2] >= nz:
        return True
    i, j, k = np.floor(p).astype(int)
    return occupancy[k, j, i] == 0


def receiver_position(occupancy, p, n, radius, lift=LIFT_VOX, step=LIFT_STEP_VOX,
                      lift_max=LIFT_MAX_VOX, escape=LIFT_ESCAPE):
    """Where voxao_receiver puts the receiver (voxels, (3,)), or None when it is enclosed."""
    if lift <= 0 or _free(occupancy, p + lift * n):
        return p + lift * n
    l_free = l_next = None
    for l in np.arange(1, int(round(lift_max / step)) + 1) * step:
        free = _free(occupancy, p + l * n)
        if l_free is None and free:
            l_free = l
        elif l_free is not None and not free:
            l_next = l
            break
    if l_free is not None:
        out = max(lift, l_free)
        if l_next is not None:
            out = min(out, 0.5 * (l_free + l_next))
        return p + out * n
    target = p + lift * n
    c = np.floor(target).astype(int)
    best, where = np.inf, None
    for dz in range(-escape, escape + 1):  # the kernel's order, so ties resolve alike
        for dy in range(-escape, escape + 1):
            for dx in range(-escape, escape + 1):
                q = c + np.array([dx, dy, dz]) + 0.5
                dist2 = float((q - target) @ (q - target))
                if dist2 < best and (q - p) @ n > 0 and _free(occupancy, q):
                    best, where = dist2, q
    if where is None:
        return None if radius >= lift else p
    return where


def occlusion(pos_voxel, normals, elements, radius_vox, method='binned', rings=BIN_RINGS,
              sectors=BIN_SECTORS, lift=LIFT_VOX, tangent_slab=0.0,
              face_offset=FACE_OFFSET_VOX, inset=0.0) -> np.ndarray:
    """Occlusion sums (N,) of ao.cl for receivers at continuous voxel coordinates; the
    elements sit ``face_offset`` from their voxel centres and ``inset`` back along their
    normals (voxao_element_position).

    elements: (nz, ny, nx, 4) from :func:`gradient_volume` (or the kernel's output): the
    area-weighted outward normal and the occupancy.
    """
    elements = np.asarray(elements, np.float64)
    occupancy = elements[..., 3] > 0.5
    vec3 = elements[..., :3]
    area = np.abs(vec3).sum(axis=-1)
    z, y, x = np.nonzero(area >= MIN_ELEMENT_AREA)
    centres = np.stack([x, y, z], axis=1) + 0.5
    vecs = vec3[z, y, x]
    unit = vecs / np.linalg.norm(vecs, axis=1, keepdims=True)
    side = np.where(occupancy[z, y, x], 1.0, -1.0)[:, None]
    positions = centres + (face_offset * side - inset) * unit  # voxao_element_position
    out = np.zeros(len(pos_voxel))
    for k, (p, n) in enumerate(zip(np.asarray(pos_voxel, np.float64),
                                   np.asarray(normals, np.float64))):
        if not (np.all(np.isfinite(p)) and np.all(np.isfinite(n)) and radius_vox > 0):
            continue
        xr = receiver_position(occupancy, p, n, radius_vox, lift)
        if xr is None:
            out[k] = 1.0
            continue
        dc = centres - xr  # neighbourhood and slab by voxel centre, as the row ranges
        keep = ((dc * dc).sum(axis=1) <= radius_vox ** 2) & (dc @ n > tangent_slab)
        d, v = positions[keep] - xr, vecs[keep]
        r2 = (d * d).sum(axis=1)
        d, v, r2 = d[r2 > 0], v[r2 > 0], r2[r2 > 0]  # an element at the receiver adds nothing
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


def _edge_claims(a, b, s, x, y):
    """voxao_edge_claims for the edge a -> b (float32 (2,) points) of a triangle with
    orientation sign s at the points (x, y) (float32 arrays): bool array."""
    ax, ay, bx, by = a[0], a[1], b[0], b[1]
    swap = (bx < ax) or (bx == ax and by < ay)
    px, py, qx, qy = (bx, by, ax, ay) if swap else (ax, ay, bx, by)
    f = (qx - px) * (y - py) - (qy - py) * (x - px)
    if swap:
        f = -f
    if s < 0:
        f = -f
        ax, ay, bx, by = bx, by, ax, ay
    tie = (by < ay) or (by == ay and bx > ax)
    return (f > 0) | ((f == 0) & tie)


def crossing_counts(tri_vox, dims, axis) -> np.ndarray:
    """Signed crossings of voxao_crossings along ``axis``: (F, 3, 3) float32 corners in voxel
    units, dims (nx, ny, nz) -> int64 array indexed [x, y, z] with one extra entry along
    ``axis`` (crossings beyond the grid). Same float32 operations in the same order as the
    kernel (numpy float32 scalars and arrays, no fused multiply-add), so the counts are the
    kernel's where the device divides with correct rounding (CPU devices). Counts are exact
    integers here; the kernel's byte overflow (more than 127 of one sign in a cell) is not
    modelled."""
    f32 = np.float32
    half = f32(0.5)
    dim = [int(d) for d in dims]
    a = axis
    b, c = (1 if a == 0 else 0), (1 if a == 2 else 2)
    shape = list(dim)
    shape[a] += 1
    cells = np.zeros(shape, np.int64)
    for v in np.asarray(tri_vox, f32).reshape(-1, 3, 3):
        e0, e1 = v[1] - v[0], v[2] - v[1]
        n = [e0[1] * e1[2] - e0[2] * e1[1], e0[2] * e1[0] - e0[0] * e1[2],
             e0[0] * e1[1] - e0[1] * e1[0]]
        p = v[:, [b, c]]
        det = (p[1, 0] - p[0, 0]) * (p[2, 1] - p[0, 1]) - (p[1, 1] - p[0, 1]) * (p[2, 0] - p[0, 0])
        if det == 0:
            continue
        s = 1 if det > 0 else -1
        j0, k0 = (max(0, int(np.floor(q)) - 1) for q in p.min(axis=0))
        j1, k1 = (min(dim[q] - 1, int(np.floor(r)) + 1) for q, r in zip((b, c), p.max(axis=0)))
        if j0 > j1 or k0 > k1:
            continue
        jb, kc = np.meshgrid(np.arange(j0, j1 + 1), np.arange(k0, k1 + 1), indexing='ij')
        x, y = jb.astype(f32) + half, kc.astype(f32) + half
        ok = (_edge_claims(p[0], p[1], s, x, y) & _edge_claims(p[1], p[2], s, x, y)
              & _edge_claims(p[2], p[0], s, x, y))
        if not ok.any():
            continue
        x, y, jb, kc = x[ok], y[ok], jb[ok], kc[ok]
        amin, amax = v[:, a].min(), v[:, a].max()
        if n[a] != 0:
            t = v[0, a] - (n[b] * (x - v[0, b]) + n[c] * (y - v[0, c])) / n[a]
        else:
            t = np.full(x.shape, half * (amin + amax), f32)
        t = np.minimum(np.maximum(t, amin), amax)
        m = np.clip(np.floor(t + half).astype(np.int64), 0, dim[a])
        idx = [None] * 3
        idx[a], idx[b], idx[c] = m, jb, kc
        np.add.at(cells, tuple(idx), s)
    return cells


def solid_fill(tri_vox, dims, surface, rule='winding'):
    """The solid fill of voxels.voxelize (voxao_crossings, voxao_crossing_scan,
    voxao_fill_combine): tri_vox (F, 3, 3) float32 corners the fill reads, dims (nx, ny, nz),
    surface (nz, ny, nx) uint8 surface voxels, rule 'winding' (nonzero) or 'parity'
    (even-odd). Returns (occupancy (nz, ny, nx) uint8, inside voxel count, invalid columns
    per axis (3,))."""
    dim = tuple(int(d) for d in dims)
    valid_n = np.zeros(dim, np.int64)
    inside_n = np.zeros(dim, np.int64)
    bad = []
    for a in range(3):
        cells = crossing_counts(tri_vox, dims, a)
        total = cells.sum(axis=a, keepdims=True)
        winding = np.cumsum(cells, axis=a).take(np.arange(dim[a]), axis=a)
        if rule == 'winding':
            valid, inside = total == 0, winding != 0
        else:
            valid, inside = (total & 1) == 0, (winding & 1) == 1
        bad.append(int(np.count_nonzero(~valid)))
        valid = np.broadcast_to(valid, dim)
        valid_n += valid
        inside_n += valid & inside
    vote = (2 * inside_n > valid_n).transpose(2, 1, 0)
    occ = ((np.asarray(surface) != 0) | vote).astype(np.uint8)
    return occ, int(np.count_nonzero(vote)), tuple(bad)
