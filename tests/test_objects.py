"""Per-object scenes: a multi-object GLB keeps its object ids (per-object masks in the
G-buffer and the AO result), and a receive-only object is shaded but casts nothing: it is
not darkened by its own voxels and darkens nothing else."""
import numpy as np
import pytest

from voxao_cl import VoxaoError
from voxao_cl.camera import Camera
from voxao_cl.gbuffer import render_gbuffer
from voxao_cl.mesh import load_mesh
from voxao_cl.scene import Scene
from voxao_cl.shapes import sphere_over_plane_visibility

A, H = 0.3, 0.6        # ball radius and centre height above the floor's top (y = 0)


@pytest.fixture(scope='module')
def two_objects(tmp_path_factory):
    """A GLB with two nodes: 'floor' (a slab whose top is y = 0 plus a wall at x = -0.9,
    one object) and 'ball' (a sphere of radius A at height H)."""
    import trimesh
    import trimesh.creation as tc
    slab = tc.box((2.0, 0.05, 2.0))
    slab.apply_translation((0.0, -0.025, 0.0))
    wall = tc.box((0.05, 0.6, 2.0))
    wall.apply_translation((-0.925, 0.3, 0.0))
    floor = trimesh.util.concatenate([slab, wall])
    ball = tc.icosphere(subdivisions=4, radius=A)
    scene = trimesh.Scene()
    scene.add_geometry(floor, node_name='floor', geom_name='floor')
    scene.add_geometry(ball, node_name='ball', geom_name='ball',
                       transform=trimesh.transformations.translation_matrix((0.0, H, 0.0)))
    path = tmp_path_factory.mktemp('glb') / 'two.glb'
    scene.export(path)
    return load_mesh(path)


def test_glb_keeps_object_ids(two_objects, runtime):
    mesh = two_objects
    assert sorted(mesh.object_names) == ['ball', 'floor']
    ball = mesh.object_index('ball')
    cam = Camera((1.5, 1.2, 1.8), (0.0, 0.3, 0.0), width=48, height=40)
    gb = render_gbuffer(mesh, cam, runtime)
    assert np.array_equal(gb.object_id, mesh.face_objects(gb.tri_id))
    assert np.array_equal(gb.object_id >= 0, gb.mask)
    # the ball's pixels are those within its radius of its centre
    on_ball = np.linalg.norm(gb.pos_world - [0.0, H, 0.0], axis=-1) < A + 1e-3
    assert np.array_equal(gb.object_id == ball, gb.mask & on_ball)
    scene = Scene(mesh, resolution=32, device=runtime)
    res = scene.render(cam)
    masks = {k: scene.object_mask(res, k) for k in mesh.object_names}
    assert all(m.sum() > 100 for m in masks.values())
    assert not (masks['ball'] & masks['floor']).any()
    assert np.array_equal(masks['ball'] | masks['floor'], res.mask)
    with pytest.raises(VoxaoError, match='no object'):
        scene.object_mask(res, 'table')
    with pytest.raises(VoxaoError, match='no face casts'):
        Scene(mesh, resolution=16, device=runtime, receive_only=['ball', 'floor'])


def floor_errors(scene, runtime):
    """|V - closed form of the ball alone| on floor pixels with d <= 0.7 (seen from above)."""
    cam = Camera((0.3, 3.0, 0.5), (0.0, 0.0, 0.0), fov_deg=35, width=64, height=64)
    gb = render_gbuffer(scene.bvh, cam, runtime)
    v = scene.render(cam).visibility
    p = gb.pos_world
    d = np.hypot(p[..., 0], p[..., 2])
    floor = (gb.object_id == scene.mesh.object_index('floor')) & (np.abs(p[..., 1]) < 1e-5) \
        & (d <= 0.7)
    assert floor.sum() > 500
    return np.abs(v[floor] - sphere_over_plane_visibility(d[floor], A, H))


def ball_underside(scene, runtime):
    """V on the lower half of the ball, seen from low down."""
    cam = Camera((2.0, 0.35, 0.4), (0.0, H, 0.0), fov_deg=30, width=64, height=64)
    gb = render_gbuffer(scene.bvh, cam, runtime)
    v = scene.render(cam).visibility
    lower = (gb.object_id == scene.mesh.object_index('ball')) & (gb.pos_world[..., 1] < H)
    assert lower.sum() > 300
    return v[lower]


def test_receive_only_floor(two_objects, runtime):
    """Receive-only: the floor's AO is the ball's closed form alone (the floor's own wall
    does not darken it; bound 0.03 as test_ao's 128 / far-field case) and the ball's
    underside is unoccluded (>= 0.99 as a lone sphere). With the floor casting, both fail
    (checked, so the test tells the two apart)."""
    kw = dict(resolution=128, radius=1.0, device=runtime, far_field=2.0)
    receive = Scene(two_objects, receive_only=['floor'], **kw)
    err = floor_errors(receive, runtime)
    assert err.max() < 0.03, err.max()
    assert ball_underside(receive, runtime).min() >= 0.99
    casting = Scene(two_objects, **kw)
    assert floor_errors(casting, runtime).max() > 0.1
    assert ball_underside(casting, runtime).mean() < 0.95
    assert receive.grid.occupancy.sum() < casting.grid.occupancy.sum()
    assert np.array_equal(receive.grid.dims, casting.grid.dims)   # same lattice


def _ball_on_receive_only_floor():
    """A ball resting 0.03 above a floor slab (2 voxels at resolution 128): object ids
    'floor' (0) and 'ball' (1)."""
    import trimesh
    import trimesh.creation as tc
    from voxao_cl.mesh import Mesh
    slab = tc.box((2.0, 0.05, 2.0))
    slab.apply_translation((0.0, -0.025, 0.0))
    ball = tc.icosphere(subdivisions=4, radius=A)
    ball.apply_translation((0.0, A + 0.03, 0.0))
    both = trimesh.util.concatenate([slab, ball])
    ids = np.r_[np.zeros(len(slab.faces), np.int32), np.ones(len(ball.faces), np.int32)]
    return Mesh(both.vertices, both.faces, object_ids=ids, object_names=('floor', 'ball')), \
        len(ball.faces)


def test_bake_reference_of_a_scene_casts_only_its_casting_faces(runtime):
    """The ray-traced bake of a Scene with a receive-only floor: the ball's lowest points
    see nothing (the floor casts nothing), as the scene's own estimators."""
    from voxao_cl.bake_estimators import make_estimator
    mesh, _ = _ball_on_receive_only_floor()
    scene = Scene(mesh, resolution=64, radius=0.6, device=runtime, receive_only=['floor'])
    nrm = np.array([[0.0, -1.0, 0.0], [0.3, -1.0, 0.0]])
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    pts = [0.0, A + 0.03, 0.0] + (A + 1e-4) * nrm  # on the ball's underside
    occlusion = make_estimator(scene, method="reference", samples=256)[0](pts, nrm)
    assert occlusion.max() == 0.0, occlusion
    whole = make_estimator(mesh, method="reference", samples=256, radius=0.6,
                           device=runtime)[0](pts, nrm)
    assert whole.min() > 0.5, whole  # the same points with the floor casting


def test_receive_only_object_is_not_traced_by_the_near_rays(runtime):
    """A ball resting 2 voxels above a receive-only floor: the floor lies within the hybrid's
    near rays (8 voxels), which must not hit it, nor may the ball's far-field elements take
    its normals. The ball's underside stays unoccluded (measured: min 0.99998; 0.22 when the
    near rays traced the whole mesh; mean 0.25 when the floor casts)."""
    mesh, ball_faces = _ball_on_receive_only_floor()
    cam = Camera((2.0, 0.2, 0.4), (0.0, A, 0.0), fov_deg=30, width=64, height=64)
    scene = Scene(mesh, resolution=128, radius=0.6, device=runtime, receive_only=['floor'])
    assert scene.casting_bvh.triangle_count == ball_faces
    gb = render_gbuffer(scene.bvh, cam, runtime)
    lower = (gb.object_id == 1) & (gb.pos_world[..., 1] < 0.5 * A)
    assert lower.sum() > 100
    v = scene.render(cam).visibility
    assert v[lower].min() >= 0.99, v[lower].min()
    casting = Scene(mesh, resolution=128, radius=0.6, device=runtime)
    assert casting.render(cam).visibility[lower].mean() < 0.5
