"""Issue 17, defects 7-14: inputs that used to be read wrongly, crash, or give silent garbage
now give one clear VoxaoError (CLI: one line, status 2) or the right answer. Small sizes only."""
import importlib.metadata
import json
import os
import re
import warnings
import weakref

import numpy as np
import pytest
import trimesh

import voxao_cl as vx
from voxao_cl import VoxaoError
from voxao_cl.cli import main
from voxao_cl.shapes import demo_scene

from clirun import cli_error_ok, run_cli
from conftest import shared_mesh

TRI = 'v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n'
SMALL = ['--size', '16x16', '--resolution', '8']


def _cli(argv):
    """(status, stderr lines) of voxao in this process, with warnings recorded as errors."""
    with warnings.catch_warnings():
        warnings.simplefilter('error')  # a RuntimeWarning/ComplexWarning leaking is a failure
        return run_cli(argv)


def _one_line_error(status, lines, pattern):
    assert status == 2, (status, lines)
    assert cli_error_ok(status, lines, pattern), lines
    assert lines[-1].startswith('voxao: error:') and 'Traceback' not in '\n'.join(lines)


@pytest.fixture
def tri(tmp_path):
    path = tmp_path / 'tri.obj'
    path.write_text(TRI)
    return str(path)


@pytest.fixture(scope='module')
def scene(runtime):
    return vx.Scene(demo_scene(), resolution=16, device=runtime)


# -- 7: non-UTF-8 files ---------------------------------------------------------------------
def test_charset_normalizer_is_a_declared_dependency():
    requires = importlib.metadata.requires('voxao_cl') or []
    assert any(re.match(r'charset[-_]normalizer', r, re.I) for r in requires), requires


def test_latin1_obj_comment_loads(tmp_path):
    path = tmp_path / 'latin.obj'
    path.write_bytes(b'# caf\xe9 cr\xe8me\n' + TRI.encode())
    mesh = vx.load_mesh(path)
    assert mesh.faces.shape == (1, 3)


def test_truncated_binary_stl_is_one_line(tmp_path):
    full = tmp_path / 'box.stl'
    trimesh.creation.box().export(full)
    data = full.read_bytes()
    cut = tmp_path / 'cut.stl'
    cut.write_bytes(data[:len(data) // 2])
    with pytest.raises(VoxaoError, match='truncated binary STL') as info:
        vx.load_mesh(cut)
    assert '\n' not in str(info.value)
    status, lines = _cli(['render', str(cut), *SMALL, '--out', str(tmp_path / 'o.png')])
    _one_line_error(status, lines, 'truncated')
    assert vx.load_mesh(full).faces.shape == (12, 3)  # the whole file still reads


# -- 8: API shape and type misuse -----------------------------------------------------------
VERTS = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0]], float)


@pytest.mark.parametrize('vertices, faces, pattern', [
    (VERTS, [[0, 1, 3, 2]], r'faces must have shape \(F, 3\)'),          # quads
    (np.zeros((6, 2)), [[0, 1, 2]], r'vertices must have shape \(V, 3\)'),
    (np.zeros((6, 4)), [[0, 1, 2]], r'vertices must have shape \(V, 3\)'),
    (VERTS.ravel(), [[0, 1, 2]], r'vertices must have shape'),             # flat
    (VERTS, [[0, 1.5, 2]], 'whole-number'),                                # fractional index
    (VERTS, [[0, np.nan, 2]], 'whole-number'),
    (VERTS.astype(complex), [[0, 1, 2]], 'real'),
    (VERTS, [['a', 'b', 'c']], 'numeric'),
])
def test_mesh_refuses_what_it_used_to_reshape(vertices, faces, pattern):
    with pytest.raises(VoxaoError, match=pattern):
        vx.Mesh(vertices, faces)


def test_mesh_accepts_whole_float_indices():
    assert vx.Mesh(VERTS, np.array([[0.0, 1.0, 2.0]])).faces.dtype == np.int64


def test_scene_device_must_be_a_spec_not_an_int():
    with pytest.raises(VoxaoError, match='device must be a spec string'):
        vx.Scene(demo_scene(), resolution=8, device=0)


@pytest.mark.parametrize('changes, pattern', [
    (dict(rings=2.5), 'whole number'), (dict(sectors='8'), 'whole number'),
    (dict(group_size=64.0), 'whole number'), (dict(lift_vox='1'), 'number'),
    (dict(far_field=np.nan), 'finite'), (dict(skip='no'), 'True or False'),
    (dict(element_inset_vox='0.2'), 'number'), (dict(element_inset_vox=0.7), 'from 0 to 0.5'),
    (dict(element_inset_vox=-0.1), 'from 0 to 0.5'),
    (dict(face_offset_vox=0.75), 'face_offset_vox must be from 0 to 0.5'),
    (dict(face_offset_vox=-0.5), 'face_offset_vox must be from 0 to 0.5'),
    (dict(near_checker='yes'), 'near_checker must be True or False'),
    (dict(near_checker=1), 'near_checker must be True or False'),
    (dict(near_grid=5), r'near_grid must be 0, a whole number g .* rows up to 4, '
                        r'columns up to 8\), got 5'),
    (dict(near_grid=(5, 1)), 'rows up to 4'), (dict(near_grid=(1, 9)), 'columns up to 8'),
    (dict(near_grid=(2, 0)), 'near_grid must be'), (dict(near_grid=(2,)), 'near_grid must be'),
    (dict(near_grid=(2.0, 1)), 'near_grid must be'),
    (dict(rings=1, sectors=1, near_grid=(16, 16)), 'near_grid must be'),  # 256 > a uchar
    (dict(near_grid=-1), 'near_grid must be'), (dict(near_grid=True), 'near_grid must be'),
    (dict(near_grid=1.0), 'near_grid must be'),
    (dict(near_rays=2), 'near_rays=2 sets random rays per bin, which only near_grid=0'),
    (dict(far_mesh_vox=0.1), r'far_mesh_vox must be 0 \(the voxel far field\) or a cube '),
    (dict(far_mesh_vox=np.inf), 'far_mesh_vox must be'), (dict(far_mesh_vox='2'), 'far_mesh_vox'),
    (dict(far_mesh_vox=True), 'far_mesh_vox must be'),
    (dict(near_radius_vox=0.0), 'near_radius_vox must be a positive number of voxels, or None'),
    (dict(near_radius_vox='8'), 'near_radius_vox must be'),
    (dict(near_radius_vox=True), 'near_radius_vox must be'),
    (dict(near_radius_vox=np.inf), 'near_radius_vox must be'),
])
def test_settings_types_are_checked_before_the_compiler(scene, changes, pattern):
    with pytest.raises(VoxaoError, match=pattern):
        scene.with_settings(**changes)


def test_bins_and_near_grid_follow_the_method():
    """The hybrid's bins are 8 x 16 with 4 x 4 grid directions each; the voxel methods keep
    4 x 8 and have no near field; a new method brings its own unless they are given. A
    square grid may be given as one number, a pair as a list (from JSON)."""
    from voxao_cl.settings import AOSettings
    h = AOSettings(radius_world=1.0)
    assert (h.rings, h.sectors, h.near_grid, h.near_grid_cells) == (8, 16, (4, 4), (4, 4))
    assert AOSettings(1.0, near_grid=2).near_grid_cells == (2, 2)
    assert AOSettings(1.0, rings=16, sectors=16).near_grid == (2, 4)  # the default, clipped
    listed = AOSettings(1.0, near_grid=[4, 1])
    assert listed.near_grid == (4, 1) and hash(listed) == hash(AOSettings(1.0, near_grid=(4, 1)))
    b = h.replace(method='binned')
    assert (b.rings, b.sectors, b.near_grid) == (4, 8, 0)
    assert (b.replace(method='hybrid').rings, AOSettings(1.0, rings=4).sectors) == (8, 16)
    rays = AOSettings(radius_world=1.0, near_grid=0, near_rays=4)
    assert rays.near_rays == 4 and rays.near_grid == 0


def test_estimator_of_another_scene_is_refused(runtime, scene):
    other = vx.Scene(demo_scene(), resolution=12, device=runtime)
    cam = scene.default_camera(16, 16)
    with pytest.raises(VoxaoError, match='another Scene'):
        scene.render(cam, estimator=other.estimator)
    with pytest.raises(VoxaoError, match='with_settings'):
        scene.render(cam, estimator=object())
    with pytest.raises(VoxaoError, match='needs a Camera'):
        scene.render('front')
    same = scene.render(cam, estimator=scene.with_settings(method='formfactor'))
    assert same.stats['method'] == 'formfactor'


def test_released_storage_is_an_error_not_a_crash(runtime):
    scene = vx.Scene(demo_scene(), resolution=8, device=runtime)
    cam = scene.default_camera(16, 16)
    scene.render(cam)
    scene.volume.storage.release()
    with pytest.raises(VoxaoError, match='released'):
        scene.render(cam)


# -- 9: shade_depth buffers -----------------------------------------------------------------
@pytest.fixture(scope='module')
def buffers(scene, runtime):
    from voxao_cl.camera import depth_from_view_z
    cam = scene.default_camera(24, 20)
    gb = vx.render_gbuffer(scene.bvh, cam, runtime=runtime)
    near, far = cam.near_far_for_bounds(scene.mesh.bounds)
    z = (gb.pos_world - cam.eye) @ cam.basis()[2]
    window = np.where(gb.mask, depth_from_view_z(z, 'window', near, far), 1.0)
    reverse = np.where(gb.mask, depth_from_view_z(z, 'reverse', near, far), 0.0)
    linear = np.where(gb.mask, z, np.nan)
    return dict(cam=cam, gb=gb, near=near, far=far, window=window.astype(np.float32),
                reverse=reverse.astype(np.float32), linear=linear.astype(np.float32),
                truth=scene.render(cam).visibility)


@pytest.mark.parametrize('label, pattern', [
    ('negative linear', 'negative linear depth.*pass -depth'),
    ('window above 1', r'must lie in \[0, 1\]'),
    ('window below 0', r'must lie in \[0, 1\]'),
    ('uint8', 'float32/float64'),
    ('reverse passed as window', 'kind="reverse"'),
    ('window passed as reverse', 'kind="window"'),
    ('window all background', 'no foreground pixel.*reverse'),
    ('linear all background', 'no foreground pixel.*positive'),
    ('wrong near/far', 'near/far'),
    ('normals 2D', r'normals have shape \(20, 24\)'),
    ('normals transposed', r'normals have shape \(24, 20, 3\)'),
])
def test_shade_depth_refuses_unusable_buffers(scene, buffers, label, pattern):
    b = buffers
    cam, near, far = b['cam'], b['near'], b['far']
    calls = {
        'negative linear': lambda: scene.shade_depth(cam, -b['linear'], 'linear'),
        'window above 1': lambda: scene.shade_depth(cam, b['window'] * 2, 'window', near, far),
        'window below 0': lambda: scene.shade_depth(cam, b['window'] - 0.9, 'window', near, far),
        'uint8': lambda: scene.shade_depth(cam, (b['window'] * 255).astype(np.uint8), 'window',
                                           near, far),
        'reverse passed as window': lambda: scene.shade_depth(cam, b['reverse'], 'window',
                                                              near, far),
        'window passed as reverse': lambda: scene.shade_depth(cam, b['window'], 'reverse',
                                                              near, far),
        'window all background': lambda: scene.shade_depth(cam, np.ones((20, 24), np.float32),
                                                           'window', near, far),
        'linear all background': lambda: scene.shade_depth(
            cam, np.full((20, 24), np.nan, np.float32), 'linear'),
        'wrong near/far': lambda: scene.shade_depth(cam, b['window'], 'window', near * 50,
                                                    far * 50),
        'normals 2D': lambda: scene.shade_depth(cam, b['window'], 'window', near, far,
                                                normals=np.zeros((20, 24))),
        'normals transposed': lambda: scene.shade_depth(
            cam, b['window'], 'window', near, far, normals=np.zeros((24, 20, 3))),
    }
    with pytest.raises(VoxaoError, match=pattern) as info:
        calls[label]()
    assert '\n' not in str(info.value)


def test_shade_depth_flips_normals_facing_away(scene, buffers):
    b = buffers
    args = (b['cam'], b['window'], 'window', b['near'], b['far'])
    given = scene.shade_depth(*args, normals=b['gb'].normal_world).visibility
    flipped = scene.shade_depth(*args, normals=-b['gb'].normal_world).visibility
    mask = np.isfinite(given)
    assert mask.sum() > 50 and np.array_equal(mask, np.isfinite(flipped))
    assert np.nanmax(np.abs(flipped - given)) < 1e-5
    assert np.nanmax(np.abs(given - b['truth'])) < 1e-3   # the same answer as render()


# -- 10: extreme numbers --------------------------------------------------------------------
def test_huge_radius_is_clamped_not_overflowed(runtime):
    mesh = demo_scene()
    base = vx.Scene(mesh, resolution=16, device=runtime)
    cam = base.default_camera(24, 24)
    h = base.grid.voxel_size
    ref = vx.Scene(mesh, resolution=16, radius=100 * h, device=runtime).render(cam).visibility
    for radius_vox in (1e8, 3e9, 1e15):
        scene = vx.Scene(mesh, resolution=16, radius=radius_vox * h, device=runtime)
        v = scene.render(cam).visibility
        assert np.nanmax(np.abs(v - ref)) < 1e-5, radius_vox
        assert scene.estimator.radius_clamped


@pytest.mark.parametrize('scale', [1e14, 1e-14, 1e300])
def test_meshes_outside_the_supported_size_are_refused(scale):
    mesh = demo_scene()
    with pytest.raises(VoxaoError, match='rescale it'):
        vx.Mesh(mesh.vertices * scale, mesh.faces)


@pytest.mark.parametrize('scale', [1e9, 1e-9])
def test_large_and_small_meshes_inside_the_range_render_the_same(runtime, scale):
    mesh = demo_scene()
    ref = vx.Scene(mesh, resolution=16, device=runtime)
    scaled = vx.Scene(vx.Mesh(mesh.vertices * scale, mesh.faces), resolution=16,
                      device=runtime)
    a = ref.render(ref.default_camera(24, 24)).visibility
    b = scaled.render(scaled.default_camera(24, 24)).visibility
    assert np.array_equal(np.isfinite(a), np.isfinite(b)) and np.isfinite(a).sum() > 100
    assert np.nanmax(np.abs(a - b)) < 1e-3


def test_orbit_frames_are_streamed_not_kept(runtime, tmp_path, monkeypatch):
    """At every GIF frame at most the first and the current AOResult are alive."""
    from voxao_cl import images
    from voxao_cl.scene import Scene
    alive, most = [], [0]
    real_render, real_append = Scene.render, images.GifStream.append

    def render(self, *args, **kwargs):
        result = real_render(self, *args, **kwargs)
        alive.append(weakref.ref(result))
        return result

    def append(self, frame):
        import gc
        gc.collect()
        most[0] = max(most[0], sum(r() is not None for r in alive))
        return real_append(self, frame)
    monkeypatch.setattr(Scene, 'render', render)
    monkeypatch.setattr(images.GifStream, 'append', append)
    gif = tmp_path / 'o.gif'
    assert main(['render', '--size', '16x16', '--resolution', '8', '--orbit', '6', '--anim',
                 str(gif), '--out', str(tmp_path / 'o.png'), '--device', runtime.name]) == 0
    assert len(alive) == 6 and most[0] <= 2
    import imageio.v3 as iio
    frames = iio.imread(gif, index=None)
    assert frames.shape[0] == 6 and frames.shape[1:3] == (16, 16)


def test_gif_stream_is_lossless(tmp_path):
    from voxao_cl.images import save_animation, to_gray
    import imageio.v3 as iio
    rng = np.random.default_rng(1)
    frames = [rng.random((9, 13)).astype(np.float32) for _ in range(4)]
    frames[2][2:4] = np.nan
    save_animation(tmp_path / 'a.gif', iter(frames), fps=20)
    back = iio.imread(tmp_path / 'a.gif', index=None)
    back = back if back.ndim == 3 else back[..., 0]
    assert all(np.array_equal(back[i], to_gray(f)) for i, f in enumerate(frames))
    assert iio.immeta(tmp_path / 'a.gif', index=None)['duration'] == 50


# -- 11: bench ------------------------------------------------------------------------------
def _bench_rows():
    rows = []
    for method, t, err in (('binned', 5.0, 0.02), ('raytrace', 50.0, 0.03)):
        rows.append(dict(mesh='demo', method=method, config='c', radius_frac=0.1, view=0,
                         time_ms=t, rmse=err, bias=0.0, ssim=0.9, frame_ms=t, width=8,
                         height=8, device='d', mem_bytes_est=1.0, mlookups_per_s=1.0,
                         ref_mean_se=0.01))
    return rows


def test_bench_without_matplotlib_writes_every_table(tmp_path, monkeypatch, capsys):
    from voxao_cl import bench
    monkeypatch.setattr(bench, 'figures_available', lambda: False)
    monkeypatch.setattr(bench, 'run_sweep', lambda *a, **k: _bench_rows())
    out = tmp_path / 'b'
    assert main(['bench', '--quick', '--out', str(out)]) == 0
    text = capsys.readouterr().out
    assert text.index('will be skipped') < text.index('configurations')  # said up front
    assert 'skipped the figures bench_pareto.png, bench_scaling.png' in text
    for name in ('results.json', 'results.csv', 'results.md'):
        assert (out / name).stat().st_size > 0
    assert not (out / 'bench_pareto.png').exists()


def test_bench_summary_never_prints_nan_speedup(tmp_path, monkeypatch, capsys):
    from voxao_cl import bench
    rows = [r for r in _bench_rows() if r['method'] != 'raytrace']   # nothing to compare with
    monkeypatch.setattr(bench, 'run_sweep', lambda *a, **k: rows)
    assert main(['bench', '--quick', '--no-figures', '--out', str(tmp_path)]) == 0
    text = capsys.readouterr().out
    assert 'nan' not in text.lower() and 'no ray-traced curve' in text
    assert 'nanx' not in (tmp_path / 'results.md').read_text()


def test_bench_damaged_cache_entry_is_recomputed(tmp_path, runtime):
    from voxao_cl import refcache
    from voxao_cl.bvh import BVH
    mesh = demo_scene()
    cam = vx.Camera.default_for_bounds(mesh.bounds, 12, 10)
    bvh = BVH(mesh)
    gb = vx.render_gbuffer(bvh, cam, runtime=runtime)
    args = (str(tmp_path), mesh.name, refcache.mesh_hash(mesh), bvh, cam, 0.3, gb)
    log = []
    V, se, info = refcache.cached_reference(*args, ref_samples=16, ref_se=None, runtime=runtime,
                                         log=log.append)
    path = refcache.reference_path(str(tmp_path), mesh.name, refcache.mesh_hash(mesh), cam, 0.3)
    data = open(path, 'rb').read()
    for damaged in (data[:len(data) // 2], b'', b'PK\x03\x04garbage'):
        with open(path, 'wb') as fh:
            fh.write(damaged)
        V2, _, info2 = refcache.cached_reference(*args, ref_samples=16, ref_se=None,
                                              runtime=runtime, log=log.append)
        assert info2['ref_cached'] is False and np.array_equal(V, V2, equal_nan=True)
        assert any('damaged' in line and os.path.basename(path) in line for line in log)
    assert refcache.cached_reference(*args, ref_samples=16, ref_se=None, runtime=runtime,
                                  log=log.append)[2]['ref_cached'] is True


# -- 12: compare ----------------------------------------------------------------------------
@pytest.fixture
def images(tmp_path):
    rng = np.random.default_rng(0)
    ref = rng.random((16, 16)).astype(np.float32)
    ref[:4] = np.nan
    disjoint = np.full((16, 16), np.nan, np.float32)
    disjoint[:4] = 0.5
    files = dict(ref=ref, same=ref.copy(), disjoint=disjoint,
                 u8=np.nan_to_num(ref * 255).astype(np.uint8), bg0=np.nan_to_num(ref),
                 negse=-0.01 * np.nan_to_num(ref), cplx=ref.astype(np.complex64))
    paths = {}
    for name, arr in files.items():
        paths[name] = str(tmp_path / f'{name}.npy')
        np.save(paths[name], arr)
    huge = tmp_path / 'huge.npy'   # a header announcing 8 TB, and 64 bytes of data
    with open(huge, 'wb') as fh:
        np.lib.format.write_array_header_1_0(fh, {'descr': '<f8', 'fortran_order': False,
                                                  'shape': (10 ** 6, 10 ** 6)})
        fh.write(b'\0' * 64)
    paths['huge'] = str(huge)
    return paths


@pytest.mark.parametrize('args, pattern', [
    (['disjoint', 'ref'], 'share no foreground'),
    (['u8', 'ref'], '8-bit image'),
    (['bg0', 'ref'], 'no NaN background'),
    (['ref', 'bg0'], 'no NaN background'),
    (['same', 'ref', '--ref-se', 'negse'], 'negative'),
    (['cplx', 'ref'], 'real-valued'),
    (['huge', 'ref'], 'not a readable .npy'),
])
def test_cli_compare_refuses_unusable_images(images, args, pattern, tmp_path):
    argv = ['compare'] + [images.get(a, a) for a in args]
    status, lines = _cli(argv)
    _one_line_error(status, lines, pattern)
    assert 'device memory' not in lines[-1]


def test_cli_compare_prints_valid_json_for_identical_images(images, capsys):
    assert main(['compare', images['same'], images['ref']]) == 0
    line = capsys.readouterr().out.strip()
    metrics = json.loads(line, parse_constant=lambda c: pytest.fail(f'{c} is not JSON'))
    assert metrics['psnr'] is None and metrics['rmse'] == 0.0 and metrics['pixels'] == 192


def test_api_compare_refuses_no_overlap_unless_asked():
    a = np.full((8, 8), np.nan)
    a[0] = 0.5
    b = np.full((8, 8), np.nan)
    b[1] = 0.5
    with pytest.raises(VoxaoError, match='share no foreground'):
        vx.compare(a, b)
    assert np.isnan(vx.metrics.compare(a, b, require_overlap=False)['rmse'])


# -- 13: binvox -----------------------------------------------------------------------------
def test_binvox_of_a_non_cubic_grid_is_placed_right_by_trimesh(runtime, tmp_path):
    mesh = vx.load_mesh(shared_mesh('cow.obj'))
    grid = vx.voxelize(mesh, 48, solid=False, runtime=runtime)
    assert len(set(grid.dims)) == 3
    path = tmp_path / 'cow.binvox'
    grid.save_binvox(path)
    loaded = trimesh.load(path)
    transform = np.asarray(loaded.transform)
    scales = np.linalg.norm(transform[:3, :3], axis=0)
    assert np.allclose(scales, scales[0])          # one voxel size for all axes
    points, _ = trimesh.sample.sample_surface(mesh.to_trimesh(), 5000, seed=0)
    idx = loaded.points_to_indices(points)
    ok = np.all((idx >= 0) & (idx < np.array(loaded.shape)), axis=1)
    filled = np.zeros(len(points), bool)
    filled[ok] = np.asarray(loaded.matrix)[tuple(idx[ok].T)]
    # trimesh spaces centres scale / (dim - 1) apart (the spec: scale / dim), so about a
    # voxel drifts across the grid; a per-axis scale put 8.5% of the bunny's samples in place
    assert filled.mean() > 0.8, filled.mean()
    assert grid.occupied(points).mean() == 1.0
    back = vx.VoxelGrid.load_binvox(path, solid=False)
    assert back.occupied(points).mean() == 1.0


def test_binvox_reads_non_cubic_files(tmp_path):
    # dim 3 2 1: one voxel at x=2, y=1, z=0; index = x*(nz*ny) + z*ny + y = 2*2 + 0 + 1 = 5
    path = tmp_path / 'old.binvox'
    path.write_bytes(b'#binvox 1\ndim 3 2 1\ntranslate 0 0 0\nscale 3\ndata\n'
                     + bytes([0, 5, 1, 1]))
    g = vx.VoxelGrid.load_binvox(path)
    assert g.dims == (3, 2, 1) and g.count == 1 and g.occupancy[0, 1, 2] == 1
    np.testing.assert_allclose(g.centers_world(), [[2.5, 1.5, 0.5]])


# -- 14: messages ---------------------------------------------------------------------------
def test_version(capsys):
    with pytest.raises(SystemExit) as info:
        main(['--version'])
    assert info.value.code == 0 and capsys.readouterr().out.strip() == f'voxao {vx.__version__}'


@pytest.mark.parametrize('ext, magic', [('.jpg', b'\xff\xd8'), ('.jpeg', b'\xff\xd8'),
                                        ('.tif', b'II'), ('.bmp', b'BM'),
                                        ('.png', b'\x89PNG')])
def test_out_extension_names_the_format(runtime, tri, tmp_path, ext, magic):
    out = tmp_path / f'pic{ext}'
    assert main(['render', tri, *SMALL, '--out', str(out), '--device', runtime.name]) == 0
    assert out.read_bytes()[:len(magic)] == magic


@pytest.mark.parametrize('argv, pattern', [
    (['--out', 'pic.xyz'], 'unknown image extension'),
    (['--out', 'pic.jpg', '--png-bits', '16'], '16-bit'),
    (['--composite', 'c.gif'], 'unknown image extension'),
])
def test_unknown_image_extension_is_refused_before_work(tri, tmp_path, argv, pattern,
                                                        monkeypatch):
    from voxao_cl import mesh as mesh_mod
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(mesh_mod, 'load_mesh',
                        lambda *a: pytest.fail('the mesh was loaded before the check'))
    status, lines = _cli(['render', tri, *SMALL, *argv])
    _one_line_error(status, lines, pattern)
    assert not [p for p in os.listdir(tmp_path) if p.startswith(('pic', 'c.'))]


def test_memory_error_is_not_blamed_on_the_device():
    from voxao_cl.cli import _describe
    message, status = _describe(MemoryError('Unable to allocate 7 TiB'))
    assert 'host memory' in message and 'device' not in message.split(';')[0] and status == 2
    message, status = _describe(RuntimeError('clEnqueue: MEM_OBJECT_ALLOCATION_FAILURE'))
    assert 'device memory' in message and status == 2
    assert _describe(KeyError('x'))[1] == 1


@pytest.mark.parametrize('argv, pattern', [
    (['voxelize', '{tri}', '--resolution', '8', '--margin', '1e300', '--out', 'v.binvox'],
     'smaller --margin'),
    (['render', '{tri}', *SMALL, '--eye', '1e300,1e300,1e300', '--out', 'o.png'],
     'too far from the origin'),
    (['render', '{tiny_far}', *SMALL, '--out', 'o.png'], 'default view cannot be placed'),
    (['render', '{tri}', *SMALL, '--far-field', '1e300', '--out', 'o.png'], 'at most'),
    (['voxelize', '{tri}', '--resolution', '8', '--out', 'v.xyz'], r'\.binvox'),
])
def test_no_warning_leaks_and_the_right_thing_is_blamed(tmp_path, tri, monkeypatch, argv,
                                                        pattern):
    monkeypatch.chdir(tmp_path)
    tiny_far = tmp_path / 'tiny_far.obj'
    tiny_far.write_text('v 1e5 0 0\nv 100000.00000001 0 0\nv 1e5 1e-8 0\nf 1 2 3\n')
    argv = [a.format(tri=tri, tiny_far=tiny_far) for a in argv]
    status, lines = _cli(argv)
    _one_line_error(status, lines, pattern)
    assert 'up vector' not in lines[-1]
    if '--eye' not in argv:  # only a camera the user gave may be blamed
        assert 'camera eye' not in lines[-1]


def test_reference_radius_beyond_float32_is_every_hit(runtime, tmp_path):
    """No overflow warning; an infinite-for-float32 radius counts every hit, like 1e30."""
    out = {}
    for radius in ('1e300', '1e30'):
        npy = tmp_path / f'r{radius}.npy'
        status, lines = _cli(['reference', '--size', '12x12', '--samples', '16',
                              '--radius', radius, '--npy', str(npy), '--no-progress',
                              '--device', runtime.name])
        assert status == 0, lines
        out[radius] = np.load(npy)
    assert np.array_equal(out['1e300'], out['1e30'], equal_nan=True)
    assert np.nanmin(out['1e30']) < 0.9   # the demo scene occludes itself
