"""Back-face culling of the hybrid's rays (voxao_cl/culling.py, cl/hybrid.cl
voxao_cull_receiver): when a mesh allows it, and that culled frames match unculled ones."""
import dataclasses

import numpy as np
import pytest

from culling_check import box_mesh, cup_camera, cup_mesh
from voxao_cl.camera import Camera
from voxao_cl.culling import closure, eye_outside
from voxao_cl.mesh import Mesh
from voxao_cl.metrics import rmse
from voxao_cl.reference import reference_ao
from voxao_cl.scene import Scene
from voxao_cl.shapes import demo_scene, room, room_camera, sphere


def test_closed_meshes_allow_culling_and_flawed_ones_do_not():
    ball = sphere(0.5, subdivisions=3)
    c = closure(ball.vertices, ball.faces)
    assert c.ok and len(c.holes) == 0 and len(c.caps) == 0
    inward = closure(ball.vertices, ball.faces[:, ::-1])
    assert not inward.ok and 'inward' in inward.reason
    flipped = ball.faces.copy()
    flipped[0] = flipped[0, ::-1]
    assert not closure(ball.vertices, flipped).ok  # one face wound against its neighbours
    box = box_mesh()
    fin = np.vstack([box.vertices, [[0.5, 0.5, 1.5]]])  # a third face on an edge of the box
    a, b = next((f[i], f[(i + 1) % 3]) for f in box.faces for i in range(3))
    fins = np.vstack([box.faces, [[a, b, len(box.vertices)]]])
    assert not closure(fin, fins).ok


def test_texture_seams_are_not_holes():
    """Vertices repeated at one position (a UV seam) count as one."""
    ball = sphere(0.5, subdivisions=3)
    split_v = ball.vertices[ball.faces].reshape(-1, 3)  # every face its own corners
    split_f = np.arange(len(split_v)).reshape(-1, 3)
    c = closure(split_v, split_f)
    assert c.ok and len(c.holes) == 0


def test_holes_are_capped_and_the_eye_tested_through_them():
    box = box_mesh()
    up = box.face_normals()[:, 1] > 0.5  # the top's two triangles
    assert up.sum() == 2
    opened = Mesh(box.vertices, box.faces[~up])
    c = closure(opened.vertices, opened.faces)
    assert c.ok and len(c.holes) == 1 and len(c.caps) == 4  # the square's 4 edges
    # the caps close the box again: with them it is closed and encloses the same volume
    v = np.vstack([opened.triangles.reshape(-1, 3), c.caps.reshape(-1, 3)])
    f = np.arange(len(v)).reshape(-1, 3)
    again = closure(v, f)
    assert again.ok and len(again.holes) == 0
    assert c.holes[0, :3] == pytest.approx([0.0, 0.5, 0.0])
    assert c.holes[0, 3] == pytest.approx(np.sqrt(0.5))
    # an eye inside the open box is inside its capped solid, though no face lies above it
    assert not eye_outside(c, [0.1, 0.2, 0.05])
    assert eye_outside(c, [0.1, 2.0, 0.05]) and eye_outside(c, [3.0, 0.1, -0.2])
    assert not eye_outside(closure(box.vertices, box.faces), [0.1, 0.2, 0.05])


def test_a_cup_seen_from_above_culls_only_outside_it(runtime):
    """Looking into an open box: its inner walls are back faces, seen through the hole's cap.
    The pixels inside it must not cull (their segment to the eye crosses the cap), those on
    the sphere and the box's outside may; with the rays over the whole radius the frame is
    then the unculled one. Culling every pixel (the control) brightens the inside."""
    mesh = cup_mesh()
    c = closure(mesh.vertices, mesh.faces)
    assert c.ok and len(c.holes) == 1
    cam = cup_camera()
    scene = Scene(mesh, resolution=48, device=runtime)
    culled = scene.render(cam)
    assert culled.stats['cull_back_faces'] and not culled.stats['far_levels']
    plain = scene.render(cam, scene.with_settings(radius_world=scene.radius,
                                                  cull_back_faces=False))
    a, b = culled.visibility, plain.visibility
    assert np.array_equal(a[np.isfinite(a)], b[np.isfinite(b)])
    # the control: without its hole the cup's caps are not asked, and its inside culls
    closed = dataclasses.replace(c, caps=np.zeros((0, 3, 3)))
    scene.bvh.__dict__['closure'] = closed
    try:
        wrong = scene.render(cam, scene.with_settings(radius_world=scene.radius)).visibility
    finally:
        scene.bvh.__dict__['closure'] = c
    inside = np.isfinite(b) & (np.abs(wrong - b) > 0.05)
    assert inside.sum() > 20 and (wrong[inside] > b[inside]).all()


def test_rooms_seen_from_inside_are_not_culled(runtime):
    """An inward room refuses (its part has negative volume); an outward one, or one open at
    the top, holds the eye inside: no receiver culls, and the frame is the unculled one."""
    cam = room_camera(48, 36)
    for inward, ceiling in ((True, True), (False, True), (False, False)):
        mesh = room(inward=inward, ceiling=ceiling)
        scene = Scene(mesh, resolution=64, device=runtime)
        culled = scene.render(cam)
        assert not culled.stats['cull_back_faces'], (inward, ceiling)
        plain = scene.render(cam, scene.with_settings(radius_world=scene.radius,
                                                      cull_back_faces=False))
        np.testing.assert_array_equal(culled.visibility, plain.visibility)


@pytest.mark.parametrize('near_radius_vox', [None, 3.0])
def test_culled_frames_match_unculled(runtime, near_radius_vox):
    """On the demo scene (closed boxes, a sphere, a torus and a column, crossing one another):
    with the near rays over the whole radius the culled frame is the unculled one. With rays
    of 3 voxels and the clustered meshes' shells beyond, the shells' back faces hit only at
    their seams, and the culled frame is no farther from the reference (measured: RMSE
    0.0190 culled, 0.0217 not, against 512 rays per pixel)."""
    mesh = demo_scene()
    cam = Camera.default_for_bounds(mesh.bounds, 96, 96)
    kw = {} if near_radius_vox is None else dict(near_radius_vox=near_radius_vox)
    scene = Scene(mesh, resolution=48, device=runtime, **kw)
    culled = scene.render(cam)
    assert culled.stats['cull_back_faces']
    assert bool(culled.stats['far_levels']) == (near_radius_vox is not None)
    plain = scene.render(cam, scene.with_settings(radius_world=scene.radius,
                                                  cull_back_faces=False, **kw))
    assert not plain.stats['cull_back_faces']
    a, b = culled.visibility, plain.visibility
    assert np.array_equal(np.isfinite(a), np.isfinite(b))
    if near_radius_vox is None:
        assert np.array_equal(a[np.isfinite(a)], b[np.isfinite(b)])
        return
    ref = reference_ao(mesh, cam, radius=scene.radius, samples=512, runtime=runtime)
    assert rmse(a, ref.visibility) <= rmse(b, ref.visibility) + 1e-3
    assert not np.array_equal(a[np.isfinite(a)], b[np.isfinite(b)])  # the shells did cull


def test_culled_grid_hits_as_rays_one_by_one_off_closed_spheres(runtime):
    """cl/bvh.h voxao_bvh_cells with cull_back, from points just outside two closed spheres
    0.05 apart, hits what voxao_bvh_any (every face) hits along the same directions: a ray's
    first hit is a front face. From points just inside them, where every hit is a back face,
    it hits nothing (the control: the test can fail)."""
    from packet_check import grid_and_single
    grid, single = grid_and_single(runtime, 8, 16, 400, cull=True, floor=False)
    assert single.mean() > 0.01
    assert (grid != single).mean() < 1e-3, ((grid != single).sum(), single.sum())
    grid, single = grid_and_single(runtime, 8, 16, 400, cull=True, floor=False, side=-1.0)
    assert single.mean() > 0.02 and grid.sum() == 0, (single.mean(), grid.sum())
