"""BVH build, ray traversal (closest / any hit) and the G-buffer."""
import numpy as np
import pytest

from conftest import shared_mesh
from voxao_cl import Camera, VoxaoError
from voxao_cl.bvh import BVH, LEAF_SIZE, STACK_SIZE, Tracer
from voxao_cl.camera import depth_from_view_z
from voxao_cl.gbuffer import GBuffer, gbuffer_from_depth, render_gbuffer, trace_primary
from voxao_cl.mesh import Mesh, load_mesh


# -- meshes ------------------------------------------------------------------------------
def icosphere(subdiv=2, radius=1.0, centre=(0.0, 0.0, 0.0)):
    t = (1.0 + 5 ** 0.5) / 2.0
    v = np.array([[-1, t, 0], [1, t, 0], [-1, -t, 0], [1, -t, 0], [0, -1, t], [0, 1, t],
                  [0, -1, -t], [0, 1, -t], [t, 0, -1], [t, 0, 1], [-t, 0, -1], [-t, 0, 1]],
                 float)
    f = np.array([[0, 11, 5], [0, 5, 1], [0, 1, 7], [0, 7, 10], [0, 10, 11], [1, 5, 9],
                  [5, 11, 4], [11, 10, 2], [10, 7, 6], [7, 1, 8], [3, 9, 4], [3, 4, 2],
                  [3, 2, 6], [3, 6, 8], [3, 8, 9], [4, 9, 5], [2, 4, 11], [6, 2, 10],
                  [8, 6, 7], [9, 8, 1]])
    v = v / np.linalg.norm(v, axis=1, keepdims=True)
    for _ in range(subdiv):
        edges = {}
        verts = list(v)
        new_f = []

        def mid(a, b):
            key = (min(a, b), max(a, b))
            if key not in edges:
                p = verts[a] + verts[b]
                verts.append(p / np.linalg.norm(p))
                edges[key] = len(verts) - 1
            return edges[key]
        for a, b, c in f:
            ab, bc, ca = mid(a, b), mid(b, c), mid(c, a)
            new_f += [[a, ab, ca], [b, bc, ab], [c, ca, bc], [ab, bc, ca]]
        v, f = np.array(verts), np.array(new_f)
    return Mesh(v * radius + np.asarray(centre), f, name='icosphere')


def box_mesh(lo=(0, 0, 0), hi=(1, 2, 3)):
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    v = np.array([[(lo, hi)[(k >> a) & 1][a] for a in range(3)] for k in range(8)])
    f = np.array([[0, 2, 1], [1, 2, 3], [4, 5, 6], [5, 7, 6], [0, 1, 4], [1, 5, 4],
                  [2, 6, 3], [3, 6, 7], [0, 4, 2], [2, 4, 6], [1, 3, 5], [3, 7, 5]])
    return Mesh(v, f, name='box')


def random_triangles(n=40, seed=1):
    rng = np.random.default_rng(seed)
    centres = rng.uniform(-1, 1, (n, 1, 3))
    tris = centres + rng.normal(scale=0.3, size=(n, 3, 3))
    return Mesh(tris.reshape(-1, 3), np.arange(3 * n).reshape(n, 3), name='random')


SMALL = {'icosphere': lambda: icosphere(2),
         'random': lambda: random_triangles(),
         'box': lambda: box_mesh(),
         'far_sphere': lambda: icosphere(2, radius=0.5, centre=(1e4, -2e4, 3e4)),
         'one_triangle': lambda: random_triangles(1, seed=3)}


@pytest.fixture(scope='module')
def bunny():
    return load_mesh(shared_mesh('stanford-bunny.obj'))


@pytest.fixture(scope='module')
def bunny_bvh(bunny):
    return BVH(bunny)


# -- brute force reference ----------------------------------------------------------------
def brute_force(tris, org, dirs, tmin=0.0, tmax=np.inf):
    """Möller-Trumbore in float64 over every triangle: (t, tri, min edge barycentric)."""
    v0, v1, v2 = tris[:, 0], tris[:, 1], tris[:, 2]
    e1, e2 = v1 - v0, v2 - v0
    n = len(org)
    best_t = np.full(n, np.inf)
    best_tri = np.full(n, -1)
    best_edge = np.full(n, np.inf)
    near_edge = np.zeros(n, bool)   # any triangle crossed near one of its edges
    for k in range(0, n, 256):
        o, d = org[k:k + 256, None], dirs[k:k + 256, None]
        p = np.cross(d, e2)
        det = (e1 * p).sum(-1)
        with np.errstate(divide='ignore', invalid='ignore'):
            inv = 1.0 / det
            s = o - v0
            u = (s * p).sum(-1) * inv
            q = np.cross(s, e1)
            v = (d * q).sum(-1) * inv
            t = (e2 * q).sum(-1) * inv
        w = 1.0 - u - v
        edge = np.minimum(np.minimum(u, v), w)
        ok = (det != 0) & (edge >= 0) & (t > tmin) & (t < tmax)
        close = (det != 0) & (np.abs(edge) < 1e-5) & (t > tmin) & (t < tmax)
        near_edge[k:k + 256] = close.any(axis=1)
        t = np.where(ok, t, np.inf)
        j = np.argmin(t, axis=1)
        rows = np.arange(len(j))
        best_t[k:k + 256] = t[rows, j]
        best_tri[k:k + 256] = np.where(np.isfinite(t[rows, j]), j, -1)
        best_edge[k:k + 256] = edge[rows, j]
    return best_t, best_tri, near_edge


def random_rays(mesh, n, seed):
    rng = np.random.default_rng(seed)
    b = mesh.bounds
    centre, diag = b.mean(axis=0), np.linalg.norm(b[1] - b[0])
    org = centre + rng.normal(size=(n, 3)) * diag
    aim = centre + rng.normal(size=(n, 3)) * diag * 0.3
    d = aim - org
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    d *= rng.uniform(0.5, 2.0, (n, 1))   # non-unit directions: t in their units
    return org, d


# -- BVH structure ------------------------------------------------------------------------
@pytest.mark.parametrize('name', sorted(SMALL))
@pytest.mark.parametrize('leaf_size', [1, 4, LEAF_SIZE])
def test_bvh_invariants_small(name, leaf_size):
    bvh = BVH(SMALL[name](), leaf_size=leaf_size)
    check_invariants(bvh)
    assert bvh.leaves()[1].max() <= leaf_size


def test_bvh_leaf_size_must_be_positive():
    with pytest.raises(VoxaoError, match='leaf_size must be at least 1'):
        BVH(SMALL[sorted(SMALL)[0]](), leaf_size=0)


def test_bvh_invariants_bunny(bunny_bvh):
    check_invariants(bunny_bvh)
    assert bunny_bvh.build_ms < 3000


def check_invariants(bvh):
    n = bvh.triangle_count
    first, count = bvh.leaves()
    assert (count >= 1).all() and (count <= bvh.leaf_size).all()
    seen = np.zeros(n, int)
    for f, c in zip(first, count):
        seen[f:f + c] += 1
    assert (seen == 1).all(), 'every triangle in exactly one leaf'
    assert sorted(bvh.tri_order) == list(range(n))
    assert bvh.depth < STACK_SIZE
    # leaf boxes are their triangles' box, inner child boxes the union of the grandchildren's
    verts = bvh.tri_vertices
    leaf = bvh.child_count > 0
    for node, side in zip(*np.nonzero(leaf)):
        f, c = bvh.child_ref[node, side], bvh.child_count[node, side]
        tv = verts[f:f + c].reshape(-1, 3)
        assert np.array_equal(tv.min(axis=0), bvh.child_bounds[node, side, 0])
        assert np.array_equal(tv.max(axis=0), bvh.child_bounds[node, side, 1])
    inner = bvh.child_count == 0
    nodes, sides = np.nonzero(inner)
    kids = bvh.child_ref[nodes, sides]
    assert (kids > nodes).all() and (kids < bvh.node_count).all()
    assert len(np.unique(kids)) == len(kids) == bvh.node_count - 1, 'a tree, every node reached'
    parent = bvh.child_bounds[nodes, sides]                     # (K, 2, 3)
    union = np.stack([np.full_like(parent[:, 0], np.inf), np.full_like(parent[:, 1], -np.inf)], 1)
    for c in (0, 1):
        ok = bvh.child_count[kids, c] >= 0
        child = bvh.child_bounds[kids, c]
        union[ok, 0] = np.minimum(union[ok, 0], child[ok, 0])
        union[ok, 1] = np.maximum(union[ok, 1], child[ok, 1])
    assert np.array_equal(union, parent)


def test_bvh_local_origin_keeps_precision():
    mesh = SMALL['far_sphere']()
    bvh = BVH(mesh)
    np.testing.assert_allclose(bvh.origin_world, mesh.bounds.mean(axis=0))
    back = bvh.tri_vertices.astype(np.float64) + bvh.origin_world
    assert np.abs(back - mesh.triangles[bvh.tri_order]).max() < 1e-7


def test_bvh_rejects_bad_mesh():
    with pytest.raises(VoxaoError):
        BVH((np.zeros((3, 3)), np.array([[0, 1, 5]])))


# -- traversal vs brute force --------------------------------------------------------------
@pytest.mark.parametrize('name', sorted(SMALL))
def test_closest_and_any_vs_brute_force(runtime, name):
    mesh = SMALL[name]()
    bvh = BVH(mesh)
    tracer = Tracer(bvh, runtime)
    org, d = random_rays(mesh, 3000, seed=len(name))
    # reference on exactly the float32 geometry and rays the device sees
    tris_local = bvh.tri_vertices.astype(np.float64)
    org_local = bvh.to_local(org).astype(np.float64)
    d32 = d.astype(np.float32).astype(np.float64)
    ref_t, ref_slot, near_edge = brute_force(tris_local, org_local, d32)
    ref_tri = np.where(ref_slot >= 0, bvh.tri_order[np.maximum(ref_slot, 0)], -1)
    t, tri = tracer.closest(org, d)
    assert t.dtype == np.float32 and tri.dtype == np.int32 and t.shape == (len(org),)
    clean = ~near_edge
    assert clean.mean() > 0.95
    hit = ref_tri >= 0
    assert 0.02 < hit.mean() < 0.98, 'the ray batch should both hit and miss'
    np.testing.assert_array_equal(tri[clean] >= 0, hit[clean])
    both = clean & hit & (tri >= 0)
    np.testing.assert_allclose(t[both], ref_t[both], rtol=1e-5,
                               atol=1e-6 * np.linalg.norm(mesh.bounds[1] - mesh.bounds[0]))
    assert np.isinf(t[tri < 0]).all()
    # the same triangle unless another one lies at (almost) the same distance
    assert (tri[both] == ref_tri[both]).mean() > 0.995
    # any hit within a random tmax
    tmax = np.where(np.isfinite(ref_t), ref_t, 10.0) * np.random.default_rng(0).uniform(
        0.5, 1.5, len(org))
    far_enough = np.abs(tmax - ref_t) > 1e-4 * np.maximum(ref_t, 1.0)
    any_hit = tracer.any_hit(org, d, tmax)
    assert any_hit.dtype == bool
    expect = ref_t < tmax
    sel = clean & far_enough
    np.testing.assert_array_equal(any_hit[sel], expect[sel])
    # tmin skips the first hit
    t2, _ = tracer.closest(org, d, tmin=np.where(np.isfinite(ref_t), ref_t * 1.0001, 0.0))
    assert (t2[both] > ref_t[both]).all()


def test_watertight_shared_edges(runtime):
    """Rays aimed exactly at shared edges and vertices of a closed mesh never slip through."""
    mesh = icosphere(3)
    tracer = Tracer(BVH(mesh), runtime)
    f, v = mesh.faces, mesh.vertices
    edge_pts = np.concatenate([(v[f[:, 0]] + v[f[:, 1]]) / 2, (v[f[:, 1]] * 0.3 + v[f[:, 2]] * 0.7),
                               v * 0.999999])      # vertices slightly inside the hull
    rng = np.random.default_rng(5)
    org = rng.normal(size=(len(edge_pts), 3)) * 0.05
    d = edge_pts - org
    t, tri = tracer.closest(org, d)    # from inside: every ray must leave the sphere
    assert (tri >= 0).all()
    np.testing.assert_allclose(t, 1.0, atol=1e-3)


def test_tracer_input_checks(runtime, bunny_bvh):
    tracer = Tracer(bunny_bvh, runtime)
    with pytest.raises(VoxaoError):
        tracer.closest(np.zeros((3, 3)), np.ones((2, 3)))
    with pytest.raises(VoxaoError):
        tracer.any_hit(np.zeros((3, 3)), np.ones((3, 3)), tmax=[1.0, 2.0])
    t, tri = tracer.closest(np.zeros((0, 3)), np.zeros((0, 3)))
    assert t.shape == (0,) and tri.shape == (0,)


def test_chunking_matches(runtime):
    mesh = icosphere(2)
    org, d = random_rays(mesh, 1000, seed=3)
    small = Tracer(BVH(mesh), runtime, chunk=97)
    big = Tracer(small.bvh, runtime)
    np.testing.assert_array_equal(small.closest(org, d)[1], big.closest(org, d)[1])
    np.testing.assert_array_equal(small.any_hit(org, d, 1.0), big.any_hit(org, d, 1.0))


def test_any_hit_ao_rays_bunny(runtime, bunny, bunny_bvh):
    """AO-like rays from the surface: any_hit agrees with closest hit within tmax."""
    rng = np.random.default_rng(2)
    n = 20000
    fi = rng.integers(0, len(bunny.faces), n)
    tv = bunny.triangles[fi]
    uv = rng.random((n, 2))
    uv = np.where(uv.sum(1, keepdims=True) > 1, 1 - uv, uv)
    p = tv[:, 0] + uv[:, :1] * (tv[:, 1] - tv[:, 0]) + uv[:, 1:] * (tv[:, 2] - tv[:, 0])
    nrm = bunny.face_normals()[fi]
    d = rng.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    d = np.where((d * nrm).sum(1, keepdims=True) < 0, -d, d)
    p = p + nrm * 1e-5 * bunny.diagonal
    tmax = 0.1 * bunny.diagonal
    tracer = Tracer(bunny_bvh, runtime)
    hit = tracer.any_hit(p, d, tmax)
    t, tri = tracer.closest(p, d, tmax)
    np.testing.assert_array_equal(hit, tri >= 0)
    assert 0.02 < hit.mean() < 0.9


# -- primary rays and the G-buffer -------------------------------------------------------
def test_camera_rays_match_kernel(runtime):
    """camera.py's ray_directions equals the kernel's rays (from the kernel's own float32 hit
    positions on a big sphere around the eye), and the Tracer agrees with the primary kernel."""
    cam = Camera(eye=(0.3, -0.2, 0.1), target=(1.0, 0.5, -2.0), up=(0, 0, 1), fov_deg=70,
                 width=37, height=23)
    sphere = icosphere(4, radius=50.0, centre=cam.eye + 0.01)
    bvh = BVH(sphere)
    raw = trace_primary(bvh, cam, runtime)
    assert (raw['tri_id'] >= 0).all()
    d = raw['pos_local'].astype(np.float64) - (cam.eye - bvh.origin_world)
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    np.testing.assert_allclose(d, cam.ray_directions(), atol=2e-6)
    dirs = cam.ray_directions().reshape(-1, 3)
    t, tri = Tracer(bvh, runtime).closest(np.broadcast_to(cam.eye, dirs.shape), dirs)
    # float32 rounding of the two ray constructions differs: an edge pixel may flip
    assert (tri.reshape(cam.height, cam.width) == raw['tri_id']).mean() > 0.99
    np.testing.assert_allclose(t.reshape(cam.height, cam.width), raw['distance'], rtol=2e-5)


@pytest.fixture(scope='module')
def bunny_gbuffer(runtime, bunny_bvh, bunny):
    cam = Camera.default_for_bounds(bunny.bounds, 512, 512)
    return render_gbuffer(bunny_bvh, cam, runtime)


def test_gbuffer_vs_embree(bunny, bunny_gbuffer):
    ray_pyembree = pytest.importorskip('trimesh.ray.ray_pyembree')
    try:
        intersector = ray_pyembree.RayMeshIntersector(bunny.to_trimesh())
    except Exception as exc:  # embreex missing or broken
        pytest.skip(f'Embree unavailable: {exc}')
    gb = bunny_gbuffer
    cam = gb.camera
    dirs = cam.ray_directions().reshape(-1, 3)
    orig = np.broadcast_to(cam.eye, dirs.shape)
    tri, ray, loc = intersector.intersects_id(orig, dirs, multiple_hits=False,
                                              return_locations=True)
    n = cam.width * cam.height
    e_mask = np.zeros(n, bool)
    e_mask[ray] = True
    e_tri = np.full(n, -1)
    e_tri[ray] = tri
    e_dist = np.full(n, np.inf)
    e_dist[ray] = np.linalg.norm(loc - cam.eye, axis=1)
    mask = gb.mask.ravel()
    assert (mask == e_mask).mean() >= 0.999
    both = mask & e_mask
    assert both.sum() > 0.1 * n
    err = np.abs(gb.distance.ravel()[both] - e_dist[both])
    assert err.max() < 1e-4 * bunny.diagonal
    assert (gb.tri_id.ravel()[both] == e_tri[both]).mean() > 0.99
    pos_err = np.linalg.norm(gb.pos_world.reshape(-1, 3)[ray] - loc, axis=1)[both[ray]]
    assert pos_err.max() < 1e-4 * bunny.diagonal


def test_gbuffer_fields(bunny, bunny_gbuffer):
    gb = bunny_gbuffer
    h, w = gb.shape
    assert gb.mask.shape == (h, w) and gb.mask.dtype == bool
    assert gb.distance.dtype == np.float32 and gb.pos_world.dtype == np.float64
    assert gb.normal_world.dtype == np.float32 and gb.tri_id.dtype == np.int32
    assert gb.depth.dtype == np.float32
    fg = gb.mask
    assert gb.foreground_count == fg.sum() > 0
    assert np.isinf(gb.distance[~fg]).all() and np.isnan(gb.pos_world[~fg]).all()
    assert np.isnan(gb.normal_world[~fg]).all() and (gb.tri_id[~fg] == -1).all()
    assert (gb.depth[~fg] == 1.0).all()
    assert (gb.depth[fg] > 0).all() and (gb.depth[fg] < 1).all()
    n = gb.normal_world[fg]
    np.testing.assert_allclose(np.linalg.norm(n, axis=1), 1.0, atol=1e-5)
    dirs = gb.camera.ray_directions()[fg]
    assert ((n * dirs).sum(1) < 0).all(), 'normals face the camera'
    # the normal is the hit face's (up to orientation)
    fn = bunny.face_normals()[gb.tri_id[fg]]
    np.testing.assert_allclose(np.abs((fn * n).sum(1)), 1.0, atol=1e-4)
    assert gb.stats['gbuffer_ms'] > 0
    z = gb.view_z
    np.testing.assert_allclose(gb.depth[fg], depth_from_view_z(z[fg], 'window', gb.near, gb.far),
                               atol=1e-6)
    assert gb.near < z[fg].min() and z[fg].max() < gb.far


def test_gbuffer_save_load(tmp_path, bunny_gbuffer):
    path = tmp_path / 'g.npz'
    bunny_gbuffer.save(path)
    back = GBuffer.load(path)
    np.testing.assert_array_equal(back.distance, bunny_gbuffer.distance)
    np.testing.assert_array_equal(back.tri_id, bunny_gbuffer.tri_id)
    assert back.camera.width == bunny_gbuffer.camera.width and back.near == bunny_gbuffer.near


# -- G-buffers from a user's depth buffer ----------------------------------------------------
@pytest.mark.parametrize('kind', ['window', 'reverse', 'linear', 'distance'])
def test_gbuffer_from_depth_round_trip(bunny, bunny_gbuffer, kind):
    gb = bunny_gbuffer
    fg = gb.mask
    near, far = gb.near, gb.far
    z = gb.view_z
    if kind == 'distance':
        depth = gb.distance
    else:
        depth = depth_from_view_z(z, kind, near, far)
    depth = np.where(fg, depth, {'window': 1.0, 'reverse': 0.0}.get(kind, np.inf))
    depth = depth.astype(np.float32)
    back = gbuffer_from_depth(gb.camera, depth, kind, near=near, far=far,
                              normals=gb.normal_world)
    np.testing.assert_array_equal(back.mask, fg)
    err = np.linalg.norm(back.pos_world[fg] - gb.pos_world[fg], axis=1)
    assert err.max() < 1e-4 * bunny.diagonal, (kind, err.max() / bunny.diagonal)
    assert back.tri_id is None
    np.testing.assert_allclose(back.normal_world[fg], gb.normal_world[fg], atol=1e-6)
    np.testing.assert_allclose(back.depth[fg], gb.depth[fg], atol=2e-6)


def test_gbuffer_from_depth_errors_and_background(bunny_gbuffer):
    cam = bunny_gbuffer.camera
    with pytest.raises(VoxaoError, match=r'\(10, 20\).*\(512, 512\)'):
        gbuffer_from_depth(cam, np.zeros((10, 20)), 'linear')
    with pytest.raises(VoxaoError):
        gbuffer_from_depth(cam, np.zeros((512, 512)), 'window')  # needs near/far
    with pytest.raises(VoxaoError):
        gbuffer_from_depth(cam, np.zeros((512, 512)), 'bogus')
    depth = np.full((512, 512), 2.0)
    depth[:10] = np.nan
    depth[10:20] = np.inf
    depth[20:30] = -1.0
    gb = gbuffer_from_depth(cam, depth, 'linear')
    assert not gb.mask[:30].any() and gb.mask[30:].all()
    assert gb.normal_world is None
    assert np.isnan(gb.pos_world[:30]).all() and (gb.depth[:30] == 1.0).all()
    win = np.full((512, 512), 0.5, np.float32)
    win[:5] = 1.0
    gb = gbuffer_from_depth(cam, win, 'window', near=0.1, far=10.0)
    assert not gb.mask[:5].any() and gb.mask[5:].all()
    rev = np.full((512, 512), 0.5, np.float32)
    rev[:5] = 0.0
    gb = gbuffer_from_depth(cam, rev, 'reverse', near=0.1, far=np.inf)
    assert not gb.mask[:5].any() and gb.mask[5:].all()
    np.testing.assert_allclose(gb.view_z[gb.mask], 0.2, rtol=1e-6)


def test_triangle_bounding_radii_hold_the_corners_from_the_float32_centroid():
    """voxao_cl.bvh.bounding_radii (tris' v1.w, read by the near rays' culling): about the
    centroid a float32 kernel computes, every corner lies within the stored radius, for tiny,
    huge, far-off and degenerate triangles; no radius is a denormal float."""
    from voxao_cl.bvh import bounding_radii
    rng = np.random.default_rng(11)
    base = rng.uniform(-1, 1, (4000, 1, 3)) * rng.choice([1e-3, 1.0, 1e3, 1e6], (4000, 1, 1))
    size = rng.choice([1e-7, 1e-3, 1.0, 10.0], (4000, 1, 1))
    v = (base + size * rng.standard_normal((4000, 3, 3))).astype(np.float32)
    v[:10] = v[:10, :1]  # degenerate: three equal corners
    r = bounding_radii(v)
    c = (v[:, 0] + v[:, 1] + v[:, 2]) * np.float32(1.0 / 3.0)
    corner = np.linalg.norm(v.astype(np.float64) - c[:, None].astype(np.float64), axis=2)
    assert (corner.max(axis=1) <= r.astype(np.float64)).all()
    assert r.dtype == np.float32 and (r >= np.finfo(np.float32).tiny).all()
    # not loose where the triangle is large against its coordinates' rounding
    sized = corner.max(axis=1) > 1e-3 * np.abs(v).max(axis=(1, 2))
    assert sized.sum() > 1000 and (r[sized] / corner.max(axis=1)[sized]).max() < 1.001
