"""Orthographic views through every stage (G-buffer, unprojection, voxel AO, reference AO,
SSAO/GTAO), held to the closed-form bounds of the perspective tests in test_ao.py,
test_reference.py and test_baselines.py (plane: unoccluded; sphere over plane:
V = 1 - a^2 h / (h^2 + d^2)^1.5)."""
import numpy as np
import pytest

from voxao_cl.baselines import GTAO, gtao, ssao
from voxao_cl.camera import Camera
from voxao_cl.gbuffer import render_gbuffer
from voxao_cl.reference import reference_ao
from voxao_cl.scene import Scene
from voxao_cl.shapes import plane, sphere_over_plane, sphere_over_plane_visibility

from test_reference import se_ratio

SOP = dict(a=0.3, h=0.6)


def top_ortho(view_height, size, target=(0.0, 0.0, 0.0), tilt=(0.0, 0.0, 0.0)):
    """Orthographic camera looking down -y (tilted by ``tilt`` in the eye offset)."""
    t = np.asarray(target, float)
    return Camera.orthographic_view(t + np.array([0.0, 5.0, 0.0]) + tilt, t, (0.0, 0.0, -1.0),
                                    view_height=view_height, width=size, height=size)


def test_plane_is_unoccluded_voxel_ao(runtime):
    """As test_flat_plane_and_lone_sphere_are_unoccluded: V >= 0.99 away from the rim."""
    for resolution in (32, 64, 128):
        scene = Scene(plane(1.0, thickness=0.04), resolution=resolution, radius=0.3,
                      device=runtime)
        cam = top_ortho(1.6, 48, tilt=(0.4, 0.0, 1.2))   # oblique, rim out of view
        v = scene.render(cam).visibility
        fg = np.isfinite(v)
        assert fg.all()
        assert np.nanmin(v) >= 0.99, (resolution, np.nanmin(v))


def test_sphere_over_plane_voxel_ao_closed_form(runtime):
    """The bound of test_ao's (128, far field 2) case, 0.03, on the plane pixels of an
    orthographic top view with d <= 0.7 (d < a is hidden under the sphere)."""
    a, h = SOP['a'], SOP['h']
    mesh = sphere_over_plane(a, h, half_size=0.8, thickness=0.05, subdivisions=5)
    scene = Scene(mesh, resolution=128, radius=1.0, device=runtime, far_field=2.0)
    cam = top_ortho(1.5, 64)
    gb = render_gbuffer(scene.bvh, cam, runtime)
    v = scene.render(cam).visibility
    p = gb.pos_world
    d = np.hypot(p[..., 0], p[..., 2])
    floor = gb.mask & (np.abs(p[..., 1]) < 1e-5) & (d <= 0.7)
    assert floor.sum() > 1000
    err = np.abs(v[floor] - sphere_over_plane_visibility(d[floor], a, h))
    assert err.max() < 0.03, err.max()


def test_sphere_over_plane_reference_closed_form(runtime):
    """The bounds of test_reference's perspective case: mean |error| / SE < 3, mean |error|
    < 0.01 on the plane pixels."""
    a, h = SOP['a'], SOP['h']
    mesh = sphere_over_plane(a=a, h=h, half_size=3.0, subdivisions=5)
    cam = Camera.orthographic_view((0.9, 2.4, 1.6), (0.2, 0.0, 0.1), view_height=2.5,
                                   width=40, height=40)
    res = reference_ao(mesh, cam, radius=20.0, samples=256, runtime=runtime, progress=False)
    gb = render_gbuffer(mesh, cam, runtime)
    pos = gb.pos_world
    on_plane = gb.mask & (np.abs(pos[..., 1]) < 1e-5) & (gb.normal_world[..., 1] > 0.999)
    assert on_plane.sum() > 500
    d = np.hypot(pos[..., 0], pos[..., 2])[on_plane]
    exact = sphere_over_plane_visibility(d, a=a, h=h)
    ratio, zero_err = se_ratio(res.visibility[on_plane], exact, res.std_error[on_plane])
    assert ratio < 3.0, ratio
    assert zero_err < 0.02
    assert np.mean(np.abs(res.visibility[on_plane] - exact)) < 0.01
    assert np.isnan(res.visibility[~gb.mask]).all()


@pytest.mark.parametrize('method', ['ssao', 'gtao'])
def test_baselines_plane_unoccluded(runtime, method):
    """As test_baselines' test_flat_plane_is_unoccluded: V >= 0.98 inside."""
    gb = render_gbuffer(plane(half_size=3.0, thickness=0.05), top_ortho(2.0, 96, tilt=(0.5, 0, 0.3)),
                        runtime=runtime)
    fn = ssao if method == 'ssao' else gtao
    for radius in (0.2, 1.0):
        v = fn(gb, radius, runtime=runtime).visibility
        assert np.isfinite(v).all()
        assert v[4:-4, 4:-4].min() >= 0.98, (radius, v[4:-4, 4:-4].min())


def test_gtao_sphere_over_plane_rings(runtime):
    """As test_gtao_sphere_over_plane_against_closed_form: ring means at d in [0.7, 1.6]
    within (-0.03, 0.005) of the closed form."""
    gb = render_gbuffer(sphere_over_plane(subdivisions=4, **SOP), top_ortho(3.6, 96),
                        runtime=runtime)
    v = GTAO(slices=8, steps=16, falloff=0.0, runtime=runtime).run(gb, 2.0).visibility
    p = gb.pos_world
    d = np.hypot(p[..., 0], p[..., 2])
    floor = gb.mask & (np.abs(p[..., 1]) < 1e-4)
    closed = sphere_over_plane_visibility(d, **SOP)
    for lo, hi in ((0.7, 1.0), (1.0, 1.3), (1.3, 1.6)):
        ring = floor & (d >= lo) & (d < hi)
        assert ring.sum() > 50
        err = (v[ring] - closed[ring]).mean()
        assert -0.03 < err < 0.005, (lo, hi, err)
    close = floor & (d < 0.5)
    assert v[close].mean() < v[floor & (d > 1.6)].mean() - 0.08
    s = ssao(gb, 2.0, runtime=runtime).visibility
    assert s[close].mean() < s[floor & (d > 1.6)].mean() - 0.08


def test_user_depth_buffer_orthographic(runtime):
    """An orthographic depth buffer (window, reverse, linear) shades like the G-buffer."""
    from voxao_cl.camera import depth_from_view_z
    mesh = sphere_over_plane(subdivisions=4, **SOP)
    scene = Scene(mesh, resolution=48, device=runtime)
    cam = top_ortho(2.0, 48, tilt=(0.6, 0.0, 1.0))
    ref = scene.render(cam)
    gb = render_gbuffer(scene.bvh, cam, runtime=runtime)
    fg = np.isfinite(ref.visibility)
    for kind in ('window', 'reverse', 'linear'):
        depth = depth_from_view_z(gb.view_z, kind, gb.near, gb.far, orthographic=True)
        depth = np.where(fg, depth, {'window': 1.0, 'reverse': 0.0, 'linear': np.inf}[kind])
        got = scene.shade_depth(cam, depth.astype(np.float32), kind, gb.near, gb.far,
                                normals=gb.normal_world)
        assert np.array_equal(np.isfinite(got.visibility), fg), kind
        assert np.nanmax(np.abs(got.visibility - ref.visibility)) < 0.02, kind
