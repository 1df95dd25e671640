"""Baking AO onto meshes: receivers, closed-form scenes, exporters (trimesh round trips), CLI."""
import json
import os
import struct

import numpy as np
import pytest

from conftest import shared_mesh

from voxao_cl import Mesh, Scene, VoxaoError
from voxao_cl.bake import (bake_texture, bake_vertices, dilate, edge_stats, rasterize_uv,
                           textured_mesh, vertex_normals, weld_vertices)
from voxao_cl.cli import main
from voxao_cl.export import export, vertex_colors

trimesh = pytest.importorskip('trimesh')

# plane under a sphere (NOTES.md): V = 1 - a^2 h / (h^2 + d^2)^(3/2), sphere fully above
# the horizon of every plane point; the radius reaches the far side of the sphere everywhere
SPHERE_A, SPHERE_H, PLANE_HALF = 0.5, 1.0, 1.5
FAR_RADIUS = 3.0


def grid_plane(n=25, half=PLANE_HALF):
    """(vertices, faces, uv) of an upward-facing square in z = 0, uv = the xy square."""
    t = np.linspace(-half, half, n)
    x, y = np.meshgrid(t, t)
    v = np.column_stack([x.ravel(), y.ravel(), np.zeros(n * n)])
    i = np.arange(n * n).reshape(n, n)
    a, b, c, d = i[:-1, :-1].ravel(), i[:-1, 1:].ravel(), i[1:, 1:].ravel(), i[1:, :-1].ravel()
    f = np.concatenate([np.column_stack([a, b, c]), np.column_stack([a, c, d])])
    uv = (v[:, :2] + half) / (2 * half)
    return v, f, uv


def plane_under_sphere(n=25):
    v, f, uv = grid_plane(n)
    s = trimesh.creation.icosphere(subdivisions=4, radius=SPHERE_A)
    sv = np.asarray(s.vertices) + [0, 0, SPHERE_H]
    mesh = Mesh(np.vstack([v, sv]), np.vstack([f, np.asarray(s.faces) + len(v)]), name='ps')
    return mesh, len(v), uv


def closed_form(points):
    d2 = points[:, 0] ** 2 + points[:, 1] ** 2
    return 1.0 - SPHERE_A ** 2 * SPHERE_H / (SPHERE_H ** 2 + d2) ** 1.5


# -- receivers ---------------------------------------------------------------------------------
def test_vertex_normals_area_weighted():
    # a vertex shared by a large face tilted one way and a small one tilted the other
    v = np.array([[0, 0, 0], [4, 0, 0], [0, 4, 0], [0, 0, 0], [-1, 0, 0.0], [0, 0, 1]])
    f = np.array([[0, 1, 2], [3, 5, 4]])  # second face: normal -y... shares vertex by position
    n, stats, used = vertex_normals(Mesh(v, f))
    c0 = np.cross(v[1] - v[0], v[2] - v[0])
    c1 = np.cross(v[5] - v[3], v[4] - v[3])
    want = (c0 + c1) / np.linalg.norm(c0 + c1)
    np.testing.assert_allclose(n[0], want, atol=1e-12)
    np.testing.assert_allclose(n[3], want, atol=1e-12)  # welded with vertex 0
    assert stats['welded_vertices'] == 5 and used.all()


def test_vertex_normals_fallbacks_are_counted():
    # two copies of one triangle with opposite winding (a two-sided sheet: the sums cancel),
    # a triangle of zero area, and a vertex no face uses
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [5, 5, 5], [6, 5, 5], [7, 5, 5],
                  [9, 9, 9.0]])
    f = np.array([[0, 1, 2], [0, 2, 1], [3, 4, 5]])
    n, stats, used = vertex_normals(Mesh(v, f))
    assert np.isfinite(n).all()
    np.testing.assert_allclose(np.linalg.norm(n, axis=1), 1.0)
    assert stats['normal_cancelled'] == 3
    assert stats['normal_missing'] == 3
    assert stats['degenerate_faces'] == 1
    assert stats['unreferenced'] == 1 and not used[6]
    assert abs(n[0, 2]) == pytest.approx(1.0)  # the sheet's own normal, one side

    vis, bstats = bake_vertices(Mesh(v, f), estimator=lambda p, q: np.zeros(len(p)),
                                return_stats=True)
    assert vis[6] == 1.0 and bstats['unreferenced'] == 1


def test_edge_stats_open_and_nonmanifold():
    v, f, _ = grid_plane(3)  # 2x2 quads: 8 boundary edges
    assert edge_stats(f) == dict(boundary_edges=8, nonmanifold_edges=0)
    fins = np.array([[0, 1, 2], [0, 1, 3], [0, 1, 4]])  # three faces on edge (0, 1)
    assert edge_stats(fins)['nonmanifold_edges'] == 1


def test_weld_by_position():
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 0, 0.0]])
    w = weld_vertices(v)
    assert w[0] == w[2] != w[1]


def test_rasterize_covers_the_charts_exactly():
    v, f, uv = grid_plane(5)
    mesh = Mesh(v, f)
    size = 16
    face, bary = rasterize_uv(mesh, uv, size)
    assert (face >= 0).all()  # the charts tile the square
    corners = v[f[face]]                                           # (S, S, 3, 3)
    pos = np.einsum('ijk,ijkd->ijd', bary, corners)
    j, i = np.mgrid[0:size, 0:size]
    u, vv = (i + 0.5) / size, 1.0 - (j + 0.5) / size
    np.testing.assert_allclose(pos[..., 0], -PLANE_HALF + 2 * PLANE_HALF * u, atol=1e-12)
    np.testing.assert_allclose(pos[..., 1], -PLANE_HALF + 2 * PLANE_HALF * vv, atol=1e-12)


def test_rasterize_half_square_and_dilate():
    mesh = Mesh(np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0.0]]), np.array([[0, 1, 2]]))
    uv = np.array([[0, 0], [0.5, 0], [0, 0.5]])
    face, _ = rasterize_uv(mesh, uv, 32)
    covered = face >= 0
    # texel centres strictly inside u + v < 1/2 within the bottom-left quarter
    j, i = np.mgrid[0:32, 0:32]
    u, vv = (i + 0.5) / 32, 1.0 - (j + 0.5) / 32
    np.testing.assert_array_equal(covered, (u + vv <= 0.5 + 1e-12) & (u <= 0.5) & (vv <= 0.5))
    tex = np.where(covered, 0.25, np.nan).astype(np.float32)
    out, filled = dilate(tex, covered, 2)
    from scipy.ndimage import distance_transform_edt
    ring = ~covered & (distance_transform_edt(~covered) <= 2)
    assert filled == ring.sum() > 0
    assert (out[ring] == 0.25).all() and np.isnan(out[~covered & ~ring]).all()


# -- closed form -------------------------------------------------------------------------------
def test_reference_bake_plane_under_sphere(runtime):
    mesh, n_plane, _ = plane_under_sphere()
    vis, stats = bake_vertices(mesh, radius=FAR_RADIUS, method='reference', samples=2048,
                               device=runtime, return_stats=True)
    want = closed_form(mesh.vertices[:n_plane])
    err = vis[:n_plane] - want
    # 2048 rays: i.i.d. standard error <= 0.011 (Sobol does better: max 0.005 measured);
    # the icosphere is within 0.3% of the sphere
    assert np.abs(err).max() < 0.02
    assert abs(err.mean()) < 0.002
    assert stats['boundary_edges'] > 0 and stats['samples'] == 2048


def test_voxel_bake_plane_under_sphere(runtime):
    mesh, n_plane, _ = plane_under_sphere()
    vis = bake_vertices(mesh, radius=FAR_RADIUS, resolution=96, device=runtime)
    err = vis[:n_plane] - closed_form(mesh.vertices[:n_plane])
    assert np.sqrt(np.mean(err ** 2)) < 0.015  # 0.0103 measured (0.015 at N=64)
    assert vis.dtype == np.float32 and vis.shape == (len(mesh.vertices),)


def test_texture_bake_plane_under_sphere(runtime):
    mesh, n_plane, uv_plane = plane_under_sphere(9)
    # UVs: the plane fills the square, the sphere is squeezed into one texel column
    uv = np.vstack([uv_plane, np.zeros((len(mesh.vertices) - n_plane, 2))])
    size = 24
    tex, stats = bake_texture(mesh, size=size, uv=uv, radius=FAR_RADIUS, method='reference',
                              samples=1024, device=runtime, return_stats=True)
    j, i = np.mgrid[0:size, 0:size]
    pts = np.column_stack([(-PLANE_HALF + 2 * PLANE_HALF * (i + 0.5) / size).ravel(),
                           (-PLANE_HALF + 2 * PLANE_HALF * (1 - (j + 0.5) / size)).ravel()])
    want = closed_form(pts).reshape(size, size)
    assert stats['texels_covered'] == size * size
    assert np.abs(tex - want).max() < 0.025 and abs((tex - want).mean()) < 0.003  # 0.007, 2e-4


def test_buried_receivers_are_traced(runtime):
    # a sphere inside a closed sphere: every ray from the inner one hits the outer shell
    # within the radius (V = 0); the solid-filled voxels around it have no elements, so the
    # voxel far field alone would see open sky there
    inner = trimesh.creation.icosphere(subdivisions=2, radius=0.3)
    outer = trimesh.creation.icosphere(subdivisions=3, radius=1.0)
    n_inner = len(inner.vertices)
    mesh = Mesh(np.vstack([inner.vertices, outer.vertices]),
                np.vstack([inner.faces, np.asarray(outer.faces) + n_inner]), name='nested')
    vis, stats = bake_vertices(mesh, radius=2.5, resolution=48, device=runtime,
                               return_stats=True, far_mesh_vox=0)
    assert stats['buried'] == n_inner and stats['buried_samples'] == 256
    assert (vis[:n_inner] == 0).all()
    assert vis[n_inner:].min() > 0.99  # the outside sees nothing
    # by default the clustered mesh takes the radius beyond the rays: nothing is buried
    vis, stats = bake_vertices(mesh, radius=2.5, resolution=48, device=runtime,
                               return_stats=True)
    assert 'buried' not in stats and (vis[:n_inner] == 0).all()
    assert vis[n_inner:].min() > 0.99
    # at R = 1 a disc of the radius holds ~370 of its triangles: the rays take the whole
    # radius (constants.HYBRID_WHOLE_RADIUS_TRIS), ask no voxel, and nothing is buried
    vis, stats = bake_vertices(mesh, radius=1.0, resolution=48, device=runtime,
                               return_stats=True)
    assert 'buried' not in stats and (vis[:n_inner] == 0).all()
    assert vis[n_inner:].min() > 0.99


# -- API ---------------------------------------------------------------------------------------
def test_custom_estimator_and_bad_ones():
    v, f, _ = grid_plane(4)
    seen = {}

    def quarter(points, normals):
        seen['n'] = normals
        return np.full(len(points), 0.25)
    vis = bake_vertices(Mesh(v, f), estimator=quarter)
    np.testing.assert_array_equal(vis, np.float32(0.75))
    np.testing.assert_allclose(seen['n'], [[0, 0, 1]] * len(v))
    with pytest.raises(VoxaoError, match='one occlusion per point'):
        bake_vertices(Mesh(v, f), estimator=lambda p, n: np.zeros(3))
    with pytest.raises(VoxaoError, match='function'):
        bake_vertices(Mesh(v, f), estimator=3)


def test_bad_arguments(runtime):
    v, f, uv = grid_plane(4)
    mesh = Mesh(v, f)
    with pytest.raises(VoxaoError, match='no UV'):
        bake_texture(mesh, size=8)
    with pytest.raises(VoxaoError, match='one UV per vertex'):
        bake_texture(mesh, size=8, uv=uv[:-1])
    with pytest.raises(VoxaoError, match='texture size'):
        bake_texture(mesh, size=0, uv=uv)
    with pytest.raises(VoxaoError, match='margin'):
        bake_texture(mesh, size=8, uv=uv, margin=-1)
    with pytest.raises(VoxaoError, match='samples'):
        bake_vertices(mesh, method='binned', samples=64, device=runtime)
    with pytest.raises(VoxaoError, match='reference method takes'):
        bake_vertices(mesh, method='reference', resolution=64, device=runtime)
    with pytest.raises(VoxaoError, match='not buried_samples'):
        bake_vertices(mesh, method='reference', buried_samples=64, device=runtime)
    with pytest.raises(VoxaoError, match='buried_samples must be'):
        bake_vertices(mesh, buried_samples=-1, device=runtime)
    with pytest.raises(VoxaoError, match='unknown method'):
        bake_vertices(mesh, method='nope', device=runtime)
    with pytest.raises(VoxaoError, match='radius'):
        bake_vertices(mesh, radius=-1.0, device=runtime)


def test_scene_is_reused(runtime):
    mesh, _, _ = plane_under_sphere(9)
    scene = Scene(mesh, resolution=48, radius=1.0, device=runtime)
    a = bake_vertices(scene)
    b = bake_vertices(mesh, radius=1.0, resolution=48, device=runtime)
    np.testing.assert_array_equal(a, b)
    with pytest.raises(VoxaoError, match='voxelized at 48'):
        bake_vertices(scene, resolution=64)


def test_unwrap_when_asked(runtime):
    pytest.importorskip('xatlas')
    box = trimesh.creation.box()
    tm, uv = textured_mesh(box, unwrap=True)
    assert uv.shape == (len(tm.vertices), 2) and len(tm.faces) == 12
    tex, stats = bake_texture(tm, size=32, uv=uv, device=runtime, resolution=32,
                              return_stats=True)
    covered = np.isfinite(tex)
    assert stats['texels_covered'] > 0 and covered.sum() >= stats['texels_covered']
    # a convex box: nothing but its own faces, which never occlude a face point
    assert np.nanmin(tex) > 0.9


# -- exporters ---------------------------------------------------------------------------------
@pytest.fixture
def baked():
    v, f, uv = grid_plane(6)
    mesh = Mesh(v, f, name='plane')
    rng = np.random.default_rng(3)
    vis = rng.random(len(v)).astype(np.float32)
    vis[:3] = [0.0, 1.0, 0.5]
    tex = rng.random((16, 16)).astype(np.float32)
    return mesh, vis, uv, tex


def _grey_ok(colors, vis):
    colors = np.asarray(colors)
    assert colors.dtype == np.uint8 and colors.shape == (len(vis), 4)
    assert (colors[:, 3] == 255).all()
    assert (colors[:, 0] == colors[:, 1]).all() and (colors[:, 0] == colors[:, 2]).all()
    assert np.abs(colors[:, 0] / 255.0 - vis).max() <= 0.5 / 255 + 1e-7


def test_ply_round_trip(tmp_path, baked):
    mesh, vis, _, _ = baked
    export(tmp_path / 'm.ply', mesh, vis)
    t = trimesh.load(tmp_path / 'm.ply', process=False)
    ao = t.metadata['_ply_raw']['vertex']['data']['ao']
    assert ao.dtype == np.float32 and np.array_equal(ao, vis)  # exactly
    _grey_ok(t.visual.vertex_colors, vis)
    np.testing.assert_array_equal(t.vertices, mesh.vertices)
    np.testing.assert_array_equal(t.faces, mesh.faces)


def _glb_accessor(path, name):
    """COLOR_0 (or another attribute) of the first primitive, read straight from the GLB."""
    data = open(path, 'rb').read()
    (js_len,) = struct.unpack_from('<I', data, 12)
    gltf = json.loads(data[20:20 + js_len])
    binary = data[20 + js_len + 8:]
    acc = gltf['accessors'][gltf['meshes'][0]['primitives'][0]['attributes'][name]]
    view = gltf['bufferViews'][acc['bufferView']]
    width = {'VEC2': 2, 'VEC3': 3, 'VEC4': 4}[acc['type']]
    dtype = {5121: np.uint8, 5126: np.float32}[acc['componentType']]
    return gltf, np.frombuffer(binary, dtype, acc['count'] * width,
                               view['byteOffset']).reshape(-1, width)


def test_glb_round_trip(tmp_path, baked):
    mesh, vis, uv, tex = baked
    export(tmp_path / 'c.glb', mesh, vis)
    g = list(trimesh.load(tmp_path / 'c.glb', process=False).geometry.values())[0]
    _grey_ok(g.visual.vertex_colors, vis)
    np.testing.assert_allclose(g.vertices, mesh.vertices, atol=1e-6)

    export(tmp_path / 't.glb', mesh, vis, uv, tex)
    g = list(trimesh.load(tmp_path / 't.glb', process=False).geometry.values())[0]
    np.testing.assert_allclose(g.visual.uv, uv, atol=1e-6)
    occ = np.asarray(g.visual.material.occlusionTexture)
    assert np.abs(occ / 255.0 - tex).max() <= 0.5 / 255 + 1e-7
    gltf, colors = _glb_accessor(tmp_path / 't.glb', 'COLOR_0')
    _grey_ok(colors, vis)
    assert gltf['materials'][0]['occlusionTexture'] == {'index': 0}
    assert not (tmp_path / 't_ao.png').exists()  # embedded; a PNG only when asked


def test_obj_round_trip(tmp_path, baked):
    mesh, vis, uv, tex = baked
    export(tmp_path / 'c.obj', mesh, vis)
    t = trimesh.load(tmp_path / 'c.obj', process=False)
    _grey_ok(t.visual.vertex_colors, vis)

    written = export(tmp_path / 't.obj', mesh, vis, uv, tex)
    assert sorted(os.path.basename(p) for p in written) == ['t.mtl', 't.obj', 't_ao.png']
    t = trimesh.load(tmp_path / 't.obj', process=False)
    np.testing.assert_allclose(t.visual.uv, uv, atol=1e-8)
    img = np.asarray(t.visual.material.image.convert('L'))
    assert np.abs(img / 255.0 - tex).max() <= 0.5 / 255 + 1e-7
    assert 'map_Ka t_ao.png' in (tmp_path / 't.mtl').read_text()


def test_failed_export_leaves_files_untouched(tmp_path, baked):
    mesh, vis, uv, tex = baked
    out = tmp_path / 'm.obj'
    out.write_text('old')
    (tmp_path / 'm.mtl').write_text('old mtl')
    with pytest.raises(VoxaoError, match='does not exist'):
        export(out, mesh, vis, uv, tex, texture_path=tmp_path / 'missing' / 'ao.png')
    assert out.read_text() == 'old' and (tmp_path / 'm.mtl').read_text() == 'old mtl'
    with pytest.raises(VoxaoError, match='vertices'):
        export(out, mesh, vis[:-1])
    assert out.read_text() == 'old'
    assert sorted(p.name for p in tmp_path.iterdir()) == ['m.mtl', 'm.obj']  # no temps


def test_vertex_colors_quantise():
    c = vertex_colors(np.array([0.0, 1.0, 0.5, 1 / 255, np.nan]))
    np.testing.assert_array_equal(c[:, 0], [0, 255, 128, 1, 255])


# -- CLI ---------------------------------------------------------------------------------------
def _obj_with_uv(tmp_path):
    mesh, n_plane, uv_plane = plane_under_sphere(9)
    uv = np.vstack([uv_plane, np.zeros((len(mesh.vertices) - n_plane, 2))])
    path = tmp_path / 'ps.obj'
    export(path, mesh, np.ones(len(mesh.vertices)), uv, np.ones((4, 4)))
    return path, mesh


def test_cli_bake_ply_and_texture(tmp_path, capsys, runtime):
    path, mesh = _obj_with_uv(tmp_path)
    out = tmp_path / 'out.ply'
    # R = 1 reaches from the plane to the sphere (0.5 above it; the default R, 0.45, does not:
    # the exact AO is then 1 everywhere)
    rc = main(['bake', str(path), '--out', str(out), '--texture', '16', '--resolution', '32',
               '--radius', '1.0', '--texture-out', str(tmp_path / 'tex.png'), '--json',
               str(tmp_path / 's.json'), '--no-progress'])
    assert rc == 0
    t = trimesh.load(out, process=False)
    ao = t.metadata['_ply_raw']['vertex']['data']['ao']
    assert len(ao) == len(t.vertices) and (ao >= 0).all() and (ao <= 1).all()
    # the plane under the sphere is darkened: 1 - (a/D)^2 = 0.75 right below it
    assert ao.min() < 0.9
    import imageio.v3 as iio
    assert iio.imread(tmp_path / 'tex.png').shape == (16, 16)
    stats = json.loads((tmp_path / 's.json').read_text())
    assert stats['texture']['texels_covered'] > 0 and stats['resolution'] == 32


@pytest.mark.parametrize('args, message', [
    (['--out', 'x.stl'], '--out must end in'),
    (['--out', 'x.ply', '--texture-out', 'a.png'], 'needs --texture'),
    (['--out', 'x.ply', '--texture', '8', '--texture-out', 'a.jpg'], '.png'),
    (['--out', 'x.ply', '--method', 'reference', '--resolution', '8'], '--samples'),
    (['--out', 'x.ply', '--samples', '8'], 'for --method reference'),
    (['--out', 'x.ply', '--radius', '-1'], 'radius'),
])
def test_cli_bake_errors(tmp_path, capsys, args, message):
    path = shared_mesh('suzanne.obj')
    rc = main(['bake', str(path)] + args)
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and err[-1].startswith('voxao: error:') and message in err[-1]


def test_cli_no_uvs_is_one_line(tmp_path, capsys):
    path = shared_mesh('suzanne.obj')
    out = tmp_path / 'o.glb'
    rc = main(['bake', str(path), '--out', str(out), '--texture', '8'])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and 'no UV coordinates' in err[0] and '--unwrap' in err[0]
    assert not out.exists()


def test_preview_interpolates_the_bake(runtime):
    from voxao_cl import Camera
    from voxao_cl.bake import preview
    v, f, uv = grid_plane(5)
    mesh = Mesh(v, f)
    cam = Camera(eye=(0, 0, 4.0), target=(0, 0, 0), up=(0, 1, 0), width=32, height=32)
    vis = 0.5 + 0.1 * v[:, 0]  # linear in x: barycentric interpolation reproduces it
    img = preview(mesh, visibility=vis, camera=cam, runtime=runtime)
    from voxao_cl.gbuffer import render_gbuffer
    gb = render_gbuffer(mesh, cam, runtime=runtime)
    fg = np.isfinite(img)
    assert fg.sum() > 100 and (fg == gb.mask).all()
    np.testing.assert_allclose(img[fg], 0.5 + 0.1 * gb.pos_world[fg][:, 0], atol=1e-5)
    tex = np.tile(np.linspace(0, 1, 8, dtype=np.float32), (8, 1))  # grows with u (and x)
    img = preview(mesh, uv=uv, texture=tex, camera=cam, runtime=runtime)
    u = (gb.pos_world[fg][:, 0] + PLANE_HALF) / (2 * PLANE_HALF)
    np.testing.assert_allclose(img[fg], tex[0, np.clip((u * 8).astype(int), 0, 7)], atol=1e-6)
    with pytest.raises(VoxaoError, match='not both'):
        preview(mesh, camera=cam)


def test_smooth_texel_normals():
    from voxao_cl.bake import texel_receivers
    # a tent: two faces meeting at a ridge; smooth normals tilt between the face normals
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 1], [1, 1, 1], [0, 2, 0], [1, 2, 0.0]])
    f = np.array([[0, 1, 3], [0, 3, 2], [2, 3, 5], [2, 5, 4]])
    uv = v[:, [0, 1]] / [1, 2]
    mesh = Mesh(v, f)
    face, bary = rasterize_uv(mesh, uv, 16)
    _, flat, _ = texel_receivers(mesh, face, bary)
    _, smooth, degenerate = texel_receivers(mesh, face, bary, smooth=True)
    np.testing.assert_allclose(np.linalg.norm(smooth, axis=1), 1.0)
    np.testing.assert_allclose(flat, mesh.face_normals()[face[face >= 0]])
    assert degenerate == 0 and np.abs(smooth - flat).max() > 0.1  # near the ridge
    # between the slopes' normals (0, -+1, 1)/sqrt(2) at the eaves and (0, 0, 1) at the ridge
    assert (np.abs(smooth[:, 1]) <= np.abs(flat[:, 1]) + 1e-12).all()
    assert np.abs(smooth[:, 0]).max() < 1e-12 and (smooth[:, 2] >= flat[:, 2] - 1e-12).all()
