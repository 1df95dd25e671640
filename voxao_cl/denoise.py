"""Edge-aware smoothing of a noisy AO image (the hybrid estimator's near-field rays).

The hybrid traces one stratified ray per direction bin, rotated per pixel, so neighbouring
pixels on one surface hold independent estimates of nearly the same value. A small joint
bilateral filter averages them, guided by the G-buffer as XeGTAO's and CACAO's denoisers
are: a neighbour counts only when it lies on the pixel's tangent plane (within a pixel
footprint) and faces the same way, so creases, contact lines and silhouettes stay sharp.
"""
from __future__ import annotations

import numpy as np

#: a neighbour whose normal is rotated by theta weighs cos(theta)^NORMAL_POWER (0.86 at 2
#: degrees, 0.38 at 5, 0.02 at 10). 256 with CHECKER_MIN_WEIGHT 0.5 (the eleventh session,
#: the near grid's multi-jittered directions): mean RMSE 0.0062 -> 0.0059 over the nine
#: scenes against 64 and 1.0, the bunny 0.0076 -> 0.0066, homer 0.0068 -> 0.0061, at 5-14%
#: more receivers traced (a sharper weight leaves more holes without support, which then
#: trace); 64 had been best (mean 0.0102 against 0.0106) while the near field's noise was
#: high, and 1024 traced up to 0.86 of the bunny's receivers for no lower error
NORMAL_POWER = 256.0
#: ... and exp(-(off-plane distance / (PLANE_FOOTPRINTS pixel footprints))^2)
PLANE_FOOTPRINTS = 0.5
#: the value of a pixel with no estimate of its own (the hybrid's checkerboard): no sample
HOLE = -1.0
#: a receiver on an odd square of the hybrid's checkerboard traces its own near rays when
#: its neighbours on the even squares weigh less than this in the denoise (the pixel itself
#: weighs 1 there; the two opposite pairs of neighbours on the even squares weigh up to 2
#: each): a hole is filled only from neighbours on its own surface. 0.05 (any neighbour at
#: all) left the filled holes the largest error on the bunny and homer once the near grid's
#: noise fell. With NORMAL_POWER 256 (benchmarks/levers.py xcw and host patches, nine
#: scenes): 0.25, 0.5 and 1.0 gave mean RMSE 0.0059, 0.0059, 0.0058 with the bunny's
#: receivers 0.614, 0.649 and 0.710 traced (0.518 at 0.05 and NORMAL_POWER 64); 0.5 is the
#: least err^2 x time on the bunny and homer
CHECKER_MIN_WEIGHT = 0.5


def denoise(visibility, pos_world, normals, footprint_world, radius_px=1) -> np.ndarray:
    """Joint bilateral filter of ``visibility`` (H, W) float32, NaN on background.

    pos_world (H, W, 3) and normals (H, W, 3) from the G-buffer; footprint_world (H, W): the
    width of one pixel at each pixel's distance (world units); radius_px: half-width of the
    (2r+1)^2 window (0 returns the input). Returns a new (H, W) float32 array.

    The neighbours at +d and -d share one weight, the smaller of their two: so the filter
    stays symmetric about the pixel and a linear ramp of AO passes unchanged, even beside a
    crease where one side is cut off (a one-sided average would brighten the darkest pixels
    along every wall-floor seam).

    A negative value (:data:`HOLE`: a pixel with no estimate of its own, the hybrid's
    checkerboard) is no sample: it takes the average of its neighbours alone (NaN if none
    weighs anything)."""
    v = np.asarray(visibility, np.float32)
    if radius_px <= 0:
        return v.copy()
    fg = np.isfinite(v)
    sample = fg & (v >= 0)
    vals = np.where(sample, v, 0.0).astype(np.float64)
    # the pixel itself, weight 1, then its neighbours (the order the device sums in)
    total, weight = _pair_sums(fg, sample, vals, pos_world, normals, footprint_world,
                               radius_px, vals.copy(), sample.astype(np.float64))
    out = np.full(v.shape, np.nan, np.float32)
    ok = fg & (weight > 0)
    out[ok] = (total[ok] / weight[ok]).astype(np.float32)
    return out


def checker_traced(pixels, pos_world, normals, footprint_world, radius_px=1):
    """The hybrid's checkerboard in numpy (cl/denoise.cl voxao_checker_plan, its reference in
    the tests): (n,) bool, does the receiver at each of the (n,) pixel indices of the
    (H, W) G-buffer (pos_world (H, W, 3), normals (H, W, 3), footprint_world (H, W)) trace
    near rays? Those on the even squares ((column + row) even) always do; one on an odd
    square when its receiving neighbours on the even squares weigh less than
    :data:`CHECKER_MIN_WEIGHT` in :func:`denoise` (which then fills it from them)."""
    h, w = footprint_world.shape
    pixels = np.asarray(pixels, np.int64)
    even_rx = np.zeros((h, w), bool)
    even_rx.flat[pixels] = True
    jj, ii = np.mgrid[0:h, 0:w]
    even_rx &= (ii + jj) % 2 == 0
    fg = np.zeros((h, w), bool)
    fg.flat[pixels] = True
    _, weight = _pair_sums(fg, even_rx, np.zeros((h, w)), pos_world, normals, footprint_world,
                           radius_px)
    odd = ((pixels % w) + (pixels // w)) % 2 == 1
    return ~odd | ~(weight.flat[pixels] >= CHECKER_MIN_WEIGHT)


def _pair_sums(fg, sample, vals, pos_world, normals, footprint_world, radius_px,
               total=None, weight=None):
    """(total, weight) (H, W) float64 over each pixel's (2r+1)^2 window, the pixel itself
    left out, added to ``total`` and ``weight`` (default zeros): the neighbours' values
    ``vals`` and weights, the pair at +d and -d sharing the smaller of their two. fg: the
    pixels with a surface; sample: those whose value counts."""
    p = np.where(fg[..., None], np.asarray(pos_world, np.float64), 0.0)
    n = np.where(fg[..., None], np.asarray(normals, np.float64), 0.0)
    sigma = PLANE_FOOTPRINTS * np.where(fg, footprint_world, 1.0)
    total = np.zeros(fg.shape) if total is None else total
    weight = np.zeros(fg.shape) if weight is None else weight
    r = int(radius_px)
    offsets = [(dy, dx) for dy in range(0, r + 1) for dx in range(-r, r + 1)
               if dy > 0 or dx > 0]  # one of each +d / -d pair
    for dy, dx in offsets:
        fwd, fwd_val = _neighbour_weight(p, n, vals, sample, sigma, dy, dx)
        bwd, bwd_val = _neighbour_weight(p, n, vals, sample, sigma, -dy, -dx)
        wt = np.minimum(fwd, bwd)
        total += wt * (fwd_val + bwd_val)
        weight += 2.0 * wt
    return total, weight


def _neighbour_weight(p, n, vals, fg, sigma, dy, dx):
    """(weight, value) (H, W) of each pixel's neighbour at offset (dy, dx); 0 off the image
    or the foreground."""
    h, w = fg.shape
    wt, val = np.zeros((h, w)), np.zeros((h, w))
    ys, xs = slice(max(0, -dy), min(h, h - dy)), slice(max(0, -dx), min(w, w - dx))
    yn, xn = slice(max(0, dy), min(h, h + dy)), slice(max(0, dx), min(w, w + dx))
    cos = np.clip((n[ys, xs] * n[yn, xn]).sum(-1), 0.0, 1.0)
    off = ((p[yn, xn] - p[ys, xs]) * n[ys, xs]).sum(-1) / sigma[ys, xs]
    wt[ys, xs] = cos ** NORMAL_POWER * np.exp(-off * off) * fg[yn, xn]
    val[ys, xs] = vals[yn, xn]
    return wt, val


def pixel_footprint(camera, pos_world) -> np.ndarray:
    """(H, W) width of one pixel (world units) at each position: its depth along the view
    axis over the focal length in pixels (a constant for an orthographic view)."""
    fx = camera.pixel_mapping()[0]
    if camera.orthographic:
        return np.full(pos_world.shape[:2], 1.0 / fx)
    _, _, f = camera.basis()
    return np.abs((np.asarray(pos_world, np.float64) - camera.eye) @ f) / fx


# -- on the device (cl/denoise.cl): the same maths, the reference above ----------------------
DENOISE_FILE = 'denoise.cl'
IMAGE_LOCAL = (8, 8)
SCATTER_LOCAL = 64


def scatter_device(runtime, pixel_list, occlusion, n, n_pixels, wait_for=None, holes=False):
    """(n_pixels device array, event): 1 - clip(occlusion[k], 0, 1) at pixel_list[k] for the
    n receivers, NaN elsewhere (cl/denoise.cl voxao_scatter_visibility); with ``holes``, a
    NaN occlusion (a receiver with no estimate of its own) gives :data:`HOLE`."""
    import pyopencl.array as cla
    image = cla.empty(runtime.queue, n_pixels, np.float32)
    fill = image.fill(np.float32(np.nan), wait_for=wait_for)
    events = [fill.events[-1]] if getattr(fill, 'events', None) else None
    if not n:
        return image, events[-1] if events else None
    kern = runtime.kernel(DENOISE_FILE, 'voxao_scatter_visibility',
                          **(dict(VOXAO_SCATTER_HOLES=1) if holes else {}))
    local = runtime.local_size(SCATTER_LOCAL, kern)
    event = runtime.launch(kern, n, local, pixel_list.data, occlusion.data, np.int32(n),
                           image.data, wait_for=events)
    return image, event


def _image_defines(gbuffer, radius_px):
    """The build defines of cl/denoise.cl's image kernels (the denoise and the checkerboard)."""
    from .constants import DEPTH_KIND_IDS
    defines = dict(VOXAO_DEPTH_KIND=DEPTH_KIND_IDS[gbuffer.depth_kind],
                   VOXAO_DENOISE_RADIUS=int(radius_px), VOXAO_NORMAL_POWER=float(NORMAL_POWER),
                   VOXAO_PLANE_FOOTPRINTS=float(PLANE_FOOTPRINTS),
                   VOXAO_CHECKER_MIN_WEIGHT=float(CHECKER_MIN_WEIGHT))
    squarings = np.log2(NORMAL_POWER)
    if squarings == int(squarings) and squarings >= 0:  # c^(2^k) by k squarings
        defines['VOXAO_NORMAL_SQUARINGS'] = int(squarings)
    return defines


def _gbuffer_args(gbuffer):
    """The G-buffer and camera arguments of cl/denoise.cl's image kernels."""
    cam = gbuffer.camera
    _, right_s, up_s, forward = cam.kernel_frame()
    return (gbuffer.depth_dev.data, gbuffer.normal_dev.data, np.int32(cam.width),
            np.int32(cam.height), right_s, up_s, forward, np.float32(gbuffer.depth_near),
            np.float32(gbuffer.depth_far), np.float32(cam.pixel_mapping()[0]))


def denoise_device(runtime, visibility, gbuffer, radius_px=1, wait_for=None):
    """(H*W device array, event): :func:`denoise` of the device image ``visibility`` (H*W
    float32, NaN on background, :data:`HOLE` where a receiver has no estimate) guided by the
    device buffers of ``gbuffer`` (a :class:`voxao_cl.gbuffer.GBuffer` on ``runtime``):
    positions from its depth, its normals (a pixel without one faces the eye), the pixel
    footprint of its camera."""
    import pyopencl.array as cla
    cam = gbuffer.camera
    out = cla.empty(runtime.queue, cam.width * cam.height, np.float32)
    kern = runtime.kernel(DENOISE_FILE, 'voxao_denoise', **_image_defines(gbuffer, radius_px))
    local = runtime.local_shape(IMAGE_LOCAL, kern)
    event = runtime.launch(kern, (cam.width, cam.height), local, visibility.data,
                           *_gbuffer_args(gbuffer), out.data, wait_for=wait_for)
    return out, event


def checker_plan_device(runtime, gbuffer, pixel_list, n, receiver_at, radius_px=1,
                        wait_for=None):
    """((n,) uint8 device array, (1,) int32 device count of its 1s, event):
    :func:`checker_traced` on the device (cl/denoise.cl voxao_checker_plan) for the n
    receivers at the device ``pixel_list`` of ``gbuffer``'s image; receiver_at: the (H*W,)
    int32 device map of each pixel's receiver (-1: none); radius_px: the denoise's."""
    import pyopencl.array as cla
    traced = cla.empty(runtime.queue, max(n, 1), np.uint8)
    count = cla.zeros(runtime.queue, 1, np.int32)
    kern = runtime.kernel(DENOISE_FILE, 'voxao_checker_plan',
                          **_image_defines(gbuffer, radius_px))
    event = runtime.launch(kern, n, runtime.local_size(SCATTER_LOCAL, kern), pixel_list.data,
                           np.int32(n), receiver_at.data, *_gbuffer_args(gbuffer),
                           traced.data, count.data,
                           wait_for=(wait_for or []) + count.events[-1:])
    return traced, count, event
