"""Scene setup on the device: the separable Sobel and the padded central differences against
the direct stencil (bit for bit), the element count kept on the device, images filled from the
element buffer without a host round trip, and the voxelizer's duplicate-face bookkeeping
against its first form."""
import numpy as np
import pytest

from conftest import shared_mesh
from test_ao import STORAGES, blob_grid
from voxao_cl.constants import MIN_ELEMENT_AREA
from voxao_cl.gradient import GradientVolume
from voxao_cl.mesh import load_mesh
from voxao_cl.voxels import VoxelGrid, face_order, grid_for_bounds, triangles_voxel, voxelize


def host_count(elements):
    """Elements counted on the host as before the count moved to the device."""
    e = np.abs(elements[..., :3].astype(np.float32))
    return int(((e[..., 0] + e[..., 1]) + e[..., 2] >= MIN_ELEMENT_AREA).sum())


def sheets_grid(seed=7):
    """Random occupancy touching every border, with one-voxel sheets along each axis, so the
    sheet rule and the grid edges both enter the stencil."""
    rng = np.random.default_rng(seed)
    occ = (rng.random((9, 11, 13)) < 0.4).astype(np.uint8)
    occ[4] = 1
    occ[:, 5, :] = 1
    occ[:, :, 6] = 0
    occ[1:8, 2:9, 6] = 1
    return VoxelGrid(occ, np.zeros(3), 1.0)


@pytest.mark.parametrize('make_grid', [blob_grid, sheets_grid])
@pytest.mark.parametrize('storage', STORAGES)
@pytest.mark.parametrize('stencil', ['central', 'sobel'])
def test_padded_passes_are_the_direct_stencil(runtime, make_grid, storage, stencil):
    """The padded passes (the separable Sobel, central differences) against the direct
    one-pass kernel, which test_ao checks against numpy_ref."""
    grid = make_grid()
    direct = GradientVolume(runtime, grid, storage, stencil, direct=True)
    passes = GradientVolume(runtime, grid, storage, stencil)
    a, b = direct.elements_host, passes.elements_host
    assert np.array_equal(a.view(np.uint16), b.view(np.uint16))  # bit for bit, signs of 0 too
    assert np.abs(a[..., :3].astype(np.float32)).max() >= 0.5  # the test has elements to check
    assert passes.element_count == direct.element_count == host_count(a) > 0


def test_separable_sobel_on_the_bunny(runtime):
    grid = voxelize(load_mesh(shared_mesh('stanford-bunny.obj')), 40, runtime=runtime)
    direct = GradientVolume(runtime, grid, 'buffer', 'sobel', direct=True)
    passes = GradientVolume(runtime, grid, 'buffer', 'sobel')
    assert np.array_equal(direct.elements_host.view(np.uint16),
                          passes.elements_host.view(np.uint16))
    assert direct.element_count == host_count(direct.elements_host)
    assert passes.element_count == host_count(passes.elements_host) > 1000


@pytest.mark.parametrize('stencil', ['central', 'sobel'])
@pytest.mark.parametrize('storage', ('image3d', 'image2d_array'))
def test_image_storage_is_filled_on_the_device(runtime, stencil, storage):
    volume = GradientVolume(runtime, blob_grid(), storage, stencil)
    if volume.storage.kind != storage:
        pytest.skip(f'{storage}: {volume.storage.fallback_reason}')
    got = volume.storage.read_back(runtime)
    assert np.array_equal(got, volume.elements_host.astype(np.float32))


def test_element_count_of_an_empty_grid(runtime):
    volume = GradientVolume(runtime, VoxelGrid(np.zeros((5, 6, 7), np.uint8), np.zeros(3), 1.0),
                            'buffer', 'sobel')
    assert volume.element_count == 0
    assert not volume.elements_host[..., :3].any()


def old_face_order(tri):
    """The duplicate bookkeeping as voxelize first wrote it (unique over (F, 3) rows)."""
    corners = np.ascontiguousarray(tri).view(np.dtype((np.void, 12))).reshape(-1, 3)
    _, first, group = np.unique(np.sort(corners, axis=1), axis=0, return_index=True,
                                return_inverse=True)
    perm = np.argsort(corners, axis=1, kind='stable')
    even = ((perm[:, 1] - perm[:, 0]) % 3 == 1) & ((perm[:, 2] - perm[:, 1]) % 3 == 1)
    unique = np.zeros(len(tri), bool)
    unique[first] = True
    same_way = even == even[first[group.ravel()]]
    return unique, same_way & ~unique, same_way


def test_face_order_matches_its_first_form():
    mesh = load_mesh(shared_mesh('stanford-bunny.obj'))
    origin, h, _ = grid_for_bounds(mesh.bounds, 64)
    tri = triangles_voxel(mesh, origin, h)
    rng = np.random.default_rng(1)
    pick = rng.choice(len(tri), 500, replace=False)
    dup = tri[pick].copy()
    dup[::2] = dup[::2, ::-1]  # half of the copies face the other way
    dup[1::4] = np.roll(dup[1::4], 1, axis=1)  # some rotated, same way
    degenerate = tri[:50].copy()
    degenerate[:, 2] = degenerate[:, 0]  # repeated corners
    faces = np.concatenate([tri, dup, degenerate, degenerate[::-1, ::-1]])
    new, old = face_order(faces), old_face_order(faces)
    for a, b in zip(new, old):
        assert np.array_equal(a, b)
    assert (~new[0]).sum() >= 500 and new[1].sum() > 0 and (~new[2]).sum() > 0


def test_bvh_built_beside_the_voxelizer(runtime, monkeypatch):
    """Scene builds its BVH on a thread while the device voxelizes: the same BVH as one built
    alone, the same grid, and an error of the build reaches the caller as itself (the
    view-limited scene, which needs the BVH first, too)."""
    import voxao_cl.bvh as bvh_module
    from voxao_cl.bvh import BVH
    from voxao_cl.errors import VoxaoError
    from voxao_cl.scene import Scene
    from voxao_cl.shapes import sphere_over_plane
    mesh = sphere_over_plane(0.3, 0.35, half_size=0.8)
    scene = Scene(mesh, resolution=32, device=runtime)
    alone = BVH(mesh)
    assert np.array_equal(scene.bvh.child_bounds, alone.child_bounds)
    assert np.array_equal(scene.bvh.tri_order, alone.tri_order)
    grid = voxelize(mesh, 32, runtime=runtime, keep_surface=True)
    assert np.array_equal(scene.grid.occupancy, grid.occupancy)
    assert scene.setup_stats['bvh_build_ms'] >= scene.bvh.build_ms > 0
    view = scene.default_camera(24, 24)
    limited = Scene(mesh, resolution=32, device=runtime, view=view)
    assert limited.setup_stats['view_limited']

    def broken(self, *a, **k):
        raise VoxaoError('mesh: the BVH build failed (test)')
    monkeypatch.setattr(bvh_module.BVH, '__init__', broken)
    for kw in ({}, {'view': view}):
        with pytest.raises(VoxaoError, match='the BVH build failed'):
            Scene(mesh, resolution=32, device=runtime, **kw)
