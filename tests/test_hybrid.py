"""The hybrid estimator: exact near field by short rays, voxel far field, the fill's seen air."""
import numpy as np
import pytest

from voxao_cl.camera import Camera
from voxao_cl.metrics import rmse
from voxao_cl.reference import reference_ao
from voxao_cl.scene import Scene
from voxao_cl.shapes import (plane, room, room_camera, sphere, sphere_over_plane,
                             sphere_over_plane_visibility, v_groove)


@pytest.mark.parametrize('resolution', [32, 128])
def test_flat_plane_and_lone_sphere_are_unoccluded(runtime, resolution):
    for mesh, name in ((plane(1.0, thickness=0.04), 'plane'), (sphere(0.5), 'sphere')):
        scene = Scene(mesh, resolution=resolution, radius=0.3, device=runtime, method='hybrid')
        cam = Camera((0.4, 2.0, 1.2), (0.0, 0.0, 0.0), fov_deg=35, width=48, height=48)
        v = scene.render(cam).visibility
        fg = np.isfinite(v)
        if name == 'plane':  # away from the slab's rim, a real occluder
            fg[:8] = fg[-8:] = False
            fg[:, :8] = fg[:, -8:] = False
        assert fg.sum() > 100
        assert np.nanmin(v[fg]) >= 0.99, (name, resolution, np.nanmin(v[fg]))


# Measured max error around the apex, resolution 64, R = 0.4, with the default's 2048
# directions: 0.0029 at 60 degrees, 0.0029 at 90, 0.0021 at 120 (seed 1: 0.0020, 0.0038,
# 0.0031); with 1024: 0.0098, 0.0038, 0.0047 (seeds 1-3 at 60: 0.0078, 0.0107, 0.0107). The
# groove's few triangles take the rays over the whole radius
# (constants.HYBRID_WHOLE_RADIUS_TRIS): the directions' sampling error alone. With 128 directions: 0.031, 0.027, 0.022 (seeds 1-3 at
# 60: 0.031, 0.039, 0.016), the target 0.03 missed. With rays of 8 voxels and the far
# field: 0.0300, 0.025, 0.023 (seeds 1-3 at 60: 0.036, 0.045, 0.017); with one azimuth per
# grid column 0.0304, 0.021, 0.015; with rays of 6 voxels 0.029, 0.022, 0.015; with 4 random
# rays in each of 4 x 8 bins, rays of 6 voxels, 0.034, 0.024, 0.015; elements 0.5 voxel
# inside the solid, with the mesh's normals; with the gradient's and 0.2 inside: 0.047,
# 0.021, 0.021; 0.064 at 60 degrees 0.5 inside (there the far field saw the walls' voxel
# staircases edge-on beyond the rays' reach; central differences: -0.16).
@pytest.mark.parametrize('opening_deg', [60.0, 90.0, 120.0])
def test_v_groove_apex(runtime, opening_deg):
    """At the apex of a V-groove V = sin(beta/2): a crease no voxel resolves."""
    scene = Scene(v_groove(opening_deg, length=2.0, depth=1.0), resolution=64, radius=0.4,
                  device=runtime, method='hybrid')
    x = np.linspace(-0.4, 0.4, 9)
    pts = np.stack([x, np.zeros_like(x), np.zeros_like(x)], axis=1)
    occ = scene.estimator.occlusion_at(pts, np.tile([0.0, 1.0, 0.0], (len(x), 1)))
    expected = np.sin(np.radians(opening_deg) / 2)
    assert np.abs((1.0 - occ) - expected).max() < 0.03, (1.0 - occ, expected)


def test_v_groove_is_dark_where_the_voxel_method_is_bright(runtime):
    """The same apex through the pure voxel method: the conservative voxels fill the crease
    and the lift carries the receiver out of it (the defect the near field fixes)."""
    scene = Scene(v_groove(60.0), resolution=64, radius=0.4, device=runtime, method='binned')
    pts = np.array([[0.0, 0.0, 0.0]])
    v_voxel = 1.0 - scene.estimator.occlusion_at(pts, [[0.0, 1.0, 0.0]])[0]
    assert v_voxel > 0.5 + 0.1  # far too bright: the true value is 0.5


# Measured max error over d in [0.02, 0.7] (the default's 8 x 16 bins, 4 x 4 multi-jittered
# grid directions each, rays of 8 voxels, then the clustered shells to R): 0.0038 at 64 and
# 128 (seed 1: 0.0039); with 4 x 2, 0.0040 (seeds 1-3: 0.0038-0.0048). With the voxel far
# field beyond the rays: 0.013 and 0.023,
# beyond d = 0.25 0.013 at both. With one direction per bin: 0.019 and 0.020,
# beyond d = 0.25 0.015 and 0.013 (one azimuth per column: 0.025 and 0.023, beyond d = 0.25 0.013 at both; rays of
# 6 voxels: 0.025 and 0.029). With 2 random rays in each of 4 x 8 bins, rays of 6 voxels:
# 0.052 and 0.023, beyond d = 0.25 0.018 and 0.013 (the elements 0.5 voxel inside the solid with
# the mesh's normals; 0.2 inside with the gradient's: 0.038 and 0.022, beyond d = 0.25 0.029
# and 0.022). With rays of 4 voxels 0.041 and 0.049, at d = 0.1-0.15, where the gap under
# the sphere is 1-3 voxels: the near rays reach part of the sphere and the voxel far field,
# whose elements there sit on the filled gap, the rest). The target is 0.03 at the
# default resolution (128): met since the rays reach 6 voxels.
@pytest.mark.parametrize('resolution', [64, 128])
def test_sphere_resting_on_a_plane_contact(runtime, resolution):
    """Points on the plane around the contact of a resting sphere (h = a):
    V = 1 - a^3 / (a^2 + d^2)^(3/2), down to 0 at the contact itself."""
    a = 0.3
    mesh = sphere_over_plane(a, a, half_size=0.8, thickness=0.05, subdivisions=6)
    scene = Scene(mesh, resolution=resolution, radius=1.0, device=runtime, method='hybrid')
    d = np.linspace(0.02, 0.7, 18)
    pts = np.stack([d, np.zeros_like(d), np.zeros_like(d)], axis=1)
    occ = scene.estimator.occlusion_at(pts, np.tile([0.0, 1.0, 0.0], (len(d), 1)))
    err = np.abs((1.0 - occ) - sphere_over_plane_visibility(d, a, a))
    assert err.max() <= 0.03, (resolution, err.round(3))
    assert err[:2].max() <= 0.02 and err[6:].max() <= 0.03, (resolution, err.round(3))


# Measured max error over d in [0, 0.7] at resolution 128, R = 1: 0.0054 with 4 x 4
# directions per bin (seed 1: 0.0034), 0.0045 with 4 x 2 (seeds 1-3: 0.0054, 0.0046,
# 0.0037), the clustered shells beyond rays of 8 voxels. With the voxel far field
# there: 0.023 at d = 0, the centre of the shadow (too bright); two shells and the voxels
# beyond 32 voxels: 0.035. An aggregate lands in one direction bin, capped at its share, so
# the far-field aggregates under-counted the sphere's underside (0.048) until the aggregates
# that fill their bin were opened (constants.HYBRID_AGGREGATE_FILL; 0.039 at a fill of 1);
# kappa 3 gave 0.017 at about 3x the far-field cost. The target is 0.03.
def test_floating_sphere_over_a_plane(runtime):
    a, h = 0.3, 0.6
    mesh = sphere_over_plane(a, h, half_size=0.8, thickness=0.05, subdivisions=5)
    scene = Scene(mesh, resolution=128, radius=1.0, device=runtime)
    d = np.linspace(0.0, 0.7, 15)
    pts = np.stack([d, np.zeros_like(d), np.zeros_like(d)], axis=1)
    occ = scene.estimator.occlusion_at(pts, np.tile([0.0, 1.0, 0.0], (len(d), 1)))
    err = np.abs((1.0 - occ) - sphere_over_plane_visibility(d, a, h))
    assert err.max() < 0.03, err.round(3)


def test_each_method_reads_its_own_element_placement(runtime):
    """The hybrid's elements sit HYBRID_ELEMENT_INSET_VOX inside the voxel solid; the voxel
    methods keep theirs on its boundary. A voxel method over a hybrid scene gets a pyramid of
    its own placement (built once, counted in the scene's device bytes) and the same sums as
    in a scene of its own with the hybrid's stencil."""
    from voxao_cl.constants import HYBRID_ELEMENT_INSET_VOX
    from voxao_cl.settings import AOSettings
    assert AOSettings(radius_world=1.0).element_inset_vox == HYBRID_ELEMENT_INSET_VOX > 0
    assert AOSettings(radius_world=1.0, method='binned').element_inset_vox == 0.0
    assert AOSettings(radius_world=1.0).replace(method='binned').element_inset_vox == 0.0
    mesh = sphere_over_plane(0.3, 0.35, half_size=0.8)
    scene = Scene(mesh, resolution=48, device=runtime)
    cam = scene.default_camera(48, 48)
    hybrid_bytes = scene.device_bytes()
    binned = scene.with_settings(method='binned')
    assert binned.pyramid is not scene.estimator.pyramid is scene.volume.pyramid
    got = scene.render(cam, binned).visibility
    assert scene.device_bytes() > hybrid_bytes
    own = Scene(mesh, resolution=48, device=runtime, method='binned',
                stencil='sobel').render(cam).visibility
    assert np.array_equal(got, own, equal_nan=True)
    assert len(scene.volume.pyramids) == 2 and binned.pyramid is scene.with_settings(
        method='binned').pyramid


def test_hybrid_is_deterministic_and_seeded(runtime):
    mesh = sphere_over_plane(0.3, 0.35, half_size=0.8)
    scene = Scene(mesh, resolution=64, device=runtime, method='hybrid')
    cam = scene.default_camera(64, 64)
    a = scene.render(cam).visibility
    b = scene.render(cam).visibility
    c = scene.render(cam, scene.with_settings(seed=7)).visibility
    assert np.array_equal(a, b, equal_nan=True)
    fg = np.isfinite(a)
    assert not np.array_equal(a[fg], c[fg])
    assert abs(np.nanmean(a) - np.nanmean(c)) < 0.01


@pytest.mark.parametrize('inward,ceiling', [(True, True), (False, True), (True, False)])
def test_room_seen_from_inside(runtime, inward, ceiling):
    """A closed room viewed from inside: the solid fill fills its air, and the fill regions
    the camera sees into are carved back, whichever way the walls face."""
    from voxao_cl.constants import HYBRID_NEAR_RADIUS_VOX
    mesh = room(inward=inward, ceiling=ceiling)
    cam = room_camera(64, 48)
    # the carving guards the voxel far field: rays of 8 voxels and the far field beyond them
    # (by default a room this coarse takes the exact near field over the whole radius)
    far = dict(near_radius_vox=HYBRID_NEAR_RADIUS_VOX, far_mesh_vox=0)
    scene = Scene(mesh, resolution=96, device=runtime, **far)
    result = scene.render(cam)
    ref = reference_ao(mesh, cam, radius=scene.radius, samples=256, runtime=runtime)
    err = rmse(result.visibility, ref.visibility)
    assert err <= 0.03, (inward, ceiling, err, result.stats['air_carved_voxels'])
    solid = Scene(mesh, resolution=96, device=runtime, fill='solid', **far).render(cam)
    # the defect, without the carving: measured 0.059-0.065 with rays of 8 voxels (of 6:
    # 0.088-0.094; the binned method: 0.9), against 0.016-0.019 carved
    assert rmse(solid.visibility, ref.visibility) > max(0.05, 2.5 * err)
    # by default the room's few triangles take the whole radius, and no voxel can fill it
    auto = Scene(mesh, resolution=96, device=runtime, fill='solid').render(cam)
    assert auto.stats['near_radius_world'] == pytest.approx(scene.radius)
    assert rmse(auto.visibility, ref.visibility) <= 0.03


def test_fill_modes(runtime):
    from voxao_cl import VoxaoError
    mesh = room()
    cam = room_camera(32, 24)
    surface = Scene(mesh, resolution=48, device=runtime, fill='surface')
    assert surface.render(cam).stats['air_carved_voxels'] == 0
    auto = Scene(mesh, resolution=48, device=runtime)
    first = auto.render(cam).stats['air_carved_voxels']
    assert first > 0
    assert auto.render(cam).stats['air_carved_voxels'] == 0  # carved once, kept
    with pytest.raises(VoxaoError):
        Scene(mesh, resolution=48, device=runtime, fill='hollow')


NEAR_START_KERNEL = r'''
#include "bvh.h"
__kernel void any_both(__global const float4 *nodes, __global const float4 *tris,
                       __global const float4 *org, __global const float4 *dir,
                       const float reach, __global int *out) {
    const int i = get_global_id(0);
    const float3 o = org[i].xyz, d = dir[i].xyz;
    const float3 pad = (float3)(1.001f * reach) + 1e-6f * fabs(o);
    const int root = voxao_bvh_start_node(nodes, o - pad, o + pad);
    out[3 * i] = voxao_bvh_any(nodes, tris, o, d, 0.0f, reach);
    out[3 * i + 1] = voxao_bvh_any_from(nodes, tris, root, o, d, 0.0f, reach);
    out[3 * i + 2] = root;
}
'''


def test_near_rays_below_their_shared_start_node_hit_as_from_the_root(runtime):
    """The near rays of one receiver start below voxao_bvh_start_node of the box they stay
    in (cl/bvh.h): short rays from surface points of the demo scene hit exactly what the
    same rays hit from the root, and the start nodes do lie below the root. Two spheres 0.05
    apart, rays of 0.1 diagonals from points around the gap: hits and misses both. (On the
    demo scene every start node is the root: its floor's two big triangles widen every box
    on their path, so the near rays there gain nothing.)"""
    import pyopencl.array as cla
    from voxao_cl.bvh import BVH
    from voxao_cl.mesh import Mesh
    from voxao_cl.runtime import spliced_source
    a, b = sphere(0.5, centre=(0.0, 0.0, 0.0)), sphere(0.5, centre=(1.05, 0.0, 0.0))
    mesh = Mesh(np.vstack([a.vertices, b.vertices]),
                np.vstack([a.faces, b.faces + len(a.vertices)]))
    bvh = BVH(mesh)
    import pyopencl as cl
    any_both = cl.Kernel(runtime.build(spliced_source('near_start_test.cl',
                                                      source=NEAR_START_KERNEL),
                                       'near_start_test.cl'),
                         'any_both')
    nodes, tris = bvh.to_device(runtime)
    q = runtime.queue
    rng = np.random.default_rng(7)
    centroids = mesh.triangles.mean(axis=1)
    gap = np.linalg.norm(centroids - (0.525, 0.0, 0.0), axis=1)

    def rays(faces, reach):  # (any hit from the root, from the start node, start node)
        w = rng.dirichlet(np.ones(3), len(faces))
        normal = mesh.face_normals()[faces]
        pos = (mesh.triangles[faces] * w[:, :, None]).sum(1) + 1e-5 * bvh.diagonal * normal
        d = rng.normal(size=(len(faces), 3))
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        d *= np.sign((d * normal).sum(1))[:, None]  # into the open hemisphere
        org4, dir4 = np.zeros((2, len(faces), 4), np.float32)
        org4[:, :3], dir4[:, :3] = bvh.to_local(pos), d
        out = cla.empty(q, 3 * len(faces), np.int32)
        any_both(q, (len(faces),), None, nodes, tris, cla.to_device(q, org4).data,
                     cla.to_device(q, dir4).data, np.float32(reach * bvh.diagonal), out.data)
        return out.get().reshape(-1, 3)

    at_gap = rays(rng.choice(np.flatnonzero(gap < 0.25), 4000), 0.1)
    assert 0.05 < at_gap[:, 0].mean() < 0.95  # hits and misses both
    assert np.array_equal(at_gap[:, 0], at_gap[:, 1])
    anywhere = rays(rng.integers(0, len(mesh.faces), 4000), 0.02)
    assert np.array_equal(anywhere[:, 0], anywhere[:, 1])
    assert (anywhere[:, 2] > 0).mean() > 0.5  # the descent is shared, not a no-op


@pytest.mark.parametrize('rays,leaf_size', [(32, None), (64, None), (32, 1), (32, 4)])
def test_near_rays_of_a_receiver_in_one_traversal_hit_as_one_by_one(runtime, rays, leaf_size):
    """cl/bvh.h voxao_bvh_any_rays (all near rays of a receiver in one traversal, passing over
    what no ray can reach) hits exactly what voxao_bvh_any hits ray by ray, from the root (see
    packet_check.py for the scene and the rays), whatever the BVH's leaves hold."""
    from packet_check import packet_and_single
    packet, single = packet_and_single(runtime, rays, 1500, leaf_size)
    assert 0.02 < single.mean() < 0.9  # hits and misses both
    assert np.array_equal(packet, single)


def test_default_reach_takes_the_whole_radius_where_triangles_are_few(runtime):
    """near_radius_vox None: the rays take the whole radius, with no voxel far field, when a
    disc of the radius on the mesh's surface holds at most HYBRID_WHOLE_RADIUS_TRIS of its
    triangles (count / area x pi R^2), else 8 voxels and the clustered mesh beyond them. Either
    side of the threshold on one mesh, and an explicit reach kept."""
    from voxao_cl.constants import HYBRID_NEAR_RADIUS_VOX, HYBRID_WHOLE_RADIUS_TRIS
    mesh = sphere_over_plane(0.3, 0.35, half_size=0.8, thickness=0.05, subdivisions=3)
    t = mesh.triangles
    area = 0.5 * np.linalg.norm(np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]), axis=1).sum()
    r_threshold = np.sqrt(HYBRID_WHOLE_RADIUS_TRIS * area / (np.pi * len(t)))
    below = Scene(mesh, resolution=64, radius=0.9 * r_threshold, device=runtime)
    assert below.estimator.radius_vox > 1.5 * HYBRID_NEAR_RADIUS_VOX  # beyond the default
    assert below.estimator.near_radius_vox == pytest.approx(below.estimator.radius_vox)
    cam = below.default_camera(48, 48)
    stats = below.render(cam).stats
    assert stats.voxel_lookups == 0 and stats['near_radius_world'] == pytest.approx(
        0.9 * r_threshold)
    above = Scene(mesh, resolution=64, radius=1.1 * r_threshold, device=runtime)
    assert above.estimator.radius_vox > HYBRID_NEAR_RADIUS_VOX
    assert above.estimator.near_radius_vox == HYBRID_NEAR_RADIUS_VOX
    # beyond the rays, the clustered mesh (far_mesh_vox), or with 0 the voxel far field
    assert above.estimator.far_levels and above.render(cam).stats.voxel_lookups == 0
    voxels = above.with_settings(far_mesh_vox=0)
    assert not voxels.far_levels and above.render(cam, voxels).stats.voxel_lookups > 0
    kept = below.with_settings(near_radius_vox=5.0)
    assert kept.near_radius_vox == 5.0 and kept.radius_vox > 5.0


def test_clustered_mesh_keeps_the_surface():
    """Mesh.clustered (the far mesh): far fewer faces; every point of a sphere's clustering on
    its surface to a tenth of a cube (the quadrics' point, where the mean of a cube's vertices
    would sit up to half a cube inside), its area kept; both sides of a slab thinner than a
    cube kept apart (per facing), not merged into one sheet between them."""
    import trimesh
    from voxao_cl.mesh import Mesh
    ball = trimesh.creation.icosphere(subdivisions=5, radius=1.0)
    mesh = Mesh(ball.vertices, ball.faces)
    coarse = mesh.clustered(0.1)
    assert len(coarse.faces) < len(mesh.faces) / 3
    assert np.abs(np.linalg.norm(coarse.vertices, axis=1) - 1.0).max() < 0.01
    assert abs(coarse.area() / mesh.area() - 1.0) < 0.03
    slab = trimesh.creation.box((1.0, 0.02, 1.0))
    thin = Mesh(slab.vertices, slab.faces).clustered(0.1)
    assert np.allclose(np.unique(thin.vertices[:, 1].round(6)), [-0.01, 0.01])
    assert abs(thin.area() - 2.0) < 0.1  # its top and bottom, the rims gone


def test_far_mesh_shells_double_and_match_the_exact_rays(runtime):
    """Beyond the near rays (far_mesh_vox), shells out to R, each twice the last one's reach
    and asking a mesh clustered per a cube twice as large; under a sphere resting on a plane
    the result stays within 0.01 of the exact rays over the whole radius, where the voxel far
    field, from rays of 4 voxels, is off by far more (measured: 0.002 against 0.080; cubes of
    2 and 3 voxels: 0.0049, 0.0088)."""
    mesh = sphere_over_plane(0.3, 0.3, half_size=0.8, thickness=0.05, subdivisions=6)
    scene = Scene(mesh, resolution=128, radius=1.0, device=runtime, near_radius_vox=4.0,
                  far_mesh_vox=1.0)
    est = scene.estimator
    cubes, starts, ends = zip(*est.far_levels)
    assert cubes[:2] == (1.0, 2.0) and ends[0] == 8.0 and ends[-1] == est.radius_vox
    assert starts[0] == 3.0 and starts[1] == 8.0 - 1.0 and est.covers_radius
    assert est.rays_reach_vox == est.radius_vox
    d = np.linspace(0.02, 0.7, 18)
    pts = np.stack([d, np.zeros_like(d), np.zeros_like(d)], axis=1)
    up = np.tile([0.0, 1.0, 0.0], (len(d), 1))
    exact = scene.with_settings(near_radius_vox=1e3).occlusion_at(pts, up)
    shells = est.occlusion_at(pts, up)
    voxels = scene.with_settings(far_mesh_vox=0).occlusion_at(pts, up)
    assert np.abs(shells - exact).max() < 0.01 < np.abs(voxels - exact).max(), (
        np.abs(shells - exact).max(), np.abs(voxels - exact).max())


def test_near_rays_stop_at_the_ao_radius(runtime):
    """Near rays longer than the AO radius would count occluders beyond it: their reach is
    clamped to R, and then no voxel sum is needed. A sphere 0.3 above a plane, R = 0.25 (10 voxels) and near rays asked for 20
    voxels: the plane below the sphere sees nothing within R (exactly V = 1)."""
    mesh = sphere_over_plane(0.3, 0.6, half_size=0.8, thickness=0.05)
    scene = Scene(mesh, resolution=64, radius=0.25, device=runtime)
    est = scene.with_settings(near_radius_vox=20.0)
    assert est.near_radius_vox == pytest.approx(0.25 / scene.grid.voxel_size)
    d = np.linspace(0.0, 0.2, 5)
    pts = np.stack([d, np.zeros_like(d), np.zeros_like(d)], axis=1)
    occ = est.occlusion_at(pts, np.tile([0.0, 1.0, 0.0], (len(d), 1)))
    assert occ.max() < 0.01, occ
    # the rays cover the whole radius: no voxel is read
    assert est.last_stats['voxel_lookups'] == est.last_stats['far_terms'] == 0


@pytest.mark.parametrize('method', ['hybrid', 'binned'])
@pytest.mark.parametrize('lanes', ['VOXAO_ELEMENT_LANES', 'VOXAO_CHILD_LANES',
                                   'VOXAO_AGGREGATE_LANES'])
def test_far_field_in_lanes_sums_as_one_at_a_time(runtime, method, lanes):
    """The CPU build's far field in vector lanes (cl/ao.h): four brick-list elements per step
    (voxao_sum_brick4, lanes past a list's end masked off), and an inner node's eight
    children judged together (voxao_child_verdicts). Each selects what the one-at-a-time
    loop selects and adds it in the same order: the same occlusion and the same work counts.
    A sphere resting on a plane, receivers on both and in the contact."""
    mesh = sphere_over_plane(0.3, 0.3, half_size=0.8, thickness=0.05)
    # 78 x 33 x 78 voxels: odd node counts along y (9, 5, 3) with the sphere's top in the last
    # row, so some judged children lie outside the grid
    scene = Scene(mesh, resolution=75, radius=0.6, device=runtime,
                  far_mesh_vox=0)  # the voxel far field beyond the rays
    rng = np.random.default_rng(7)
    faces = rng.integers(0, len(mesh.faces), 3000)
    bary = rng.dirichlet(np.ones(3), len(faces))
    pts = np.einsum('ij,ijk->ik', bary, mesh.triangles[faces])
    nrm = mesh.face_normals()[faces]
    keys = ('voxel_lookups', 'far_terms', 'nodes_visited', 'nodes_skipped_empty')
    results = []
    for on in (0, 1):
        est = scene.with_settings(method=method)
        own = est._defines
        # the child lanes keep their verdicts on the coordinate stack
        extra = {lanes: on, 'VOXAO_STACK_COORDS': 1}
        est._defines = lambda *a, own=own, extra=extra, **k: {**own(*a, **k), **extra}
        occ = est.occlusion_at(pts, nrm)
        results.append((occ, [est.last_stats[k] for k in keys]))
    (one, work_one), (lanes_on, work_on) = results
    assert work_one == work_on and work_one[0] > 100 * len(pts), (work_one, work_on)
    assert work_one[1] > 0 and work_one[3] > 0
    assert 0.05 < float(np.mean(one > 0.01)) < 0.95  # occluded and open receivers both
    assert np.array_equal(one, lanes_on)  # the same terms in the same order, bit for bit


ROTATION_KERNEL = r'''
#include "hybrid.cl"
__kernel void rotations(const int n, const int pattern_width, const uint seed,
                        __global float2 *out) {
    const int k = get_global_id(0);
    if (k >= n) return;
    float ru, rv;
    voxao_near_rotation(k, pattern_width, seed, &ru, &rv);
    out[k] = (float2)(ru, rv);
}
'''


def _near_rotations(runtime, scene, n, pattern_width, seed=0, checker=False, **settings):
    """cl/hybrid.cl voxao_near_rotation of pixels 0..n-1, (n, 2) float32 (ru, rv), built with
    the defines of the scene's hybrid estimator with ``settings`` (on the checkerboard:
    ``checker``)."""
    import pyopencl as cl
    import pyopencl.array as cla
    from voxao_cl.runtime import spliced_source
    defines = scene.with_settings(**settings)._defines(64, checker=checker)
    prg = runtime.build(spliced_source('rotation_test.cl', source=ROTATION_KERNEL),
                        'rotation_test.cl', **defines)
    out = cla.empty(runtime.queue, 2 * n, np.float32)
    cl.Kernel(prg, 'rotations')(runtime.queue, (n,), None, np.int32(n), np.int32(pattern_width),
                                np.uint32(seed), out.data)
    return out.get().reshape(n, 2)


@pytest.mark.parametrize('denoise_px', [1, 2])
def test_near_rotations_interleave_over_the_denoise_window(runtime, denoise_px):
    """The pixels of an image take their near rays' rotations in a w x w grid of cells, w the
    denoise's window (2 denoise_px + 1): every w x w block of pixels holds every cell once,
    each jittered inside its cell by the hash that points (pattern width 0) take whole."""
    scene = Scene(sphere(0.5), resolution=32, device=runtime)
    width, height, w = 23, 17, 2 * denoise_px + 1
    assert scene.with_settings(denoise_px=denoise_px).near_interleave() == w
    image = _near_rotations(runtime, scene, width * height, width, denoise_px=denoise_px)
    points = _near_rotations(runtime, scene, width * height, 0, denoise_px=denoise_px)
    assert ((image >= 0.0) & (image < 1.0)).all() and ((points >= 0.0) & (points < 1.0)).all()
    cells = np.floor(image * w).astype(int)
    np.testing.assert_allclose(image * w - cells, points, atol=1e-5)  # the same jitter
    cell_id = (cells[:, 0] * w + cells[:, 1]).reshape(height, width)
    for y in range(height - w + 1):
        for x in range(width - w + 1):
            assert len(np.unique(cell_id[y:y + w, x:x + w])) == w * w, (x, y)
    # a point is not interleaved, and the seed moves every rotation
    assert len(np.unique(np.floor(points[:w * w] * w), axis=0)) < w * w
    other = _near_rotations(runtime, scene, width * height, width, seed=5, denoise_px=denoise_px)
    assert np.array_equal(np.floor(other * w), cells) and not np.allclose(other, image)


def test_checker_rotations_stratify_every_window(runtime):
    """On the checkerboard the traced pixels take their rotations from 5 cells, so that the
    4 traced pixels beside a hole and the 5 of a traced pixel's 3 x 3 window (itself and its
    diagonal neighbours) hold distinct cells; each is jittered inside its cell by the hash
    that points take whole."""
    scene = Scene(sphere(0.5), resolution=32, device=runtime)
    width, height, cells_n = 23, 17, 5
    image = _near_rotations(runtime, scene, width * height, width, checker=True, denoise_px=1)
    points = _near_rotations(runtime, scene, width * height, 0, checker=True, denoise_px=1)
    assert ((image >= 0.0) & (image < 1.0)).all()
    cells = np.floor(image * cells_n).astype(int)
    np.testing.assert_allclose(image * cells_n - cells, points, atol=1e-5)  # the same jitter
    assert np.array_equal(cells[:, 1], (2 * cells[:, 0]) % cells_n)  # the lattice (c, 2c) / 5
    cell = cells[:, 0].reshape(height, width)
    for y in range(1, height - 1):
        for x in range(1, width - 1):
            if (x + y) % 2:  # a hole: its four traced neighbours
                window = [cell[y, x - 1], cell[y, x + 1], cell[y - 1, x], cell[y + 1, x]]
            else:  # a traced pixel and its diagonal neighbours
                window = [cell[y, x], cell[y - 1, x - 1], cell[y - 1, x + 1],
                          cell[y + 1, x - 1], cell[y + 1, x + 1]]
            assert len(set(window)) == len(window), (x, y, window)


# Measured, seeds 0-2, 96x96, one random ray in each of 4 x 8 bins (RAYS_4X8): RMSE 0.0121,
# 0.0121, 0.0112 with independent rotations against 0.0106, 0.0102, 0.0096 interleaved
# (0.85-0.87x); 4 rays per bin, independent: 0.0047. On the checkerboard (half the receivers
# trace): 0.0179, 0.0167, 0.0162 independent against 0.0129, 0.0134, 0.0142 in its cells
# (0.72-0.88x). The default's grid of 8 x 16 directions, each column with its own phase, gains
# less from the interleave (seed 1 on the checkerboard: 0.0056 -> 0.0054).
RAYS_4X8 = dict(rings=4, sectors=8, near_grid=0)
@pytest.mark.parametrize('near_checker', [False, True])
def test_interleaved_near_rays_lower_the_denoised_error(runtime, monkeypatch, near_checker):
    """Under a sphere floating over a plane, with near rays as long as the radius (so the
    image is the rays and the denoise alone), the interleaved rotations (the denoise's window,
    or the checkerboard's cells) leave a smaller error against the closed form than one
    independent rotation per pixel, for every seed."""
    import voxao_cl.hybrid as hybrid
    a, h = 0.3, 0.45
    mesh = sphere_over_plane(a, h, half_size=0.8, thickness=0.05, subdivisions=5)
    cam = Camera((0.0, 1.6, 0.9), (0.0, 0.0, 0.0), fov_deg=40, width=96, height=96)
    org, dirs = cam.ray_origins().reshape(-1, 3), cam.ray_directions().reshape(-1, 3)
    on_plane = org + (-org[:, 1] / dirs[:, 1])[:, None] * dirs
    to_centre = org - (0.0, h, 0.0)
    b = (to_centre * dirs).sum(1)
    sees_sphere = b * b - ((to_centre ** 2).sum(1) - (a + 0.01) ** 2) >= 0.0
    d = np.hypot(on_plane[:, 0], on_plane[:, 2])
    # within d = 0.35 every point of the sphere lies within R = 1 of the plane point
    sel = ~sees_sphere & (d > 0.05) & (d < 0.35)
    exact = sphere_over_plane_visibility(d[sel], a, h)
    for seed in range(3):
        errors = []
        for interleave in (False, True):
            monkeypatch.setattr(hybrid, 'NEAR_INTERLEAVE', interleave)
            scene = Scene(mesh, resolution=64, radius=1.0, device=runtime, seed=seed,
                          near_radius_vox=1e3, near_checker=near_checker, denoise_px=1,
                          **RAYS_4X8)
            assert scene.estimator.near_interleave() == (3 if interleave else 1)
            result = scene.render(cam)
            assert result.stats['near_checker'] == near_checker
            v = result.visibility.reshape(-1)[sel]
            errors.append(float(np.sqrt(np.mean((v - exact) ** 2))))
        assert errors[1] < 0.93 * errors[0] and max(errors) < 0.02, (seed, errors)


@pytest.mark.parametrize('rows,cols,tmin_frac', [(8, 16, 0.0), (4, 8, 0.0), (16, 32, 0.0),
                                                (32, 32, 0.0), (24, 16, 0.0), (32, 32, 0.4),
                                                (4, 8, 0.4)])
def test_near_grid_hits_as_rays_one_by_one(runtime, rows, cols, tmin_frac):
    """cl/bvh.h voxao_bvh_cells (the near grid: each triangle rasterised into the cells its
    elevation and azimuth ranges reach, voxao_tri_cells, and their directions tested by
    multiply-adds) hits what voxao_bvh_any
    hits along each of the same directions, from the root, but for the directions that
    graze a triangle's edge or end at the rays' length, where the two tests round apart (see
    packet_check.py for the scene); from tmin_frac of the rays' length on, as the clustered
    mesh's pass beyond the near rays tests them."""
    from packet_check import grid_and_single
    grid, single = grid_and_single(runtime, rows, cols, 600, tmin_frac)
    assert 0.02 < single.mean() < 0.9  # hits and misses both
    assert (grid != single).mean() < 1e-3, ((grid != single).sum(), single.sum())
