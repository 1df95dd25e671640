"""Fitting into other tools: mesh adapters (PyVista, Open3D), depth buffers from files, the
`voxao render --depth` command with matrices or intrinsics, and its errors."""
import numpy as np
import pytest

from voxao_cl import VoxaoError
from voxao_cl.camera import Camera, depth_from_view_z
from voxao_cl.cli import main
from voxao_cl.gbuffer import explain_empty_depth, load_depth_file, render_gbuffer
from voxao_cl.mesh import as_mesh
from voxao_cl.shapes import demo_scene, sphere_over_plane


# -- mesh adapters -----------------------------------------------------------------------------
def test_pyvista_polydata():
    pv = pytest.importorskip('pyvista')
    sphere = pv.Sphere(radius=0.5, theta_resolution=12, phi_resolution=8)
    mesh = as_mesh(sphere)
    assert len(mesh.faces) == sphere.triangulate().n_cells
    assert np.allclose(mesh.vertices, sphere.points)
    quads = pv.Plane(i_resolution=3, j_resolution=2)          # quads: fanned
    mesh = as_mesh(quads)
    assert len(mesh.faces) == 2 * quads.n_cells
    assert np.isclose(np.linalg.norm(np.cross(*(mesh.triangles[:, 1:] - mesh.triangles[:, :1])
                                              .transpose(1, 0, 2)), axis=1).sum() / 2, 1.0)


class FakeVector:
    """What np.asarray sees in Open3D's Vector3dVector / Vector3iVector."""
    def __init__(self, a):
        self.a = np.asarray(a)

    def __array__(self, dtype=None, copy=None):
        return self.a if dtype is None else self.a.astype(dtype)


class FakeOpen3DLegacy:
    """Stand-in for open3d.geometry.TriangleMesh (Open3D needs libusb, absent here)."""
    def __init__(self, v, f):
        self.vertices, self.triangles = FakeVector(v), FakeVector(f)

    def has_triangles(self):
        return True


class FakeTensor:
    def __init__(self, a):
        self.a = np.asarray(a)

    def numpy(self):
        return self.a


class FakeOpen3DTensor:
    """Stand-in for open3d.t.geometry.TriangleMesh."""
    def __init__(self, v, f):
        self.vertex = type('V', (), {'positions': FakeTensor(v)})()
        self.triangle = type('T', (), {'indices': FakeTensor(f)})()


def test_open3d_meshes():
    ref = demo_scene()
    try:
        import open3d as o3d
        legacy = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(ref.vertices),
                                           o3d.utility.Vector3iVector(ref.faces))
        tensor = o3d.t.geometry.TriangleMesh.from_legacy(legacy)
    except Exception:  # not installed, or cannot load (missing system libraries)
        legacy = FakeOpen3DLegacy(ref.vertices, ref.faces)
        tensor = FakeOpen3DTensor(ref.vertices, ref.faces)
    for obj in (legacy, tensor):
        m = as_mesh(obj)
        assert np.array_equal(m.faces, ref.faces) and np.allclose(m.vertices, ref.vertices)
    with pytest.raises(VoxaoError, match='not a triangle mesh'):
        as_mesh(object())


# -- depth files -------------------------------------------------------------------------------
def test_depth_files(tmp_path):
    d = np.linspace(0.1, 0.9, 12).reshape(3, 4)
    np.save(tmp_path / 'd.npy', d.astype(np.float32))
    assert np.allclose(load_depth_file(tmp_path / 'd.npy'), d, atol=1e-7)
    import imageio.v3 as iio
    iio.imwrite(tmp_path / 'd.png', np.round(d * 65535).astype(np.uint16))
    assert np.allclose(load_depth_file(tmp_path / 'd.png', 'window'), d, atol=1e-5)
    mm = np.array([[0, 1500], [2000, 0]], np.uint16)
    iio.imwrite(tmp_path / 'mm.png', mm)
    got = load_depth_file(tmp_path / 'mm.png', 'linear', 0.001)
    assert np.allclose(got[mm > 0], [1.5, 2.0]) and np.isinf(got[mm == 0]).all()
    try:
        import OpenEXR
    except ImportError:
        OpenEXR = None
    if OpenEXR is not None:
        z = d.astype(np.float32)
        with OpenEXR.File({'type': OpenEXR.scanlineimage}, {'Z': z}) as f:
            f.write(str(tmp_path / 'd.exr'))
        assert np.allclose(load_depth_file(tmp_path / 'd.exr'), d, atol=1e-6)
    for bad, message in (('nope.npy', 'not found'), ('d.txt', 'unsupported')):
        (tmp_path / 'd.txt').write_text('1')
        with pytest.raises(VoxaoError, match=message):
            load_depth_file(tmp_path / bad)


def test_empty_depth_names_the_cause():
    z = np.full((4, 4), 3.0)
    assert 'negate' in explain_empty_depth(-z, 'linear')
    assert 'linear or distance' in explain_empty_depth(z, 'window', 1.0, 5.0)
    assert 'reverse' in explain_empty_depth(np.ones((4, 4)), 'window', 1.0, 5.0)
    assert 'window' in explain_empty_depth(np.zeros((4, 4)), 'reverse', 1.0, 5.0)
    assert 'no finite' in explain_empty_depth(np.full((4, 4), np.nan), 'distance')


# -- voxao render --depth -------------------------------------------------------------------
@pytest.fixture(scope='module')
def frame(tmp_path_factory, runtime):
    """A sphere-over-plane mesh, a camera with an off-centre principal point and fx != fy,
    its G-buffer and the reference AO image of `voxao render` with that camera."""
    folder = tmp_path_factory.mktemp('frame')
    mesh = sphere_over_plane(half_size=1.0, subdivisions=3)
    mesh.to_trimesh().export(folder / 'm.obj')
    K = np.array([[70.0, 0, 30.0], [0, 60.0, 20.0], [0, 0, 1]])
    base = Camera((1.2, 1.6, 2.0), (0.0, 0.2, 0.0), width=56, height=44)
    R = base.view_matrix()[:3, :3] * np.array([[1], [-1], [-1]])   # OpenGL -> OpenCV axes
    t = -R @ base.eye
    cam = Camera.from_opencv(K, R, t, 56, 44)
    gb = render_gbuffer(mesh, cam, runtime)
    np.save(folder / 'view.npy', cam.view_matrix())
    proj = cam.projection_matrix(gb.near, gb.far)
    np.save(folder / 'proj.npy', proj)
    np.save(folder / 'window.npy', gb.depth)
    np.save(folder / 'normals.npy', np.nan_to_num(gb.normal_world))
    np.save(folder / 'negz.npy', np.where(gb.mask, -gb.view_z, np.nan))
    args = ['render', str(folder / 'm.obj'), '--resolution', '32']
    ref = folder / 'ref.npy'
    assert main(args + ['--view-matrix', str(folder / 'view.npy'), '--proj-matrix',
                        str(folder / 'proj.npy'), '--size', '56x44', '--npy', str(ref),
                        '--out', str(folder / 'ref.png')]) == 0
    return dict(folder=folder, args=args, gb=gb, cam=cam, K=K, R=R, t=t, ref=np.load(ref))


def test_render_with_matrices_is_the_camera(frame):
    """--view-matrix/--proj-matrix render the camera they came from."""
    assert np.array_equal(np.isfinite(frame['ref']), frame['gb'].mask)


def test_render_depth_matches_the_gbuffer_render(frame):
    f, args = frame['folder'], frame['args']
    out = f / 'a.npy'
    view = ','.join(f'{v:.17g}' for v in np.load(f / 'view.npy').ravel())
    k = frame['K']
    intr = f'{k[0, 0]},{k[1, 1]},{k[0, 2]},{k[1, 2]}'
    gb = frame['gb']
    runs = {
        'window+matrices': ['--depth', str(f / 'window.npy'), '--view-matrix', view,
                            '--proj-matrix', str(f / 'proj.npy'), '--normals',
                            str(f / 'normals.npy')],
        'window+intrinsics': ['--depth', str(f / 'window.npy'), '--view-matrix', view,
                              '--intrinsics', intr, '--near', repr(gb.near), '--far',
                              repr(gb.far), '--normals', str(f / 'normals.npy')],
    }
    for name, extra in runs.items():
        assert main(args + extra + ['--npy', str(out), '--out', str(f / 'a.png')]) == 0, name
        got = np.load(out)
        assert np.array_equal(np.isfinite(got), gb.mask), name
        assert np.nanmax(np.abs(got - frame['ref'])) < 0.02, name


@pytest.mark.parametrize('extra,message', [
    (['--depth', 'negz.npy', '--depth-kind', 'linear'], 'negate'),
    (['--depth', 'window.npy', '--depth-kind', 'window'], 'near'),
    (['--depth', 'window.npy', '--near', '0.01', '--far', '0.5'], 'near the mesh'),
    (['--depth', 'window.npy', '--proj-matrix', 'proj.npy', '--orbit', '3'], 'orbit'),
    (['--depth', 'window.npy', '--proj-matrix', 'proj.npy', '--size', '10x10'], 'size'),
    (['--depth', 'window.npy', '--proj-matrix', 'proj.npy', '--normals', 'window.npy'],
     'normals'),
    (['--view-matrix', '1,2,3'], '16 numbers'),
    (['--proj-matrix', 'proj.npy', '--intrinsics', '1,1,1,1'], 'not both'),
    (['--near', '1'], 'belongs to --depth'),
])
def test_render_depth_errors(frame, capsys, extra, message):
    f = frame['folder']
    extra = [str(f / e) if e.endswith('.npy') else e for e in extra]
    if '--view-matrix' not in extra:
        extra += ['--view-matrix', str(f / 'view.npy')]
    capsys.readouterr()
    assert main(frame['args'] + extra + ['--out', str(f / 'err.png')]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith('voxao: error:') and message in err[0], err
    assert not (f / 'err.png').exists()
