"""A user's depth buffer: reading it from a file, and saying what is wrong with one that shows
nothing or lands off the mesh (one line each, for :class:`voxao_cl.errors.VoxaoError`).

Depth kinds as :data:`voxao_cl.camera.DEPTH_KINDS`; arrays (H, W) float32, row 0 at the top.
"""
from __future__ import annotations

import os

import numpy as np

from .errors import VoxaoError


# -- depth buffers from files and what is wrong with an empty one ---------------------------
DEPTH_FILE_TYPES = ('.npy', '.exr', '.png')


def load_depth_file(path, kind='window', png_scale=None) -> np.ndarray:
    """A depth image (H, W) float64 from ``.npy`` (2-D numeric), ``.exr`` (first channel;
    needs the ``OpenEXR`` package) or ``.png`` (8/16-bit grey). A PNG holds integers: for
    window/reverse depth they are normalised by the type's maximum (65535 or 255); for
    linear/distance depth they are multiplied by ``png_scale`` world units (default 1; e.g.
    0.001 for millimetre depth maps) and 0 means no data."""
    path = os.fspath(path)
    if not os.path.exists(path):
        raise VoxaoError(f'depth file not found: {path}')
    ext = os.path.splitext(path)[1].lower()
    if ext not in DEPTH_FILE_TYPES:
        raise VoxaoError(f'{path}: unsupported depth file type {ext or "(none)"}; use one of '
                         f'{", ".join(DEPTH_FILE_TYPES)}')
    try:
        if ext == '.npy':
            d = np.load(path, allow_pickle=False)
        elif ext == '.exr':
            d = _read_exr(path)
        else:
            import imageio.v3 as iio
            raw = iio.imread(path)
            if raw.ndim == 3:
                raw = raw[..., 0]
            if not np.issubdtype(raw.dtype, np.integer):
                raise ValueError(f'PNG of type {raw.dtype}')
            if kind in ('window', 'reverse'):
                d = raw.astype(np.float64) / np.iinfo(raw.dtype).max
            else:
                d = np.where(raw > 0, raw.astype(np.float64) * (png_scale or 1.0), np.inf)
    except VoxaoError:
        raise
    except Exception as exc:  # numpy, imageio and OpenEXR raise many types for bad files
        raise VoxaoError(f'{path}: cannot read the depth buffer ({type(exc).__name__}: '
                         f'{str(exc).splitlines()[0] if str(exc) else "no detail"})') from None
    d = np.asarray(d)
    if d.ndim == 3 and d.shape[2] == 1:
        d = d[..., 0]
    if d.ndim != 2 or not np.issubdtype(d.dtype, np.number):
        raise VoxaoError(f'{path}: a depth buffer must be a numeric (H, W) array, got '
                         f'{d.shape} {d.dtype}')
    return d.astype(np.float64)


def _read_exr(path) -> np.ndarray:
    try:
        import OpenEXR
    except ImportError:
        raise VoxaoError('reading .exr depth needs the OpenEXR package: '
                         '`pip install OpenEXR`, or save the buffer as .npy') from None
    with OpenEXR.File(path) as f:
        channels = f.channels()
        name = next((c for c in ('Z', 'Y', 'R', 'depth', 'D') if c in channels),
                    sorted(channels)[0])
        d = np.asarray(channels[name].pixels)
    return d[..., 0] if d.ndim == 3 else d


def depth_foreground(depth, kind: str) -> np.ndarray:
    """(H, W) bool: the pixels ``kind`` reads as surface (the rule of ``cl/unproject.cl``)."""
    d = np.asarray(depth, np.float64)
    with np.errstate(invalid='ignore'):
        if kind == 'window':
            return np.isfinite(d) & (d >= 0.0) & (d < 1.0)
        if kind == 'reverse':
            return np.isfinite(d) & (d > 0.0) & (d <= 1.0)
        return np.isfinite(d) & (d > 0.0)


def explain_empty_depth(depth, kind: str, near=None, far=None) -> str:
    """Why a depth buffer in which no pixel is foreground is probably so: one sentence naming
    the likely cause (sign, kind, near/far) and what to do."""
    d = np.asarray(depth, np.float64)
    finite = d[np.isfinite(d)]
    if not finite.size:
        return ('the depth buffer holds no finite value (all NaN or infinite); foreground '
                f'{kind} depth is finite' + (' and positive in front of the camera'
                                             if kind in ('linear', 'distance') else ''))
    lo, hi = float(finite.min()), float(finite.max())
    span = f'its values span [{lo:.6g}, {hi:.6g}]'
    if kind in ('linear', 'distance'):
        if hi <= 0 and lo < 0:
            return (f'no pixel has a positive {kind} depth ({span}): the buffer looks like '
                    'OpenGL/PyVista eye-space z, which is negative in front of the camera; '
                    'negate it')
        return f'no pixel has a positive {kind} depth ({span}); is it a depth buffer at all?'
    if kind == 'window':
        if lo >= 1.0 and hi > 1.0:
            return (f'no pixel is a window depth in [0, 1) ({span}): for eye-space or ray '
                    'distances use --depth-kind linear or distance')
        if lo >= 1.0:
            return (f'every pixel is at the far plane (window depth 1, {span}): the buffer is '
                    'empty, or it is reverse-Z (use --depth-kind reverse)')
        if hi < 0:
            return (f'every window depth is negative ({span}): clip-space z in [-1, 1]? map '
                    'it with (z + 1) / 2, or negate an eye-space z and use --depth-kind linear')
    if kind == 'reverse':
        if hi <= 0 and lo < 0:
            return (f'every reverse-Z depth is negative ({span}): a sign flip? negate it, or '
                    'for eye-space z use --depth-kind linear')
        if hi <= 0:
            return ('every pixel is at reverse-Z\'s far plane (depth 0): the buffer is empty, '
                    'or it is a forward depth (use --depth-kind window)')
        if lo > 1.0:
            return (f'no pixel is a reverse-Z depth in (0, 1] ({span}): for eye-space or ray '
                    'distances use --depth-kind linear or distance')
    return (f'no pixel reads as foreground for --depth-kind {kind} ({span}); check the kind '
            f'and the near/far planes ({near}, {far})')


def check_depth_foreground(depth, kind: str, near=None, far=None) -> np.ndarray:
    """The foreground mask of a depth buffer; VoxaoError naming the likely cause when no
    pixel is foreground (instead of a silent all-background image)."""
    fg = depth_foreground(depth, kind)
    if not fg.any():
        raise VoxaoError(explain_empty_depth(depth, kind, near, far))
    return fg


def points_inside(pos_world, mask, lo, hi, grow) -> tuple:
    """(count, fraction): how many finite ``mask`` points of ``pos_world`` (H, W, 3) there
    are, and the share of them inside the box [lo - grow, hi + grow] (world units)."""
    p = np.asarray(pos_world, np.float64)[np.asarray(mask, bool)]
    p = p[np.isfinite(p).all(-1)]
    inside = np.all((p >= np.asarray(lo) - grow) & (p <= np.asarray(hi) + grow), axis=-1)
    return len(p), (float(inside.mean()) if len(p) else 0.0)


def check_depth_near_mesh(pos_world, mask, bounds, min_fraction=0.5, what='depth buffer'):
    """VoxaoError when fewer than ``min_fraction`` of the foreground points lie within the
    mesh's box grown by a tenth of its diagonal: wrong near/far, kind or camera."""
    bounds = np.asarray(bounds, np.float64)
    grow = 0.1 * float(np.linalg.norm(bounds[1] - bounds[0]))
    _, frac = points_inside(pos_world, mask, bounds[0], bounds[1], grow)
    if frac < min_fraction:
        raise VoxaoError(f'only {100 * frac:.1f}% of the {what}\'s surface points lie near the '
                         'mesh: check --near/--far (the planes it was rendered with), '
                         '--depth-kind and the camera (it must be the one that rendered it)')
    return frac
