"""Cameras from other conventions (OpenGL view/projection, OpenCV, trimesh, poses) and the
orthographic camera: every constructor reproduces the primary rays of the convention it reads
(to 1e-6), every stage's kernel uses the same pixel mapping as camera.py."""
import numpy as np
import pytest

from voxao_cl import VoxaoError
from voxao_cl.camera import (Camera, depth_from_view_z, near_far_from_projection,
                             view_z_from_depth)

W, H = 37, 23


def frustum(l, r, b, t, n, f):
    """glFrustum."""
    return np.array([[2 * n / (r - l), 0, (r + l) / (r - l), 0],
                     [0, 2 * n / (t - b), (t + b) / (t - b), 0],
                     [0, 0, -(f + n) / (f - n), -2 * f * n / (f - n)],
                     [0, 0, -1, 0]])


def ortho(l, r, b, t, n, f):
    """glOrtho."""
    return np.array([[2 / (r - l), 0, 0, -(r + l) / (r - l)],
                     [0, 2 / (t - b), 0, -(t + b) / (t - b)],
                     [0, 0, -2 / (f - n), -(f + n) / (f - n)],
                     [0, 0, 0, 1]])


def look_at(eye, target, up):
    """gluLookAt: world -> eye."""
    f = np.subtract(target, eye) / np.linalg.norm(np.subtract(target, eye))
    s = np.cross(f, up) / np.linalg.norm(np.cross(f, up))
    u = np.cross(s, f)
    m = np.eye(4)
    m[0, :3], m[1, :3], m[2, :3] = s, u, -f
    m[:3, 3] = -m[:3, :3] @ eye
    return m


def gl_pixel_rays(view, proj, width, height):
    """Primary rays of an OpenGL camera, straight from the matrices: the pixel centres' NDC
    points on the near and far planes mapped back by inv(P V). Origins, unit directions."""
    jj, ii = np.mgrid[0:height, 0:width]
    x = 2 * (ii + 0.5) / width - 1
    y = 1 - 2 * (jj + 0.5) / height   # row 0 at the top, window y from the bottom
    inv = np.linalg.inv(proj @ view)

    def back(z):
        p = np.stack([x, y, np.full_like(x, z, dtype=float), np.ones_like(x, dtype=float)], -1)
        w = p @ inv.T
        return w[..., :3] / w[..., 3:]

    a, b = back(-1.0), back(1.0)
    d = (b - a) / np.linalg.norm(b - a, axis=-1, keepdims=True)
    return a, d


def assert_same_rays(cam, origins, dirs, tol=1e-6):
    """Directions equal; origins on the same lines (a pinhole's are all the eye)."""
    np.testing.assert_allclose(cam.ray_directions(), dirs, atol=tol)
    rel = origins - cam.ray_origins()
    off_line = rel - (rel * dirs).sum(-1, keepdims=True) * dirs
    assert np.abs(off_line).max() < tol * max(1.0, np.abs(origins).max())


def test_from_view_projection_perspective_off_centre():
    view = look_at((0.3, 1.2, 4.0), (0.1, 0.0, -0.2), (0.0, 1.0, 0.1))
    proj = frustum(-0.31, 0.17, -0.12, 0.2, 0.5, 30.0)   # off centre, fx != fy
    cam = Camera.from_view_projection(view, proj, W, H)
    origins, dirs = gl_pixel_rays(view, proj, W, H)
    assert_same_rays(cam, origins, dirs)
    assert np.allclose(near_far_from_projection(proj), (0.5, 30.0))
    # and back: the camera's own matrices are the ones it came from
    np.testing.assert_allclose(cam.view_matrix(), view, atol=1e-12)
    np.testing.assert_allclose(cam.projection_matrix(0.5, 30.0), proj, atol=1e-12)


def test_from_view_projection_orthographic():
    view = look_at((2.0, 3.0, 1.0), (0.0, 0.0, 0.0), (0.0, 1.0, 0.0))
    proj = ortho(-1.3, 0.9, -0.4, 0.7, 0.1, 12.0)
    cam = Camera.from_view_projection(view, proj, W, H)
    assert cam.orthographic
    origins, dirs = gl_pixel_rays(view, proj, W, H)
    assert_same_rays(cam, origins, dirs)
    np.testing.assert_allclose(cam.projection_matrix(0.1, 12.0), proj, atol=1e-12)
    assert np.allclose(near_far_from_projection(proj), (0.1, 12.0))
    # orthographic window depth is affine in z
    z = np.linspace(0.2, 11.0, 9)
    d = depth_from_view_z(z, 'window', 0.1, 12.0, orthographic=True)
    clip_z = proj[2, 2] * -z + proj[2, 3]
    assert np.allclose(d, 0.5 * clip_z + 0.5)
    assert np.allclose(view_z_from_depth(d, 'window', 0.1, 12.0, True), z)
    r = depth_from_view_z(z, 'reverse', 0.1, 12.0, orthographic=True)
    assert np.allclose(view_z_from_depth(r, 'reverse', 0.1, 12.0, True), z)


def test_from_view_projection_refuses_what_it_cannot_represent():
    view = look_at((0, 0, 3.0), (0, 0, 0), (0, 1, 0))
    proj = frustum(-0.1, 0.1, -0.1, 0.1, 0.1, 10.0)
    with pytest.raises(VoxaoError, match='rotation'):
        Camera.from_view_projection(view @ np.diag([2.0, 2.0, 2.0, 1.0]), proj, 8, 8)
    with pytest.raises(VoxaoError, match='transpose'):
        Camera.from_view_projection(view, frustum(-0.1, 0.2, -0.1, 0.1, 0.1, 10.0).T, 8, 8)
    with pytest.raises(VoxaoError, match='4x4'):
        Camera.from_view_projection(np.eye(3), proj, 8, 8)


def test_from_opencv_reprojects_pixel_centres():
    K = np.array([[310.0, 0.0, 14.2], [0.0, 270.0, 12.9], [0.0, 0.0, 1.0]])   # fx != fy
    rvec = np.array([0.2, -0.5, 0.1])
    angle = np.linalg.norm(rvec)
    k = rvec / angle
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    R = np.eye(3) + np.sin(angle) * kx + (1 - np.cos(angle)) * kx @ kx      # Rodrigues
    t = np.array([0.3, -0.1, 5.0])
    cam = Camera.from_opencv(K, R, t, W, H)
    pts = cam.ray_origins() + 2.5 * cam.ray_directions()
    x_cam = pts @ R.T + t
    uv = x_cam @ K.T
    uv = uv[..., :2] / uv[..., 2:]
    jj, ii = np.mgrid[0:H, 0:W]
    # OpenCV: pixel (i, j)'s centre is at (u, v) = (i, j)
    assert np.abs(uv[..., 0] - ii).max() < 1e-6 and np.abs(uv[..., 1] - jj).max() < 1e-6
    # the OpenCV rays, built directly, are this camera's rays
    d = np.stack([(ii - K[0, 2]) / K[0, 0], (jj - K[1, 2]) / K[1, 1], np.ones((H, W))], -1)
    d = d @ R                                    # camera -> world (R^T d)
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    assert_same_rays(cam, np.broadcast_to(-R.T @ t, d.shape), d)
    with pytest.raises(VoxaoError, match='skew'):
        Camera.from_opencv(K + [[0, 1.0, 0], [0, 0, 0], [0, 0, 0]], R, t, W, H)


def test_from_trimesh_scene_camera():
    trimesh = pytest.importorskip('trimesh')
    scene = trimesh.Scene(trimesh.creation.box())
    scene.camera.resolution = (W, H)
    scene.camera.fov = (70.0, 40.0)            # independent fovs: fx != fy per pixel
    rotation = trimesh.transformations.euler_matrix(0.4, -0.3, 0.2)
    scene.camera_transform = scene.camera.look_at(scene.bounds, rotation=rotation,
                                                  distance=4.0)
    cam = Camera.from_trimesh(scene)
    origins, vectors, pixels = scene.camera_rays()
    # trimesh's pixel indices count rows from the bottom
    dirs = np.full((H, W, 3), np.nan)
    dirs[H - 1 - pixels[:, 1], pixels[:, 0]] = vectors
    assert np.isfinite(dirs).all()
    assert_same_rays(cam, np.broadcast_to(origins[0], dirs.shape), dirs)
    assert np.allclose(cam.eye, origins[0])


def test_from_pose_is_the_inverse_view_matrix():
    cam0 = Camera((1.0, 2.0, 3.0), (0.2, 0.1, -0.4), (0.1, 1.0, 0.0), 55.0, W, H)
    pose = np.linalg.inv(cam0.view_matrix())      # camera -> world, OpenGL axes
    cam = Camera.from_pose(pose, 55.0, W, H)
    np.testing.assert_allclose(cam.ray_directions(), cam0.ray_directions(), atol=1e-12)
    np.testing.assert_allclose(cam.view_matrix(), cam0.view_matrix(), atol=1e-12)
    # pyrender's convention: a camera at z = 5 with identity rotation looks down -z
    pose = np.eye(4)
    pose[2, 3] = 5.0
    cam = Camera.from_pose(pose, 40.0, 9, 9)
    assert np.allclose(cam.ray_directions()[4, 4], [0, 0, -1])
    assert np.allclose(cam.eye, [0, 0, 5])
    ortho_cam = Camera.from_pose(pose, 40.0, 9, 9, ortho_height=2.0)
    assert np.allclose(ortho_cam.ray_origins()[0, 0], [-1 + 1 / 9, 1 - 1 / 9, 5])


def test_orthographic_camera_pixels_and_matrices():
    cam = Camera.orthographic_view((0.5, 4.0, 1.0), (0.0, 0.0, 0.0), (0.0, 0.0, -1.0),
                                   view_height=3.0, width=W, height=H)
    assert cam.orthographic and np.allclose(cam.ray_directions(), cam.basis()[2])
    near, far = 0.5, 9.0
    pts = cam.ray_origins() + 2.0 * cam.ray_directions()
    clip = np.concatenate([pts, np.ones((H, W, 1))], -1) @ (cam.projection_matrix(near, far)
                                                            @ cam.view_matrix()).T
    ndc = clip[..., :3] / clip[..., 3:]
    jj, ii = np.mgrid[0:H, 0:W]
    assert np.allclose((ndc[..., 0] + 1) / 2 * W - 0.5, ii)
    assert np.allclose((1 - ndc[..., 1]) / 2 * H - 0.5, jj)
    width_world = np.linalg.norm(cam.ray_origins()[0, -1] - cam.ray_origins()[0, 0]) * W / (W - 1)
    assert np.isclose(width_world, 3.0 * W / H)
    # resizing and orbiting keep the mapping
    assert cam.orbit(30.0).orthographic and cam.resized(2 * W, 2 * H).ortho_height == 3.0
    with pytest.raises(VoxaoError, match='orthographic'):
        Camera((0, 0, 3), (0, 0, 0), ortho_height=-1.0)


def test_gbuffer_save_load_keeps_the_mapping(tmp_path, runtime):
    from voxao_cl.gbuffer import GBuffer, render_gbuffer
    from voxao_cl.shapes import sphere
    for cam in (Camera((0, 0, 3.0), (0, 0, 0), width=16, height=12,
                       intrinsics=(20.0, 15.0, 7.0, 5.5)),
                Camera.orthographic_view((0, 0, 3.0), (0, 0, 0), view_height=2.5, width=16,
                                         height=12)):
        gb = render_gbuffer(sphere(1.0, 2), cam, runtime)
        gb.save(tmp_path / 'g.npz')
        back = GBuffer.load(tmp_path / 'g.npz')
        assert back.camera.pixel_mapping() == pytest.approx(cam.pixel_mapping())
        assert back.camera.orthographic == cam.orthographic
        np.testing.assert_allclose(back.camera.ray_origins(), cam.ray_origins(), atol=1e-12)


@pytest.mark.parametrize('which', ['off_centre', 'orthographic'])
def test_kernels_use_the_same_pixel_mapping(runtime, which):
    """Primary-ray kernel and unprojection kernel against camera.py for the generalised
    mappings: hit distances on a plane and unprojected positions."""
    from voxao_cl import numpy_ref
    from voxao_cl.ao import Unprojector
    from voxao_cl.gbuffer import trace_primary
    from voxao_cl.bvh import BVH
    from voxao_cl.mesh import Mesh
    from voxao_cl.voxels import VoxelGrid
    if which == 'off_centre':
        cam = Camera((0.3, 2.0, 0.4), (0.1, 0.0, 0.0), (0, 0, -1), width=W, height=H,
                     intrinsics=(30.0, 22.0, 8.3, 15.1))
    else:
        cam = Camera.orthographic_view((0.3, 2.0, 0.4), (0.1, 0.0, 0.0), (0, 0, -1),
                                       view_height=1.7, width=W, height=H)
    s = 5.0
    plane = Mesh(np.array([[-s, 0, -s], [s, 0, -s], [s, 0, s], [-s, 0, s]], float),
                 np.array([[0, 2, 1], [0, 3, 2]]))
    bvh = BVH(plane)
    raw = trace_primary(bvh, cam, runtime)
    o, d = cam.ray_origins(), cam.ray_directions()
    t = -o[..., 1] / d[..., 1]
    assert (raw['tri_id'] >= 0).all()
    np.testing.assert_allclose(raw['distance'], t, rtol=2e-6)
    hit = raw['pos_local'].astype(np.float64) + bvh.origin_world
    np.testing.assert_allclose(hit, o + t[..., None] * d, atol=2e-6)
    near, far = 0.5, 6.0
    grid = VoxelGrid(np.zeros((4, 4, 4), np.uint8), np.array([-1.0, -1.0, -1.0]), 0.02)
    normals = np.tile([0.0, 1.0, 0.0], (H, W, 1))
    z = t * (d @ cam.basis()[2])
    pixels = np.arange(W * H)
    for kind in ('distance', 'window', 'reverse', 'linear'):
        depth = t if kind == 'distance' else depth_from_view_z(z, kind, near, far,
                                                                cam.orthographic)
        plist, pos, _, n, _ = Unprojector(runtime).run(cam, depth.astype(np.float32), normals,
                                                       grid, kind, near, far)
        order = np.argsort(plist.get()[:n])
        got = pos.get().reshape(-1, 4)[:n][order, :3]
        ref = numpy_ref.unproject(pixels, t.ravel(), cam, grid.origin_world, grid.voxel_size)
        tol = 2e-2 if kind == 'window' else 2e-3  # voxels; float32 window depth is coarse
        assert n == W * H and np.abs(got - ref).max() < tol, kind
