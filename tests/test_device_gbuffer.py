"""The G-buffer lives on the device: what a frame copies between host and device, the device
denoise against its host reference, and the seen-air test on the device."""
import numpy as np
import pytest

from voxao_cl import Camera, Scene
from voxao_cl.denoise import HOLE, denoise, denoise_device, pixel_footprint
from voxao_cl.freespace import SEED_BACKOFF_VOX, seed_points
from voxao_cl.gbuffer import gbuffer_from_depth, render_gbuffer
from voxao_cl.shapes import demo_scene, room, room_camera
from voxao_cl.unproject import count_fill_seeds

W, H = 48, 40
#: what may come back besides the image: the receiver count, the seed count, the work sums
SMALL = 256


@pytest.fixture(scope='module')
def demo(runtime):
    return Scene(demo_scene(), resolution=48, device=runtime)


def test_render_brings_back_only_the_image(demo):
    cam = demo.default_camera(W, H)
    demo.render(cam)  # the first frame may switch the seen-air test to the fill voxels
    result = demo.render(cam)
    s = result.stats
    assert 4 * W * H <= s.bytes_to_host <= 4 * W * H + SMALL, s.bytes_to_host
    assert s.bytes_to_device == 0
    moved = demo.runtime.transfers()
    assert result.normals.shape == (H, W, 3)  # host copies made now, on request
    assert demo.runtime.transfers()[1] > moved[1]
    assert result.object_id.shape == (H, W)


@pytest.mark.parametrize('method', ['binned', 'formfactor'])
def test_voxel_methods_bring_back_only_the_image(demo, method):
    cam = demo.default_camera(W, H)
    s = demo.render(cam, demo.with_settings(method=method)).stats
    assert 4 * W * H <= s.bytes_to_host <= 4 * W * H + SMALL
    assert s.bytes_to_device == 0


@pytest.mark.parametrize('with_normals', [True, False])
def test_shade_depth_uploads_only_the_depth_and_normals(demo, with_normals):
    cam = demo.default_camera(W, H)
    gb = render_gbuffer(demo.bvh, cam, runtime=demo.runtime)
    normals = gb.normal_world if with_normals else None
    demo.shade_depth(cam, gb.depth, 'window', gb.near, gb.far, normals=normals)
    s = demo.shade_depth(cam, gb.depth, 'window', gb.near, gb.far, normals=normals).stats
    # the depth as float32 and the normals as float4 (given, or from depth derivatives)
    assert s.bytes_to_device == 4 * W * H + 16 * W * H
    assert 4 * W * H <= s.bytes_to_host <= 4 * W * H + SMALL


def test_render_gbuffer_copies_nothing_until_asked(runtime):
    cam = Camera((0.3, 0.4, 3.0), (0, 0, 0), width=W, height=H)
    from voxao_cl.shapes import sphere
    before = runtime.transfers()
    gb = render_gbuffer(sphere(0.8, 3), cam, runtime=runtime)
    assert runtime.transfers()[1] == before[1]
    assert gb.mask.any() and np.isfinite(gb.pos_world[gb.mask]).all()
    assert runtime.transfers()[1] > before[1]


def _noisy_visibility(gb, seed=0):
    rng = np.random.default_rng(seed)
    v = (0.5 + 0.4 * rng.random(gb.shape)).astype(np.float32)
    return np.where(gb.mask, v, np.nan).astype(np.float32)


@pytest.mark.parametrize('radius_px', [1, 2])
@pytest.mark.parametrize('ortho', [False, True])
def test_device_denoise_matches_the_host_reference(demo, radius_px, ortho):
    cam = demo.default_camera(W, H)
    if ortho:
        cam = Camera.orthographic_view(cam.eye, cam.target, view_height=3.0, width=W, height=H)
    gb = render_gbuffer(demo.bvh, cam, runtime=demo.runtime)
    v = _noisy_visibility(gb)
    normals = gb.facing_normals()
    want = denoise(v, gb.pos_world, normals, pixel_footprint(cam, gb.pos_world), radius_px)
    out, event = denoise_device(demo.runtime, demo.runtime.to_device(v.ravel()), gb, radius_px)
    got = demo.runtime.to_host(out, wait_for=[event]).reshape(gb.shape)
    assert np.array_equal(np.isnan(got), np.isnan(want))
    assert np.isfinite(want).sum() > 100
    np.testing.assert_allclose(got, want, atol=1e-5, equal_nan=True)
    assert np.nanmax(np.abs(got - v)) > 1e-3  # the filter did something


@pytest.mark.parametrize('radius_px', [1, 2])
def test_device_denoise_fills_the_holes_as_the_host_reference(demo, radius_px):
    """The checkerboard's holes (HOLE) take the average of their neighbours alone, on the
    device as in numpy; a hole is no sample for its neighbours; the output holds no HOLE."""
    cam = demo.default_camera(W, H)
    gb = render_gbuffer(demo.bvh, cam, runtime=demo.runtime)
    v = _noisy_visibility(gb)
    jj, ii = np.mgrid[0:H, 0:W]
    v[((ii + jj) % 2 == 1) & np.isfinite(v)] = HOLE
    normals = gb.facing_normals()
    want = denoise(v, gb.pos_world, normals, pixel_footprint(cam, gb.pos_world), radius_px)
    out, event = denoise_device(demo.runtime, demo.runtime.to_device(v.ravel()), gb, radius_px)
    got = demo.runtime.to_host(out, wait_for=[event]).reshape(gb.shape)
    np.testing.assert_allclose(got, want, atol=1e-5, equal_nan=True)
    holes = v == HOLE
    filled = holes & np.isfinite(want)
    assert filled.sum() > 0.8 * holes.sum() and not (got < 0).any()  # (the rest: silhouettes)
    # a hole on a plane is the mean of its neighbours there; a traced pixel ignores the holes
    flat = denoise(np.where(holes, HOLE, 0.5).astype(np.float32), gb.pos_world, normals,
                   pixel_footprint(cam, gb.pos_world), radius_px)
    np.testing.assert_allclose(flat[np.isfinite(flat)], 0.5, atol=1e-6)


def test_device_checker_plan_is_the_numpy_plan(demo):
    """cl/denoise.cl voxao_checker_plan marks the receivers denoise.checker_traced marks: the
    even squares, and the odd ones whose even neighbours weigh too little (silhouettes,
    creases); the rest are holes the denoise fills from their own surface."""
    from checker_check import plan_and_reference
    pixels, got, want, count = plan_and_reference(demo.runtime, demo.bvh,
                                                  demo.default_camera(W, H))
    assert np.array_equal(got, want) and count == want.sum()
    odd = (pixels % W + pixels // W) % 2 == 1
    assert got[~odd].all() and 0 < got[odd].sum() < 0.5 * odd.sum()


def test_checkerboard_frame_against_every_receiver(demo):
    """The checkerboard frame (with the denoise) traces about half its receivers and is close
    to the frame in which every receiver traces; the background stays NaN and nothing is left
    a hole."""
    cam = demo.default_camera(96, 80)
    checker = demo.render(cam, demo.with_settings(near_checker=True, denoise_px=1))
    full = demo.render(cam, demo.with_settings(near_checker=False, denoise_px=1))
    s = checker.stats
    assert s['near_checker'] and not full.stats['near_checker']
    assert 0.5 * s.pixels_shaded < s['near_traced'] < 0.7 * s.pixels_shaded
    assert full.stats['near_traced'] == full.stats.pixels_shaded
    assert s.near_rays == s['near_traced'] * full.stats.near_rays // full.stats.pixels_shaded
    a, b = checker.visibility, full.visibility
    assert np.array_equal(np.isfinite(a), np.isfinite(b)) and not (a < 0).any()
    d = np.abs(a - b)[np.isfinite(a)]
    assert d.mean() < 0.02, d.mean()
    # without the denoise nothing fills holes: every receiver traces
    raw = demo.render(cam, demo.with_settings(near_checker=True, denoise_px=0)).stats
    assert not raw['near_checker'] and raw['near_traced'] == raw.pixels_shaded


@pytest.mark.parametrize('kind', ['window', 'linear', 'reverse'])
def test_device_denoise_from_a_depth_buffer(demo, kind):
    cam = demo.default_camera(W, H)
    gb = render_gbuffer(demo.bvh, cam, runtime=demo.runtime)
    z = gb.view_z
    far = gb.far
    if kind == 'window':
        depth = gb.depth
    elif kind == 'linear':
        depth = np.where(gb.mask, z, np.inf).astype(np.float32)
    else:
        far = np.inf
        depth = np.where(gb.mask, gb.near / z, 0.0).astype(np.float32)
    user = gbuffer_from_depth(cam, depth, kind, gb.near, far, normals=gb.normal_world)
    user.on_device(demo.runtime)
    v = _noisy_visibility(user, 1)
    with np.errstate(invalid='ignore'):  # background depths unproject to inf
        pos = cam.unproject(depth, kind, gb.near, far)
        want = denoise(v, pos, user.facing_normals(), pixel_footprint(cam, pos), 1)
    out, event = denoise_device(demo.runtime, demo.runtime.to_device(v.ravel()), user, 1)
    got = demo.runtime.to_host(out, wait_for=[event]).reshape(user.shape)
    np.testing.assert_allclose(got, want, atol=1e-5, equal_nan=True)


def test_device_seed_count_is_a_superset_of_the_host_test(runtime):
    scene = Scene(room(), resolution=32, device=runtime, fill='solid')
    cam = room_camera(32, 24)
    gb = render_gbuffer(scene.bvh, cam, runtime=runtime)
    grid = scene.grid
    occupied = runtime.to_device((grid.occupancy != 0).astype(np.uint8).ravel())
    seeds = seed_points(cam, gb.pos_world, gb.mask, grid.voxel_size)[1:]  # the eye apart
    host = int(grid.occupied(seeds).sum())
    device = count_fill_seeds(runtime, gb, grid, occupied, SEED_BACKOFF_VOX)
    assert host > 100 and host <= device <= host + max(10, host // 20)
    empty = runtime.to_device(np.zeros(grid.occupancy.size, np.uint8))
    assert count_fill_seeds(runtime, gb, grid, empty, SEED_BACKOFF_VOX) == 0


def test_carving_inside_a_room_still_downloads_positions(runtime):
    scene = Scene(room(), resolution=32, device=runtime)
    cam = room_camera(32, 24)
    first = scene.render(cam).stats
    assert first.air_carved_voxels > 0
    assert first.bytes_to_host > 4 * 32 * 24 + SMALL  # the positions came down to carve
    again = scene.render(cam).stats
    assert again.air_carved_voxels == 0 and again.bytes_to_host <= 4 * 32 * 24 + SMALL


def _imports(module):
    """The voxao_cl modules ``module`` imports anywhere (top level or inside functions)."""
    import ast
    import importlib.util
    path = importlib.util.find_spec(f'voxao_cl.{module}').origin
    found = set()
    for node in ast.walk(ast.parse(open(path).read())):
        if isinstance(node, ast.ImportFrom) and node.level == 1:
            found.add((node.module or '').split('.')[0])
            if not node.module:
                found.update(a.name for a in node.names)
    return found


@pytest.mark.parametrize('module', ['gbuffer', 'baselines', 'unproject', 'estimators',
                                    'denoise', 'frame_memory', 'results', 'freespace'])
def test_stages_below_the_scene_do_not_import_it(module):
    """The G-buffer and the stages a frame runs sit below the scene (no import cycle)."""
    assert 'scene' not in _imports(module)


def test_a_result_pickles_with_its_host_copies(demo):
    import pickle
    result = demo.render(demo.default_camera(W, H))
    back = pickle.loads(pickle.dumps(result))
    np.testing.assert_array_equal(back.normals, result.normals)
    np.testing.assert_array_equal(back.object_id, result.object_id)
