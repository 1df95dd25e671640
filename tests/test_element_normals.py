"""The hybrid's far-field elements: with the mesh's normals (cl/element_normals.cl), the small
ones folded into their bricks' lists (cl/pyramid.cl, VOXAO_FOLD_AREA), and the aggregates
opened when they fill their direction bin (cl/ao.h, VOXAO_AGGREGATE_FILL)."""
import numpy as np
import pytest
import trimesh

from voxao_cl.bvh import Tracer
from voxao_cl.constants import ELEMENT_NORMAL_REACH_VOX
from voxao_cl.errors import VoxaoError
from voxao_cl.mesh import Mesh
from voxao_cl.scene import Scene
from voxao_cl.settings import AOSettings
from voxao_cl.shapes import sphere


def _lists(scene):
    """(mesh-normal elements, gradient-normal elements) of the scene's hybrid, (E, 2, 4)."""
    s = scene.settings
    turned = scene.estimator.pyramid
    gradient = scene.volume.pyramid_for(s.face_offset_vox, s.element_inset_vox, None,
                                        s.element_fold_area)
    assert turned is not gradient
    return (turned, turned.elem.get().reshape(-1, 2, 4),
            gradient.elem.get().reshape(-1, 2, 4))


def _traced(scene, mesh, grad, runtime):
    """The reference: each element's two rays traced on their own (voxao_cl.bvh.Tracer), the
    nearer hit's face normal turned to the gradient's side. Returns (expected (E, 3) vectors,
    hit (E,) bool)."""
    grid = scene.grid
    area = np.linalg.norm(grad[:, 1, :3], axis=1)
    origins = grid.origin_world + grid.voxel_size * grad[:, 0, :3].astype(np.float64)
    unit = grad[:, 1, :3] / area[:, None]
    reach = ELEMENT_NORMAL_REACH_VOX * grid.voxel_size
    tracer = Tracer(scene.bvh, runtime)
    t_out, f_out = tracer.closest(origins, unit, tmax=reach)
    t_in, f_in = tracer.closest(origins, -unit, tmax=reach)
    face = np.where((f_in >= 0) & ((f_out < 0) | (t_in < t_out)), f_in, f_out)
    hit = face >= 0
    fn = mesh.face_normals()[np.maximum(face, 0)]
    fn *= np.where((fn * unit).sum(1) < 0, -1.0, 1.0)[:, None]
    return np.where(hit[:, None], area[:, None] * fn, grad[:, 1, :3]), hit


def test_elements_take_the_normal_of_the_nearest_triangle_along_them(runtime):
    mesh = sphere(0.5, subdivisions=3)
    scene = Scene(mesh, resolution=40, device=runtime)
    pyramid, turned, grad = _lists(scene)
    # positions, order and areas stay; only the directions change
    assert np.array_equal(turned[:, 0], grad[:, 0])
    area = np.linalg.norm(grad[:, 1, :3], axis=1)
    np.testing.assert_allclose(np.linalg.norm(turned[:, 1, :3], axis=1), area, rtol=1e-5)
    expected, hit = _traced(scene, mesh, grad, runtime)
    close = np.linalg.norm(turned[:, 1, :3] - expected, axis=1) <= 1e-4 * area
    # the device builds the ray origins in float32 voxel units: a ray through a triangle's
    # edge may pick its neighbour
    assert close.mean() > 0.995, (~close).sum()
    # (the misses: elements of the gradient's inner layer, over 1.5 voxels from the surface)
    assert hit.mean() > 0.95 and abs(pyramid.normals_from_mesh - hit.sum()) <= (~close).sum()
    assert scene.setup_stats['elements_mesh_normals'] == pyramid.normals_from_mesh


def test_a_rotated_box_has_six_element_directions(runtime):
    """The gradient turns the elements at a box's edges and corners; the mesh's normals are
    the six faces' (the test would fail with gradient normals)."""
    rotation = trimesh.transformations.rotation_matrix(0.5, [1.0, 2.0, 0.3])[:3, :3]
    box = trimesh.creation.box((1.0, 0.7, 0.5))
    mesh = Mesh(np.asarray(box.vertices) @ rotation.T, np.asarray(box.faces))
    scene = Scene(mesh, resolution=48, device=runtime)
    _, turned, grad = _lists(scene)
    hit = _traced(scene, mesh, grad, runtime)[1]
    assert hit.mean() > 0.9
    faces = np.concatenate([rotation.T, -rotation.T])  # rows: the six outward normals

    def off_faces(e):
        u = e[hit, 1, :3] / np.linalg.norm(e[hit, 1, :3], axis=1, keepdims=True)
        return 1.0 - (u @ faces.T).max(axis=1)
    assert off_faces(turned).max() < 1e-5
    assert (off_faces(grad) > 0.01).mean() > 0.2


def test_mesh_normals_are_the_hybrids_and_need_it():
    assert AOSettings(1.0).element_normals == 'mesh'
    assert AOSettings(1.0, method='binned').element_normals == 'gradient'
    assert AOSettings(1.0).replace(method='formfactor').element_normals == 'gradient'
    assert AOSettings(1.0, method='binned').replace(method='hybrid').element_normals == 'mesh'
    with pytest.raises(VoxaoError, match="only the hybrid"):
        AOSettings(1.0, method='binned', element_normals='mesh')
    with pytest.raises(VoxaoError, match='unknown element_normals'):
        AOSettings(1.0, element_normals='faces')


def test_one_pyramid_per_normals_choice(runtime):
    mesh = sphere(0.5, subdivisions=2)
    scene = Scene(mesh, resolution=24, device=runtime)
    scene.render(scene.default_camera(24, 24))
    assert len(scene.volume.pyramids) == 1  # the hybrid's own, built once
    est = scene.with_settings(element_normals='gradient')
    scene.render(scene.default_camera(24, 24), estimator=est)
    assert len(scene.volume.pyramids) == 2
    assert est.pyramid.normals_from_mesh is None
    assert scene.device_bytes() > 0


def _host_fold(elem, first, fold_area):
    """numpy's fold of unfolded lists (E, 2, 4), (bricks + 1,): per brick, the elements of at
    least ``fold_area`` (all of them when none is), their areas scaled to the brick's total."""
    area = np.linalg.norm(elem[:, 1, :3].astype(np.float64), axis=1)
    out, starts = [], [0]
    for b in range(len(first) - 1):
        lo, hi = int(first[b]), int(first[b + 1])
        if hi == lo:
            starts.append(starts[-1])
            continue
        keep = area[lo:hi] >= fold_area
        if not keep.any():
            keep[:] = True
        part = elem[lo:hi][keep].copy()
        part[:, 1, :3] *= area[lo:hi].sum() / area[lo:hi][keep].sum()
        out.append(part)
        starts.append(starts[-1] + len(part))
    return np.concatenate(out), np.array(starts)


def test_small_elements_fold_into_their_bricks(runtime):
    scene = Scene(sphere(0.5, subdivisions=3), resolution=40, device=runtime,
                  element_normals='gradient')
    s = scene.settings
    assert s.element_fold_area > 0
    whole = scene.volume.pyramid_for(s.face_offset_vox, s.element_inset_vox)
    folded = scene.volume.pyramid_for(s.face_offset_vox, s.element_inset_vox, None,
                                      s.element_fold_area)
    assert folded is scene.estimator.pyramid
    elem, first = _host_fold(whole.elem.get().reshape(-1, 2, 4), whole.elem_first.get(),
                             s.element_fold_area)
    assert np.array_equal(folded.elem_first.get(), first)
    got = folded.elem.get().reshape(-1, 2, 4)
    assert np.array_equal(got[:, 0], elem[:, 0])  # the same elements, in the same order
    np.testing.assert_allclose(got[:, 1], elem[:, 1], rtol=2e-6, atol=1e-7)
    assert folded.stats['elements_folded'] == whole.elements - folded.elements > 0.2 * whole.elements
    # the aggregates and counts keep every element
    assert np.array_equal(folded.count.get(), whole.count.get())
    assert np.array_equal(folded.oct_vec.get(), whole.oct_vec.get())


def test_fold_area_is_the_hybrids():
    assert AOSettings(1.0).element_fold_area > 0
    assert AOSettings(1.0, method='binned').element_fold_area == 0.0
    assert AOSettings(1.0).replace(method='binned').element_fold_area == 0.0
    for bad in (-0.1, 1.5, 'x'):
        with pytest.raises(VoxaoError, match='element_fold_area'):
            AOSettings(1.0, element_fold_area=bad)
