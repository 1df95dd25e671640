"""Error metrics of an AO image against a reference (numpy + scikit-image; no OpenCL).

Images are (H, W) float visibility with NaN (any non-finite value) on background. Every
metric is over the pixels that are foreground in BOTH images; ``mask_mismatch`` is the
fraction of pixels (foreground in either) whose foreground/background status differs.

* ``rmse``, ``mae``, ``bias`` (mean of test - reference), ``max_abs``;
* ``psnr`` = 10 log10(1 / mse) (data range 1; inf for identical images, which the
  command line's JSON writes as ``null``: JSON has no infinity);
* ``ssim``: ``skimage.metrics.structural_similarity(full=True, data_range=1)`` on both
  images with background filled with 1.0, the SSIM map averaged over the common foreground
  (a whole-image SSIM is dominated by the background);
* ``noise_floor``: with the reference's per-pixel standard error, sqrt(mean(se^2)) over the
  common foreground: the RMSE a perfect method would still show against this reference.
  ``rmse_corrected`` = sqrt(max(0, rmse^2 - noise_floor^2)) estimates the error against the
  exact answer (the reference noise is independent of the method's error).
"""
from __future__ import annotations

import numpy as np

from .errors import VoxaoError

SSIM_MIN_SIDE = 7   # skimage's default window
#: Values outside [-RANGE_SLACK, 1 + RANGE_SLACK] are not a visibility (an 8-bit image, a
#: depth buffer ...); the slack admits test images of estimators that overshoot [0, 1].
RANGE_SLACK = 0.5


def _as_image(a, name):
    kind = getattr(np.asarray(a), 'dtype', None)
    if kind is not None and (kind == np.bool_ or np.issubdtype(kind, np.complexfloating)):
        raise VoxaoError(f'{name} must hold real numbers, got dtype {kind}')
    try:
        arr = np.asarray(a, np.float64)
    except (TypeError, ValueError):
        raise VoxaoError(f'{name} must be a numeric (H, W) array') from None
    if arr.ndim != 2:
        raise VoxaoError(f'{name} must be a 2D (H, W) array, got shape {arr.shape}')
    return arr


def _pair(test, ref):
    t = _as_image(test, 'test image')
    r = _as_image(ref, 'reference image')
    if t.shape != r.shape:
        raise VoxaoError(f'image shapes differ: test {t.shape}, reference {r.shape}; '
                         'render both at the same size')
    return t, r


def common_mask(test, ref) -> np.ndarray:
    """Pixels foreground (finite) in both images."""
    t, r = _pair(test, ref)
    return np.isfinite(t) & np.isfinite(r)


def mask_mismatch(test, ref) -> float:
    t, r = _pair(test, ref)
    ft, fr = np.isfinite(t), np.isfinite(r)
    either = ft | fr
    return float((ft != fr).sum() / either.sum()) if either.any() else 0.0


def _diff(test, ref):
    t, r = _pair(test, ref)
    m = np.isfinite(t) & np.isfinite(r)
    return (t - r)[m]


def rmse(test, ref) -> float:
    d = _diff(test, ref)
    return float(np.sqrt(np.mean(d * d))) if d.size else float('nan')


def mae(test, ref) -> float:
    d = _diff(test, ref)
    return float(np.mean(np.abs(d))) if d.size else float('nan')


def bias(test, ref) -> float:
    """Mean of test - reference (positive: the method is too bright)."""
    d = _diff(test, ref)
    return float(np.mean(d)) if d.size else float('nan')


def max_abs(test, ref) -> float:
    d = _diff(test, ref)
    return float(np.max(np.abs(d))) if d.size else float('nan')


def psnr(test, ref) -> float:
    d = _diff(test, ref)
    if not d.size:
        return float('nan')
    mse = float(np.mean(d * d))
    return float('inf') if mse == 0 else float(10.0 * np.log10(1.0 / mse))


def ssim(test, ref) -> float:
    """Foreground SSIM (see the module docstring); NaN for images smaller than 7x7."""
    from skimage.metrics import structural_similarity
    t, r = _pair(test, ref)
    m = np.isfinite(t) & np.isfinite(r)
    if not m.any() or min(t.shape) < SSIM_MIN_SIDE:
        return float('nan')
    tf = np.where(np.isfinite(t), t, 1.0)
    rf = np.where(np.isfinite(r), r, 1.0)
    _, smap = structural_similarity(tf, rf, data_range=1.0, full=True)
    return float(np.mean(smap[m]))


def noise_floor(ref_std_error, mask=None) -> float:
    """sqrt(mean(se^2)) over ``mask`` (default: where se is finite)."""
    se = _as_image(ref_std_error, 'reference standard error')
    m = np.isfinite(se) if mask is None else (mask & np.isfinite(se))
    return float(np.sqrt(np.mean(se[m] ** 2))) if m.any() else float('nan')


def _check_visibility(arr, name):
    """Refuse an image that is not a visibility in [0, 1] with NaN background."""
    fin = arr[np.isfinite(arr)]
    if fin.size and (fin.min() < -RANGE_SLACK or fin.max() > 1.0 + RANGE_SLACK):
        hint = ' (an 8-bit image? divide by 255 and mark background NaN)' \
            if fin.max() > 1.0 + RANGE_SLACK and fin.max() <= 255 else ''
        raise VoxaoError(f'{name} holds values from {fin.min():.4g} to {fin.max():.4g}; '
                         f'visibility must lie in [0, 1]{hint}')


def _check_background(a, b, name_a, name_b):
    """Refuse ``a`` when it has no background but holds one constant value exactly where
    ``b`` is background: a background written as that number instead of NaN."""
    bg_b = ~np.isfinite(b)
    if not np.isfinite(a).all() or not bg_b.any() or bg_b.all():
        return
    values = np.unique(a[bg_b])
    if values.size == 1:
        raise VoxaoError(f'{name_a} has no NaN background: all {int(bg_b.sum())} pixels where '
                         f'{name_b} is background are {values[0]:g}; mark background with NaN '
                         '(for example np.where(mask, v, np.nan))')


def check_inputs(test, ref, ref_std_error=None, names=('test image', 'reference image')):
    """The (test, ref, se) images as float64 arrays, or a VoxaoError naming what is wrong:
    shapes, values outside [0, 1] (8-bit images), a background written as a number instead of
    NaN, a negative standard error."""
    t, r = _pair(test, ref)
    _check_visibility(t, names[0])
    _check_visibility(r, names[1])
    _check_background(t, r, names[0], names[1])
    _check_background(r, t, names[1], names[0])
    se = None
    if ref_std_error is not None:
        se = _as_image(ref_std_error, 'reference standard error')
        if se.shape != r.shape:
            raise VoxaoError(f'reference standard error shape {se.shape} differs from the '
                             f'reference {r.shape}')
        if (se[np.isfinite(se)] < 0).any():
            raise VoxaoError(f'the reference standard error has negative values (down to '
                             f'{np.nanmin(se):.4g}); a standard error is >= 0: pass the '
                             "reference's --se-npy output")
    return t, r, se


def compare(test, ref, ref_std_error=None, require_overlap=True) -> dict:
    """All metrics of ``test`` against ``ref`` as a dict of plain floats (see the module
    docstring); with ``ref_std_error`` (same shape) also ``noise_floor`` and
    ``rmse_corrected``. Inputs are checked by :func:`check_inputs`; images without a common
    foreground pixel are refused unless ``require_overlap`` is False (then the metrics are
    NaN)."""
    t, r, se = check_inputs(test, ref, ref_std_error)
    m = np.isfinite(t) & np.isfinite(r)
    if require_overlap and not m.any():
        ft, fr = int(np.isfinite(t).sum()), int(np.isfinite(r).sum())
        raise VoxaoError(f'the images share no foreground pixel (test {ft}, reference {fr} '
                         'foreground pixels): render both with the same camera and mesh')
    out = {'pixels': int(m.sum()), 'rmse': rmse(t, r), 'mae': mae(t, r), 'bias': bias(t, r),
           'max_abs': max_abs(t, r), 'psnr': psnr(t, r), 'ssim': ssim(t, r),
           'mask_mismatch': mask_mismatch(t, r)}
    if se is not None:
        nf = noise_floor(se, m)
        out['noise_floor'] = nf
        out['rmse_corrected'] = float(np.sqrt(max(0.0, out['rmse'] ** 2 - nf ** 2))) \
            if np.isfinite(nf) else float('nan')
    return out
