"""The OpenCL voxelizer: a conservative surface pass and a solid fill by signed crossings.

:func:`voxelize` drives cl/voxelize.cl and returns a :class:`voxao_cl.grid.VoxelGrid`. The
device works in grid-relative voxel units: the host subtracts the origin and divides by the
voxel size in float64, then converts to float32, so meshes far from the world origin keep
full precision. :func:`voxelize_surface_numpy` is the slow numpy twin of the surface pass.

Surface: a voxel is set when a triangle overlaps its closed box (Akenine-Moller 13-axis
separating-axis test, box dilated by 2^-10 voxel). Degenerate triangles are tested as the
segment or point they are.
Solid: signed crossings along x, y and z through the voxel centres, with a watertight
edge rule so each crossing of a closed mesh counts once, each crossing adding the sign of
its triangle's normal along the axis. ``fill_rule`` 'winding' (nonzero winding): a centre
is inside where the winding number is nonzero, so overlapping closed parts fill as their
union; a column whose signed crossings do not sum to zero (it went through a hole) is
ignored for that axis. 'parity' (even-odd): inside where the crossing count before the
centre is odd, a column with an odd count is ignored; overlapping closed parts cancel, so
they fill as their XOR, but the orientation of the faces does not matter. 'auto' takes
'winding' when the faces are consistently oriented (:func:`orientation_defects` is 0) and
'parity' otherwise. A voxel is solid if it is a surface voxel or if a strict majority of
its valid axes say its centre is inside (ties, e.g. one of two valid axes, and voxels with
no valid axis count as outside).
"""
from __future__ import annotations

import time

import numpy as np

from .constants import BOX_HALF_VOX
from .errors import VoxaoError
from .grid import VoxelGrid, check_memory, grid_for_bounds
from .mesh import as_mesh
from .runtime import cl, event_ms, get_runtime

#: Half edge of the triangle/box test's box, in voxels (see voxao_cl/constants.py).
BOX_HALF = BOX_HALF_VOX
#: Work-group size of every 1D kernel here (PoCL recompiles per local size: keep it fixed).
LOCAL_SIZE = 64


# -- host side of the voxelizer ----------------------------------------------------------------
def triangles_voxel(mesh, origin_world, voxel_size) -> np.ndarray:
    """(F, 3, 3) float32 triangle corners in grid-relative voxel units (float64 arithmetic,
    one final rounding), the exact input the device kernels see."""
    tris = as_mesh(mesh).triangles
    return ((tris - np.asarray(origin_world, np.float64)) / float(voxel_size)).astype(np.float32)


def voxelize_surface_numpy(tri_vox, dims) -> np.ndarray:
    """Numpy reference of the conservative surface voxelizer (slow; for tests).

    tri_vox: (F, 3, 3) float32 corners in voxel units (:func:`triangles_voxel`); dims:
    (nx, ny, nz). Returns (nz, ny, nx) uint8. Performs the same float32 operations in the same
    order as ``voxao_surface`` in cl/voxelize.cl, so the results are identical bit for bit.
    """
    f32 = np.float32
    hs = f32(BOX_HALF)
    nx, ny, nz = (int(d) for d in dims)
    dim = (nx, ny, nz)
    occ = np.zeros((nz, ny, nx), np.uint8)
    tri_vox = np.asarray(tri_vox, dtype=f32)
    for v in tri_vox:
        e = np.stack([v[1] - v[0], v[2] - v[1], v[0] - v[2]])
        n = np.array([e[0, 1] * e[1, 2] - e[0, 2] * e[1, 1],
                      e[0, 2] * e[1, 0] - e[0, 0] * e[1, 2],
                      e[0, 0] * e[1, 1] - e[0, 1] * e[1, 0]], dtype=f32)
        mn, mx = v.min(axis=0), v.max(axis=0)
        lo = [min(max(int(np.floor(mn[q])) - 1, 0), dim[q] - 1) for q in range(3)]
        hi = [min(max(int(np.floor(mx[q])) + 1, 0), dim[q] - 1) for q in range(3)]
        axes = [np.arange(lo[q], hi[q] + 1, dtype=f32) + f32(0.5) for q in range(3)]
        cz, cy, cx = np.meshgrid(axes[2], axes[1], axes[0], indexing='ij')
        centre = (cx, cy, cz)
        rel = [[v[k, q] - centre[q] for q in range(3)] for k in range(3)]  # rel[k][q]
        ok = np.ones(cx.shape, bool)
        for q in range(3):
            lo_q = np.minimum(rel[0][q], np.minimum(rel[1][q], rel[2][q]))
            hi_q = np.maximum(rel[0][q], np.maximum(rel[1][q], rel[2][q]))
            ok &= ~((lo_q > hs) | (hi_q < -hs))
        for k in range(3):
            for q in range(3):
                s1, s2 = (q + 1) % 3, (q + 2) % 3
                p = [e[k, s1] * rel[c][s2] - e[k, s2] * rel[c][s1] for c in range(3)]
                r = hs * (abs(e[k, s1]) + abs(e[k, s2]))
                p_lo = np.minimum(p[0], np.minimum(p[1], p[2]))
                p_hi = np.maximum(p[0], np.maximum(p[1], p[2]))
                ok &= ~((p_lo > r) | (p_hi < -r))
        s = (n[0] * rel[0][0] + n[1] * rel[0][1]) + n[2] * rel[0][2]
        r = hs * ((abs(n[0]) + abs(n[1])) + abs(n[2]))
        ok &= ~((s > r) | (s < -r))
        occ[lo[2]:hi[2] + 1, lo[1]:hi[1] + 1, lo[0]:hi[0] + 1] |= ok.astype(np.uint8)
    return occ


FILL_RULES = ('auto', 'winding', 'parity')


def orientation_defects(vertices, faces) -> int:
    """Edges where the faces' orientation is inconsistent: vertices (V, 3) (the float32 voxel
    coordinates the kernels see, so equal corners are merged exactly as the edge rule sees
    them), faces (F, 3) int -> the number of edges that more faces traverse one way than the
    other way plus one. 0 for a consistently oriented mesh, closed or open (an open edge is
    off by one), for any number of stacked or overlapping copies of one, and for faces glued
    back to back; a flipped face puts its three edges off by two. The solid fill uses nonzero
    winding only when this is 0."""
    faces = np.asarray(faces, np.int64).reshape(-1, 3)
    if not len(faces):
        return 0
    bits = np.ascontiguousarray(vertices, np.float32).reshape(-1, 3).view(np.uint32)
    merged = _merge_equal_rows(bits)
    vid = merged[faces]
    tail, head = vid.ravel(), vid[:, [1, 2, 0]].ravel()
    keep = tail != head                           # a repeated corner is no edge
    tail, head = tail[keep], head[keep]
    lo, hi = np.minimum(tail, head), np.maximum(tail, head)
    # one sort of the undirected edges with the direction in the lowest bit; then per edge
    # the net count of traversals (forward minus backward) from its run of the sorted keys
    # (np.unique with return_inverse and a bincount did the same in twice the time)
    signed = np.sort((lo * (int(merged.max()) + 1) + hi) * 2 + (tail < head))
    edge = signed >> 1
    start = np.flatnonzero(np.r_[True, edge[1:] != edge[:-1]])
    forward = np.add.reduceat(signed & 1, start)
    length = np.diff(np.r_[start, len(signed)])
    return int(np.count_nonzero(np.abs(2 * forward - length) > 1))


#: odd 64-bit multipliers of the row hashes (:func:`_row_hash`)
_HASH_MULTIPLIERS = np.array([0x9E3779B97F4A7C15, 0xC2B2AE3D27D4EB4F, 0x165667B19E3779F9,
                              0xD6E8FEB86659FD93, 0xFF51AFD7ED558CCD, 0xC4CEB9FE1A85EC53,
                              0x94D049BB133111EB, 0xBF58476D1CE4E5B9, 0x2545F4914F6CDD1D],
                             np.uint64)


def _row_hash(rows) -> np.ndarray:
    """(N,) uint64 hash of the (N, k <= 9) integer rows: equal rows hash equal (callers check
    that unequal rows did not)."""
    h = np.zeros(len(rows), np.uint64)
    for i in range(rows.shape[1]):
        h += rows[:, i].astype(np.uint64) * _HASH_MULTIPLIERS[i]
        h ^= h >> np.uint64(29)
    return h


def _merge_equal_rows(rows, h=None) -> np.ndarray:
    """(N,) int64 ids of the (N, k) uint32 rows, equal for equal rows (numbered in the order
    of their hashes h, by default :func:`_row_hash`). Why a hash: one sorted key, where a
    lexsort of k columns took twice the time. Only rows whose hashes are equal are compared;
    should two unequal rows share a hash, the rows are lexsorted instead. ``rows`` may be a
    function of an index array, giving those rows (so only the compared ones are made)."""
    rows_of = rows if callable(rows) else rows.__getitem__
    if h is None:
        h = _row_hash(rows)
    order = np.argsort(h)  # any order of equal hashes will do (numpy's SIMD sort; 'stable'
    #                        took 4x as long)
    differ = h[order[1:]] != h[order[:-1]]
    pair = np.flatnonzero(~differ)
    if pair.size and np.any(rows_of(order[pair + 1]) != rows_of(order[pair])):
        every = rows_of(np.arange(len(h)))  # a 64-bit collision
        order = np.lexsort(every.T[::-1])
        differ = np.any(every[order[1:]] != every[order[:-1]], axis=1)
    fresh = np.ones(len(order), bool)
    fresh[1:] = differ
    merged = np.empty(len(order), np.int64)
    merged[order] = np.cumsum(fresh) - 1
    return merged


def crop_to_region(origin_world, voxel_size, dims, region, align=8):
    """The part of a grid that covers a world box, on the same voxel lattice.

    region: (2, 3) world min/max corners. The lower index is aligned down to a multiple of
    ``align`` voxels (the pyramid's brick), so bricks of the crop are bricks of the full grid.
    Returns ``(index_offset (3,) int, dims (3,) int)``; dims may be 0 where the box misses.
    """
    r = np.asarray(region, np.float64).reshape(2, 3)
    if not np.all(np.isfinite(r)) or np.any(r[1] < r[0]):
        raise VoxaoError(f'a view region must be finite (min, max) corners, got {r.tolist()}')
    full = np.asarray(dims, int)
    lo = np.clip(np.floor((r[0] - origin_world) / voxel_size).astype(int), 0, full)
    lo = (lo // align) * align
    hi = np.clip(np.ceil((r[1] - origin_world) / voxel_size).astype(int) + 1, 0, full)
    return lo, np.maximum(hi - lo, 0)


def _launch(runtime, kernel, n_items, *args):
    """A 1D launch over ``n_items`` (at least one group) in groups of LOCAL_SIZE items."""
    return runtime.launch(kernel, n_items, runtime.local_size(LOCAL_SIZE, kernel), *args)


def _solid_fill(rt, d_tri, ntri, dims, d_occ, rule):
    """Enqueue the three axis passes and the vote of the solid fill (see :func:`voxelize`)
    into d_occ, which holds the surface bit. Returns (events, counts (2,) uint32 = solid and
    inside voxels, bad (6,) uint32 = invalid columns per axis, then overflowed ones)."""
    ctx, queue, mf = rt.context, rt.queue, cl.mem_flags
    nx, ny, nz = dims
    dims4 = np.array([nx, ny, nz, 0], np.int32)
    k_cross = rt.kernel('voxelize.cl', 'voxao_crossings')
    k_scan = rt.kernel('voxelize.cl', 'voxao_crossing_scan')
    k_comb = rt.kernel('voxelize.cl', 'voxao_fill_combine')
    axes = ((nx, ny, nz), (ny, nx, nz), (nz, nx, ny))
    words = max(nb * nc * ((na + 1 + 3) // 4) for na, nb, nc in axes)
    d_cells = cl.Buffer(ctx, mf.READ_WRITE, size=4 * words)
    d_colsum = cl.Buffer(ctx, mf.READ_WRITE, size=4 * max(nb * nc for _, nb, nc in axes))
    bad = np.zeros(6, np.uint32)
    d_bad = cl.Buffer(ctx, mf.READ_WRITE | mf.COPY_HOST_PTR, hostbuf=bad)
    events = []
    for axis, (na, nb, nc) in enumerate(axes):
        nwords = (na + 1 + 3) // 4
        events.append(rt.fill_zero(d_cells, 4 * nb * nc * nwords, np.uint32(0)))
        events.append(rt.fill_zero(d_colsum, 4 * nb * nc, np.int32(0)))
        events.append(_launch(rt, k_cross, ntri, d_tri, np.int32(ntri), dims4,
                              np.int32(axis), d_cells, d_colsum))
        events.append(_launch(rt, k_scan, nb * nc, d_cells, d_colsum, dims4, np.int32(axis),
                              np.int32(nwords), np.int32(rule == 'winding'), d_occ, d_bad))
    counts = np.zeros(2, np.uint32)
    d_counts = cl.Buffer(ctx, mf.READ_WRITE | mf.COPY_HOST_PTR, hostbuf=counts)
    events.append(_launch(rt, k_comb, ny * nz, dims4, d_occ, d_counts))
    cl.enqueue_copy(queue, counts, d_counts)
    cl.enqueue_copy(queue, bad, d_bad)
    return events, counts, bad


def face_order(tri):
    """Which faces each fill reads, from (F, 3, 3) float32 corners: exact duplicates of a face
    (same corners in any order) are read once by the parity fill and the surface pass (a
    duplicate would cancel its twin in the parity fill and hollow the solid out). The winding
    fill also reads the duplicates that face the same way as the first of their corners (two
    copies of a part wind twice, and dropping some of the faces of a near-duplicate copy would
    open it), but never the ones that face the other way: a face glued back to back with its
    twin is a double-sided face, not a cancelled one.

    Returns ``(unique (F,) bool, extra (F,) bool, same_way (F,) bool)``: the first face of each
    set of duplicates, the same-way duplicates read by the winding fill only, and the faces
    that face the way of their set's first face."""
    bits = np.ascontiguousarray(tri, np.float32).reshape(-1, 3, 3).view(np.uint32)
    corner = _row_hash(bits.reshape(-1, 3)).reshape(-1, 3)
    # each face's corners in the order of their hashes, so equal faces list them alike: unless
    # two unequal corners of one face hash alike (then their bytes order them)
    perm = np.argsort(corner, axis=1, kind='stable')
    tied = np.flatnonzero((corner[:, 0] == corner[:, 1]) | (corner[:, 1] == corner[:, 2]) |
                          (corner[:, 0] == corner[:, 2]))
    if np.any(bits[tied] != bits[tied][:, [1, 2, 0]]):  # a collision
        perm = np.argsort(np.ascontiguousarray(tri).view(np.dtype((np.void, 12)))
                          .reshape(-1, 3), axis=1, kind='stable')

    def rows(idx):  # faces idx, their corners in that order: (len(idx), 9)
        return np.take_along_axis(bits[idx], perm[idx][:, :, None], axis=1).reshape(-1, 9)
    # one id per set of equal faces, hashed from the ordered corners' hashes
    group = _merge_equal_rows(rows, _row_hash(np.take_along_axis(corner, perm, axis=1)))
    first = np.full(int(group.max()) + 1 if len(group) else 0, len(group), np.int64)
    np.minimum.at(first, group, np.arange(len(group)))
    even = ((perm[:, 1] - perm[:, 0]) % 3 == 1) & ((perm[:, 2] - perm[:, 1]) % 3 == 1)
    unique = np.zeros(len(tri), bool)
    unique[first] = True
    same_way = even == even[first[group]]
    return unique, same_way & ~unique, same_way


def _mesh_triangles(m, origin, h, casts):
    """(F, 3, 3) float32 voxel-unit corners and (F, 3) faces of the casting faces."""
    tri = triangles_voxel(m, origin, h)
    faces = m.faces
    if casts is not None:
        tri, faces = tri[np.asarray(casts, bool)], faces[np.asarray(casts, bool)]
        if not len(tri):
            raise VoxaoError('no face casts occlusion (every object is receive-only)')
    return tri, faces


def _choose_rule(m, origin, h, faces, same_way, solid, fill_rule):
    """(rule, orientation defects or None, ms of the check): 'auto' becomes 'winding' when
    the faces are consistently oriented, else 'parity'."""
    t0 = time.perf_counter()
    defects = None
    if solid and fill_rule == 'auto':  # the corners of tri, vertex by vertex (same rounding)
        vert = ((m.vertices - origin) / h).astype(np.float32)
        defects = orientation_defects(vert, faces[same_way])
    rule = fill_rule
    if rule == 'auto':
        rule = 'winding' if defects == 0 else 'parity'
    return rule, defects, 1e3 * (time.perf_counter() - t0)


def _crop(origin, h, dims, tri, region):
    """(origin, dims, index offset, corners) of the part of the grid covering ``region`` (the
    whole grid, offset 0, when it is None): a crop of the same lattice, the corners shifted
    by whole voxels (exact)."""
    if region is None:
        return origin, dims, np.zeros(3, int), tri
    offset, crop = crop_to_region(origin, h, dims, region)
    if crop.min() < 1:
        raise VoxaoError('the view region does not overlap the mesh; nothing to voxelize')
    return (origin + offset * h, tuple(int(d) for d in crop), offset,
            tri - offset.astype(np.float32))


def _surface_pass(rt, tri, ntri, dims):
    """Upload the corners (float4-padded) and enqueue the surface pass into a fresh
    occupancy buffer. Returns (d_tri, d_occ, upload event, clear and surface events)."""
    ctx, mf = rt.context, cl.mem_flags
    tri4 = np.zeros((len(tri), 3, 4), np.float32)
    tri4[:, :, :3] = tri
    d_tri = cl.Buffer(ctx, mf.READ_ONLY, size=max(tri4.nbytes, 16))
    ev_up = cl.enqueue_copy(rt.queue, d_tri, tri4, is_blocking=False)
    n_vox = int(np.prod(dims))
    d_occ = cl.Buffer(ctx, mf.READ_WRITE, size=n_vox)
    ev_clear = rt.fill_zero(d_occ, n_vox)
    k_surf = rt.kernel('voxelize.cl', 'voxao_surface')
    ev_surf = _launch(rt, k_surf, ntri, d_tri, np.int32(ntri),
                      np.array([*dims, 0], np.int32), d_occ)
    return d_tri, d_occ, ev_up, [ev_clear, ev_surf]


def voxelize(mesh, resolution, margin_world=0.0, solid=True, runtime=None,
             region=None, casts=None, fill_rule='auto', keep_surface=False) -> VoxelGrid:
    """Voxelize a triangle mesh on the OpenCL device.

    region: optional (2, 3) world box; only the part of the grid covering it is voxelized
    (view-limited voxelization, :func:`crop_to_region`), on the lattice and at the voxel size of
    the full grid, so voxels inside it are the ones the full grid would have.
    casts: optional (F,) bool, the faces to voxelize (receive-only objects left out); the grid
    still covers the whole mesh, so its lattice does not depend on the choice.
    mesh: a :class:`voxao_cl.mesh.Mesh` or anything ``mesh.as_mesh`` accepts. resolution:
    voxels along the longest bbox side (1..2048); margin_world: padding in world units (see
    :func:`grid_for_bounds`). solid=False keeps only the surface shell. keep_surface: a solid
    grid also keeps its surface shell (``VoxelGrid.surface``), read back before the fill.

    The surface pass and the fill rules: see the module docstring.

    Returns a :class:`VoxelGrid` whose ``stats`` holds ``surface_ms``, ``fill_ms``,
    ``upload_ms``, ``download_ms`` (OpenCL profiling, ms), ``triangles``, ``voxels_set``,
    and for solid grids ``fill_rule`` ('winding' | 'parity', the rule used),
    ``orientation_defects`` and ``orientation_ms`` (None and ~0 unless 'auto' ran the check),
    ``inside_voxels`` (voxels whose centre the vote puts inside, a
    volume estimate: inside_voxels * voxel_size^3), ``odd_columns`` (columns per axis x, y, z
    the rule found invalid, i.e. that passed through a hole; 0 when closed) and
    ``overflow_columns`` (columns left out because more than 127 crossings of one sign fell
    between two voxel centres; 0 on any sane mesh).
    """
    rt = get_runtime(runtime)
    m = as_mesh(mesh)
    origin, h, dims = grid_for_bounds(m.bounds, resolution, margin_world)
    tri, faces = _mesh_triangles(m, origin, h, casts)
    if fill_rule not in FILL_RULES:
        raise VoxaoError(f'unknown fill rule {fill_rule!r}; use one of {", ".join(FILL_RULES)}')
    unique, extra, same_way = face_order(tri)
    ntri, duplicates = int(unique.sum()), len(tri) - int(unique.sum())
    tri = np.concatenate([tri[unique], tri[extra]])  # the unique faces first
    full_voxels = int(np.prod(dims))
    origin_full = origin
    origin, dims, offset, tri = _crop(origin, h, dims, tri, region)
    check_memory(dims, solid, len(tri), rt)
    d_tri, d_occ, ev_up, surface_events = _surface_pass(rt, tri, ntri, dims)
    # the fill rule only now, while the device runs the surface pass (the bunny: 13 ms of
    # the host's that used to come before it)
    rule, defects, orientation_ms = _choose_rule(m, origin_full, h, faces, same_way, solid,
                                                 fill_rule)
    stats = {'triangles': ntri + duplicates, 'duplicate_triangles': duplicates,
             'dims': dims, 'resolution': int(resolution),
             'voxel_size': h, 'grid_bytes': int(np.prod(dims)), 'region_offset': offset.tolist(),
             'voxels_not_voxelized': full_voxels - int(np.prod(dims))}
    fill_events, counts, surface = [], None, None
    if solid and keep_surface:  # the in-order queue reads the shell back before the fill
        surface = np.empty(tuple(reversed(dims)), np.uint8)
        cl.enqueue_copy(rt.queue, surface, d_occ, is_blocking=False)
    if solid:
        fill_events, counts, bad = _solid_fill(rt, d_tri, len(tri) if rule == 'winding'
                                               else ntri, dims, d_occ, rule)
        stats.update(fill_rule=rule, orientation_defects=defects, orientation_ms=orientation_ms,
                     odd_columns=tuple(int(c) for c in bad[:3]),
                     overflow_columns=tuple(int(c) for c in bad[3:]))
    nx, ny, nz = dims
    occ = np.empty((nz, ny, nx), np.uint8)
    ev_down = cl.enqueue_copy(rt.queue, occ, d_occ)
    stats.update(upload_ms=event_ms(ev_up), surface_ms=sum(event_ms(e) for e in surface_events),
                 fill_ms=sum(event_ms(e) for e in fill_events), download_ms=event_ms(ev_down))
    return _finish(VoxelGrid(occ, origin, h, solid=bool(solid), stats=stats, surface=surface),
                   counts, ntri)


def _finish(grid, counts, ntri):
    """Fill in the grid's counts and check them against the device's (solid grids)."""
    stats = grid.stats
    stats['voxels_set'] = grid.count
    if counts is not None:
        stats['inside_voxels'] = int(counts[1])
        if int(counts[0]) != stats['voxels_set']:  # pragma: no cover - would be a kernel bug
            raise VoxaoError('voxelizer counts disagree; please report this as a bug')
    stats['triangles_per_s'] = ntri / max(stats['surface_ms'] * 1e-3, 1e-9)
    return grid
