"""Importing pyopencl safely: PoCL's kernel cache made usable first, a broken install reported
as one readable line instead of an import error.

:mod:`voxao_cl.runtime` imports ``cl`` from here; nothing else should import pyopencl before
this module has run (PoCL reads POCL_CACHE_DIR when pyopencl loads it).
"""
from __future__ import annotations

import os
import stat
import sys
import tempfile

from .errors import VoxaoError


def _usable_folder(path) -> bool:
    """True when ``path`` exists or can be created, and files can be made in it."""
    try:
        os.makedirs(path, exist_ok=True)
    except OSError:
        return False
    return os.path.isdir(path) and os.access(path, os.W_OK | os.X_OK)


def _private_temp_folder():
    """A folder only this user can use, under the temp folder; None if none can be made."""
    path = os.path.join(tempfile.gettempdir(), f'voxao-cache-{os.getuid()}')
    try:
        os.makedirs(path, mode=0o700, exist_ok=True)
        st = os.lstat(path)
        if stat.S_ISDIR(st.st_mode) and st.st_uid == os.getuid() and not st.st_mode & 0o077:
            return path
        return tempfile.mkdtemp(prefix='voxao-cache-')  # someone else's: a fresh one
    except (OSError, AttributeError):
        return None


def _kernel_cache_fallback():
    """PoCL keeps compiled kernels in POCL_CACHE_DIR, else $XDG_CACHE_HOME/pocl, else
    ~/.cache/pocl, and when it cannot create that folder (HOME=/nonexistent, a read-only HOME
    or XDG_CACHE_HOME) it does not start at all: every command would report "no OpenCL
    platform"; pyopencl's and pytools' caches (platformdirs: XDG_CACHE_HOME, else ~/.cache)
    fail the same way at the first kernel. Then point PoCL (POCL_CACHE_DIR) and those
    (XDG_CACHE_HOME) at a private temporary folder, and say so in one line on stderr. Must
    run before pyopencl is imported. Returns the folder, or None when the usual one works."""
    if os.environ.get('POCL_CACHE_DIR'):
        return None  # the user's choice
    xdg = os.environ.get('XDG_CACHE_HOME', '')
    base = xdg if os.path.isabs(xdg) else os.path.join(os.path.expanduser('~'), '.cache')
    if _usable_folder(os.path.join(base, 'pocl')):
        return None
    folder = _private_temp_folder()
    if folder is None or not _usable_folder(os.path.join(folder, 'pocl')):
        return None
    os.environ['POCL_CACHE_DIR'] = os.path.join(folder, 'pocl')
    os.environ['XDG_CACHE_HOME'] = folder
    print(f'voxao: warning: cannot create the kernel cache in {base} (HOME or XDG_CACHE_HOME '
          f'is missing or read-only); using {folder} instead', file=sys.stderr)
    return folder


KERNEL_CACHE_FALLBACK = _kernel_cache_fallback()

try:  # keep `import voxao_cl` working (and errors readable) when pyopencl is broken
    import pyopencl as cl
except Exception as exc:  # pragma: no cover - depends on the machine
    cl = None
    _IMPORT_ERROR = exc
else:
    _IMPORT_ERROR = None

INSTALL_HINT = ('install a CPU OpenCL driver with `pip install pocl-binary-distribution` '
                '(or your GPU vendor\'s OpenCL driver)')


def _require_cl():
    if cl is None:
        raise VoxaoError(f'pyopencl cannot be imported ({_IMPORT_ERROR}); '
                         'reinstall it with `pip install pyopencl`')
