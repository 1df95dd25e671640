"""Object-space AO (voxao_cl.object_space_ao) against closed forms: given points under a
sphere over a plane, and the surface voxels of a flat slab (open) and of a V-groove (dark
at the concave apex)."""
import numpy as np
import pytest

import voxao_cl as vx
from voxao_cl.scene import Scene
from voxao_cl.shapes import plane, sphere_over_plane, sphere_over_plane_visibility, v_groove


def test_points_under_a_sphere_match_the_closed_form(runtime):
    a, h = 0.3, 0.6
    mesh = sphere_over_plane(a, h, half_size=0.8, thickness=0.05, subdivisions=5)
    d = np.linspace(0.0, 0.7, 15)
    pts = np.stack([d, np.zeros_like(d), np.zeros_like(d)], axis=1)
    # normals of any length: normalised by the call
    res = vx.object_space_ao(mesh, pts, np.tile([0.0, 2.0, 0.0], (len(d), 1)), radius=1.0,
                             resolution=64, device=runtime, far_field=2.0)
    assert res.visibility.shape == (15,) and res.visibility.dtype == np.float32
    assert np.allclose(np.linalg.norm(res.normals_world, axis=1), 1.0)
    err = np.abs(res.visibility - sphere_over_plane_visibility(d, a, h))
    # measured 0.061 at resolution 64 (test_ao: the voxel staircase of the sphere)
    assert err.max() < 0.07, err.round(3)
    assert res.stats['points'] == 15 and res.stats['voxel_lookups'] > 0


def test_surface_voxels_open_on_a_slab_dark_in_a_groove(runtime):
    slab = Scene(plane(half_size=1.0, thickness=0.1), resolution=64, radius=0.2, device=runtime)
    res = vx.object_space_ao(slab)
    p, n, v = res.points_world, res.normals_world, res.visibility
    assert len(v) == res.stats['points'] > 1000 and p.shape == n.shape == (len(v), 3)
    assert np.all((v >= 0) & (v <= 1))
    top = (n[:, 1] > 0.99) & (np.abs(p[:, 0]) < 0.7) & (np.abs(p[:, 2]) < 0.7)
    assert top.sum() > 1000 and v[top].min() >= 0.99  # a flat open face sees the sky

    groove = Scene(v_groove(90.0), resolution=64, radius=0.4, device=runtime)
    res = vx.object_space_ao(groove)
    p, n, v = res.points_world, res.normals_world, res.visibility
    apex = (np.abs(p[:, 0]) < 0.6) & (np.hypot(p[:, 1], p[:, 2]) < 2.5 * groove.grid.voxel_size) \
        & (n[:, 1] > 0.5)
    assert apex.sum() > 50
    # closed form at the apex line sin(45 deg) = 0.71; measured median 0.80 (the voxel
    # method's lift carries the receivers out of the crease, see test_hybrid)
    assert 0.6 < np.median(v[apex]) < 0.88, np.median(v[apex])


def test_bad_receivers_are_refused(runtime):
    scene = Scene(plane(half_size=1.0, thickness=0.1), resolution=32, device=runtime)
    with pytest.raises(vx.VoxaoError, match='both'):
        vx.object_space_ao(scene, points_world=[[0.0, 0.0, 0.0]])
    with pytest.raises(vx.VoxaoError, match='non-zero'):
        vx.object_space_ao(scene, [[0.0, 0.0, 0.0]], [[0.0, 0.0, 0.0]])
    with pytest.raises(vx.VoxaoError, match='screen space'):
        vx.object_space_ao(scene, method='ssao')
    with pytest.raises(vx.VoxaoError, match='voxelized at 32'):
        vx.object_space_ao(scene, resolution=64)
