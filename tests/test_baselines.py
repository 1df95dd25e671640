"""Screen-space baselines (cl/baselines.cl): Crytek-style SSAO and GTAO.

Closed-form and limiting scenes, the GTAO kernel against a numpy transcription of its
per-pixel integral, and defined output (NaN background, [0, 1], determinism, bad input).
Images are 96x96 so the file runs in well under a minute on 2 PoCL cores.
"""
import numpy as np
import pytest

from voxao_cl import VoxaoError
from voxao_cl.baselines import GTAO, SSAO, gtao, ssao, view_space
from voxao_cl.camera import Camera
from voxao_cl.gbuffer import render_gbuffer
from voxao_cl.mesh import Mesh
from voxao_cl.shapes import plane, sphere, sphere_over_plane, sphere_over_plane_visibility

SIZE = 96
SOP = dict(a=0.3, h=0.6)   # sphere_over_plane defaults


def top_camera(height=5.0, target=(0.0, 0.0, 0.0), size=SIZE):
    """Looking straight down -y from `height` above `target`."""
    t = np.asarray(target, float)
    return Camera(eye=t + (0.0, height, 0.0), target=t, up=(0.0, 0.0, -1.0), fov_deg=40.0,
                  width=size, height=size)


@pytest.fixture(scope='module')
def sop_gbuffer(runtime):
    return render_gbuffer(sphere_over_plane(subdivisions=4, **SOP), top_camera(), runtime=runtime)


@pytest.fixture(scope='module')
def plane_gbuffer(runtime):
    return render_gbuffer(plane(half_size=3.0, thickness=0.05), top_camera(2.0),
                          runtime=runtime)


def corner_mesh():
    """Floor (top at y = 0) in an inner corner of two walls at x = -1 and z = -1, 1 high."""
    import trimesh
    import trimesh.creation as tc
    parts = [tc.box((2.4, 0.05, 2.4)), tc.box((2.4, 1.0, 0.05)), tc.box((0.05, 1.0, 2.4))]
    for part, offset in zip(parts, ((0.2, -0.025, 0.2), (0.2, 0.5, -1.025),
                                    (-1.025, 0.5, 0.2))):
        part.apply_translation(offset)
    merged = trimesh.util.concatenate(parts)
    return Mesh(np.asarray(merged.vertices), np.asarray(merged.faces), name='corner')


# -- numpy reference of the GTAO kernel (float64 maths on the kernel's float32 inputs) ------

def surface_on_ray(ray, q, nq, focal, min_cos=0.1, max_pixels=1.5):
    """The eye ray's intersection with the tangent plane of the pixel seeing q (or q)."""
    den = ray @ nq
    if not (abs(den) >= min_cos * np.linalg.norm(ray)):
        return q
    t = (q @ nq) / den
    if not t > 0:
        return q
    s = t * ray
    return s if np.linalg.norm(s - q) <= max_pixels * q[2] / focal else q


def gtao_reference(pos4, nrm4, focal, radius, i, j, est: GTAO, min_pixels=1.3):
    """GTAO visibility of pixel (column i, row j), written from the papers' maths."""
    h, w = pos4.shape[:2]
    if pos4[j, i, 3] == 0:
        return np.nan
    p = pos4[j, i, :3].astype(np.float64)
    n = nrm4[j, i, :3].astype(np.float64)
    n /= np.linalg.norm(n)
    v = -p / np.linalg.norm(p)
    radius_px = radius * focal / p[2]
    tile = (j % 4) * 4 + (i % 4)
    rotation = est.noise()[tile, 0]
    fractions = est.step_fractions(est.steps, est.power)[tile].astype(np.float64)
    e1 = np.array([1.0, 0.0, 0.0]) - v[0] * v
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(e1, v)
    total = 0.0
    for k in range(est.slices):
        phi = (k + rotation) * np.pi / est.slices
        t = np.cos(phi) * e1 + np.sin(phi) * e2                # slice direction, normal to v
        omega = np.array([t[0] - t[2] * p[0] / p[2], -(t[1] - t[2] * p[1] / p[2])])
        omega /= np.linalg.norm(omega)                          # its screen direction
        axis = np.cross(t, v)
        n_proj = n - axis * (n @ axis)
        gamma = np.clip(np.arctan2(n_proj @ t, n_proj @ v), -np.pi / 2, np.pi / 2)
        low = {+1: np.cos(gamma + np.pi / 2), -1: np.cos(gamma - np.pi / 2)}
        best = dict(low)
        for frac in fractions:
            off = (frac + min_pixels / radius_px) * radius_px * omega
            for side in (+1, -1):
                u, vv = i + 0.5 + side * off[0], j + 0.5 + side * off[1]
                if not (0 <= u < w and 0 <= vv < h):
                    continue
                si, sj = int(u), int(vv)
                if (si, sj) == (i, j) or pos4[sj, si, 3] == 0:
                    continue
                ray = np.array([(u - 0.5 * w) / focal, (0.5 * h - vv) / focal, 1.0])
                q = surface_on_ray(ray, pos4[sj, si, :3].astype(np.float64),
                                   nrm4[sj, si, :3].astype(np.float64), focal)
                delta = q - p
                dist = np.linalg.norm(delta)
                if est.falloff > 0:
                    weight = np.clip((radius - dist) / (est.falloff * radius), 0.0, 1.0)
                else:
                    weight = float(dist < radius)
                cos_h = (delta @ v) / dist
                best[side] = max(best[side], low[side] + weight * (cos_h - low[side]))
        h1 = gamma + np.clip(np.arccos(np.clip(best[+1], -1, 1)) - gamma, -np.pi / 2, np.pi / 2)
        h0 = gamma + np.clip(-np.arccos(np.clip(best[-1], -1, 1)) - gamma, -np.pi / 2, np.pi / 2)
        arcs = sum(0.25 * (np.cos(gamma) + 2.0 * hh * np.sin(gamma) - np.cos(2.0 * hh - gamma))
                   for hh in (h0, h1))
        total += np.linalg.norm(n_proj) * arcs
    return float(np.clip(total / est.slices, 0.0, 1.0))


def heightfield_visibility(x, eye, centre, a, radius, k=40, nt=160):
    """AO of a point on the plane y = 0 (normal +y) when everything behind the sphere, seen
    from `eye`, counts as solid: what a screen-space method can know (quadrature)."""
    i, j = np.meshgrid(np.arange(k), np.arange(k))
    u1, u2 = (i.ravel() + 0.5) / k, (j.ravel() + 0.5) / k
    r, phi = np.sqrt(u1), 2 * np.pi * u2
    w = np.stack([r * np.cos(phi), np.sqrt(1 - u1), r * np.sin(phi)], -1)
    t = (np.arange(nt) + 0.5) / nt * radius
    q = x + t[None, :, None] * w[:, None, :]
    d = q - eye
    length = np.linalg.norm(d, axis=-1)
    d = d / length[..., None]
    oc = eye - centre
    b = (oc * d).sum(-1)
    disc = b * b - (oc @ oc - a * a)
    hidden = (disc > 0) & (-b - np.sqrt(np.maximum(disc, 0)) < length)
    return 1.0 - hidden.any(1).mean()


# -- tests ------------------------------------------------------------------------------------

@pytest.mark.parametrize('method', ['ssao', 'gtao'])
def test_flat_plane_is_unoccluded(runtime, plane_gbuffer, method):
    fn = ssao if method == 'ssao' else gtao
    for radius in (0.2, 1.0):
        v = fn(plane_gbuffer, radius, runtime=runtime).visibility
        assert np.isfinite(v).all()
        assert v[4:-4, 4:-4].min() >= 0.98, (radius, v[4:-4, 4:-4].min())


def test_gtao_plane_converges_with_slices(runtime, plane_gbuffer):
    """Slices uniform in angle about the view vector: a plane seen from above integrates to 1
    up to the slice quadrature (normals here up to 27 degrees off the view vector)."""
    for slices, tol in ((2, 3e-3), (4, 1e-4)):
        v = gtao(plane_gbuffer, 0.5, slices=slices, steps=4, runtime=runtime).visibility
        assert abs(v[4:-4, 4:-4] - 1.0).max() < tol, slices


@pytest.mark.parametrize('method', ['ssao', 'gtao'])
def test_inner_corner_darkens_towards_the_corner(runtime, method):
    cam = Camera(eye=(1.6, 2.2, 1.6), target=(-0.5, 0.0, -0.5), fov_deg=40.0,
                 width=SIZE, height=SIZE)
    gb = render_gbuffer(corner_mesh(), cam, runtime=runtime)
    radius = 0.5
    fn = ssao if method == 'ssao' else gtao
    v = fn(gb, radius, runtime=runtime).visibility
    p = gb.pos_world
    floor = gb.mask & (np.abs(p[..., 1]) < 1e-4)
    gap = np.minimum(p[..., 0] + 1.0, p[..., 2] + 1.0)          # distance to the nearer wall
    near = floor & (p[..., 0] + 1.0 < 0.15) & (p[..., 2] + 1.0 < 0.15)
    far = floor & (gap > 1.2 * radius)
    assert near.sum() >= 4 and far.sum() >= 100
    assert v[near].mean() < v[far].mean() - 0.2, (v[near].mean(), v[far].mean())
    assert v[far].mean() > 0.97


@pytest.mark.parametrize('method', ['ssao', 'gtao'])
def test_sphere_over_plane_darker_underneath(runtime, sop_gbuffer, method):
    fn = ssao if method == 'ssao' else gtao
    v = fn(sop_gbuffer, 2.0, runtime=runtime).visibility
    p = sop_gbuffer.pos_world
    d = np.hypot(p[..., 0], p[..., 2])
    floor = sop_gbuffer.mask & (np.abs(p[..., 1]) < 1e-4)
    close, away = floor & (d < 0.5), floor & (d > 1.6)
    assert close.sum() > 50 and away.sum() > 50
    assert v[close].mean() < v[away].mean() - 0.08


def test_gtao_sphere_over_plane_against_closed_form(runtime, sop_gbuffer):
    """GTAO (8 slices x 16 steps, hard cutoff R = 2 so the whole sphere is in range) against
    V = 1 - a^2 h / (h^2 + d^2)^1.5 on the plane pixels seen from above. A screen-space
    method reads the depth buffer as a height field: the sphere occludes as if it were a
    column down to the plane, so GTAO is darker than the closed form near the sphere (by ~0.14
    at d < 0.5, 0.05 at 0.5-0.7). Measured here: ring means at d in [0.7, 1.6] within 0.03 of
    the closed form (never brighter by more than 0.005), and each sampled pixel within 0.045
    of the height-field AO (the screen-space truth, by quadrature)."""
    radius = 2.0
    est = GTAO(slices=8, steps=16, falloff=0.0, runtime=runtime)
    v = est.run(sop_gbuffer, radius).visibility
    p = sop_gbuffer.pos_world
    d = np.hypot(p[..., 0], p[..., 2])
    floor = sop_gbuffer.mask & (np.abs(p[..., 1]) < 1e-4)
    closed = sphere_over_plane_visibility(d, **SOP)
    for lo, hi in ((0.7, 1.0), (1.0, 1.3), (1.3, 1.6)):
        ring = floor & (d >= lo) & (d < hi)
        err = (v[ring] - closed[ring]).mean()
        assert -0.03 < err < 0.005, (lo, hi, err)
    eye = sop_gbuffer.camera.eye
    centre = np.array([0.0, SOP['h'], 0.0])
    row = SIZE // 2
    cols = [c for c in range(SIZE // 2 + 8, SIZE - 4, 4) if floor[row, c]]
    assert len(cols) >= 6
    for c in cols:
        hf = heightfield_visibility(p[row, c], eye, centre, SOP['a'], radius)
        assert abs(v[row, c] - hf) < 0.045, (c, d[row, c], v[row, c], hf)


@pytest.mark.parametrize('falloff', [0.0, 0.4])
def test_gtao_kernel_matches_numpy_reference(runtime, sop_gbuffer, falloff):
    radius = 1.0
    est = GTAO(slices=3, steps=5, falloff=falloff, runtime=runtime)
    v = est.run(sop_gbuffer, radius).visibility
    pos, nrm, focal = view_space(sop_gbuffer)
    pixels = [(48, 48), (47, 30), (60, 40), (33, 58), (48, 66), (70, 70), (2, 3), (93, 50),
              (40, 47), (55, 52), (48, 60), (59, 48), (36, 48)]
    for i, j in pixels:
        ref = gtao_reference(pos, nrm, focal, radius, i, j, est)
        assert abs(v[j, i] - ref) < 1e-4, (i, j, v[j, i], ref)
    assert min(v[j, i] for i, j in pixels) < 0.9      # the set includes occluded pixels


def test_background_nan_range_and_determinism(runtime):
    gb = render_gbuffer(sphere(0.5, subdivisions=3), top_camera(3.0), runtime=runtime)
    assert 0 < gb.mask.sum() < gb.mask.size
    for fn in (ssao, gtao):
        a = fn(gb, 0.3, runtime=runtime)
        b = fn(gb, 0.3, runtime=runtime)
        v = a.visibility
        assert v.dtype == np.float32 and v.shape == gb.shape
        np.testing.assert_array_equal(np.isnan(v), ~gb.mask)
        assert np.nanmin(v) >= 0.0 and np.nanmax(v) <= 1.0
        np.testing.assert_array_equal(v, b.visibility)          # bitwise, NaN included
        assert a.stats['ao_ms'] > 0 and a.stats['method'] in ('ssao', 'gtao')
        assert a.stats['radius_world'] == 0.3


def test_outputs_in_range_on_a_cluttered_view(runtime, sop_gbuffer):
    for fn, kw in ((ssao, dict(samples=8)), (gtao, dict(slices=2, steps=4))):
        v = fn(sop_gbuffer, 0.7, runtime=runtime, **kw).visibility
        assert np.isfinite(v[sop_gbuffer.mask]).all()
        assert v[sop_gbuffer.mask].min() >= 0.0 and v[sop_gbuffer.mask].max() <= 1.0


def test_ssao_sample_kernel():
    k = SSAO.sample_kernel(64, seed=3)
    assert k.shape == (64, 4) and k.dtype == np.float32
    length = np.linalg.norm(k[:, :3], axis=1)
    assert (k[:, 2] > 0).all() and length.min() >= 0.1 - 1e-6 and length.max() <= 1.0 + 1e-6
    assert np.median(length) < 0.5                               # denser near the centre
    cos = k[:, 2] / length
    assert abs((cos ** 2).mean() - 0.5) < 0.05                    # cosine-weighted: E[cos^2] = 1/2
    np.testing.assert_array_equal(k, SSAO.sample_kernel(64, seed=3))
    assert not np.array_equal(k, SSAO.sample_kernel(64, seed=4))


def test_ssao_seed_changes_the_pattern_only(runtime, sop_gbuffer):
    a = ssao(sop_gbuffer, 1.0, samples=32, seed=0, runtime=runtime).visibility
    b = ssao(sop_gbuffer, 1.0, samples=32, seed=1, runtime=runtime).visibility
    m = sop_gbuffer.mask
    assert not np.array_equal(a, b)
    assert abs(np.mean(a[m]) - np.mean(b[m])) < 0.01


def test_bad_settings_raise(runtime, plane_gbuffer):
    with pytest.raises(VoxaoError):
        ssao(plane_gbuffer, -1.0, runtime=runtime)
    with pytest.raises(VoxaoError):
        gtao(plane_gbuffer, float('nan'), runtime=runtime)
    with pytest.raises(VoxaoError):
        SSAO(samples=0, runtime=runtime)
    with pytest.raises(VoxaoError):
        GTAO(slices=0, runtime=runtime)
    with pytest.raises(VoxaoError):
        GTAO(falloff=2.0, runtime=runtime)
