"""Writing AO buffers: PNG (8/16-bit grayscale, background white), .npy, composites.

Every writer goes through :func:`voxao_cl.files.atomic_path`, so a failed run never leaves
an existing output truncated.
"""
from __future__ import annotations

import numpy as np

from .errors import VoxaoError
from .files import atomic_path


def to_gray(visibility, bits=8) -> np.ndarray:
    """(H, W) float visibility in [0, 1], NaN background -> uint8/uint16 with background white."""
    v = np.asarray(visibility, np.float64)
    v = np.where(np.isfinite(v), np.clip(v, 0.0, 1.0), 1.0)
    top = 255 if bits == 8 else 65535
    return np.round(v * top).astype(np.uint8 if bits == 8 else np.uint16)


def save_png(path, visibility, bits=8) -> None:
    """Write an AO buffer as a grayscale PNG (bits 8 or 16)."""
    import imageio.v3 as iio
    if bits not in (8, 16):
        raise VoxaoError(f'PNG depth must be 8 or 16 bits, got {bits}')
    with atomic_path(path, '.png') as tmp:
        iio.imwrite(tmp, to_gray(visibility, bits), extension='.png')


def save_npy(path, array) -> None:
    """Write an array as .npy atomically."""
    with atomic_path(path, '.npy') as tmp:
        with open(tmp, 'wb') as fh:
            np.save(fh, np.asarray(array))


def composite(visibility, normals, light_dir=(0.3, 0.8, 0.5), ambient=0.6) -> np.ndarray:
    """AO times a simple diffuse shading, (H, W) float in [0, 1], NaN background.

    shade = AO * (ambient + (1 - ambient) * max(0, n . l)) with l a fixed world direction.
    """
    l = np.asarray(light_dir, np.float64)
    l = l / np.linalg.norm(l)
    n_dot_l = np.clip(np.nan_to_num(np.asarray(normals, np.float64) @ l), 0.0, 1.0)
    return np.asarray(visibility) * (ambient + (1.0 - ambient) * n_dot_l)


def save_animation(path, frames, fps=12.0) -> None:
    """Write (H, W) visibility frames as an animated GIF (background white), atomically."""
    import imageio.v3 as iio
    if not str(path).lower().endswith('.gif'):
        raise VoxaoError(f'animations are written as GIF; name the file .gif, got {path}')
    with atomic_path(path, '.gif') as tmp:
        iio.imwrite(tmp, np.stack([to_gray(f) for f in frames]), extension='.gif',
                    duration=1000.0 / fps, loop=0)
