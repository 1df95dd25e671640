"""Edge-aware smoothing of a noisy AO image (the hybrid estimator's near-field rays).

The hybrid traces one stratified ray per direction bin, rotated per pixel, so neighbouring
pixels on one surface hold independent estimates of nearly the same value. A small joint
bilateral filter averages them, guided by the G-buffer as XeGTAO's and CACAO's denoisers
are: a neighbour counts only when it lies on the pixel's tangent plane (within a pixel
footprint) and faces the same way, so creases, contact lines and silhouettes stay sharp.
"""
from __future__ import annotations

import numpy as np

#: a neighbour whose normal is rotated by theta weighs cos(theta)^NORMAL_POWER (0.37 at 5
#: degrees, 0.004 at 10): measured on demo, spot, bunny and suzanne at 512x512, 256 beats 16
#: and 64 on RMSE and SSIM on every one (bunny RMSE 0.0130 -> 0.0119, SSIM 0.963 -> 0.971)
NORMAL_POWER = 256.0
#: ... and exp(-(off-plane distance / (PLANE_FOOTPRINTS pixel footprints))^2)
PLANE_FOOTPRINTS = 0.5


def denoise(visibility, pos_world, normals, footprint_world, radius_px=1) -> np.ndarray:
    """Joint bilateral filter of ``visibility`` (H, W) float32, NaN on background.

    pos_world (H, W, 3) and normals (H, W, 3) from the G-buffer; footprint_world (H, W): the
    width of one pixel at each pixel's distance (world units); radius_px: half-width of the
    (2r+1)^2 window (0 returns the input). Returns a new (H, W) float32 array."""
    v = np.asarray(visibility, np.float32)
    if radius_px <= 0:
        return v.copy()
    fg = np.isfinite(v)
    p = np.where(fg[..., None], np.asarray(pos_world, np.float64), 0.0)
    n = np.where(fg[..., None], np.asarray(normals, np.float64), 0.0)
    sigma = PLANE_FOOTPRINTS * np.where(fg, footprint_world, 1.0)
    vals = np.where(fg, v, 0.0).astype(np.float64)
    total = np.zeros(v.shape)
    weight = np.zeros(v.shape)
    h, w = v.shape
    r = int(radius_px)
    for dy in range(-r, r + 1):
        for dx in range(-r, r + 1):
            ys = slice(max(0, -dy), min(h, h - dy))
            xs = slice(max(0, -dx), min(w, w - dx))
            yn = slice(max(0, dy), min(h, h + dy))
            xn = slice(max(0, dx), min(w, w + dx))
            cos = np.clip((n[ys, xs] * n[yn, xn]).sum(-1), 0.0, 1.0)
            off = ((p[yn, xn] - p[ys, xs]) * n[ys, xs]).sum(-1) / sigma[ys, xs]
            wt = cos ** NORMAL_POWER * np.exp(-off * off) * fg[yn, xn]
            total[ys, xs] += wt * vals[yn, xn]
            weight[ys, xs] += wt
    out = np.full(v.shape, np.nan, np.float32)
    ok = fg & (weight > 0)
    out[ok] = (total[ok] / weight[ok]).astype(np.float32)
    out[fg & ~ok] = v[fg & ~ok]
    return out


def pixel_footprint(camera, pos_world) -> np.ndarray:
    """(H, W) width of one pixel (world units) at each position: its depth along the view
    axis over the focal length in pixels (a constant for an orthographic view)."""
    fx = camera.pixel_mapping()[0]
    if camera.orthographic:
        return np.full(pos_world.shape[:2], 1.0 / fx)
    _, _, f = camera.basis()
    return np.abs((np.asarray(pos_world, np.float64) - camera.eye) @ f) / fx
