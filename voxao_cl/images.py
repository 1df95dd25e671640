"""Writing AO buffers: PNG (8/16-bit grayscale, background white), .npy, composites.

Every writer goes through :func:`voxao_cl.files.atomic_path`, so a failed run never leaves
an existing output truncated.
"""
from __future__ import annotations

import contextlib

import numpy as np

from .errors import VoxaoError
from .files import atomic_path


def to_gray(visibility, bits=8) -> np.ndarray:
    """(H, W) float visibility in [0, 1], NaN background -> uint8/uint16 with background white."""
    v = np.asarray(visibility, np.float64)
    v = np.where(np.isfinite(v), np.clip(v, 0.0, 1.0), 1.0)
    top = 255 if bits == 8 else 65535
    return np.round(v * top).astype(np.uint8 if bits == 8 else np.uint16)


#: Image formats by file extension, with the bit depths each holds.
IMAGE_FORMATS = {'.png': (8, 16), '.tif': (8, 16), '.tiff': (8, 16), '.jpg': (8,),
                 '.jpeg': (8,), '.bmp': (8,)}


def image_format(path, bits=8, formats=IMAGE_FORMATS) -> str:
    """The extension (``.png``, ``.jpg`` ...) ``path`` names, checked before any work: an
    unknown extension or a bit depth the format cannot hold is a VoxaoError; a path with no
    extension gets PNG."""
    import os
    ext = os.path.splitext(os.fspath(path))[1].lower()
    if not ext and '.png' in formats:  # no extension (a device, a pipe): PNG, as always
        return '.png'
    if ext not in formats:
        raise VoxaoError(f'cannot write {path}: unknown image extension {ext or "(none)"}; '
                         f'name it {", ".join(formats)}')
    if bits not in formats[ext]:
        raise VoxaoError(f'{ext} images hold {" or ".join(map(str, formats[ext]))} bits, not '
                         f'{bits}; use .png or .tif for 16-bit output')
    return ext


def save_png(path, visibility, bits=8) -> None:
    """Write an AO buffer as a grayscale image (bits 8 or 16) in the format the extension
    names (PNG, TIFF, JPEG, BMP; see :data:`IMAGE_FORMATS`)."""
    import imageio.v3 as iio
    if bits not in (8, 16):
        raise VoxaoError(f'image depth must be 8 or 16 bits, got {bits}')
    ext = image_format(path, bits)
    with atomic_path(path, ext) as tmp:
        iio.imwrite(tmp, to_gray(visibility, bits), extension=ext)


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
    """Write (H, W) visibility frames (any iterable) as an animated GIF (background white),
    atomically; frames are encoded one at a time, never held together."""
    with animation_writer(path, fps) as writer:
        for frame in frames:
            writer.append(frame)


@contextlib.contextmanager
def animation_writer(path, fps=12.0):
    """A :class:`GifStream` on a temporary file beside ``path``, moved over ``path`` when the
    block ends without an error (nothing is left behind otherwise)."""
    if not str(path).lower().endswith('.gif'):
        raise VoxaoError(f'animations are written as GIF; name the file .gif, got {path}')
    if not (np.isfinite(fps) and fps > 0):
        raise VoxaoError(f'the frame rate must be a positive number, got {fps}')
    with atomic_path(path, '.gif') as tmp:
        with open(tmp, 'wb') as fh:
            stream = GifStream(fh, fps)
            yield stream
            stream.close()


class GifStream:
    """Animated grayscale GIF written frame by frame (looping), so an orbit of K views costs
    one frame of memory, not K. Uses Pillow's GIF encoder (``getheader``/``getdata``)."""

    def __init__(self, fh, fps):
        self.fh = fh
        self.duration_ms = 1000.0 / fps
        self.frames = 0
        self.shape = None

    def append(self, visibility) -> None:
        """Encode one (H, W) visibility frame (NaN background, shown white)."""
        from PIL import GifImagePlugin, Image
        gray = to_gray(visibility)
        if self.shape is None:
            self.shape = gray.shape
        elif gray.shape != self.shape:
            raise VoxaoError(f'animation frames differ in size: {gray.shape} after '
                             f'{self.shape}')
        im = Image.fromarray(gray, 'L')
        if self.frames == 0:
            header, _ = GifImagePlugin.getheader(im, info={'loop': 0,
                                                           'duration': self.duration_ms})
            self.fh.write(b''.join(header))
        for chunk in GifImagePlugin.getdata(im, duration=self.duration_ms):
            self.fh.write(chunk)
        self.frames += 1

    def close(self) -> None:
        if self.frames == 0:
            raise VoxaoError('an animation needs at least one frame')
        self.fh.write(b';')  # GIF trailer
