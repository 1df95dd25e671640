"""Atomic output files: write beside the destination, rename over it only on success."""
from __future__ import annotations

import contextlib
import os
import tempfile

from .errors import VoxaoError


@contextlib.contextmanager
def atomic_path(path, suffix=''):
    """Yield a temporary path beside ``path``; move it over ``path`` only on success."""
    path = os.fspath(path)
    folder = os.path.dirname(os.path.abspath(path))
    if not os.path.isdir(folder):
        raise VoxaoError(f'output folder {folder} does not exist; create it first')
    try:
        fd, tmp = tempfile.mkstemp(prefix='.voxao-',
                                   suffix=suffix or os.path.splitext(path)[1], dir=folder)
    except OSError as exc:
        raise VoxaoError(f'cannot write {path}: {exc.strerror or exc}') from None
    os.close(fd)
    try:
        yield tmp
        os.chmod(tmp, _default_file_mode())  # mkstemp makes 0600; outputs get the usual mode
        os.replace(tmp, path)
    except OSError as exc:
        raise VoxaoError(f'cannot write {path}: {exc.strerror or exc}') from None
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)


def _default_file_mode() -> int:
    umask = os.umask(0)
    os.umask(umask)
    return 0o666 & ~umask
