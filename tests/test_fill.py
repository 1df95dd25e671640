"""Solid fill by signed crossings: nonzero winding for consistently oriented meshes (the union
of overlapping parts), parity for the rest, bit for bit against the numpy reference."""
import numpy as np
import pytest
import trimesh

from conftest import shared_mesh
from voxao_cl import Scene, VoxaoError, load_mesh
from voxao_cl.mesh import Mesh
from voxao_cl.numpy_ref import solid_fill
from voxao_cl.shapes import demo_scene
from voxao_cl.voxels import (estimate_bytes, grid_for_bounds, orientation_defects,
                             triangles_voxel, voxelize, voxelize_surface_numpy)


def _mesh(tm, name='test'):
    return Mesh(np.asarray(tm.vertices), np.asarray(tm.faces), name=name)


def _join(*meshes):
    v, f, base = [], [], 0
    for m in meshes:
        v.append(np.asarray(m.vertices))
        f.append(np.asarray(m.faces) + base)
        base += len(m.vertices)
    return Mesh(np.vstack(v), np.vstack(f))


def _sphere(centre, radius=1.0, subdivisions=4):
    tm = trimesh.creation.icosphere(subdivisions=subdivisions, radius=radius)
    tm.apply_translation(centre)
    return tm


CENTRES = np.array([[-0.45, -0.2, 0.1], [0.45, 0.2, -0.1]])


def _two_spheres(subdivisions=4):
    return _join(*(_sphere(c, subdivisions=subdivisions) for c in CENTRES))


def _flipped(tm, fraction, seed=0):
    """A copy of tm with a random fraction of its faces turned over."""
    faces = np.asarray(tm.faces).copy()
    flip = np.random.default_rng(seed).random(len(faces)) < fraction
    faces[flip] = faces[flip][:, ::-1]
    return Mesh(np.asarray(tm.vertices), faces)


def _centres_world(grid):
    nz, ny, nx = grid.shape
    k, j, i = np.meshgrid(np.arange(nz), np.arange(ny), np.arange(nx), indexing='ij')
    return grid.voxel_to_world(np.stack([i, j, k], axis=-1) + 0.5)   # (nz, ny, nx, 3)


# -- bit identity with the numpy reference ----------------------------------------------------
def _reference(mesh, res, rule):
    origin, h, dims = grid_for_bounds(mesh.bounds, res)
    tri = triangles_voxel(mesh, origin, h)
    corners = np.ascontiguousarray(tri).view(np.dtype((np.void, 12))).reshape(-1, 3)
    _, first = np.unique(np.sort(corners, axis=1), axis=0, return_index=True)
    unique = tri[np.sort(first)]
    surface = voxelize_surface_numpy(unique, dims)
    return solid_fill(tri if rule == 'winding' else unique, dims, surface, rule)


def _cases():
    torus = trimesh.creation.torus(major_radius=1.0, minor_radius=0.35, major_sections=32,
                                   minor_sections=16)
    torus.apply_translation((0.0173, 0.21, -0.033))
    sphere = _sphere((0.123, 0.0456, -0.0789), subdivisions=2)
    open_sphere = trimesh.Trimesh(sphere.vertices, sphere.faces[::7][:-3])  # a sieve
    box = trimesh.creation.box(extents=(1.0, 0.7, 0.45))
    return {'torus': _mesh(torus), 'two_spheres': _two_spheres(2),
            'doubled_box': _join(box, box),           # exact duplicates: winding counts them
            'flipped_faces': _flipped(sphere, 0.2), 'sieve': _mesh(open_sphere)}


@pytest.mark.parametrize('name', ['torus', 'two_spheres', 'doubled_box', 'flipped_faces',
                                  'sieve'])
@pytest.mark.parametrize('rule', ['winding', 'parity'])
def test_fill_identical_to_numpy_reference(runtime, name, rule):
    mesh = _cases()[name]
    res = 29 if name != 'sieve' else 24
    grid = voxelize(mesh, res, fill_rule=rule, runtime=runtime)
    occ, inside, bad = _reference(mesh, res, rule)
    assert grid.stats['fill_rule'] == rule
    differ = int(np.count_nonzero(grid.occupancy != occ))
    # exact where the device divides with correct rounding (CPU devices); a GPU may round a
    # crossing that lands on a voxel centre the other way
    assert differ <= (0 if runtime.is_cpu else 4), f'{differ} voxels differ'
    if runtime.is_cpu:
        assert grid.stats['inside_voxels'] == inside
        assert grid.stats['odd_columns'] == bad
    assert grid.stats['overflow_columns'] == (0, 0, 0)


# -- overlapping parts ---------------------------------------------------------------------
@pytest.mark.parametrize('res', [48, 96])
def test_overlapping_spheres_fill_as_union(runtime, res):
    mesh = _two_spheres()
    grid = voxelize(mesh, res, runtime=runtime)
    assert grid.stats['fill_rule'] == 'winding' and grid.stats['orientation_defects'] == 0
    assert grid.stats['odd_columns'] == (0, 0, 0)
    p = _centres_world(grid)
    dist = np.linalg.norm(p[..., None, :] - CENTRES, axis=-1)     # (nz, ny, nx, 2)
    union = (dist < 1.0).any(axis=-1)
    # away from both spheres' surfaces by 1.5 voxels (the faceting is < 0.002)
    clear = np.all(np.abs(dist - 1.0) > 1.5 * grid.voxel_size, axis=-1)
    occ = grid.occupancy != 0
    assert np.array_equal(occ[clear], union[clear]), np.count_nonzero(occ[clear] != union[clear])
    lens = clear & (dist < 1.0).all(axis=-1)
    assert lens.sum() > 100 and occ[lens].all()
    # the old rule leaves the lens hollow: what this test guards against
    parity = voxelize(mesh, res, fill_rule='parity', runtime=runtime)
    assert not (parity.occupancy != 0)[lens].any()


def test_teapot_parts_fill_solid(runtime):
    m = load_mesh(shared_mesh('teapot.obj'))
    tm = trimesh.Trimesh(m.vertices, m.faces)
    parts = tm.split(only_watertight=False)
    assert len(parts) == 4                      # body, handle, spout, lid
    grid = voxelize(m, 128, runtime=runtime)
    assert grid.stats['fill_rule'] == 'winding'
    p = _centres_world(grid).reshape(-1, 3)
    # each part on its own (its own grid, same resolution): which centres it holds
    holds = np.stack([voxelize(_mesh(part), 128, runtime=runtime).occupied(p)
                      for part in parts])
    # clear of the surface: more than 2.5 voxels from any surface voxel
    from scipy.ndimage import distance_transform_edt
    shell = voxelize(m, 128, solid=False, runtime=runtime).occupancy
    far = (distance_transform_edt(shell == 0) > 2.5).ravel()
    occ = (grid.occupancy != 0).ravel()
    overlap = far & (holds.sum(axis=0) >= 2)
    union = holds.any(axis=0)
    print(f'teapot: {overlap.sum()} centres in two parts, {np.count_nonzero(occ[far] != union[far])}'
          f' of {far.sum()} clear centres differ from the union of the parts')
    assert overlap.sum() > 150          # 286 measured
    assert occ[overlap].all()
    assert np.mean(occ[far] == union[far]) > 0.999
    parity = voxelize(m, 128, fill_rule='parity', runtime=runtime)
    assert not (parity.occupancy != 0).ravel()[overlap].all()


def test_near_duplicate_copies_fill_and_shade_like_one(runtime):
    one = demo_scene()
    shift = np.array([1e-7, -1e-7, 1e-7])
    two = Mesh(np.vstack([one.vertices, one.vertices + shift]),
               np.vstack([one.faces, one.faces + len(one.vertices)]))
    g1 = voxelize(one, 96, runtime=runtime)
    g2 = voxelize(two, 96, runtime=runtime)
    assert g2.stats['fill_rule'] == 'winding'
    assert g2.stats['inside_voxels'] == pytest.approx(g1.stats['inside_voxels'], rel=1e-3)
    assert np.count_nonzero(g1.occupancy != g2.occupancy) <= 1e-3 * g1.count
    s1, s2 = Scene(one, 96, device=runtime), Scene(two, 96, device=runtime)
    cam = s1.default_camera(96, 96)
    v1, v2 = s1.render(cam).visibility, s2.render(cam).visibility
    both = np.isfinite(v1) & np.isfinite(v2)
    assert both.sum() > 0.5 * np.isfinite(v1).sum()
    assert np.nanmax(np.abs(v1[both] - v2[both])) <= 0.01


# -- orientation ----------------------------------------------------------------------------
def test_inside_out_mesh_fills_like_the_outward_one(runtime):
    tm = _sphere((0.1, 0.0, 0.05), subdivisions=3)
    out = voxelize(_mesh(tm), 40, runtime=runtime)
    inward = voxelize(Mesh(tm.vertices, np.asarray(tm.faces)[:, ::-1]), 40, runtime=runtime)
    assert inward.stats['fill_rule'] == 'winding'
    assert np.array_equal(out.occupancy, inward.occupancy)


def test_inconsistent_orientation_falls_back_to_parity(runtime):
    tm = _sphere((0.1, 0.0, 0.05), subdivisions=3)
    bad = _flipped(tm, 0.1, seed=3)
    origin, h, _ = grid_for_bounds(bad.bounds, 40)
    assert orientation_defects(((bad.vertices - origin) / h).astype(np.float32), bad.faces) > 0
    auto = voxelize(bad, 40, runtime=runtime)
    parity = voxelize(bad, 40, fill_rule='parity', runtime=runtime)
    assert auto.stats['fill_rule'] == 'parity'
    assert np.array_equal(auto.occupancy, parity.occupancy)
    # parity ignores orientation: the same solid as the well oriented sphere
    good = voxelize(_mesh(tm), 40, runtime=runtime)
    assert np.array_equal(auto.occupancy, good.occupancy)
    # forcing the winding rule on it loses columns (the flipped faces unbalance them)
    forced = voxelize(bad, 40, fill_rule='winding', runtime=runtime)
    assert sum(forced.stats['odd_columns']) > 0 == sum(parity.stats['odd_columns'])


def test_orientation_defects_counts_flipped_edges():
    tm = _sphere((0, 0, 0), subdivisions=1)
    v, f = np.asarray(tm.vertices, np.float32), np.asarray(tm.faces)
    assert orientation_defects(v, f) == 0
    assert orientation_defects(v, f[:-5]) == 0                      # open: still consistent
    assert orientation_defects(v, np.vstack([f, f])) == 0          # stacked copies
    assert orientation_defects(v, np.vstack([f, f[:, ::-1]])) == 0  # glued back to back
    one = f.copy()
    one[0] = one[0, ::-1]
    assert orientation_defects(v, one) == 3
    assert orientation_defects(v, f[:0]) == 0


def test_open_mesh_still_fills(runtime):
    tm = _sphere((0.0, 0.0, 0.0), subdivisions=3)
    holed = Mesh(tm.vertices, np.asarray(tm.faces)[np.arange(len(tm.faces)) % 40 != 0])
    grid = voxelize(holed, 48, runtime=runtime)
    assert grid.stats['fill_rule'] == 'winding' and sum(grid.stats['odd_columns']) > 0
    p = _centres_world(grid)
    r = np.linalg.norm(p, axis=-1)
    clear = np.abs(r - 1.0) > 1.5 * grid.voxel_size
    agree = np.mean((grid.occupancy != 0)[clear] == (r < 1.0)[clear])
    assert agree > 0.999, agree


def test_bad_fill_rule_and_memory_estimate(runtime):
    with pytest.raises(VoxaoError):
        voxelize(_two_spheres(1), 16, fill_rule='evenodd', runtime=runtime)
    est = estimate_bytes((100, 50, 30), True)
    # the largest axis pass: a signed byte per voxel (+ the sentinel, padded to a word) and an
    # int total per column; along z: 100 x 50 columns of (30 + 1) bytes -> 8 words + 1
    assert est['crossings'] == max(50 * 30 * 4 * (26 + 1), 100 * 30 * 4 * (13 + 1),
                                   100 * 50 * 4 * (8 + 1)) == 180_000
    assert estimate_bytes((100, 50, 30), False)['crossings'] == 0


@pytest.mark.parametrize('collide', [False, True])
def test_duplicate_faces_and_edges_found_by_hash_or_bytes(monkeypatch, collide):
    """The voxelizer's duplicate faces (face_order) and orientation check merge equal corners
    through a 64-bit hash; equal hashes of unequal rows fall back to comparing the bytes. With
    every row hashing alike (collide) the answers are the same."""
    from voxao_cl import voxelizer
    if collide:
        monkeypatch.setattr(voxelizer, '_row_hash',
                            lambda rows: np.zeros(len(rows), np.uint64))
    tm = _sphere((0, 0, 0), subdivisions=2)
    v, f = np.asarray(tm.vertices, np.float32), np.asarray(tm.faces)
    one = f.copy()
    one[0] = one[0, ::-1]
    assert orientation_defects(v, f) == 0 and orientation_defects(v, one) == 3
    assert orientation_defects(v, np.vstack([f, f[:7, ::-1]])) == 0  # glued back to back
    tri = v[np.vstack([f, f[:5], f[10:13, [1, 2, 0]], f[20:22, ::-1]])]
    unique, extra, same_way = voxelizer.face_order(tri)
    n = len(f)
    assert unique[:n].all() and not unique[n:].any()          # the first of each set
    assert extra[n:n + 8].all() and not extra[n + 8:].any()   # copies and rotations wind alike
    assert same_way[:n + 8].all() and not same_way[n + 8:].any()  # the flipped twins do not
