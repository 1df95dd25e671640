"""Every kernel, storage and schedule on tiny inputs, on the VOXAO_STRICT_DEVICE device.

Each test checks its result against a numpy reference or, where there is none, against the
CPU driver (the ``reference`` fixture); under Oclgrind the conftest also fails any test that
made Oclgrind log an error. Inputs are a few hundred voxels and a few dozen pixels: Oclgrind
interprets every work-item.
"""
import numpy as np
import pytest

from voxao_cl import numpy_ref
from voxao_cl.ao import AOEstimator, AOSettings, GradientVolume, Unprojector
from voxao_cl.camera import Camera, depth_from_view_z
from voxao_cl.shapes import demo_scene, sphere
from voxao_cl.voxels import VolumeStorage, VoxelGrid, triangles_voxel, voxelize, \
    voxelize_surface_numpy

STORAGES = [pytest.param('image3d', marks=pytest.mark.image_storage),
            pytest.param('image2d_array', marks=pytest.mark.image_storage), 'buffer']


def blob_grid(shape=(10, 9, 12), seed=3):
    """A lumpy solid with a one-voxel sheet, in a grid with an empty border."""
    rng = np.random.default_rng(seed)
    z, y, x = np.indices(shape)
    c = np.array(shape) / 2.0
    r = np.sqrt(((z - c[0]) / 3.5) ** 2 + ((y - c[1]) / 3.0) ** 2 + ((x - c[2]) / 4.0) ** 2)
    occ = (r + 0.15 * rng.standard_normal(shape) < 1.0).astype(np.uint8)
    occ[1, 2:-2, 2:-2] = 1
    occ[[0, -1]] = 0
    occ[:, [0, -1]] = 0
    occ[:, :, [0, -1]] = 0
    return VoxelGrid(occ, np.array([0.1, -0.2, 0.3]), 0.05)


def receivers(grid, n=6, seed=5):
    rng = np.random.default_rng(seed)
    centre = np.array(grid.dims) / 2.0
    dirs = rng.standard_normal((n, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    pos = centre + dirs * rng.uniform(2.5, 4.0, (n, 1))
    normals = dirs + 0.3 * rng.standard_normal((n, 3))
    return pos, normals / np.linalg.norm(normals, axis=1, keepdims=True)


def small_camera(width=8, height=6):
    return Camera.default_for_bounds(demo_scene().bounds, width=width, height=height)


@pytest.mark.parametrize('solid', [False, True])
def test_voxelizer(strict, reference, solid):
    mesh = sphere(0.5, subdivisions=1)
    grid = voxelize(mesh, 10, solid=solid, runtime=strict)
    surface = voxelize_surface_numpy(triangles_voxel(mesh, grid.origin_world, grid.voxel_size),
                                     grid.dims)
    if solid:
        assert (grid.occupancy >= surface).all() and grid.count > surface.sum()
        if reference is not None:
            other = voxelize(mesh, 10, solid=True, runtime=reference)
            assert np.array_equal(grid.occupancy, other.occupancy)
    else:
        assert np.array_equal(grid.occupancy, surface)


@pytest.mark.parametrize('kind', STORAGES)
def test_storage_read_back(strict, kind):
    rng = np.random.default_rng(0)
    occ = (rng.random((5, 6, 7)) < 0.5).astype(np.uint8)
    h4 = rng.standard_normal((5, 6, 7, 4)).astype(np.float16)
    for array in (occ, h4):
        storage = VolumeStorage.upload(strict, array, kind)
        back = storage.read_back(strict)
        assert np.array_equal(back, array.astype(back.dtype))


@pytest.mark.parametrize('storage', STORAGES)
@pytest.mark.parametrize('stencil', ['central', 'sobel'])
def test_gradient_volume_and_pyramid(strict, storage, stencil):
    grid = blob_grid()
    volume = GradientVolume(strict, grid, storage, stencil)
    ref = numpy_ref.gradient_volume(grid.occupancy, stencil)
    assert np.abs(volume.elements_host.astype(np.float64) - ref).max() < 2e-3
    pyramid = volume.pyramid
    counts = pyramid.count.get()
    top = pyramid.levels[-1]
    assert counts[top[3]:].sum() == volume.element_count > 0  # the top level holds them all


@pytest.mark.parametrize('storage', STORAGES)
@pytest.mark.parametrize('stencil', ['central', 'sobel'])
def test_direct_gradient_kernel(strict, storage, stencil):
    """The one-pass kernel reading the occupancy storage gives the padded passes' elements."""
    grid = blob_grid()
    direct = GradientVolume(strict, grid, storage, stencil, direct=True)
    passes = GradientVolume(strict, grid, 'buffer', stencil)
    assert np.array_equal(direct.elements_host.view(np.uint16),
                          passes.elements_host.view(np.uint16))
    assert direct.element_count == passes.element_count > 0


@pytest.mark.parametrize('storage', STORAGES)
@pytest.mark.parametrize('schedule', ['item', 'group'])
@pytest.mark.parametrize('mode', ['plain', 'tree', 'far'])
def test_ao_kernels(strict, reference, storage, schedule, mode):
    grid = blob_grid()
    volume = GradientVolume(strict, grid, storage)
    pos, normals = receivers(grid)
    settings = AOSettings(radius_world=0.3, method='binned', schedule=schedule, group_size=16,
                          skip=mode != 'plain', far_field=0.5 if mode == 'far' else 0.0)
    got, stats = AOEstimator(strict, volume, settings).occlusion_voxel(pos, normals)
    assert stats['schedule'] == schedule
    exact = numpy_ref.occlusion(pos, normals, volume.elements_host, 0.3 / grid.voxel_size)
    assert exact.max() > 0.05
    if mode != 'far':
        assert np.abs(got - exact).max() < 1e-4
        return
    # the far field approximates the exact sum; the CPU driver gives the same approximation
    assert stats['far_terms'] > 0 and np.abs(got - exact).max() < 0.05
    if reference is not None:
        other = GradientVolume(reference, grid, storage)
        want = AOEstimator(reference, other, settings).occlusion_voxel(pos, normals)[0]
        assert np.abs(got - want).max() < 1e-5


@pytest.mark.parametrize('kind', ['distance', 'window', 'reverse', 'linear'])
def test_compaction_and_unprojection(strict, kind):
    cam = Camera((0.4, 0.9, 2.5), (0.0, 0.1, 0.0), fov_deg=50, width=9, height=7)
    rng = np.random.default_rng(1)
    dist = rng.uniform(1.5, 3.0, (7, 9))
    dist[rng.random((7, 9)) < 0.3] = np.inf
    _, _, f = cam.basis()
    near, far = 0.5, 10.0
    depth = dist if kind == 'distance' else \
        depth_from_view_z(dist * (cam.ray_directions() @ f), kind, near, far)
    if kind in ('window', 'reverse'):
        depth = np.where(np.isfinite(dist), depth, 1.0 if kind == 'window' else 0.0)
    grid = VoxelGrid(np.zeros((4, 4, 4), np.uint8), np.array([-1.0, -1.0, -1.0]), 0.02)
    normals = np.tile([0.0, 0.0, 1.0], (7, 9, 1))
    plist, pos, _, n, _ = Unprojector(strict).run(cam, depth.astype(np.float32), normals, grid,
                                                  kind, near, far)
    fg = np.flatnonzero(np.isfinite(dist))
    pixels = plist.get()[:n]
    assert np.array_equal(pixels, fg)  # order-preserving compaction (one work-group here)
    ref = numpy_ref.unproject(pixels, dist.ravel()[pixels], cam, grid.origin_world,
                              grid.voxel_size)
    got = pos.get().reshape(-1, 4)[:n, :3]
    assert np.abs(got - ref).max() < (2e-2 if kind == 'window' else 2e-3)


def test_trace_gbuffer_baselines_and_reference(strict, reference):
    """BVH closest/any hit, the primary-ray G-buffer, SSAO, GTAO and the ray-traced reference;
    compared with the CPU driver (bitwise where the arithmetic is the same)."""
    from voxao_cl.baselines import gtao, ssao
    from voxao_cl.bvh import BVH, Tracer
    from voxao_cl.gbuffer import render_gbuffer
    from voxao_cl.reference import reference_ao
    mesh = demo_scene()
    bvh = BVH(mesh)
    cam = small_camera()
    rng = np.random.default_rng(2)
    org = rng.uniform(-1, 1, (12, 3)) + mesh.bounds.mean(axis=0)
    dirs = rng.standard_normal((12, 3))

    def run(rt):
        tracer = Tracer(bvh, runtime=rt)
        t, tri = tracer.closest(org, dirs)
        hit = tracer.any_hit(org, dirs, 0.5)
        gb = render_gbuffer(bvh, cam, runtime=rt)
        return dict(t=t, tri=tri, hit=hit, dist=gb.distance,
                    ssao=ssao(gb, 0.4, samples=8, runtime=rt).visibility,
                    gtao=gtao(gb, 0.4, slices=2, steps=4, runtime=rt).visibility,
                    ref=reference_ao(bvh, small_camera(4, 3), radius=0.4, samples=16,
                                     runtime=rt).visibility)
    got = run(strict)
    assert np.isfinite(got['dist']).sum() > 10
    for key in ('ssao', 'gtao', 'ref'):
        v = got[key][np.isfinite(got[key])]
        assert v.size and (v >= 0).all() and (v <= 1).all(), key
    if reference is None:
        pytest.skip('no second device to compare with (VOXAO_STRICT_REFERENCE)')
    want = run(reference)
    assert np.array_equal(got['tri'], want['tri']) and np.array_equal(got['hit'], want['hit'])
    for key in ('t', 'dist', 'ssao', 'gtao', 'ref'):
        assert np.allclose(got[key], want[key], rtol=1e-5, atol=1e-5, equal_nan=True), key


@pytest.mark.image_storage  # "auto" storage is image3d on a GPU-typed device
def test_scene_render_default_schedule(strict, reference):
    """The whole frame with the device's own choices (Oclgrind reports a GPU: 'auto' may pick
    the group schedule), against the CPU driver."""
    from voxao_cl.scene import Scene
    res = Scene(demo_scene(), resolution=24, device=strict).render(small_camera())
    assert np.isfinite(res.visibility).sum() > 10
    if reference is not None:
        want = Scene(demo_scene(), resolution=24, device=reference).render(small_camera())
        assert_rays_agree(res.visibility, want.visibility)


def assert_rays_agree(got, want):
    """The hybrid's near rays on two devices: a ray grazing an edge may hit on one and miss
    on the other (float rounding), which moves a pixel by one bin's share (1/128 at the
    hybrid's 8 x 16 bins, 1/32 at 4 x 8)."""
    assert np.array_equal(np.isnan(got), np.isnan(want))
    diff = np.abs(got - want)[np.isfinite(want)]
    assert diff.max() <= 2.0 / 32 + 1e-4 and diff.mean() <= 0.01, (diff.max(), diff.mean())


@pytest.mark.parametrize('far_stride', [1, 2])
def test_hybrid_kernels(strict, reference, far_stride):
    """The default estimator's near rays, far field and (far_stride 2) sparse far field with
    its resolve, on buffer storage, against the CPU driver."""
    from voxao_cl.scene import Scene
    kw = dict(resolution=24, storage='buffer', far_stride=far_stride, denoise_px=0)
    res = Scene(demo_scene(), device=strict, **kw).render(small_camera())
    assert np.isfinite(res.visibility).sum() > 10 and res.stats['method'] == 'hybrid'
    if reference is not None:
        want = Scene(demo_scene(), device=reference, **kw).render(small_camera())
        assert_rays_agree(res.visibility, want.visibility)


def test_hybrid_checkerboard(strict, reference):
    """The checkerboard of near rays (with the denoise) (cl/denoise.cl voxao_checker_plan, the holes'
    scatter and denoise; cl/hybrid.cl built with VOXAO_NEAR_CHECKER), on buffer storage,
    against the host reference of the plan and the CPU driver's frame."""
    from checker_check import plan_and_reference
    from voxao_cl.scene import Scene
    cam = small_camera(16, 12)  # (at 8 x 6 every receiver of the demo traces its own)
    scene = Scene(demo_scene(), resolution=24, storage='buffer', device=strict,
                  near_checker=True, denoise_px=1)
    res = scene.render(cam)
    s = res.stats
    assert s['near_checker'] and 0 < s['near_traced'] < s.pixels_shaded
    assert np.isfinite(res.visibility).sum() == s.pixels_shaded and not (res.visibility < 0).any()
    _, got, want, count = plan_and_reference(strict, scene.bvh, cam)
    assert np.array_equal(got, want) and count == want.sum()
    if reference is not None:
        other = Scene(demo_scene(), resolution=24, storage='buffer', device=reference,
                      near_checker=True, denoise_px=1)
        assert_rays_agree(res.visibility, other.render(cam).visibility)


def short_rays_long_radius(**settings):
    """The demo scene and Scene keywords for R of 10.6 voxels from near rays of 1.5, on
    buffer storage with no denoise: what lies beyond the rays dominates."""
    mesh = demo_scene()
    diagonal = float(np.linalg.norm(mesh.bounds[1] - mesh.bounds[0]))
    return mesh, dict(resolution=24, storage='buffer', denoise_px=0, near_radius_vox=1.5,
                      radius=0.3 * diagonal, **settings)


def test_hybrid_far_field_in_lanes(strict, reference):
    """The CPU build's far field in vector lanes (cl/ao.h: four brick-list elements per step,
    an inner node's eight children judged together, a node's group aggregates together, the
    coordinate stack), built for this device: within bounds (Oclgrind) and as the CPU driver
    renders."""
    from voxao_cl.scene import Scene
    # inner nodes to open, aggregates and brick lists
    mesh, kw = short_rays_long_radius(far_mesh_vox=0)
    scene = Scene(mesh, device=strict, **kw)
    est = scene.with_settings()
    own = est._defines
    lanes = dict(VOXAO_ELEMENT_LANES=1, VOXAO_CHILD_LANES=1, VOXAO_AGGREGATE_LANES=1,
                 VOXAO_STACK_COORDS=1)
    est._defines = lambda *a, **k: {**own(*a, **k), **lanes}
    res = scene.render(small_camera(), estimator=est)
    assert np.isfinite(res.visibility).sum() > 10
    assert res.stats['voxel_lookups'] > 0 and res.stats['far_terms'] > 0
    if reference is not None:
        want = Scene(mesh, device=reference, **kw).render(small_camera())
        assert_rays_agree(res.visibility, want.visibility)


def test_hybrid_far_mesh_shells(strict, reference):
    """Beyond the near rays, the shells of clustered meshes (cl/hybrid.cl VOXAO_MID_LEVELS:
    every shell's BVH in one pair of buffers, each walked from its own root, over its
    [start, end]), built for this device: within bounds (Oclgrind) and as the CPU driver
    renders."""
    from voxao_cl.scene import Scene
    mesh, kw = short_rays_long_radius(far_mesh_vox=0.5)  # shells to 3, 6 and 10.6 voxels
    scene = Scene(mesh, device=strict, **kw)
    assert len(scene.estimator.far_levels) == 3
    res = scene.render(small_camera())
    assert np.isfinite(res.visibility).sum() > 10 and res.stats['voxel_lookups'] == 0
    if reference is not None:
        want = Scene(mesh, device=reference, **kw).render(small_camera())
        assert_rays_agree(res.visibility, want.visibility)


def test_hybrid_back_face_culling(strict, reference):
    """The rays past back faces (cl/hybrid.cl voxao_cull_receiver: the caps' balls, the
    segment and distance tests against their triangles, the ray to the eye; cl/bvh.h
    voxao_bvh_cells' cull_back), built for this device: a cup seen from above, with one hole
    and its cap, within bounds (Oclgrind) and as the CPU driver renders."""
    from culling_check import cup_camera, cup_mesh
    from voxao_cl.scene import Scene
    kw = dict(resolution=16, storage='buffer', denoise_px=0)
    res = Scene(cup_mesh(), device=strict, **kw).render(cup_camera(10, 8))
    assert res.stats['cull_back_faces'] and np.isfinite(res.visibility).sum() > 20
    if reference is not None:
        want = Scene(cup_mesh(), device=reference, **kw).render(cup_camera(10, 8))
        assert_rays_agree(res.visibility, want.visibility)


def test_element_normals_kernel(strict, reference):
    """The far-field elements turned to the mesh's normals (cl/element_normals.cl: two short
    rays each through the BVH), within bounds and as the CPU driver turns them."""
    from voxao_cl.scene import Scene
    mesh = sphere(0.5, subdivisions=1)
    pyramid = Scene(mesh, resolution=10, storage='buffer', device=strict).estimator.pyramid
    assert pyramid.normals_from_mesh > 0.5 * pyramid.elements
    if reference is not None:
        want = Scene(mesh, resolution=10, storage='buffer', device=reference).estimator.pyramid
        assert pyramid.normals_from_mesh == want.normals_from_mesh
        np.testing.assert_allclose(pyramid.elem.get(), want.elem.get(), atol=1e-5)


@pytest.mark.parametrize('radius_px', [1, 2])
def test_denoise_and_scatter_kernels(strict, radius_px):
    """cl/denoise.cl: the device denoise against its host reference (voxao_cl/denoise.py)
    and the visibility scatter."""
    from voxao_cl.bvh import BVH
    from voxao_cl.denoise import denoise, denoise_device, pixel_footprint, scatter_device
    from voxao_cl.gbuffer import render_gbuffer
    cam = small_camera()
    gb = render_gbuffer(BVH(demo_scene()), cam, runtime=strict)
    pixels = np.flatnonzero(gb.mask.ravel()).astype(np.int32)
    occ = np.random.default_rng(2).random(len(pixels)).astype(np.float32) * 0.6
    image, ev = scatter_device(strict, strict.to_device(pixels), strict.to_device(occ),
                               len(pixels), cam.width * cam.height)
    v = strict.to_host(image, wait_for=[ev]).reshape(gb.shape)
    want_v = np.full(gb.shape, np.nan, np.float32)
    want_v.flat[pixels] = 1.0 - occ
    np.testing.assert_array_equal(v, want_v)
    out, ev = denoise_device(strict, image, gb, radius_px)
    got = strict.to_host(out, wait_for=[ev]).reshape(gb.shape)
    want = denoise(v, gb.pos_world, gb.facing_normals(), pixel_footprint(cam, gb.pos_world),
                   radius_px)
    np.testing.assert_allclose(got, want, atol=1e-5)


def test_seen_air_seed_count(strict):
    """cl/unproject.cl voxao_count_fill_seeds inside a room: at least the host's count."""
    from voxao_cl.freespace import SEED_BACKOFF_VOX, seed_points
    from voxao_cl.gbuffer import render_gbuffer
    from voxao_cl.shapes import room, room_camera
    from voxao_cl.unproject import count_fill_seeds
    mesh, cam = room(), room_camera(12, 9)
    grid = voxelize(mesh, 16, solid=True, runtime=strict)
    gb = render_gbuffer(mesh, cam, runtime=strict)
    seeds = seed_points(cam, gb.pos_world, gb.mask, grid.voxel_size)[1:]
    host = int(grid.occupied(seeds).sum())
    occupied = strict.to_device((grid.occupancy != 0).astype(np.uint8).ravel())
    assert host <= count_fill_seeds(strict, gb, grid, occupied, SEED_BACKOFF_VOX) \
        <= host + 5


def test_near_grid(strict):
    """The near field's grid (cl/bvh.h voxao_bvh_cells, each triangle rasterised into the
    directions its cone may hold) hits what voxao_bvh_any hits along each of its directions
    (tests/packet_check.py)."""
    from packet_check import grid_and_single
    grid, single = grid_and_single(strict, 8, 16, 12)
    assert single.any() and (grid != single).sum() <= 1, ((grid != single).sum(), single.sum())


def test_near_ray_packet(strict):
    """All near rays of a receiver in one traversal (cl/bvh.h voxao_bvh_any_rays, the CPU
    launch of the hybrid) hit what voxao_bvh_any hits ray by ray (tests/packet_check.py)."""
    from packet_check import packet_and_single
    packet, single = packet_and_single(strict, 32, 24)
    assert single.any() and np.array_equal(packet, single)
