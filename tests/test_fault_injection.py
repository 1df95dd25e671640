"""Issue 17: fault injection, a real `voxao render --orbit` subprocess each time.

1. SIGINT and SIGTERM at random moments: afterwards the outputs are either all the old ones
   or all new ones, and no `.voxao-*` temporary remains.
2. A write failure at each output in turn, with no hook in the library: once the process has
   passed its checks (PoCL is loaded, Linux /proc tells), it is stopped, the folder of one
   output is swapped for a plain file (so creating anything there fails, for root too), and
   it is continued. It must exit 2 with one line naming that output, and leave every old
   output intact and no temporary anywhere.
3. A full disk in the middle of a file: a tiny tmpfs (where mounting is allowed).
"""
import os
import pathlib
import random
import signal
import subprocess
import sys
import time

import pytest

# `python -m` puts the working directory first on sys.path: run the subprocesses from here,
# not from the checkout, whose source tree would shadow the installed package
HERE = os.path.dirname(os.path.abspath(__file__))

OUTPUTS = (('--out', 'o.png'), ('--npy', 'o.npy'), ('--json', 'o.json'), ('--anim', 'o.gif'))
RENDER = ['render', '--orbit', '3', '--size', '48x40', '--resolution', '24']

pytestmark = pytest.mark.skipif(not sys.platform.startswith('linux'),
                                reason='signals, /proc and tmpfs as on Linux')


def _layout(root, separate=False):
    """{flag: path}; each output in its own folder when ``separate``. Old contents written."""
    paths = {}
    for flag, name in OUTPUTS:
        folder = root / flag.strip('-') if separate else root
        folder.mkdir(exist_ok=True)
        paths[flag] = folder / name
        paths[flag].write_bytes(b'old ' + name.encode())
    return paths


def _command(paths):
    cmd = [sys.executable, '-m', 'voxao_cl.cli', *RENDER]
    for flag, path in paths.items():
        cmd += [flag, str(path)]
    return cmd


def _old(paths):
    return {flag: p.read_bytes() == b'old ' + p.name.encode() for flag, p in paths.items()}


def _temporaries(root):
    return [str(p) for p in pathlib.Path(root).rglob('.voxao-*')]


def _default_sigint():
    """Background jobs of a shell start with SIGINT ignored; the child would inherit that."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def _env():
    return dict(os.environ, PYTHONDONTWRITEBYTECODE='1')


def _writing(folder):
    """Whether a `.voxao-*` temporary sits in ``folder``: the run is writing its outputs."""
    try:
        return any(name.startswith('.voxao-') for name in os.listdir(folder))
    except OSError:
        return False


def _timed_run(paths):
    """One uninterrupted run, polled: (duration, seconds from the start until the first
    temporary appeared, until the new outputs were in place) -- the write window."""
    folder, png = paths['--out'].parent, paths['--out']
    t0 = time.perf_counter()
    proc = subprocess.Popen(_command(paths), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                            env=_env(), cwd=HERE)
    first = placed = None
    while proc.poll() is None:
        if first is None and _writing(folder):
            first = time.perf_counter() - t0
        if placed is None and png.read_bytes() != b'old ' + png.name.encode():
            placed = time.perf_counter() - t0
        time.sleep(0.001)
    duration = time.perf_counter() - t0
    err = proc.communicate(timeout=600)[1].decode()
    assert proc.returncode == 0, err
    return duration, first, placed


def _signal_trial(label, paths, sig, delay=None, after_first_temporary=None):
    """Start a run, signal it ``delay`` s after the start or, with ``after_first_temporary``,
    that long after its first temporary appeared; check it left the old or the new set and
    no temporary. Returns (old set kept, a temporary existed just before the signal, where)."""
    folder = paths['--out'].parent
    t0 = time.perf_counter()
    proc = subprocess.Popen(_command(paths), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                            env=_env(), preexec_fn=_default_sigint, cwd=HERE)
    if after_first_temporary is None:
        time.sleep(delay)
    else:
        while proc.poll() is None and not _writing(folder):
            time.sleep(0.001)
        time.sleep(after_first_temporary)
    at = time.perf_counter() - t0
    writing = _writing(folder)  # checked before the signal: a temporary means mid-write
    proc.send_signal(sig)
    err = proc.communicate(timeout=600)[1].decode()
    old = _old(paths)
    where = (f'{label}, {sig.name} at {at:.2f} s ({"mid-write" if writing else "not writing"}): '
             f'rc {proc.returncode}')
    assert all(old.values()) or not any(old.values()), f'{where}: mixed set {old}; {err}'
    assert not _temporaries(folder), where
    assert 'Traceback' not in err or proc.returncode < 0, f'{where}: {err}'
    return all(old.values()), writing, where


def test_signals_at_random_moments_leave_an_old_or_new_set(runtime, tmp_path):
    # the first run may compile the kernels (a fresh HOME has no PoCL cache); the trials
    # run warm, so time a warm run, or the random moments fall after most trials have ended
    subprocess.run(_command(_layout(tmp_path / 'warm')), capture_output=True, env=_env(),
                   timeout=600, cwd=HERE)
    ref = _layout(tmp_path / 'ref')
    duration, first, placed = _timed_run(ref)
    assert not any(_old(ref).values())
    seed = int(time.time())
    rng = random.Random(seed)
    outcomes = []
    for trial in range(6):  # moments anywhere from the start to after the end
        sig = (signal.SIGINT, signal.SIGTERM)[trial % 2]
        delay = rng.uniform(0.05, 1.1 * duration)
        outcomes.append(_signal_trial(f'seed {seed}, trial {trial}',
                                      _layout(tmp_path / f't{trial}'), sig, delay))
    # some run must have been cut short while it was writing (a temporary existed). The
    # write window is ~1/4 of a run (from ~65% to ~90%), so six random moments all miss it
    # in ~1 test of 5, more when load makes the timed run and the trials differ: then aim
    # at it, a random moment in its first half after the first temporary (bounded tries)
    window = (placed or duration) - (first or duration)
    for extra in range(5):
        if any(old and writing for old, writing, _ in outcomes) or window < 0.02:
            break
        sig = (signal.SIGINT, signal.SIGTERM)[extra % 2]
        outcomes.append(_signal_trial(f'seed {seed}, aimed {extra}',
                                      _layout(tmp_path / f'w{extra}'), sig,
                                      after_first_temporary=rng.uniform(0, window / 2)))
    assert any(old and writing for old, writing, _ in outcomes) or window < 0.02, \
        (f'seed {seed}; run {duration:.2f} s, writing from {first} to {placed} s', outcomes)


def _wait_for_pocl(proc, timeout=120.0):
    """Poll /proc/PID/maps until the OpenCL driver is loaded: the checks are done by then."""
    maps = pathlib.Path(f'/proc/{proc.pid}/maps')
    end = time.monotonic() + timeout
    while time.monotonic() < end and proc.poll() is None:
        try:
            if 'pocl' in maps.read_text():
                return True
        except OSError:
            pass
        time.sleep(0.002)
    return False


@pytest.mark.parametrize('flag', [f for f, _ in OUTPUTS])
def test_write_failure_at_each_output_leaves_the_old_set(runtime, tmp_path, flag):
    if 'portable computing language' not in runtime.properties['platform'].lower():
        pytest.skip('the gate watches for PoCL being loaded')
    paths = _layout(tmp_path, separate=True)
    folder = paths[flag].parent
    proc = subprocess.Popen(_command(paths), stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, env=_env(), cwd=HERE)
    assert _wait_for_pocl(proc), proc.communicate()[1]
    proc.send_signal(signal.SIGSTOP)
    try:
        folder.rename(folder.with_name(folder.name + '.away'))
        folder.write_text('not a folder any more')
    finally:
        proc.send_signal(signal.SIGCONT)
    err = proc.communicate(timeout=600)[1].decode().strip().splitlines()
    assert proc.returncode == 2, err
    assert err[-1].startswith('voxao: error: cannot write ' + flag), err
    paths[flag] = folder.with_name(folder.name + '.away') / paths[flag].name
    assert all(_old(paths).values()), _old(paths)
    assert not _temporaries(tmp_path)


def test_disk_full_inside_a_file_leaves_the_old_set(runtime, tmp_path):
    """The .npy goes to an 8 KiB tmpfs that its old version half fills: the new one (7808
    bytes) fails with ENOSPC in the middle. Needs mount rights (root with CAP_SYS_ADMIN)."""
    paths = _layout(tmp_path, separate=True)
    folder = paths['--npy'].parent
    os.remove(paths['--npy'])
    mounted = subprocess.run(['mount', '-t', 'tmpfs', '-o', 'size=8k', 'tmpfs', str(folder)],
                             capture_output=True)
    if mounted.returncode != 0:
        pytest.skip(f'cannot mount a tmpfs here: {mounted.stderr.decode().strip()}')
    try:
        paths['--npy'].write_bytes(b'old o.npy')
        proc = subprocess.run(_command(paths), capture_output=True, env=_env(), timeout=600, cwd=HERE)
        err = proc.stderr.decode().strip().splitlines()
        assert proc.returncode == 2, err
        assert err[-1].startswith('voxao: error: cannot write --npy') and ('space' in err[-1] or 'disk full' in err[-1]), err
        assert all(_old(paths).values()), _old(paths)
        assert not _temporaries(tmp_path)
    finally:
        subprocess.run(['umount', str(folder)], capture_output=True)


def test_an_interrupt_between_a_temporary_and_its_registration_leaves_nothing(tmp_path,
                                                                              monkeypatch):
    """A temporary is registered before it is made, so an interrupt at the moment it comes
    into being is cleaned up (with mkstemp one landed between the file and its registration,
    and the random-signal test above left a `.voxao-*` file behind about 1 run in 14)."""
    from voxao_cl import files
    real_open = os.open

    def open_then_interrupt(path, *args, **kwargs):
        fd = real_open(path, *args, **kwargs)
        if os.path.basename(path).startswith(files.TEMP_PREFIX):
            raise KeyboardInterrupt  # where a signal's handler would run
        return fd

    monkeypatch.setattr(files.os, 'open', open_then_interrupt)
    outputs = files.OutputSet()
    out = outputs.add(str(tmp_path / 'o.png'))
    with pytest.raises(KeyboardInterrupt):
        outputs.temporary(out)
    assert _temporaries(tmp_path)  # it was made ...
    files.remove_temporaries()
    assert not _temporaries(tmp_path)  # ... and the cleanup knew of it


# A fresh interpreter imports trimesh under an import hook that signals it while trimesh's
# __init__ imports trimesh.path, inside its `except BaseException`: SIGINT raised in the
# importing thread, or SIGTERM sent to the process from another thread (which takes it: a
# signal mask in the main thread would not have held it back), with a handler raising as the
# CLI's does.
_IMPORT_SIGNALLED = '''
import importlib.abc, os, signal, sys, threading, types
class Stop(KeyboardInterrupt):
    pass
def stop(signum, frame):
    raise Stop(signum)
signal.signal(signal.SIGTERM, stop)
def send():
    if SIG == 'SIGINT':
        signal.raise_signal(signal.SIGINT)
    else:
        blocked = threading.Thread(target=os.kill, args=(os.getpid(), signal.SIGTERM))
        signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGTERM})  # the kernel picks it
        blocked.start()
        blocked.join()
        signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGTERM})
class Hook(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path, target=None):
        if name == 'trimesh.path':
            sys.meta_path.remove(self)
            send()
        return None
sys.meta_path.insert(0, Hook())
from voxao_cl.mesh import import_trimesh
try:
    import_trimesh()
    print('swallowed')
except KeyboardInterrupt as exc:
    print('interrupted', type(exc).__name__)
import trimesh
print('path is a module', isinstance(trimesh.path, types.ModuleType))
'''


@pytest.mark.parametrize('sig,raised', [('SIGINT', 'KeyboardInterrupt'), ('SIGTERM', 'Stop')])
def test_a_signal_during_the_trimesh_import_is_not_swallowed(sig, raised):
    """trimesh's __init__ swallows any exception of its optional imports: a Ctrl-C or SIGTERM
    in the first 0.4 s of a run went unnoticed. import_trimesh holds the signal back until
    the import is done, then its handler raises; trimesh is whole."""
    code = f'SIG = {sig!r}\n' + _IMPORT_SIGNALLED
    done = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                          env=_env(), cwd=HERE, timeout=300)
    assert done.returncode == 0, done.stderr
    assert done.stdout.split('\n')[:2] == [f'interrupted {raised}', 'path is a module True'], \
        done.stdout


def test_signals_held_acts_on_a_held_signal_after_the_block_as_its_handler_would():
    """files.signals_held notes SIGINT, SIGTERM and SIGHUP in the block and then acts on the
    first as the handler before it would; the handlers are put back."""
    from voxao_cl.files import signals_held
    seen = []
    before = signal.signal(signal.SIGTERM, lambda signum, frame: seen.append(signum))
    try:
        with signals_held():
            signal.raise_signal(signal.SIGTERM)
            assert seen == []  # held
        assert seen == [signal.SIGTERM]
        with pytest.raises(KeyboardInterrupt):
            with signals_held():
                signal.raise_signal(signal.SIGINT)
        assert signal.getsignal(signal.SIGINT) is signal.default_int_handler
    finally:
        signal.signal(signal.SIGTERM, before)
