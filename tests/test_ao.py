"""The AO core: every kernel against its numpy reference, schedules/storages/work-group sizes
against each other, closed-form scenes, and defined output on bad input."""
import numpy as np
import pytest

from voxao_cl import constants, numpy_ref
from voxao_cl.ao import AOEstimator, AOSettings, GradientVolume, Unprojector
from voxao_cl.camera import Camera, depth_from_view_z
from voxao_cl.scene import Scene
from voxao_cl.shapes import plane, sphere, sphere_over_plane, sphere_over_plane_visibility
from voxao_cl.voxels import VoxelGrid

STORAGES = ('image3d', 'image2d_array', 'buffer')


def blob_grid(shape=(14, 12, 16), seed=3):
    """A lumpy solid with a one-voxel sheet attached, in a grid with an empty border."""
    rng = np.random.default_rng(seed)
    z, y, x = np.indices(shape)
    c = np.array(shape) / 2.0
    r = np.sqrt(((z - c[0]) / 4.5) ** 2 + ((y - c[1]) / 3.5) ** 2 + ((x - c[2]) / 5.0) ** 2)
    occ = (r + 0.15 * rng.standard_normal(shape) < 1.0).astype(np.uint8)
    occ[2, 2:-2, 2:-2] = 1  # a one-voxel-thick sheet
    occ[[0, -1]] = 0
    occ[:, [0, -1]] = 0
    occ[:, :, [0, -1]] = 0
    return VoxelGrid(occ, np.array([0.1, -0.2, 0.3]), 0.05)


def receivers(grid, n=40, seed=5):
    """Receivers on and near the blob's surface, normals roughly outward (voxel coordinates)."""
    rng = np.random.default_rng(seed)
    nx, ny, nz = grid.dims
    centre = np.array([nx, ny, nz]) / 2.0
    dirs = rng.standard_normal((n, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    pos = centre + dirs * rng.uniform(3.0, 6.0, (n, 1))
    normals = dirs + 0.3 * rng.standard_normal((n, 3))
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    return pos, normals


def device_occlusion(runtime, volume, settings, pos, normals):
    return AOEstimator(runtime, volume, settings).occlusion_voxel(pos, normals)


@pytest.mark.parametrize('storage', STORAGES)
@pytest.mark.parametrize('stencil', ['central', 'sobel'])
def test_gradient_volume_matches_numpy(runtime, storage, stencil):
    grid = blob_grid()
    volume = GradientVolume(runtime, grid, storage, stencil)
    ref = numpy_ref.gradient_volume(grid.occupancy, stencil)
    got = volume.elements_host.astype(np.float64)
    assert np.abs(got - ref).max() < 2e-3  # half-float rounding of values <= 2
    assert np.array_equal(volume.elements_host[..., 3], grid.occupancy)
    assert volume.storage.kind == storage or volume.storage.fallback_reason


def test_gradient_area_is_surface_area(runtime):
    """The elements are area-weighted normals: over a box, the positive part of each component
    sums to the box's face area across that axis, exactly; the vectors sum to zero; and a
    one-voxel sheet carries its full area on both sides (the two-sided rule)."""
    occ = np.zeros((12, 14, 16), np.uint8)
    occ[3:9, 4:10, 5:12] = 1  # x 7, y 6, z 6 voxels
    volume = GradientVolume(runtime, VoxelGrid(occ, np.zeros(3), 1.0), 'buffer')
    e = volume.elements_host[..., :3].astype(np.float64).reshape(-1, 3)
    assert np.allclose(np.maximum(e, 0).sum(axis=0), [6 * 6, 7 * 6, 7 * 6])
    assert np.allclose(e.sum(axis=0), 0.0)
    sheet = np.zeros((10, 10, 10), np.uint8)
    sheet[5, 2:8, 2:8] = 1  # normal along z (array axis 0)
    elements = GradientVolume(runtime, VoxelGrid(sheet, np.zeros(3), 1.0), 'buffer').elements_host
    up = elements[6, 2:8, 2:8, 2].astype(np.float64)
    down = elements[4, 2:8, 2:8, 2].astype(np.float64)
    assert np.allclose(up, 1.0) and np.allclose(down, -1.0)


EXACT = dict(far_field=0.0)  # the exact sums: plain neighbourhood loop or pyramid skipping


@pytest.mark.parametrize('method', ['binned', 'formfactor'])
@pytest.mark.parametrize('schedule', ['item', 'group'])
@pytest.mark.parametrize('skip', [False, True])
def test_ao_kernel_matches_numpy(runtime, method, schedule, skip):
    grid = blob_grid()
    volume = GradientVolume(runtime, grid, 'buffer')
    pos, normals = receivers(grid)
    settings = AOSettings(radius_world=0.4, method=method, schedule=schedule, skip=skip, **EXACT)
    got, stats = device_occlusion(runtime, volume, settings, pos, normals)
    assert stats['schedule'] == schedule
    ref = numpy_ref.occlusion(pos, normals, volume.elements_host, 0.4 / grid.voxel_size,
                              method=method)
    assert ref.max() > 0.05, 'the test scene must occlude something'
    assert np.abs(got - ref).max() < 1e-4


SECTOR_KERNEL = r'''
#include "ao.h"
__kernel void sectors(__global const float2 *uv, __global int *out) {
    const int i = get_global_id(0);
    out[i] = voxao_sector(uv[i].x, uv[i].y);
}
'''


@pytest.mark.parametrize('sectors', [8, 16, 12])
def test_sectors_are_numpys(runtime, sectors):
    """cl/ao.h voxao_sector: 8 and 16 sectors by comparisons, others by atan2, each the
    sector numpy's atan2 gives (directions on the boundaries aside)."""
    import pyopencl as cl
    import pyopencl.array as cla
    from voxao_cl.runtime import spliced_source
    rng = np.random.default_rng(2)
    uv = rng.normal(size=(20000, 2)).astype(np.float32)
    kern = cl.Kernel(runtime.build(spliced_source('sector_test.cl', source=SECTOR_KERNEL),
                                   'sector_test.cl', VOXAO_BIN_SECTORS=sectors), 'sectors')
    out = cla.empty(runtime.queue, len(uv), np.int32)
    kern(runtime.queue, (len(uv),), None, cla.to_device(runtime.queue, uv).data, out.data)
    phi = np.arctan2(uv[:, 1].astype(np.float64), uv[:, 0])
    want = np.clip(((phi + np.pi) * sectors / (2 * np.pi)).astype(int), 0, sectors - 1)
    assert (out.get() == want).mean() > 0.999


@pytest.mark.parametrize('rings,sectors', [(8, 16), (4, 16), (2, 12)])
def test_ao_kernel_matches_numpy_with_other_bins(runtime, rings, sectors):
    """Other direction bins (cl/ao.h voxao_sector: 16 sectors by comparisons, 12 by atan2),
    as numpy bins them."""
    grid = blob_grid()
    volume = GradientVolume(runtime, grid, 'buffer')
    pos, normals = receivers(grid)
    settings = AOSettings(radius_world=0.4, method='binned', rings=rings, sectors=sectors,
                          **EXACT)
    got, _ = device_occlusion(runtime, volume, settings, pos, normals)
    ref = numpy_ref.occlusion(pos, normals, volume.elements_host, 0.4 / grid.voxel_size,
                              method='binned', rings=rings, sectors=sectors)
    assert ref.max() > 0.05, 'the test scene must occlude something'
    assert np.abs(got - ref).max() < 1e-4


@pytest.mark.parametrize('skip', [False, True])
def test_element_placement_reaches_every_path(runtime, skip):
    """face_offset_vox and element_inset_vox move the elements the same way in the direct
    voxel loop and in the pyramid's lists and aggregates (the pyramid once ignored the face
    offset): both match numpy's placement."""
    grid = blob_grid()
    volume = GradientVolume(runtime, grid, 'buffer')
    pos, normals = receivers(grid)
    settings = AOSettings(radius_world=0.4, method='binned', skip=skip, face_offset_vox=0.3,
                          element_inset_vox=0.4, **EXACT)
    got, _ = device_occlusion(runtime, volume, settings, pos, normals)
    ref = numpy_ref.occlusion(pos, normals, volume.elements_host, 0.4 / grid.voxel_size,
                              face_offset=0.3, inset=0.4)
    default = numpy_ref.occlusion(pos, normals, volume.elements_host, 0.4 / grid.voxel_size)
    assert np.abs(ref - default).max() > 0.01, 'the placement must change the sums'
    assert np.abs(got - ref).max() < 1e-4


def test_schedules_storages_and_group_sizes_agree(runtime):
    """Every schedule, storage and work-group size gives the same sums to 1e-5 (relative to
    the occlusion sum)."""
    grid = blob_grid()
    pos, normals = receivers(grid, n=24)
    results = {}
    for storage in STORAGES:
        volume = GradientVolume(runtime, grid, storage)
        for method in ('formfactor', 'binned'):
            for skip in (False, True):
                base = AOSettings(radius_world=0.5, method=method, schedule='item', skip=skip,
                                  **EXACT)
                results[storage, method, skip, 'item'] = device_occlusion(
                    runtime, volume, base, pos, normals)[0]
                for size in (16, 64, 256):
                    s = base.replace(schedule='group', group_size=size)
                    results[storage, method, skip, size] = device_occlusion(
                        runtime, volume, s, pos, normals)[0]
    for method in ('formfactor', 'binned'):
        ref = results['buffer', method, False, 'item']
        assert ref.max() > 0.05
        for key, value in results.items():
            if key[1] == method:
                assert np.abs(value - ref).max() <= 1e-5 * max(ref.max(), 1e-3), key


def numpy_pyramid_level0(elements, brick, groups):
    """Per-brick, per-group summed element vectors, weights and centroids (pyramid.cl)."""
    nz, ny, nx, _ = elements.shape
    e = elements[..., :3].astype(np.float64)
    area = np.abs(e).sum(-1)
    z, y, x = np.nonzero(area >= 1e-4)
    v = e[z, y, x]
    axis = np.argmax(np.abs(v), axis=1)  # dominant axis and sign, first axis on ties
    octant = 2 * axis + (v[np.arange(len(v)), axis] < 0)
    bdims = -(-np.array([nx, ny, nz]) // brick)
    node = x // brick + bdims[0] * (y // brick + bdims[1] * (z // brick))
    key = node * groups + octant
    n_keys = int(np.prod(bdims)) * groups
    w = np.linalg.norm(v, axis=1)
    vec = np.stack([np.bincount(key, v[:, c], n_keys) for c in range(3)], 1)
    weight = np.bincount(key, w, n_keys)
    side = np.where(elements[z, y, x, 3] > 0.5, 0.5, -0.5)[:, None]  # on the voxel face
    centre = np.stack([x, y, z], 1) + 0.5 + side * v / w[:, None]
    pos = np.stack([np.bincount(key, w * centre[:, c], n_keys) for c in range(3)], 1)
    pos = np.divide(pos, weight[:, None], out=np.zeros_like(pos), where=weight[:, None] > 0)
    return vec, weight, pos, np.bincount(node, minlength=int(np.prod(bdims)))


def test_pyramid_matches_numpy_and_sums_up(runtime):
    grid = blob_grid((30, 27, 35))
    volume = GradientVolume(runtime, grid, 'buffer')
    pyr = volume.pyramid
    vec4 = pyr.oct_vec.get().reshape(-1, pyr.GROUPS, 4)
    pos4 = pyr.oct_pos.get().reshape(-1, pyr.GROUPS, 4)
    count = pyr.count.get()
    vec, weight, pos, cnt = numpy_pyramid_level0(volume.elements_host, pyr.BRICK, pyr.GROUPS)
    n0 = pyr.bricks
    assert np.allclose(vec4[:n0, :, :3].reshape(-1, 3), vec, atol=1e-4)
    assert np.allclose(vec4[:n0, :, 3].ravel(), weight, atol=1e-4)
    assert np.allclose(pos4[:n0, :, :3].reshape(-1, 3), pos, atol=1e-3)
    assert np.array_equal(count[:n0], cnt)
    for level in pyr.levels[1:]:  # every level holds the same elements in all
        off, n = level[3], int(np.prod(level[:3]))
        assert count[off:off + n].sum() == cnt.sum()
        assert np.allclose(vec4[off:off + n, :, :3].sum(axis=(0, 1)), vec.sum(axis=0),
                           atol=1e-3)
    assert pyr.stats['bricks_empty'] == int((cnt == 0).sum()) > 0


@pytest.mark.parametrize('face_offset,inset', [(0.5, 0.0), (0.5, 0.2), (0.25, 0.5)])
def test_pyramid_lists_every_element_of_each_brick(runtime, face_offset, inset):
    """Level 0's element lists (cl/pyramid.cl voxao_pyramid_lists) hold exactly the voxels
    holding an element, brick by brick in z, y, x order from elem_first (the prefix sum of the
    bricks' counts), each with its position on its voxel face (moved ``inset`` back along its
    normal), its area-weighted normal and its voxel's slot in the brick: the AO sums read these
    instead of the voxels."""
    grid = blob_grid((30, 27, 35))
    volume = GradientVolume(runtime, grid, 'buffer')
    pyr = volume.pyramid_for(face_offset, inset)
    assert (pyr is volume.pyramid) == ((face_offset, inset) == (0.5, 0.0))
    b = pyr.BRICK
    first = pyr.elem_first.get().astype(np.int64)
    count = pyr.count.get()[:pyr.bricks].astype(np.int64)
    assert first[0] == 0 and np.array_equal(np.diff(first), count)
    assert first[-1] == pyr.elements == volume.element_count > 0
    rec = pyr.elem.get().reshape(-1, 2, 4)[:pyr.elements]
    e4 = volume.elements_host.astype(np.float32)
    filled = np.abs(e4[..., :3]).sum(-1) >= 1e-4
    nz, ny, nx = filled.shape
    bx, by = -(-nx // b), -(-ny // b)
    z, y, x = (v[filled] for v in np.indices(filled.shape))
    brick = x // b + bx * (y // b + by * (z // b))
    order = np.lexsort((x, y, z, brick))  # by brick, then z, y, x inside it
    z, y, x, brick = z[order], y[order], x[order], brick[order]
    e = e4[filled][order]
    assert np.array_equal(np.repeat(np.arange(pyr.bricks), count), brick)
    slot = rec[:, 0, 3].view(np.int32) ^ constants.INT_TAG
    assert np.array_equal(slot, x % b + b * (y % b + b * (z % b)))
    assert np.array_equal(rec[:, 1, :3], e[:, :3]) and not rec[:, 1, 3].any()
    unit = e[:, :3] / np.linalg.norm(e[:, :3], axis=1, keepdims=True)
    side = np.where(e[:, 3] > 0.5, face_offset, -face_offset)[:, None]
    pos = np.stack([x, y, z], axis=1) + 0.5 + (side - inset) * unit
    assert np.allclose(rec[:, 0, :3], pos, atol=1e-5)


def test_far_field_keeps_the_error_of_the_exact_sum(runtime):
    """The Barnes-Hut far field may differ from the exact sum, but against the ray-traced
    reference its RMSE may be at most 0.005 worse (the accuracy target of the skipping)."""
    from voxao_cl.metrics import rmse
    from voxao_cl.reference import reference_ao
    from voxao_cl.shapes import demo_scene
    # rays of 8 voxels and the voxels for the rest of the radius (the demo's triangles are
    # few enough for the default to take the whole radius exactly, constants.
    # HYBRID_WHOLE_RADIUS_TRIS)
    scene = Scene(demo_scene(), resolution=96, radius=0.8, device=runtime,  # 31 voxels
                  near_radius_vox=8.0, far_mesh_vox=0)
    cam = scene.default_camera(64, 64)
    ref = reference_ao(scene.bvh, cam, radius=0.8, samples=512, runtime=runtime,
                       progress=False).visibility
    exact = scene.render(cam, scene.with_settings(far_field=0.0))
    far = scene.render(cam, scene.with_settings(far_field=2.0))
    assert far.stats['far_terms'] > 0 and exact.stats['far_terms'] == 0
    assert far.stats['voxel_lookups'] < 0.5 * exact.stats['voxel_lookups']
    assert rmse(far.visibility, ref) <= rmse(exact.visibility, ref) + 0.005
    plain = scene.render(cam, scene.with_settings(skip=False, far_field=0.0))
    assert np.nanmax(np.abs(plain.visibility - exact.visibility)) < 1e-6
    assert exact.stats['nodes_skipped_empty'] > 0


def test_unprojection_matches_numpy_for_every_depth_kind(runtime):
    cam = Camera((0.4, 0.9, 2.5), (0.0, 0.1, 0.0), fov_deg=50, width=24, height=16)
    rng = np.random.default_rng(1)
    dist = rng.uniform(1.5, 3.0, (16, 24))
    dist[rng.random((16, 24)) < 0.3] = np.inf  # background
    _, _, f = cam.basis()
    view_z = dist * (cam.ray_directions() @ f)
    near, far = 0.5, 10.0
    grid = VoxelGrid(np.zeros((4, 4, 4), np.uint8), np.array([-1.0, -1.0, -1.0]), 0.02)
    normals = np.tile([0.0, 0.0, 1.0], (16, 24, 1))
    fg = np.flatnonzero(np.isfinite(dist))
    for kind in ('distance', 'window', 'reverse', 'linear'):
        depth = dist if kind == 'distance' else depth_from_view_z(view_z, kind, near, far)
        if kind == 'window':
            depth = np.where(np.isfinite(dist), depth, 1.0)
        if kind == 'reverse':
            depth = np.where(np.isfinite(dist), depth, 0.0)
        plist, pos, nrm, n, stats = Unprojector(runtime).run(cam, depth.astype(np.float32),
                                                             normals, grid, kind, near, far)
        assert n == len(fg) and stats['pixels_skipped_background'] == dist.size - len(fg)
        order = np.argsort(plist.get()[:n])
        pixels = plist.get()[:n][order]
        assert np.array_equal(pixels, fg)
        got = pos.get().reshape(-1, 4)[:n][order, :3]
        ref = numpy_ref.unproject(pixels, dist.ravel()[pixels], cam, grid.origin_world,
                                  grid.voxel_size)
        tol = 2e-2 if kind == 'window' else 2e-3  # voxels; float32 window depth is coarse
        assert np.abs(got - ref).max() < tol, kind
        assert np.allclose(nrm.get().reshape(-1, 4)[:n, :3], [0, 0, 1])


@pytest.mark.parametrize('resolution', [32, 64, 128])
def test_flat_plane_and_lone_sphere_are_unoccluded(runtime, resolution):
    for mesh, name in ((plane(1.0, thickness=0.04), 'plane'), (sphere(0.5), 'sphere')):
        scene = Scene(mesh, resolution=resolution, radius=0.3, device=runtime)
        cam = Camera((0.4, 2.0, 1.2), (0.0, 0.0, 0.0), fov_deg=35, width=48, height=48)
        result = scene.render(cam)
        v = result.visibility
        fg = np.isfinite(v)
        assert fg.sum() > 200
        if name == 'plane':  # away from the edges (the slab's rim is a real occluder)
            inner = fg.copy()
            inner[:8] = inner[-8:] = False
            inner[:, :8] = inner[:, -8:] = False
            assert inner.sum() > 100
            assert np.nanmin(v[inner]) >= 0.99, (name, resolution, np.nanmin(v[inner]))
        else:
            assert np.nanmin(v[fg]) >= 0.99, (name, resolution, np.nanmin(v[fg]))


def _sphere_over_plane_errors(runtime, resolution, far_field=2.0):
    a, h = 0.3, 0.6
    mesh = sphere_over_plane(a, h, half_size=0.8, thickness=0.05, subdivisions=5)
    d = np.linspace(0.0, 0.7, 15)
    radius = 1.0  # exceeds every distance from these points to the sphere
    scene = Scene(mesh, resolution=resolution, radius=radius, device=runtime, method='binned',
                  schedule='group', group_size=64, far_field=far_field)
    pts = np.stack([d, np.zeros_like(d), np.zeros_like(d)], axis=1)
    occ = scene.estimator.occlusion_at(pts, np.tile([0.0, 1.0, 0.0], (len(d), 1)))
    return np.abs((1.0 - occ) - sphere_over_plane_visibility(d, a, h))


# Measured max errors over d in [0, 0.7] (mean signed error in brackets):
#   exact sum:        0.081 (-0.049) at 64, 0.051 (-0.033) at 128, 0.036 (-0.024) at 256
#   far field kappa 2: 0.064 (-0.031) at 64, 0.022 (-0.011) at 128, 0.030 (-0.005) at 256
# Too dark: a curved voxel staircase is entered more than once by grazing rays (overcount
# ~ h / a), which the far field's aggregates undo, and the 1.5-voxel lift brings the receiver
# closer to the sphere. Both shrink with resolution.
@pytest.mark.parametrize('resolution,far_field,bound', [
    (64, 0.0, 0.09), (128, 0.0, 0.056), (256, 0.0, 0.04),
    (64, 2.0, 0.07), (128, 2.0, 0.03), (256, 2.0, 0.035)])
def test_sphere_over_plane_closed_form(runtime, resolution, far_field, bound):
    err = _sphere_over_plane_errors(runtime, resolution, far_field)
    assert err.max() < bound, (resolution, far_field, err.max())


def test_bad_input_gives_defined_output(runtime):
    # an empty grid: everything visible
    empty = VoxelGrid(np.zeros((8, 8, 8), np.uint8), np.zeros(3), 0.1)
    volume = GradientVolume(runtime, empty, 'buffer')
    pos = np.array([[4.0, 4.0, 4.0], [np.nan, 1.0, 1.0], [-50.0, 4.0, 4.0], [1e9, 0.0, 0.0],
                    [4.0, 4.0, 4.0]])
    normals = np.array([[0, 1.0, 0], [0, 1.0, 0], [1.0, 0, 0], [0, 1.0, 0], [np.nan] * 3])
    for radius in (0.01, 0.1, 50.0):  # below a voxel, normal, beyond the grid
        for skip in (False, True):
            occ, _ = device_occlusion(runtime, volume, AOSettings(radius, skip=skip,
                                                                  far_field=2.0 * skip),
                                      pos, normals)
            assert np.array_equal(occ, np.zeros(len(pos)))
    # one voxel
    one = np.zeros((5, 5, 5), np.uint8)
    one[2, 2, 2] = 1
    volume = GradientVolume(runtime, VoxelGrid(one, np.zeros(3), 1.0), 'buffer')
    for radius in (0.3, 3.0, 100.0):
        for skip in (False, True):
            occ, _ = device_occlusion(runtime, volume, AOSettings(radius, skip=skip,
                                                                  far_field=2.0 * skip),
                                      pos, normals)
            assert np.all(np.isfinite(occ)) and np.all((occ >= 0) & (occ <= 1))


def test_user_depth_buffer_gives_the_same_ao(runtime):
    """A depth buffer from another renderer (window depth, reverse-Z, linear) shades like the
    built-in G-buffer; without normals they come from depth derivatives."""
    from voxao_cl.gbuffer import render_gbuffer
    from voxao_cl.shapes import demo_scene
    scene = Scene(demo_scene(), resolution=48, device=runtime)
    cam = scene.default_camera(64, 64)
    ref = scene.render(cam)
    gbuf = render_gbuffer(scene.bvh, cam, runtime=runtime)
    near, far = gbuf.near, gbuf.far
    fg = np.isfinite(ref.visibility)
    for kind in ('window', 'reverse', 'linear', 'distance'):
        z = gbuf.view_z
        if kind == 'distance':
            depth = gbuf.distance
        else:
            depth = depth_from_view_z(z, kind, near, far)
            if kind == 'window':
                depth = np.where(fg, depth, 1.0)
        got = scene.shade_depth(cam, depth.astype(np.float32), kind, near, far,
                                normals=gbuf.normal_world)
        assert np.array_equal(np.isfinite(got.visibility), fg), kind
        assert np.nanmax(np.abs(got.visibility - ref.visibility)) < 0.02, kind
    # Derived normals are wrong at depth edges; the hybrid's near-field rays then start into
    # the surface. Measured here: median 4e-7, mean 0.031 (the binned method: mean < 0.03).
    derived = scene.shade_depth(cam, gbuf.view_z.astype(np.float32), 'linear')
    err = np.abs(derived.visibility - ref.visibility)[fg]
    assert np.median(err) < 0.01 and np.mean(err) < 0.035
    with pytest.raises(Exception, match='camera is 64x64'):
        scene.shade_depth(cam, np.zeros((10, 10), np.float32), 'linear')


def test_view_limited_voxelization_matches_the_full_grid(runtime):
    """Voxelizing only what the camera can reach gives the same AO (exact sum: identical;
    far field: within its tolerance) from far fewer voxels."""
    from voxao_cl.shapes import field_camera, field_scene
    mesh, cam = field_scene(count=6), field_camera(count=6, width=64, height=64)
    full = Scene(mesh, resolution=160, radius=0.5, device=runtime)
    limited = Scene(mesh, resolution=160, radius=0.5, device=runtime, view=cam)
    assert limited.setup_stats['voxelize_voxels_not_voxelized'] > 0.5 * np.prod(full.grid.dims)
    for far_field, tol in ((0.0, 1e-6), (2.0, 5e-3)):
        a = full.render(cam, full.with_settings(far_field=far_field)).visibility
        b = limited.render(cam, limited.with_settings(far_field=far_field)).visibility
        assert np.array_equal(np.isfinite(a), np.isfinite(b))
        assert np.nanmax(np.abs(a - b)) <= tol, far_field
    away = Camera((0.0, 50.0, 0.0), (0.0, 60.0, 1.0), width=8, height=8)
    empty = Scene(mesh, resolution=64, device=runtime, view=away)  # issue 17: defined, empty
    assert np.isnan(empty.render(away).visibility).all()
    kept = np.prod(empty.grid.dims)  # only a small corner of the grid is voxelized
    assert kept < 0.1 * (kept + empty.setup_stats['voxelize_voxels_not_voxelized'])
