"""Voxelization: SAT surface vs a numpy reference, no holes on real meshes, solid fill volume,
binvox I/O, the three device storages, bad inputs."""
import os

import numpy as np
import pytest
import trimesh

from conftest import shared_mesh
from voxao_cl import VoxaoError, load_mesh
from voxao_cl.mesh import Mesh
from voxao_cl.voxels import (MAX_RESOLUTION, VolumeStorage, VoxelGrid, check_memory,
                             grid_for_bounds, triangles_voxel, voxelize,
                             voxelize_surface_numpy)

# Set voxels / distinct voxels hit by dense surface samples (max(200k, 6 x set voxels)).
# Measured: 1.08-1.2 on the bunny, teapot, spot and fandisk at 128 and 256; with 4M samples
# it converges to 1.02-1.09 (the conservative test adds voxels touched only at an edge or a
# corner). Too few samples inflate the ratio (200k at 256: up to 1.9) by missing voxels.
BLOAT_BOUND = 1.3


def _mesh(tm, name='test'):
    return Mesh(np.asarray(tm.vertices), np.asarray(tm.faces), name=name)


def _torus():
    return trimesh.creation.torus(major_radius=1.0, minor_radius=0.35, major_sections=48,
                                  minor_sections=24)


def _rotated_box():
    tm = trimesh.creation.box(extents=(1.0, 0.6, 0.35))
    tm.apply_transform(trimesh.transformations.euler_matrix(0.3, 0.5, 0.7))
    tm.apply_translation((0.31, -0.17, 0.053))
    return tm


def _small_meshes():
    sphere = trimesh.creation.icosphere(subdivisions=3)
    sphere.apply_translation((0.123, 0.0456, -0.0789))
    box = trimesh.creation.box(extents=(1.0, 0.7, 0.45))
    torus = _torus()
    torus.apply_translation((0.0173, 0.21, -0.033))
    return {'icosphere': sphere, 'box': box, 'rotated_box': _rotated_box(), 'torus': torus}


# -- grid placement -------------------------------------------------------------------------
def test_grid_for_bounds_centres_faces_and_pads():
    bounds = np.array([[1.0, 2.0, 3.0], [3.0, 3.0, 3.5]])
    origin, h, dims = grid_for_bounds(bounds, 20, margin_world=0.25)
    assert h == pytest.approx(0.1)
    pad = int(np.ceil(0.25 / 0.1)) + 1
    vmin = (bounds[0] - origin) / h
    vmax = (bounds[1] - origin) / h
    np.testing.assert_allclose(vmin, pad + 0.5)          # bbox min faces on voxel centres
    assert vmax[0] == pytest.approx(pad + 0.5 + 20)      # longest axis: max face too
    assert np.all(vmin * h >= 0.25 + h - 1e-12)          # margin plus one voxel below
    assert np.all((np.array(dims) - vmax) * h >= 0.25 + h - 1e-12)  # and above
    assert dims[0] == 20 + 2 * pad + 1


@pytest.mark.parametrize('res', [0, -3, MAX_RESOLUTION + 1, 100000, 2.5, 'abc', None])
def test_bad_resolution_refused(res):
    with pytest.raises(VoxaoError) as err:
        grid_for_bounds([[0, 0, 0], [1, 1, 1]], res)
    assert '\n' not in str(err.value)


def test_bad_margin_refused():
    with pytest.raises(VoxaoError):
        grid_for_bounds([[0, 0, 0], [1, 1, 1]], 8, margin_world=-1)
    with pytest.raises(VoxaoError):
        grid_for_bounds([[0, 0, 0], [1, 1, 1]], 8, margin_world=float('nan'))


def test_voxelize_bad_resolution_refused(runtime):
    m = _mesh(trimesh.creation.box())
    for res in (0, 100000):
        with pytest.raises(VoxaoError):
            voxelize(m, res, runtime=runtime)


def test_memory_estimate_refuses_huge_grids(runtime):
    with pytest.raises(VoxaoError) as err:
        check_memory((2051, 2051, 2051), True, 0, runtime)
    assert 'resolution' in str(err.value)
    assert check_memory((64, 64, 64), True, 10, runtime)['occupancy'] == 64 ** 3


# -- surface: bit identity with the numpy reference -----------------------------------------
@pytest.mark.parametrize('name', ['icosphere', 'box', 'rotated_box', 'torus'])
@pytest.mark.parametrize('res', [16, 29])
def test_surface_identical_to_numpy_reference(runtime, name, res):
    m = _mesh(_small_meshes()[name], name)
    grid = voxelize(m, res, solid=False, runtime=runtime)
    origin, h, dims = grid_for_bounds(m.bounds, res)
    ref = voxelize_surface_numpy(triangles_voxel(m, origin, h), dims)
    assert grid.dims == dims and grid.count > 0
    assert np.array_equal(grid.occupancy, ref), f'{(grid.occupancy != ref).sum()} voxels differ'


@pytest.mark.parametrize('seed,res', [(0, 24), (1, 40), (2, 64)])
def test_surface_identical_on_random_soups(runtime, seed, res):
    # triangles from 1e-3 to ~2 units (many voxels wide), a sixth of them collinear
    rng = np.random.default_rng(seed)
    n = 300
    tri = rng.uniform(-1, 1, (n, 1, 3)) + 10 ** rng.uniform(-3, 0.3, (n, 1, 1)) * \
        rng.normal(size=(n, 3, 3))
    tri[:50, 2] = tri[:50, 0] + 0.5 * (tri[:50, 1] - tri[:50, 0])
    m = Mesh(tri.reshape(-1, 3), np.arange(3 * n).reshape(-1, 3))
    grid = voxelize(m, res, solid=False, runtime=runtime)
    origin, h, dims = grid_for_bounds(m.bounds, res)
    ref = voxelize_surface_numpy(triangles_voxel(m, origin, h), dims)
    assert np.array_equal(grid.occupancy, ref), f'{(grid.occupancy != ref).sum()} voxels differ'


@pytest.mark.parametrize('name', ['icosphere', 'torus'])
def test_solid_grid_keeps_the_surface_pass_shell(runtime, name):
    # the shell read back before the fill is the surface-only voxelization, bit for bit, also
    # on a cropped region and with faces left out
    m = _mesh(_small_meshes()[name], name)
    lo, hi = m.bounds
    cases = [{}, {'region': np.stack([lo, 0.5 * (lo + hi)])},
             {'casts': np.arange(len(m.faces)) % 3 != 0}]
    for kw in cases:
        solid = voxelize(m, 29, solid=True, runtime=runtime, keep_surface=True, **kw)
        shell = voxelize(m, 29, solid=False, runtime=runtime, **kw)
        assert solid.surface is not None and solid.surface.shape == solid.occupancy.shape
        assert np.array_equal(solid.surface, shell.occupancy), kw
        assert solid.count > shell.count  # the fill added voxels to the solid grid only
    assert voxelize(m, 29, solid=True, runtime=runtime).surface is None


def test_surface_degenerate_and_far_from_origin(runtime):
    tm = trimesh.creation.icosphere(subdivisions=2)
    v = np.vstack([tm.vertices, [[0.2, 0.1, 0.3], [0.9, -0.4, 0.1]]])
    n = len(tm.vertices)
    # a point triangle, a segment triangle (repeated vertex) and a collinear one
    f = np.vstack([tm.faces, [[n, n, n], [n, n + 1, n + 1], [n, n + 1, n]]])
    m = Mesh(v, f)
    grid = voxelize(m, 20, solid=True, runtime=runtime)
    origin, h, dims = grid_for_bounds(m.bounds, 20)
    ref = voxelize_surface_numpy(triangles_voxel(m, origin, h), dims)
    surf = voxelize(m, 20, solid=False, runtime=runtime)
    assert np.array_equal(surf.occupancy, ref)
    assert grid.occupied(np.array([[0.2, 0.1, 0.3], [0.9, -0.4, 0.1], [0.55, -0.15, 0.2]])).all()
    # the same mesh 1e5 units away: grid-relative float32 keeps the voxels
    far = Mesh(v + np.array([1e5, -2e5, 3e5]), f)
    gfar = voxelize(far, 20, solid=False, runtime=runtime)
    assert np.count_nonzero(gfar.occupancy != surf.occupancy) <= 2
    np.testing.assert_allclose(gfar.origin_world - surf.origin_world, [1e5, -2e5, 3e5])


# -- surface: no holes, bounded bloat on real meshes ----------------------------------------
@pytest.mark.parametrize('name,res', [('stanford-bunny.obj', 128), ('stanford-bunny.obj', 256),
                                      ('teapot.obj', 128), ('spot.obj', 128),
                                      ('fandisk.obj', 128)])
def test_surface_has_no_holes(runtime, name, res):
    m = load_mesh(shared_mesh(name))
    grid = voxelize(m, res, solid=False, runtime=runtime)
    n_samples = max(200_000, 6 * grid.count)
    pts, _ = trimesh.sample.sample_surface(m.to_trimesh(), n_samples, seed=1)
    assert grid.occupied(pts).all(), 'a surface sample fell in an empty voxel'
    idx = grid.voxel_index(pts)
    distinct = len(np.unique(idx[:, 0] + grid.dims[0] * (idx[:, 1] + grid.dims[1] * idx[:, 2])))
    ratio = grid.count / distinct
    assert 1.0 <= ratio < BLOAT_BOUND, ratio
    print(f'{name} at {res}: {grid.count} surface voxels, bloat {ratio:.3f}')
    assert grid.stats['triangles'] == len(m.faces) and grid.stats['surface_ms'] > 0


# -- solid fill ----------------------------------------------------------------------------
@pytest.mark.parametrize('name', ['icosphere', 'box', 'rotated_box', 'torus'])
@pytest.mark.parametrize('res', [64, 128])
def test_solid_volume_of_closed_meshes(runtime, name, res):
    tm = _small_meshes()[name]
    assert tm.is_watertight
    grid = voxelize(_mesh(tm, name), res, runtime=runtime)
    h3 = grid.voxel_size ** 3
    inside = grid.stats['inside_voxels'] * h3   # voxels whose centre is inside
    tol = 0.01 * tm.volume
    if name == 'box':
        # its faces lie exactly on voxel centres (grid_for_bounds does that on purpose); the
        # watertight tie rule counts those centres on one face of each pair: <= half the area
        tol += 0.5 * tm.area * grid.voxel_size
    assert abs(inside - tm.volume) <= tol
    assert grid.stats['odd_columns'] == (0, 0, 0)   # watertight: every crossing counted once
    # surface voxels add a conservative shell outside: at most sqrt(3)/2 voxel thick
    excess = grid.count * h3 - tm.volume
    assert 0 < excess < 1.1 * tm.area * grid.voxel_size
    # no stray interior holes: the solid minus the surface is what the vote put inside
    surf = voxelize(_mesh(tm, name), res, solid=False, runtime=runtime)
    assert np.all(grid.occupancy >= surf.occupancy)
    assert grid.stats['voxels_set'] == grid.count


@pytest.mark.parametrize('sub,q,res', [(3, 32, 64), (4, 8, 32), (5, 16, 64)])
def test_parity_is_watertight_on_lattice_vertices(runtime, sub, q, res):
    # vertices snapped to voxel centres (res = 2q) or half voxels: rays hit edges and
    # vertices exactly, and many triangles collapse to zero area; each crossing must still
    # be counted exactly once
    tm = trimesh.creation.icosphere(subdivisions=sub)
    v = np.round(tm.vertices * q) / q
    closed = trimesh.Trimesh(v, tm.faces, process=False)
    grid = voxelize(Mesh(v, tm.faces), res, runtime=runtime)
    assert grid.stats['odd_columns'] == (0, 0, 0)
    inside = grid.stats['inside_voxels'] * grid.voxel_size ** 3
    assert abs(inside - closed.volume) < 0.6 * closed.area * grid.voxel_size


@pytest.mark.parametrize('name', ['fandisk.obj', 'cow.obj', 'homer.obj', 'rocker-arm.obj'])
def test_solid_volume_of_shared_closed_meshes(runtime, name):
    m = load_mesh(shared_mesh(name))
    tm = m.to_trimesh()
    assert tm.is_watertight
    grid = voxelize(m, 128, runtime=runtime)
    inside = grid.stats['inside_voxels'] * grid.voxel_size ** 3
    assert inside == pytest.approx(abs(tm.volume), rel=0.02)
    assert grid.stats['odd_columns'] == (0, 0, 0)
    print(f'{name}: filled {grid.count * grid.voxel_size ** 3:.6g} (centres inside '
          f'{inside:.6g}) vs mesh volume {abs(tm.volume):.6g}')


def test_bunny_fill_despite_holes(runtime):
    m = load_mesh(shared_mesh('stanford-bunny.obj'))
    tm = m.to_trimesh()
    assert not tm.is_watertight   # open at the bottom
    grid = voxelize(m, 128, runtime=runtime)
    body = [-0.0268, 0.0941, 0.0083]          # the centroid, deep in the body
    between_ears = [-0.0491, 0.1704, -0.0279]  # midway between the ear blobs at y = 0.17
    assert grid.occupied([body, [-0.03, 0.06, 0.01], [0.0, 0.1, 0.0]]).all()
    assert not grid.occupied(between_ears)
    # far from the surface the fill agrees with trimesh's ray-based containment
    rng = np.random.default_rng(3)
    pts = rng.uniform(*m.bounds, size=(20000, 3))
    samples, _ = trimesh.sample.sample_surface(tm, 200_000, seed=2)
    from scipy.spatial import cKDTree
    far = cKDTree(samples).query(pts)[0] > 3 * grid.voxel_size
    agree = np.mean(grid.occupied(pts[far]) == tm.contains(pts[far]))
    assert agree > 0.99, agree
    assert grid.stats['inside_voxels'] * grid.voxel_size ** 3 == pytest.approx(
        trimesh.Trimesh(m.vertices, m.faces).volume, rel=0.03)


def test_surface_only_is_subset_and_hollow(runtime):
    tm = trimesh.creation.icosphere(subdivisions=3)
    surf = voxelize(_mesh(tm), 48, solid=False, runtime=runtime)
    solid = voxelize(_mesh(tm), 48, solid=True, runtime=runtime)
    assert not surf.solid and solid.solid
    assert not surf.occupied([0.0, 0.0, 0.0]) and solid.occupied([0.0, 0.0, 0.0])
    assert surf.count < solid.count
    assert 'fill_ms' in solid.stats and solid.stats['fill_ms'] > 0


# -- grid object, binvox ---------------------------------------------------------------------
def test_grid_transforms_and_params():
    occ = np.zeros((4, 3, 2), np.uint8)
    occ[3, 2, 1] = 1
    g = VoxelGrid(occ, [1.0, 2.0, 3.0], 0.5)
    assert g.dims == (2, 3, 4) and g.count == 1 and g.nbytes == 24
    np.testing.assert_allclose(g.centers_world(), [[1.75, 3.25, 4.75]])
    np.testing.assert_allclose(g.world_to_voxel(g.voxel_to_world([0.3, 1.2, 2.7])),
                               [0.3, 1.2, 2.7])
    assert g.occupied([1.99, 3.49, 4.99]) and not g.occupied([1.49, 3.49, 4.99])
    assert g.grid_params.dtype == np.float32 and g.grid_params.tolist() == [1, 2, 3, 0.5]
    assert g.dims4.dtype == np.int32 and g.dims4.tolist() == [2, 3, 4, 0]


def test_binvox_round_trip(runtime, tmp_path):
    tm = _rotated_box()
    grid = voxelize(_mesh(tm), 37, margin_world=0.1, runtime=runtime)
    assert len(set(grid.dims)) == 3           # non-cubic: axis order matters
    path = tmp_path / 'g.binvox'
    grid.save_binvox(path)
    back = VoxelGrid.load_binvox(path)
    d = max(grid.dims)
    nz, ny, nx = grid.occupancy.shape
    assert back.dims == (d, d, d)             # written cubic, padded on the high sides
    assert np.array_equal(back.occupancy[:nz, :ny, :nx], grid.occupancy)
    assert back.count == grid.count
    np.testing.assert_allclose(back.origin_world, grid.origin_world, rtol=0, atol=1e-12)
    assert back.voxel_size == pytest.approx(grid.voxel_size, rel=1e-12)
    np.testing.assert_allclose(back.centers_world(), grid.centers_world(), atol=1e-9)
    # header holds dim / translate / scale as the spec defines them
    head = path.read_bytes().split(b'data\n')[0].decode()
    assert head.startswith('#binvox 1')
    assert f'dim {d} {d} {d}' in head
    # and trimesh's own reader agrees on which voxels are set (its transform differs)
    with open(path, 'rb') as f:
        tv = trimesh.exchange.binvox.load_binvox(f)
    assert np.array_equal(np.asarray(tv.matrix, np.uint8), back.occupancy.transpose(2, 1, 0))


def test_binvox_hand_written_file(tmp_path):
    # 3^3 grid, one voxel at x=2, y=1, z=0; spec index = x*d*d + z*d + y = 19
    path = tmp_path / 'hand.binvox'
    path.write_bytes(b'#binvox 1\ndim 3 3 3\ntranslate 1 2 3\nscale 6\ndata\n'
                     + bytes([0, 19, 1, 1, 0, 7]))
    g = VoxelGrid.load_binvox(path)
    assert g.dims == (3, 3, 3) and g.count == 1
    assert g.occupancy[0, 1, 2] == 1
    assert g.voxel_size == 2.0
    np.testing.assert_allclose(g.origin_world, [1, 2, 3])
    np.testing.assert_allclose(g.centers_world(), [[6.0, 5.0, 4.0]])
    out = tmp_path / 'out.binvox'
    g.save_binvox(out)
    assert out.read_bytes().endswith(b'data\n' + bytes([0, 19, 1, 1, 0, 7]))


def test_binvox_bad_files_and_atomic_write(tmp_path, monkeypatch):
    bad = tmp_path / 'bad.binvox'
    bad.write_bytes(b'not a binvox\n')
    with pytest.raises(VoxaoError):
        VoxelGrid.load_binvox(bad)
    short = tmp_path / 'short.binvox'
    short.write_bytes(b'#binvox 1\ndim 3 3 3\ntranslate 0 0 0\nscale 1\ndata\n' + bytes([0, 5]))
    with pytest.raises(VoxaoError):
        VoxelGrid.load_binvox(short)
    with pytest.raises(VoxaoError):
        VoxelGrid.load_binvox(tmp_path / 'missing.binvox')
    g = VoxelGrid(np.ones((2, 2, 2), np.uint8), [0, 0, 0], 1.0)
    target = tmp_path / 'keep.binvox'
    target.write_bytes(b'old contents')

    def broken_replace(src, dst):
        raise OSError(28, 'No space left on device')
    monkeypatch.setattr(os, 'replace', broken_replace)
    with pytest.raises(VoxaoError):
        g.save_binvox(target)
    assert target.read_bytes() == b'old contents'
    assert sorted(p.name for p in tmp_path.iterdir()) == ['bad.binvox', 'keep.binvox',
                                                           'short.binvox']
    with pytest.raises(VoxaoError):
        g.save_binvox(tmp_path / 'no-such-folder' / 'x.binvox')


# -- storages --------------------------------------------------------------------------------
def _volumes():
    rng = np.random.default_rng(7)
    u8 = (rng.random((5, 7, 13)) < 0.4).astype(np.uint8)
    h4 = rng.normal(scale=100.0, size=(5, 7, 13, 4)).astype(np.float16)
    h4[0, 0, 0] = [0.0, -0.0, 65504.0, 6e-8]   # zero, negative zero, max, subnormal
    return u8, h4


@pytest.mark.parametrize('kind', ['image3d', 'image2d_array', 'buffer', 'auto'])
def test_storages_agree_bit_for_bit(runtime, kind):
    u8, h4 = _volumes()
    s = VolumeStorage.upload(runtime, u8, kind)
    if kind != 'auto' and runtime.image_support:
        assert s.kind == kind and s.fallback_reason is None
        import pyopencl as cl
        assert s.mem.type == {'image3d': cl.mem_object_type.IMAGE3D,
                              'image2d_array': cl.mem_object_type.IMAGE2D_ARRAY,
                              'buffer': cl.mem_object_type.BUFFER}[kind]
    if kind == 'auto':
        assert s.kind == ('buffer' if runtime.is_cpu else 'image3d')
    assert s.define == {'image3d': 0, 'image2d_array': 1, 'buffer': 2}[s.kind]
    assert s.dims4.tolist() == [13, 7, 5, 0] and s.nbytes == u8.nbytes
    assert np.array_equal(s.read_back(runtime), u8)
    s4 = VolumeStorage.upload(runtime, h4, kind)
    back = s4.read_back(runtime)
    assert back.dtype == np.float32
    assert np.array_equal(back.view(np.uint32), h4.astype(np.float32).view(np.uint32))


def test_storage_falls_back_with_reason(runtime):
    props = runtime.properties
    deep = 1 + max((props['max_image3d'] or (0, 0, 0))[2], props['max_image_array_layers'] or 0)
    wide = np.zeros((deep, 1, 1), np.uint8)      # more slices than images or layers allow
    wide[-1, 0, 0] = 1
    for kind in ('image3d', 'image2d_array'):
        s = VolumeStorage.upload(runtime, wide, kind)
        assert s.kind == 'buffer' and s.fallback_reason
        assert np.array_equal(s.read_back(runtime), wide)
    with pytest.raises(VoxaoError):
        VolumeStorage.upload(runtime, np.zeros((2, 2, 2), np.float32))
    with pytest.raises(VoxaoError):
        VolumeStorage.upload(runtime, wide, 'texture')


def test_voxelized_grid_through_storages(runtime):
    grid = voxelize(_mesh(_torus()), 40, runtime=runtime)
    for kind in ('image3d', 'image2d_array', 'buffer'):
        assert np.array_equal(VolumeStorage.upload(runtime, grid.occupancy, kind)
                              .read_back(runtime), grid.occupancy)
