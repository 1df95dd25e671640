"""Camera convention, OpenGL matrices, depth conversions, mesh loading and validation."""
import numpy as np
import pytest

from voxao_cl import Camera, Mesh, VoxaoError, load_mesh
from voxao_cl.camera import depth_from_view_z, view_z_from_depth


def test_convention_matches_the_written_formula():
    cam = Camera((1.0, 2.0, 3.0), (0.0, 0.5, 0.0), (0.0, 1.0, 0.0), 60.0, 8, 6)
    f = -np.array([1.0, 1.5, 3.0]) / np.linalg.norm([1.0, 1.5, 3.0])
    r = np.cross(f, [0, 1, 0]) / np.linalg.norm(np.cross(f, [0, 1, 0]))
    u = np.cross(r, f)
    t = np.tan(np.radians(30.0))
    i, j = 5, 1
    sx = (2 * (i + 0.5) / 8 - 1) * t * 8 / 6
    sy = (1 - 2 * (j + 0.5) / 6) * t
    d = f + sx * r + sy * u
    assert np.allclose(cam.ray_directions()[j, i], d / np.linalg.norm(d))
    assert cam.ray_directions()[0, 4][1] > cam.ray_directions()[5, 4][1]  # row 0 at the top


def test_matrices_project_pixel_rays_back_to_their_pixels():
    cam = Camera((0.3, -0.2, 4.0), (0.1, 0.0, 0.0), (0.0, 1.0, 0.0), 45.0, 32, 20)
    near, far = 0.5, 20.0
    pts = cam.eye + cam.ray_directions() * 3.0
    clip = np.einsum('ij,hwj->hwi', cam.projection_matrix(near, far) @ cam.view_matrix(),
                     np.concatenate([pts, np.ones(pts.shape[:2] + (1,))], axis=-1))
    ndc = clip[..., :3] / clip[..., 3:]
    col = (ndc[..., 0] + 1) / 2 * 32 - 0.5
    row = (1 - ndc[..., 1]) / 2 * 20 - 0.5
    jj, ii = np.mgrid[0:20, 0:32]
    assert np.allclose(col, ii, atol=1e-9) and np.allclose(row, jj, atol=1e-9)
    window = 0.5 * ndc[..., 2] + 0.5
    _, _, f = cam.basis()
    z = (pts - cam.eye) @ f
    assert np.allclose(depth_from_view_z(z, 'window', near, far), window)


@pytest.mark.parametrize('kind,far', [('window', 50.0), ('reverse', 50.0), ('reverse', np.inf),
                                      ('linear', 50.0)])
def test_depth_round_trip(kind, far):
    z = np.geomspace(0.2, 40.0, 50)
    back = view_z_from_depth(depth_from_view_z(z, kind, 0.1, far), kind, 0.1, far)
    assert np.allclose(back, z, rtol=1e-9)


@pytest.mark.parametrize('kwargs,message', [
    (dict(eye=(1, 1, 1), target=(1, 1, 1)), 'coincide'),
    (dict(eye=(0, 5, 0), target=(0, 0, 0)), 'parallel'),
    (dict(eye=(0, 0, 5), target=(0, 0, 0), up=(0, 0, 0)), 'zero'),
    (dict(eye=(0, 0, 5), target=(0, 0, 0), fov_deg=180), 'field of view'),
    (dict(eye=(0, 0, 5), target=(0, 0, 0), fov_deg=0), 'field of view'),
    (dict(eye=(0, 0, 5), target=(0, 0, 0), width=0), 'size'),
    (dict(eye=(0, 0, 5), target=(0, 0, 0), width=100000, height=100000), 'too large'),
    (dict(eye=(0, np.nan, 5), target=(0, 0, 0)), 'finite'),
])
def test_degenerate_cameras_are_refused(kwargs, message):
    with pytest.raises(VoxaoError, match=message):
        Camera(**kwargs)


def test_orbit_keeps_distance_and_target():
    cam = Camera((0.0, 1.0, 3.0), (0.0, 0.0, 0.0))
    for angle in (30, 90, 200):
        o = cam.orbit(angle)
        assert np.isclose(np.linalg.norm(o.eye - o.target), np.linalg.norm(cam.eye))
        assert np.isclose(o.eye[1], 1.0)


def test_mesh_loading_and_validation(tmp_path):
    import trimesh
    box = trimesh.creation.box((1.0, 2.0, 3.0))
    for ext in ('obj', 'ply', 'stl', 'off', 'glb'):
        path = tmp_path / f'box.{ext}'
        box.export(path)
        mesh = load_mesh(path)
        assert np.allclose(mesh.bounds, [[-0.5, -1, -1.5], [0.5, 1, 1.5]], atol=1e-6), ext
    scene = trimesh.Scene()
    scene.add_geometry(box, transform=trimesh.transformations.translation_matrix((10, 0, 0)))
    scene.add_geometry(box)
    scene.export(tmp_path / 'two.glb')
    assert np.allclose(load_mesh(tmp_path / 'two.glb').bounds[1], [10.5, 1, 1.5], atol=1e-6)
    with pytest.raises(VoxaoError, match='not found'):
        load_mesh(tmp_path / 'missing.obj')
    (tmp_path / 'x.xyz').write_text('1 2 3')
    with pytest.raises(VoxaoError, match='unsupported'):
        load_mesh(tmp_path / 'x.xyz')
    (tmp_path / 'empty.obj').write_text('# nothing\n')
    with pytest.raises(VoxaoError, match='empty|no triangles|not a triangle'):
        load_mesh(tmp_path / 'empty.obj')
    with pytest.raises(VoxaoError, match='NaN'):
        Mesh([[0, 0, 0], [1, np.nan, 0], [0, 1, 0]], [[0, 1, 2]])
    with pytest.raises(VoxaoError, match='coincide'):
        Mesh([[1, 1, 1]] * 3, [[0, 1, 2]])


def test_shipped_demo_scene_matches_its_generator():
    import pathlib
    path = pathlib.Path(__file__).resolve().parents[1] / 'data' / 'demo_scene.obj'
    if not path.exists():
        pytest.skip('data/ not in this checkout')
    from voxao_cl.shapes import demo_scene
    shipped, generated = load_mesh(path), demo_scene()
    assert len(shipped.faces) == len(generated.faces)
    assert np.allclose(shipped.bounds, generated.bounds, atol=1e-6)
