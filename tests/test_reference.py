"""Reference AO (Monte Carlo ray tracing), error metrics and the reference/compare CLI.

Scenes with known answers: sphere over plane (closed form), flat plane and lone sphere
(V = 1), an inner corner with finite walls (numerical quadrature below), two thin sheets
seen from both sides (closed form 1 - (h/R)^2), and the device any-hit against Embree.
"""
import json
import sys

import numpy as np
import pytest

from conftest import shared_mesh
from voxao_cl import Camera, VoxaoError, metrics
from voxao_cl import shapes
from voxao_cl.bvh import BVH, Tracer
from voxao_cl.cli import main
from voxao_cl.mesh import Mesh, load_mesh
from voxao_cl.reference import (bernoulli_se, reference_ao, reference_points,
                                sample_directions)


# -- scene helpers -------------------------------------------------------------------------
def rectangle(corner, e1, e2):
    """Two triangles spanning corner + [0,1] e1 + [0,1] e2 (zero thickness)."""
    c, e1, e2 = (np.asarray(v, float) for v in (corner, e1, e2))
    v = np.array([c, c + e1, c + e1 + e2, c + e2])
    return v, np.array([[0, 1, 2], [0, 2, 3]])


def merge(parts, name):
    verts, faces, off = [], [], 0
    for v, f in parts:
        verts.append(v)
        faces.append(f + off)
        off += len(v)
    return Mesh(np.concatenate(verts), np.concatenate(faces), name=name)


CORNER_L, CORNER_H = 1.5, 0.6


def corner_mesh():
    """Floor y = 0 over [0, L]^2 (x, z) and two walls of height H in x = 0 and z = 0."""
    L, H = CORNER_L, CORNER_H
    return merge([rectangle((0, 0, 0), (L, 0, 0), (0, 0, L)),
                  rectangle((0, 0, 0), (0, H, 0), (0, 0, L)),
                  rectangle((0, 0, 0), (L, 0, 0), (0, H, 0))], 'corner')


def corner_visibility_quadrature(a, b, radius, n=1200):
    """V at floor point (a, 0, b) of :func:`corner_mesh` (normal +y) by midpoint quadrature
    of the cosine-weighted hemisphere: u1, u2 on an n x n grid, w = (sqrt(u1) cos 2 pi u2,
    sqrt(1 - u1), sqrt(u1) sin 2 pi u2) has density cos(theta) / pi, and each direction is
    tested exactly against the two wall rectangles (hit closer than the radius)."""
    L, H = CORNER_L, CORNER_H
    u = (np.arange(n) + 0.5) / n
    u1, u2 = np.meshgrid(u, u, indexing='ij')
    r = np.sqrt(u1)
    wx, wy, wz = r * np.cos(2 * np.pi * u2), np.sqrt(1 - u1), r * np.sin(2 * np.pi * u2)
    with np.errstate(divide='ignore', invalid='ignore'):
        ta = np.where(wx < 0, -a / wx, np.inf)              # wall x = 0
        hit_a = (ta < radius) & (ta * wy <= H) & (b + ta * wz >= 0) & (b + ta * wz <= L)
        tb = np.where(wz < 0, -b / wz, np.inf)              # wall z = 0
        hit_b = (tb < radius) & (tb * wy <= H) & (a + tb * wx >= 0) & (a + tb * wx <= L)
    return 1.0 - float((hit_a | hit_b).mean())


def se_ratio(vis, exact, se):
    """Mean |error| / SE over the entries with SE > 0, and the max |error| where SE == 0."""
    vis, exact, se = (np.asarray(x, np.float64).ravel() for x in (vis, exact, se))
    pos = se > 0
    ratio = float(np.mean(np.abs(vis[pos] - exact[pos]) / se[pos])) if pos.any() else 0.0
    zero_err = float(np.max(np.abs(vis[~pos] - exact[~pos]))) if (~pos).any() else 0.0
    return ratio, zero_err


# -- sampler ---------------------------------------------------------------------------------
def test_sampler_is_cosine_weighted(runtime):
    n = np.array([0.3, -0.5, 0.8])
    n /= np.linalg.norm(n)
    d = sample_directions(n, 4096, key=7, seed=3, runtime=runtime).astype(np.float64)
    assert np.allclose(np.linalg.norm(d, axis=1), 1.0, atol=1e-5)
    cos = d @ n
    assert (cos >= 0).all()
    # cosine-weighted: E[cos] = 2/3, E[cos^2] = 1/2, the tangential mean is zero
    assert abs(cos.mean() - 2 / 3) < 0.01
    assert abs((cos ** 2).mean() - 0.5) < 0.01
    assert np.linalg.norm((d - cos[:, None] * n).mean(0)) < 0.02
    # other keys/seeds: other rotations
    d2 = sample_directions(n, 16, key=8, seed=3, runtime=runtime)
    assert not np.allclose(d[:16], d2)


# -- closed forms ----------------------------------------------------------------------------
def test_sphere_over_plane_closed_form(runtime):
    a, h = 0.3, 0.6
    mesh = shapes.sphere_over_plane(a=a, h=h, half_size=3.0, subdivisions=5)
    bvh = BVH(mesh)
    cam = Camera(eye=(0.9, 2.4, 1.6), target=(0.2, 0.0, 0.1), fov_deg=50, width=40, height=40)
    res = reference_ao(bvh, cam, radius=20.0, samples=256, runtime=runtime, progress=False)
    from voxao_cl.gbuffer import render_gbuffer
    gb = render_gbuffer(bvh, cam, runtime)
    pos = gb.pos_world
    plane = gb.mask & (np.abs(pos[..., 1]) < 1e-5) & (gb.normal_world[..., 1] > 0.999)
    assert plane.sum() > 500
    d = np.hypot(pos[..., 0], pos[..., 2])[plane]
    exact = shapes.sphere_over_plane_visibility(d, a=a, h=h)
    ratio, zero_err = se_ratio(res.visibility[plane], exact, res.std_error[plane])
    assert ratio < 3.0, ratio
    assert zero_err < 0.02
    assert np.mean(np.abs(res.visibility[plane] - exact)) < 0.01
    assert np.isnan(res.visibility[~gb.mask]).all() and np.isnan(res.std_error[~gb.mask]).all()
    assert res.visibility.dtype == np.float32 and res.visibility.shape == (40, 40)
    assert res.samples == 256 and res.stats['rays'] == 256 * gb.foreground_count


def test_sphere_over_plane_points_many_samples(runtime):
    bvh = BVH(shapes.sphere_over_plane())
    d = np.linspace(0.0, 1.2, 7)
    pts = np.stack([d * 0.6, np.zeros_like(d), d * 0.8], 1)
    res = reference_points(bvh, pts, np.tile([0.0, 1.0, 0.0], (len(d), 1)), radius=20.0,
                           samples=4096, runtime=runtime)
    exact = shapes.sphere_over_plane_visibility(d)
    ratio, _ = se_ratio(res.visibility, exact, res.std_error)
    assert ratio < 3.0
    assert np.all(np.abs(res.visibility - exact) < 4 * res.std_error + 1e-3)


@pytest.mark.parametrize('scene', ['plane', 'sphere'])
def test_unoccluded_scenes_are_white(runtime, scene):
    mesh = shapes.plane(1.0) if scene == 'plane' else shapes.sphere(1.0, subdivisions=3)
    cam = Camera.default_for_bounds(mesh.bounds, 32, 32)
    res = reference_ao(mesh, cam, samples=64, runtime=runtime, progress=False)
    fg = np.isfinite(res.visibility)
    assert fg.sum() > 100
    assert (res.visibility[fg] == 1.0).all() and (res.hits[fg] == 0).all()
    assert (res.std_error[fg] == 0.0).all()


def test_inner_corner_against_quadrature(runtime):
    bvh = BVH(corner_mesh())
    radius = 1.0
    ab = np.array([[0.1, 0.1], [0.3, 0.05], [0.5, 0.5], [0.2, 0.8], [0.05, 1.2], [1.1, 1.0]])
    pts = np.stack([ab[:, 0], np.zeros(len(ab)), ab[:, 1]], 1)
    res = reference_points(bvh, pts, np.tile([0.0, 1.0, 0.0], (len(ab), 1)), radius=radius,
                           samples=2048, runtime=runtime)
    exact = np.array([corner_visibility_quadrature(a, b, radius) for a, b in ab])
    assert exact.min() < 0.6 and exact.max() > 0.95   # the points span the interesting range
    ratio, _ = se_ratio(res.visibility, exact, res.std_error)
    assert ratio < 3.0, (res.visibility, exact)
    assert np.all(np.abs(res.visibility - exact) < 4 * res.std_error + 3e-3)


def test_thin_sheets_both_sides(runtime):
    """Two zero-thickness sheets y = 0 and y = h (same winding). Between them, each side
    facing the other sees an infinite ceiling: V = (h / R)^2 for R > h; outside, V = 1."""
    half, h, radius = 3.0, 0.4, 1.0
    mesh = merge([rectangle((-half, 0, -half), (2 * half, 0, 0), (0, 0, 2 * half)),
                  rectangle((-half, h, -half), (2 * half, 0, 0), (0, 0, 2 * half))], 'sheets')
    pts = np.array([[0.1, 0, 0.2], [0.1, h, 0.2], [-0.5, 0, 0.7], [-0.5, h, 0.7]])
    up, down = [0.0, 1.0, 0.0], [0.0, -1.0, 0.0]
    inner = reference_points(mesh, pts, [up, down, up, down], radius=radius, samples=1024,
                             runtime=runtime)
    outer = reference_points(mesh, pts, [down, up, down, up], radius=radius, samples=256,
                             runtime=runtime)
    exact = (h / radius) ** 2
    ratio, _ = se_ratio(inner.visibility, np.full(4, exact), inner.std_error)
    assert ratio < 3.0 and np.all(np.abs(inner.visibility - exact) < 0.05)
    assert (outer.visibility == 1.0).all()


def test_single_sheet_seen_from_both_sides(runtime):
    """The normal flips to face the camera: from below, a ball above the sheet is hidden."""
    sheet = rectangle((-2, 0, -2), (4, 0, 0), (0, 0, 4))
    ball = shapes.sphere(0.3, subdivisions=3, centre=(0.0, 0.5, 0.0))
    mesh = merge([sheet, (ball.vertices, ball.faces)], 'sheet_ball')
    above = Camera(eye=(0.0, 3.0, 0.01), target=(0, 0, 0), fov_deg=30, width=24, height=24)
    below = Camera(eye=(0.0, -3.0, 0.01), target=(0, 0, 0), fov_deg=30, width=24, height=24)
    r_above = reference_ao(mesh, above, radius=5.0, samples=128, runtime=runtime)
    r_below = reference_ao(mesh, below, radius=5.0, samples=64, runtime=runtime)
    fg = np.isfinite(r_below.visibility)
    assert fg.all() and (r_below.visibility == 1.0).all()
    assert np.nanmin(r_above.visibility) < 0.9


# -- determinism and progressive runs ----------------------------------------------------------
def test_deterministic_and_batch_independent(runtime):
    bvh = BVH(shapes.sphere_over_plane(subdivisions=3))
    cam = Camera(eye=(0.9, 2.4, 1.6), target=(0.2, 0.0, 0.1), fov_deg=50, width=24, height=24)
    a = reference_ao(bvh, cam, radius=1.0, samples=100, seed=5, runtime=runtime)
    b = reference_ao(bvh, cam, radius=1.0, samples=100, seed=5, runtime=runtime,
                     batch_rays=997)
    c = reference_ao(bvh, cam, radius=1.0, samples=100, seed=6, runtime=runtime)
    assert np.array_equal(a.hits, b.hits)
    assert a.visibility.tobytes() == b.visibility.tobytes()
    assert not np.array_equal(a.hits, c.hits)
    assert a.stats['rays'] == b.stats['rays']


def test_progressive_target_se_stops_early(runtime):
    bvh = BVH(shapes.sphere_over_plane(subdivisions=3))
    cam = Camera(eye=(0.9, 2.4, 1.6), target=(0.2, 0.0, 0.1), fov_deg=50, width=24, height=24)
    res = reference_ao(bvh, cam, radius=1.0, samples=8192, target_se=0.01, runtime=runtime)
    assert res.stats['stopped'] == 'target'
    assert res.samples < 8192 and res.stats['passes'] >= 2
    assert np.nanmean(res.std_error) <= 0.01
    # the progressive result equals a one-shot run of the same sample count
    one = reference_ao(bvh, cam, radius=1.0, samples=res.samples, runtime=runtime)
    assert np.array_equal(one.hits, res.hits)
    # max-SE criterion needs at least as many samples
    mx = reference_ao(bvh, cam, radius=1.0, samples=8192, target_se=0.04, se_of='max',
                      runtime=runtime)
    assert np.nanmax(mx.std_error) <= 0.04 or mx.samples == 8192


def test_bad_arguments(runtime):
    mesh = shapes.plane()
    with pytest.raises(VoxaoError):
        reference_points(mesh, [[0, 0, 0]], [[0, 1, 0], [0, 1, 0]], radius=1.0)
    with pytest.raises(VoxaoError):
        reference_points(mesh, [[0, 0, 0]], [[0, 1, 0]], radius=-1.0, runtime=runtime)
    with pytest.raises(VoxaoError):
        reference_points(mesh, [[0, 0, 0]], [[0, 1, 0]], samples=0)
    with pytest.raises(VoxaoError):
        reference_points(mesh, [[0, 0, 0]], [[0, 1, 0]], target_se=2.0)


def test_bernoulli_se():
    se = bernoulli_se(np.array([0, 50, 100, -1]), 100)
    assert se[0] == 0 and se[2] == 0 and abs(se[1] - 0.05) < 1e-12 and np.isnan(se[3])


# -- the tracer against Embree -----------------------------------------------------------------
def test_any_hit_matches_embree(runtime):
    pytest.importorskip('embreex')
    ray_pyembree = pytest.importorskip('trimesh.ray.ray_pyembree')
    import trimesh
    mesh = load_mesh(shared_mesh('stanford-bunny.obj'))
    tm = trimesh.Trimesh(mesh.vertices, mesh.faces, process=False)
    rng = np.random.default_rng(11)
    n = 20000
    pts, face = trimesh.sample.sample_surface(tm, n, seed=11)
    nrm = tm.face_normals[face] * np.where(rng.random(n) < 0.5, 1.0, -1.0)[:, None]
    # cosine-weighted directions around the (random-sided) face normals
    u1, u2 = rng.random(n), rng.random(n)
    t = np.cross(nrm, np.where(np.abs(nrm[:, :1]) > 0.9, [[0, 1, 0]], [[1, 0, 0]]))
    t /= np.linalg.norm(t, axis=1, keepdims=True)
    b = np.cross(nrm, t)
    r = np.sqrt(u1)
    d = (t * (r * np.cos(2 * np.pi * u2))[:, None] + b * (r * np.sin(2 * np.pi * u2))[:, None]
         + nrm * np.sqrt(1 - u1)[:, None])
    diag = mesh.diagonal
    radius = 0.1 * diag
    org = pts + nrm * 1e-5 * diag
    ours = Tracer(BVH(mesh), runtime).any_hit(org, d, tmax=radius)
    tri, ray, loc = ray_pyembree.RayMeshIntersector(tm).intersects_id(
        org, d, multiple_hits=False, return_locations=True)
    theirs = np.zeros(n, bool)
    theirs[ray] = np.linalg.norm(loc - org[ray], axis=1) < radius
    assert 0.02 < theirs.mean() < 0.98          # a meaningful mix of hits and misses
    assert (ours != theirs).mean() < 2e-3, (ours != theirs).sum()


# -- metrics -------------------------------------------------------------------------------------
def test_metrics_known_values():
    ref = np.array([[0.5, 0.5, np.nan], [1.0, 0.0, 0.2]])
    test = np.array([[0.6, 0.3, 0.4], [1.0, np.nan, 0.2]])
    # common foreground: (0,0) +0.1, (0,1) -0.2, (1,0) 0, (1,2) 0
    m = metrics.compare(test, ref)
    assert m['pixels'] == 4
    assert np.isclose(m['rmse'], np.sqrt((0.01 + 0.04) / 4))
    assert np.isclose(m['mae'], 0.3 / 4)
    assert np.isclose(m['bias'], -0.1 / 4)
    assert np.isclose(m['max_abs'], 0.2)
    assert np.isclose(m['psnr'], 10 * np.log10(1 / ((0.01 + 0.04) / 4)))
    assert np.isclose(m['mask_mismatch'], 2 / 6)
    assert np.isnan(m['ssim'])                           # smaller than the 7x7 window
    se = np.array([[0.1, 0.1, np.nan], [0.0, 0.3, 0.1]])
    m = metrics.compare(test, ref, se)
    assert np.isclose(m['noise_floor'], np.sqrt((0.01 + 0.01 + 0 + 0.01) / 4))
    assert np.isclose(m['rmse_corrected'], np.sqrt(max(0, m['rmse'] ** 2 - m['noise_floor'] ** 2)))


def test_metrics_identity_and_ssim():
    rng = np.random.default_rng(0)
    ref = rng.random((32, 32))
    ref[:5] = np.nan
    m = metrics.compare(ref, ref)
    assert m['rmse'] == 0 and m['psnr'] == float('inf') and np.isclose(m['ssim'], 1.0)
    assert m['mask_mismatch'] == 0
    white = np.where(np.isfinite(ref), 1.0, np.nan)
    s = metrics.ssim(white, ref)
    assert s < 0.5
    with pytest.raises(VoxaoError):
        metrics.compare(ref, ref[:4])
    with pytest.raises(VoxaoError):
        metrics.compare(np.zeros(4), np.zeros(4))


def test_metrics_module_does_not_import_pyopencl():
    import voxao_cl.metrics as mod
    source = open(mod.__file__).read()
    assert 'pyopencl' not in source and 'import cl' not in source


# -- CLI -------------------------------------------------------------------------------------------
@pytest.fixture(scope='module')
def scene_obj(tmp_path_factory):
    import trimesh
    mesh = shapes.sphere_over_plane(subdivisions=3)
    path = tmp_path_factory.mktemp('scene') / 'sop.obj'
    trimesh.Trimesh(mesh.vertices, mesh.faces, process=False).export(path)
    return str(path)


def test_cli_reference_and_compare(runtime, tmp_path, scene_obj, capsys):
    ref, se, png = tmp_path / 'ref.npy', tmp_path / 'se.npy', tmp_path / 'ref.png'
    js = tmp_path / 'ref.json'
    dev = ['--device', runtime.name]
    rc = main(['reference', scene_obj, '--size', '24x20', '--samples', '64', '--npy', str(ref),
               '--se-npy', str(se), '--out', str(png), '--json', str(js), '--no-progress',
               '--radius', '0.5', '--seed', '2'] + dev)
    assert rc == 0
    v = np.load(ref)
    assert v.shape == (20, 24) and v.dtype == np.float32 and np.isnan(v).any()
    assert np.load(se).shape == (20, 24) and png.exists()
    assert json.load(open(js))['samples'] == 64
    capsys.readouterr()
    # progressive
    ref2 = tmp_path / 'ref2.npy'
    assert main(['reference', scene_obj, '--size', '24x20', '--samples', '4096',
                 '--target-se', '0.03', '--npy', str(ref2), '--radius', '0.5'] + dev) == 0
    out = capsys.readouterr().out
    assert 'stopped by target' in out
    # compare: one JSON line
    test = np.load(ref2)
    tpath = tmp_path / 'test.npy'
    np.save(tpath, np.where(np.isfinite(test), np.clip(test + 0.01, 0, 1), np.nan))
    assert main(['compare', str(tpath), str(ref), '--ref-se', str(se)]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert len(lines) == 1
    m = json.loads(lines[0])
    for key in ('rmse', 'mae', 'bias', 'max_abs', 'psnr', 'ssim', 'mask_mismatch',
                'noise_floor'):
        assert key in m
    assert m['mask_mismatch'] == 0 and m['noise_floor'] > 0
    # identical images: psnr inf is still valid JSON
    assert main(['compare', str(ref), str(ref)]) == 0
    assert json.loads(capsys.readouterr().out)['rmse'] == 0


def test_cli_compare_errors(tmp_path, capsys):
    a, b = tmp_path / 'a.npy', tmp_path / 'b.npy'
    np.save(a, np.zeros((4, 5), np.float32))
    np.save(b, np.zeros((5, 4), np.float32))
    assert main(['compare', str(a), str(b)]) == 2
    err = capsys.readouterr().err.strip()
    assert 'shape mismatch' in err and len(err.splitlines()) == 1
    assert main(['compare', str(a), str(tmp_path / 'missing.npy')]) == 2
    err = capsys.readouterr().err.strip()
    assert 'not found' in err and len(err.splitlines()) == 1
    (tmp_path / 'junk.npy').write_text('not an array')
    assert main(['compare', str(a), str(tmp_path / 'junk.npy')]) == 2
    assert len(capsys.readouterr().err.strip().splitlines()) == 1


def test_cli_diff_image(tmp_path, capsys, monkeypatch):
    a, b = tmp_path / 'a.npy', tmp_path / 'b.npy'
    rng = np.random.default_rng(1)
    ref = rng.random((16, 16)).astype(np.float32)
    ref[:3] = np.nan
    np.save(a, ref + 0.05)
    np.save(b, ref)
    diff = tmp_path / 'diff.png'
    try:
        import matplotlib  # noqa: F401
        have = True
    except ImportError:
        have = False
    rc = main(['compare', str(a), str(b), '--diff', str(diff)])
    if have:
        assert rc == 0 and diff.exists()
    else:
        assert rc == 2 and 'pip install matplotlib' in capsys.readouterr().err
    # without matplotlib: one line naming the fix, no file
    monkeypatch.setitem(sys.modules, 'matplotlib', None)
    diff2 = tmp_path / 'diff2.png'
    capsys.readouterr()
    assert main(['compare', str(a), str(b), '--diff', str(diff2)]) == 2
    err = capsys.readouterr().err.strip()
    assert 'pip install matplotlib' in err and len(err.splitlines()) == 1
    assert not diff2.exists()


def test_cli_interrupt_writes_nothing(runtime, tmp_path, scene_obj, monkeypatch, capsys):
    import voxao_cl.runtime as rt_mod
    real = rt_mod.event_ms
    calls = {'n': 0}

    def interrupting(event):
        calls['n'] += 1
        if calls['n'] >= 3:        # after the G-buffer and one reference launch
            real(event)
            raise KeyboardInterrupt
        return real(event)
    monkeypatch.setattr(rt_mod, 'event_ms', interrupting)
    ref = tmp_path / 'ref.npy'
    ref.write_bytes(b'old')
    rc = main(['reference', scene_obj, '--size', '24x20', '--samples', '4096',
               '--target-se', '0.001', '--npy', str(ref), '--no-progress',
               '--device', runtime.name])
    assert rc == 130
    assert ref.read_bytes() == b'old'           # untouched, no partial result
    assert not [p for p in tmp_path.iterdir() if p.name.startswith('.voxao-')]
