"""The hybrid's sparse far field (far_stride) and the device-memory stats of a frame."""
import numpy as np

from voxao_cl.hybrid import far_sources
from voxao_cl.scene import Scene
from voxao_cl.shapes import sphere_over_plane


def _plane_receivers(width, height):
    pix = np.arange(width * height)
    pos = np.stack([pix % width * 0.4, pix // width * 0.4, np.zeros(len(pix))], 1)
    nrm = np.tile([0.0, 0.0, 1.0], (len(pix), 1))
    return pix, pos, nrm


def test_far_sources_one_per_block_on_a_plane():
    pix, pos, nrm = _plane_receivers(6, 4)
    far_list, src = far_sources(pix, pos, nrm, 6, 2)
    assert len(far_list) == 6  # 3 x 2 blocks
    # every receiver's source is its block's top-left pixel
    x, y = pix % 6, pix // 6
    assert np.array_equal(far_list[src], (y // 2 * 2) * 6 + x // 2 * 2)


def test_far_sources_keeps_receivers_unlike_their_anchor():
    pix, pos, nrm = _plane_receivers(4, 4)
    nrm[5] = [0.0, 0.6, 0.8]     # another facing (cos 0.8)
    pos[11, 2] = 1.0              # off the anchor's tangent plane (a step)
    pos[15, :2] += 3.0            # far from the anchor (a depth gap across a silhouette)
    far_list, src = far_sources(pix, pos, nrm, 4, 2)
    for k in (5, 11, 15):
        assert far_list[src[k]] == k
    assert len(far_list) == 4 + 3
    assert far_list[src[1]] == 0 and far_list[src[4]] == 0


def test_far_sources_in_any_list_order():
    pix, pos, nrm = _plane_receivers(6, 4)
    perm = np.random.default_rng(1).permutation(len(pix))
    far_list, src = far_sources(pix[perm], pos[perm], nrm[perm], 6, 2)
    x, y = pix[perm] % 6, pix[perm] // 6
    assert np.array_equal(pix[perm][far_list[src]], (y // 2 * 2) * 6 + x // 2 * 2)


def test_sparse_far_field_close_to_dense(runtime):
    mesh = sphere_over_plane(0.3, 0.35, half_size=0.8)
    scene = Scene(mesh, resolution=64, device=runtime)
    cam = scene.default_camera(96, 96)
    dense = scene.render(cam)  # the default, far_stride 1
    assert scene.settings.far_stride == 1
    sparse_est = scene.with_settings(far_stride=2)
    sparse = scene.render(cam, sparse_est)
    assert 0 < sparse.stats['far_receivers'] < sparse.stats['pixels_shaded']
    a, b = dense.visibility, sparse.visibility
    assert np.array_equal(np.isfinite(a), np.isfinite(b))
    d = np.abs(a - b)[np.isfinite(a)]
    assert d.mean() < 0.01 and d.max() < 0.1, (d.mean(), d.max())
    again = scene.render(cam, sparse_est).visibility
    assert np.array_equal(b, again, equal_nan=True)


def test_device_bytes_in_the_stats(runtime):
    mesh = sphere_over_plane(0.3, 0.35, half_size=0.8)
    scene = Scene(mesh, resolution=32, device=runtime)
    cam = scene.default_camera(40, 30)
    st = scene.render(cam).stats
    vol, pyr = scene.volume, scene.volume.pyramid
    nodes, tris = scene.bvh.to_device(scene.runtime)
    held = nodes.size + tris.size + vol.elements_buffer.nbytes + pyr.oct_vec.nbytes + \
        pyr.oct_pos.nbytes + pyr.count.nbytes + pyr.levels_dev.nbytes + \
        pyr.elem_first.nbytes + pyr.elem.nbytes
    if vol.storage.mem is not vol.elements_buffer.data:
        held += vol.storage.mem.size
    held += scene.grid.occupancy.size  # fill 'auto': the seen-air test's uchar voxels
    assert st['device_bytes_scene'] == held
    n_pix, n = 40 * 30, st['pixels_shaded']
    # G-buffer (40 B/pixel, read in place by the unprojection) + pixel list (4 B/pixel) +
    # the visibility image and its denoised copy (8 B/pixel) at least
    assert st['device_bytes_frame'] >= 52 * n_pix + 32 * n
    assert st['device_bytes_frame'] == 40 * n_pix + st['device_bytes_unproject'] + \
        st['device_bytes_ao']
