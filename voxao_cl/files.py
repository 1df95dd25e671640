"""Output files: checked before any work, written to temporary files, committed together.

What happens to what already sits at an output path (the README's promise: nothing the user
had is overwritten by a failed run or left half written):

* a regular file, or nothing: the new content goes to a hidden ``.voxao-*`` file in the same
  folder, renamed over the path only once complete. A replaced file keeps its permission
  bits (and, for root, its owner); a new file gets 0666 minus the umask;
* a symlink is followed: its target is replaced, the link itself stays;
* a regular file with several hard links is rewritten in place, from the complete temporary
  copy, so every link sees the new content;
* a non-regular file (a character device such as /dev/null, a FIFO) is written through,
  never replaced;
* a read-only file, a folder, a missing folder or a folder where no file can be created is
  refused before any work, with one line saying what to do.

:class:`OutputSet` checks a command's outputs up front (also that no two are the same file)
and, in :meth:`OutputSet.writing`, writes all of them as temporary files before renaming any,
so a failure leaves the old set as it was. SIGINT, SIGTERM and SIGHUP are held back during
the renames. :func:`atomic_path` is the one-file form every writer in the package uses;
inside ``OutputSet.writing`` it hands out that set's temporary file instead.
"""
from __future__ import annotations

import contextlib
import os
import secrets
import shutil
import signal
import stat
import tempfile
import threading

from .errors import VoxaoError

TEMP_PREFIX = '.voxao-'
_LIVE_TEMPS = set()   # temporary files not yet renamed or removed
_ACTIVE = []          # OutputSets inside writing(), innermost last
_HELD_SIGNALS = {getattr(signal, n) for n in ('SIGINT', 'SIGTERM', 'SIGHUP') if hasattr(signal, n)}


class Output:
    """One checked output. ``real``: the path with symlinks resolved; ``kind``: 'replace'
    (rename a temporary file over it), 'inplace' (hard-linked: copy into the same inode) or
    'through' (a device or FIFO: write into it); ``mode``: permission bits for a replacement."""

    def __init__(self, path, what, real, kind, mode=None, owner=None):
        self.path, self.what, self.real, self.kind = path, what, real, kind
        self.mode, self.owner = mode, owner
        self.tmp = None
        self.backup = None

    @property
    def label(self) -> str:
        return f'{self.what} {self.path}' if self.what else self.path


def check_output(path, what='') -> Output:
    """Check that ``path`` can be written without destroying what is there (module docstring);
    VoxaoError otherwise. Nothing is created."""
    path = os.fspath(path)
    label = f'{what} {path}' if what else path
    if not path.strip():
        raise VoxaoError(f'{what or "output"}: empty file name')
    real = os.path.realpath(path)
    folder = os.path.dirname(real)
    try:
        st = os.stat(real)
    except FileNotFoundError:
        st = None
    except OSError as exc:
        raise VoxaoError(f'cannot write {label}: {exc.strerror or exc}') from None
    if st is not None and stat.S_ISDIR(st.st_mode):
        raise VoxaoError(f'{label} is a folder; give a file name')
    if st is not None and not stat.S_ISREG(st.st_mode):  # /dev/null, a FIFO: write through
        if not os.access(real, os.W_OK):
            raise VoxaoError(f'{label} is not writable; choose another path')
        return Output(path, what, real, 'through')
    if not os.path.isdir(folder):
        raise VoxaoError(f'output folder {folder} does not exist; create it first')
    if st is not None and (not os.access(real, os.W_OK) or not st.st_mode & 0o222):
        # root may write anything: a file without any write bit is still refused
        raise VoxaoError(f'{label} is read-only; make it writable (chmod u+w) or choose '
                         'another path')
    if not os.access(folder, os.W_OK | os.X_OK):
        raise VoxaoError(f'cannot create files in {folder} (no write permission or a '
                         f'read-only file system); choose another folder for {label}')
    if st is None:
        return Output(path, what, real, 'replace', _default_file_mode())
    return Output(path, what, real, 'inplace' if st.st_nlink > 1 else 'replace',
                  stat.S_IMODE(st.st_mode), (st.st_uid, st.st_gid))


def _identity(out: Output):
    """What makes two outputs the same file: the inode if it exists, else the real path."""
    try:
        st = os.stat(out.real)
    except OSError:
        return ('path', out.real)
    return ('inode', st.st_dev, st.st_ino)


class OutputSet:
    """A command's outputs: checked when added, written together in :meth:`writing`."""

    def __init__(self):
        self.outputs = []
        self._current = None  # the output whose temporary is being written

    def __len__(self):
        return len(self.outputs)

    def add(self, path, what=''):
        """Check one output (skipped when ``path`` is None); VoxaoError if it cannot be
        written or is the same file as one added before. Returns the :class:`Output`."""
        if path is None:
            return None
        out = check_output(path, what)
        key = _identity(out)
        for other in self.outputs:
            # /dev/null twice is fine; any other file twice would be clobbered
            if _identity(other) == key and out.kind != 'through':
                raise VoxaoError(f'{out.label} is the same file as {other.label}; give each '
                                 'output its own path')
        self.outputs.append(out)
        return out

    def find(self, path):
        real = os.path.realpath(os.fspath(path))
        return next((o for o in self.outputs if o.real == real), None)

    @contextlib.contextmanager
    def writing(self):
        """Inside: every :func:`atomic_path` aimed at one of the outputs writes a temporary
        file. On a normal exit all temporaries are moved into place; on an exception all are
        removed and the old files stay as they were."""
        _ACTIVE.append(self)
        try:
            yield self
        except OSError as exc:
            self.discard()
            where = self._current.label if self._current else 'an output'
            raise VoxaoError(f'cannot write {where}: {_reason(exc)}; the old files were left '
                             'as they were') from None
        except BaseException:
            self.discard()
            raise
        finally:
            _ACTIVE.remove(self)
        self.commit()

    def temporary(self, out: Output, suffix='') -> str:
        """A new temporary file for ``out`` (beside it, or in the temp folder when it is a
        device), registered so an interrupt removes it."""
        folder = tempfile.gettempdir() if out.kind == 'through' else os.path.dirname(out.real)
        suffix = suffix or os.path.splitext(out.real)[1]
        try:
            tmp = _new_temporary(folder, suffix)
        except OSError as exc:
            raise VoxaoError(f'cannot write {out.label}: {_reason(exc)}; the old files were '
                             'left as they were') from None
        self._current = out
        if out.tmp:
            _remove(out.tmp)
        out.tmp = tmp
        return tmp

    def discard(self):
        """Remove every temporary file of this set."""
        for out in self.outputs:
            for name in ('tmp', 'backup'):
                if getattr(out, name):
                    _remove(getattr(out, name))
                    setattr(out, name, None)

    def commit(self):
        """Move every written temporary into place, with signals held back; if one move fails,
        undo the ones done (from hard-link backups) and raise VoxaoError."""
        # devices and FIFOs last, outside the hold: they cannot be undone, and a FIFO
        # without a reader blocks (Ctrl-C must still work)
        todo = [o for o in self.outputs if o.tmp and o.kind != 'through']
        with signals_held():
            done = []
            try:
                for out in todo:
                    _finish(out)
                    done.append(out)
            except OSError as exc:
                for out in reversed(done):
                    _undo(out)
                self.discard()
                raise VoxaoError(f'cannot write {out.label}: {_reason(exc)}; the old files '
                                 'were left as they were') from None
            for out in done:
                if out.backup:
                    _remove(out.backup)
                    out.backup = None
        for out in self.outputs:
            if out.tmp:
                try:
                    _finish(out)
                except OSError as exc:
                    self.discard()
                    raise VoxaoError(f'cannot write {out.label}: {_reason(exc)}') from None


def _finish(out: Output):
    if out.kind == 'replace':
        os.chmod(out.tmp, out.mode)
        if out.owner is not None and os.geteuid() == 0:
            with contextlib.suppress(OSError):
                os.chown(out.tmp, *out.owner)
        if os.path.exists(out.real):  # a backup lets a later failure restore the old set
            backup = out.tmp + '.old'
            with contextlib.suppress(OSError):
                os.link(out.real, backup)
                _LIVE_TEMPS.add(backup)
                out.backup = backup
        os.replace(out.tmp, out.real)
        _LIVE_TEMPS.discard(out.tmp)
    else:  # 'inplace' (keeps hard links) or 'through' (a device): copy the bytes into it
        with open(out.tmp, 'rb') as src, open(out.real, 'wb') as dst:
            shutil.copyfileobj(src, dst)
        _remove(out.tmp)
    out.tmp = None


def _undo(out: Output):
    with contextlib.suppress(OSError):
        if out.backup:
            os.replace(out.backup, out.real)
            _LIVE_TEMPS.discard(out.backup)
            out.backup = None
        elif out.kind == 'replace':
            os.remove(out.real)  # it did not exist before


@contextlib.contextmanager
def atomic_path(path, suffix=''):
    """Yield a temporary path for ``path``; it replaces ``path`` (module docstring) only when
    the block ends without an exception. Inside :meth:`OutputSet.writing` of a set holding
    ``path``, the set's temporary is yielded and the set commits it with the others."""
    active = _ACTIVE[-1] if _ACTIVE else None
    out = active.find(path) if active else None
    if out is not None:
        yield active.temporary(out, suffix)
        return
    outputs = OutputSet()
    out = outputs.add(path)
    with outputs.writing():
        yield outputs.temporary(out, suffix)


def remove_temporaries():
    """Remove every temporary file this process still holds (after an interrupt)."""
    for tmp in list(_LIVE_TEMPS):
        _remove(tmp)


def _reason(exc: OSError) -> str:
    if exc.strerror:
        return exc.strerror
    return f'{exc} (is the disk full?)'  # numpy's short writes carry no errno


def _new_temporary(folder, suffix) -> str:
    """A new empty file ``.voxao-<random><suffix>`` in ``folder`` (mode 0600, as mkstemp
    makes them), registered before it is made. Why: with mkstemp an interrupt that landed
    between the file's creation and its registration left it behind, and no signal mask can
    hold back a signal that another thread (an OpenCL driver's) takes."""
    while True:
        tmp = os.path.join(folder, f'{TEMP_PREFIX}{secrets.token_hex(8)}{suffix}')
        _LIVE_TEMPS.add(tmp)
        try:
            os.close(os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600))
            return tmp
        except FileExistsError:  # someone else's: not ours to remove; draw again
            _LIVE_TEMPS.discard(tmp)
        except OSError:
            _LIVE_TEMPS.discard(tmp)
            raise


def _remove(tmp):
    with contextlib.suppress(FileNotFoundError):
        os.remove(tmp)
    _LIVE_TEMPS.discard(tmp)


@contextlib.contextmanager
def signals_held():
    """Hold back interrupts (SIGINT, SIGTERM, SIGHUP) until the block is done, then act on the
    first as its handler would have, so that a set of renames, or an import that would
    swallow them (voxao_cl.mesh.import_trimesh), is never cut short. Why handlers that note
    the signal, not a signal mask: a mask holds back only the signals sent to this thread,
    and an OpenCL driver's threads take the rest (Python then runs the handler in the main
    thread all the same)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    caught = []
    # a handler installed outside Python (getsignal gives None) could not be put back: such
    # a signal is left as it is
    previous = {sig: signal.getsignal(sig) for sig in _HELD_SIGNALS}
    previous = {sig: handler for sig, handler in previous.items() if handler is not None}
    for sig in previous:
        signal.signal(sig, lambda signum, frame: caught.append(signum))
    try:
        yield
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
        if caught:
            _deliver(caught[0], previous[caught[0]])


def _deliver(signum, handler):
    """Act on signal ``signum`` as ``handler`` (a signal.signal value) would."""
    if callable(handler):
        handler(signum, None)
    elif handler == signal.SIG_DFL:
        signal.raise_signal(signum)  # the default action: end the process


def _default_file_mode() -> int:
    umask = os.umask(0)
    os.umask(umask)
    return 0o666 & ~umask


def jsonable(value):
    """``value`` as plain JSON values: numpy scalars and arrays to Python numbers and lists,
    dict keys to strings, NaN and infinities to None (so the file is valid JSON)."""
    import math
    import numpy as np
    if isinstance(value, dict) or hasattr(value, 'items'):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return jsonable(value.tolist())
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def write_json(path, data) -> None:
    """Write ``data`` (see :func:`jsonable`) as indented JSON through :func:`atomic_path`."""
    import json
    with atomic_path(path, '.json') as tmp:
        with open(tmp, 'w') as fh:
            json.dump(jsonable(data), fh, indent=1)
