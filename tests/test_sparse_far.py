"""The hybrid's sparse far field (far_stride) and the device-memory stats of a frame."""
import numpy as np
import pytest

from voxao_cl.hybrid import far_sources
from voxao_cl.scene import Scene
from voxao_cl.shapes import sphere_over_plane


def _plane_receivers(width, height):
    pix = np.arange(width * height)
    pos = np.stack([pix % width * 0.4, pix // width * 0.4, np.zeros(len(pix))], 1)
    nrm = np.tile([0.0, 0.0, 1.0], (len(pix), 1))
    return pix, pos, nrm, np.zeros(len(pix), np.int64)


def test_far_sources_blend_the_four_anchors_on_a_plane():
    pix, pos, nrm, hits = _plane_receivers(6, 5)
    need, src, weight = far_sources(pix, pos, nrm, hits, 6, 5, 2)
    x, y = pix % 6, pix // 6
    # on a plane only the anchors sum their own; the last column, whose right-hand anchors
    # lie off the image, blends its left-hand ones (half its weight), or sums its own where
    # all four must share
    assert np.array_equal(need, (x % 2 == 0) & (y % 2 == 0))
    assert np.array_equal(far_sources(pix, pos, nrm, hits, 6, 5, 2, share=1.0)[0],
                          ((x % 2 == 0) & (y % 2 == 0)) | (x == 5))
    k = 2 * 6 + 5  # (5, 2): the anchor (4, 2) alone
    assert set(src[k]) == {16} and np.isclose(weight[k].sum(), 1.0)
    assert np.allclose(weight.sum(1), 1.0)
    # receiver (3, 1): halfway between the anchors (2, 0), (4, 0), (2, 2), (4, 2)
    k = 1 * 6 + 3
    assert list(src[k]) == [2, 4, 14, 16] and np.allclose(weight[k], 0.25)
    # (2, 1): between (2, 0) and (2, 2) only; the corners of weight 0 repeat corner 0
    k = 1 * 6 + 2
    assert list(src[k]) == [2, 2, 14, 2] and np.allclose(weight[k], [0.5, 0, 0.5, 0])
    # between anchors the blend reproduces a far field linear in the pixel coordinates
    # exactly (the last column takes its left-hand neighbours' value)
    field = 3.0 * x + 5.0 * y
    blended = (weight * field[src]).sum(1)
    assert np.allclose(blended[x < 5], field[x < 5])
    assert np.allclose(blended[x == 5], field[x == 5] - 3.0)


def _unlike_receivers():
    """A 7 x 5 plane of receivers, three unlike their anchors, one anchor in a crease and one
    background."""
    pix, pos, nrm, hits = _plane_receivers(7, 5)
    nrm[8] = [0.0, 0.6, 0.8]      # (1, 1): another facing (cos 0.8)
    pos[10, 2] = 1.0              # (3, 1): off the anchors' tangent plane (a step)
    pos[22, :2] += 3.0            # (1, 3): far from its anchors (a depth gap)
    hits[20] = 4                  # (6, 2), an anchor in a crease (more than 3 near hits)
    keep = pix != 30              # (2, 4), an anchor, is background
    return pix[keep], pos[keep], nrm[keep], hits[keep]


def test_far_sources_receivers_that_cannot_borrow_sum_their_own():
    """share=1: a receiver borrows only when every anchor with a weight is like it."""
    pix, pos, nrm, hits = _unlike_receivers()
    need, src, weight = far_sources(pix, pos, nrm, hits, 7, 5, 2, share=1.0)
    x, y = pix % 7, pix // 7
    anchors = set(pix[(x % 2 == 0) & (y % 2 == 0)])
    unlike = {8, 10, 22}
    by_crease = {12, 19, 26, 13, 27}     # (5, 1), (5, 2), (5, 3), (6, 1), (6, 3)
    by_hole = {29, 23, 24, 31}           # (1, 4), (2, 3), (3, 3), (3, 4)
    assert set(pix[need]) == anchors | unlike | by_crease | by_hole
    for k in np.flatnonzero(~need):      # the others blend anchors only
        assert set(pix[src[k]]) <= anchors
    # (3, 2) blends the anchors (2, 2) and (4, 2)
    k = int(np.flatnonzero(pix == 2 * 7 + 3)[0])
    assert set(pix[src[k]]) == {16, 18} and np.allclose(weight[k], [0.5, 0.5, 0, 0])


def test_far_sources_borrow_from_the_anchors_like_them():
    """The default share (0.5): a receiver beside an unlike anchor blends the others, their
    weights scaled up to 1, when they carry half its weight or more; the receivers unlike
    every anchor still sum their own."""
    from voxao_cl.constants import FAR_BORROW_SHARE
    assert FAR_BORROW_SHARE == 0.5
    pix, pos, nrm, hits = _unlike_receivers()
    need, src, weight = far_sources(pix, pos, nrm, hits, 7, 5, 2)
    x, y = pix % 7, pix // 7
    anchors = set(pix[(x % 2 == 0) & (y % 2 == 0)])
    assert set(pix[need]) == anchors | {8, 10, 22}
    assert np.allclose(weight.sum(1), 1.0)
    at = {int(p): int(i) for i, p in enumerate(pix)}

    def blend(p):  # {anchor pixel: weight} of pixel p
        k = at[p]
        out = {}
        for s_, w in zip(src[k], weight[k]):
            out[int(pix[s_])] = out.get(int(pix[s_]), 0.0) + float(w)
        return {a: w for a, w in out.items() if w > 0}
    # (5, 1): the anchors (4, 0), (6, 0), (4, 2); the crease's (6, 2) left out
    assert blend(12) == pytest.approx({4: 1 / 3, 6: 1 / 3, 18: 1 / 3})
    # (6, 1): halfway between (6, 0) and the crease's (6, 2): (6, 0) alone
    assert blend(13) == pytest.approx({6: 1.0})
    # (2, 3), beside the background anchor (2, 4): (2, 2) alone; (3, 3): three anchors
    assert blend(23) == pytest.approx({16: 1.0})
    assert blend(24) == pytest.approx({16: 1 / 3, 18: 1 / 3, 32: 1 / 3})
    # a blend of like anchors only, and the corners left out repeat one of them
    for k in np.flatnonzero(~need):
        assert set(pix[src[k]]) <= anchors - {20, 30}
    # a share above the like anchors' weight: (5, 1) sums its own again
    need_more, _, _ = far_sources(pix, pos, nrm, hits, 7, 5, 2, share=0.8)
    assert need_more[at[12]] and need_more[at[24]] and not need_more[at[11]]


def test_far_sources_in_any_list_order():
    pix, pos, nrm, hits = _plane_receivers(6, 4)
    perm = np.random.default_rng(1).permutation(len(pix))
    need, src, weight = far_sources(pix[perm], pos[perm], nrm[perm], hits[perm], 6, 4, 2)
    need0, src0, weight0 = far_sources(pix, pos, nrm, hits, 6, 4, 2)
    assert np.array_equal(need, need0[perm])
    assert np.array_equal(pix[perm][src], src0[perm])  # the same anchors, by pixel
    assert np.array_equal(weight, weight0[perm])


def test_device_plan_is_the_numpy_plan(runtime):
    """cl/hybrid.cl voxao_far_plan makes the plan of far_sources, receiver for receiver, on a
    frame with silhouettes, a contact and a floor (the plan a render makes, recorded)."""
    mesh = sphere_over_plane(0.3, 0.3, half_size=0.8)
    scene = Scene(mesh, resolution=64, device=runtime, near_checker=True, denoise_px=1)
    est = scene.estimator
    calls = []
    own = est.far_plan
    est.far_plan = lambda *a, **k: calls.append((a, own(*a, **k))) or calls[-1][1]
    scene.render(scene.default_camera(160, 120), est)
    assert len(calls) == 1
    (pos_voxel, normal_list, n, pixel_list, near_hits, size, _, _, _, traced), \
        ((src, w, need, count), _) = calls[0]
    rt, bins = scene.runtime, est.settings.rings * est.settings.sectors
    assert size == (160, 120)
    hits = rt.to_host(near_hits, n * bins).reshape(n, bins).sum(1)
    pix = rt.to_host(pixel_list, n)
    pos = rt.to_host(pos_voxel, 4 * n).reshape(n, 4)[:, :3]
    nrm = rt.to_host(normal_list, 4 * n).reshape(n, 4)[:, :3]
    plan = rt.to_host(traced, n).astype(bool)
    assert 0.45 < plan.mean() < 0.7  # the checkerboard's even squares, and a few odd ones
    need0, src0, w0 = far_sources(pix, pos, nrm, hits, 160, 120, 2, traced=plan,
                                  own_hits=est.far_own_hits(), share_cos=est.far_share_cos())
    assert not need0[~plan].any()
    need = rt.to_host(need, n).astype(bool)
    assert 0.2 < need.mean() < 0.8 and (hits > 3).any()  # anchors, borrowers, creases
    assert np.array_equal(need, need0) and rt.to_host(count)[0] == need.sum()
    assert np.array_equal(rt.to_host(src, 4 * n).reshape(n, 4), src0)
    assert np.allclose(rt.to_host(w, 4 * n).reshape(n, 4), w0, atol=1e-6)


def test_sparse_far_field_close_to_dense(runtime):
    mesh = sphere_over_plane(0.3, 0.35, half_size=0.8)
    scene = Scene(mesh, resolution=64, device=runtime)
    cam = scene.default_camera(96, 96)
    assert scene.settings.far_stride == 2  # the default
    sparse = scene.render(cam)
    dense = scene.render(cam, scene.with_settings(far_stride=1))
    assert 0 < sparse.stats['far_receivers'] < sparse.stats['near_traced']
    # every receiver sums its own far field, chained after its near rays: no plan
    assert dense.stats.get('far_receivers') is None
    assert dense.stats['near_traced'] == sparse.stats['near_traced'] == dense.stats.pixels_shaded
    on_checker = scene.render(cam, scene.with_settings(far_stride=1, near_checker=True,
                                                       denoise_px=1))
    # on the checkerboard every receiver that traces sums its own (the others are filled)
    assert on_checker.stats['far_receivers'] == on_checker.stats['near_traced'] < \
        on_checker.stats.pixels_shaded
    a, b = dense.visibility, sparse.visibility
    assert np.array_equal(np.isfinite(a), np.isfinite(b))
    d = np.abs(a - b)[np.isfinite(a)]
    assert d.mean() < 0.005 and d.max() < 0.05, (d.mean(), d.max())
    again = scene.render(cam).visibility  # its buffers reused: nothing stale is read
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
