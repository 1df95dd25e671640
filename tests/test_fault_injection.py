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


def test_signals_at_random_moments_leave_an_old_or_new_set(runtime, tmp_path):
    ref = _layout(tmp_path / 'ref')
    # the first run may compile the kernels (a fresh HOME has no PoCL cache); the trials
    # run warm, so time a warm run, or the random moments fall after most trials have ended
    subprocess.run(_command(_layout(tmp_path / 'warm')), capture_output=True, env=_env(),
                   timeout=600, cwd=HERE)
    t0 = time.perf_counter()
    done = subprocess.run(_command(ref), capture_output=True, env=_env(), timeout=600, cwd=HERE)
    duration = time.perf_counter() - t0
    assert done.returncode == 0, done.stderr
    assert not any(_old(ref).values())
    seed = int(time.time())
    rng = random.Random(seed)
    outcomes = []
    for trial in range(6):
        paths = _layout(tmp_path / f't{trial}')
        sig = (signal.SIGINT, signal.SIGTERM)[trial % 2]
        delay = rng.uniform(0.05, 1.1 * duration)
        proc = subprocess.Popen(_command(paths), stdout=subprocess.DEVNULL,
                                stderr=subprocess.PIPE, env=_env(), preexec_fn=_default_sigint, cwd=HERE)
        time.sleep(delay)
        proc.send_signal(sig)
        err = proc.communicate(timeout=600)[1].decode()
        old = _old(paths)
        where = f'seed {seed}, trial {trial}, {sig.name} at {delay:.2f} s: rc {proc.returncode}'
        assert all(old.values()) or not any(old.values()), f'{where}: mixed set {old}; {err}'
        assert not _temporaries(paths['--out'].parent), where
        assert 'Traceback' not in err or proc.returncode < 0, f'{where}: {err}'
        outcomes.append((proc.returncode, all(old.values())))
    # whatever the moments were, some run must have been cut short (the run takes seconds)
    assert any(old for _, old in outcomes) or duration < 0.5, outcomes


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
