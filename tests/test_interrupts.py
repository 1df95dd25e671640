"""Issue 17, defects 5 and 6: chunked AO launches (so Ctrl-C acts within a second) give the
same result as one launch; an unwritable HOME or XDG_CACHE_HOME no longer hides PoCL.

The SIGINT latency itself is measured by benchmarks/interrupts.py, not here (no timed unit
tests); SIGINT/SIGTERM cleanup is exercised in test_fault_injection.py."""
import os
import subprocess
import sys

import numpy as np
import pytest


@pytest.mark.parametrize('skip', [True, False])
@pytest.mark.parametrize('schedule, far_stride, checker', [
    ('item', 1, False), ('group', 1, False), ('item', 2, False), ('item', 1, True),
    ('item', 2, True)])
def test_chunked_ao_equals_one_launch(runtime, monkeypatch, skip, schedule, far_stride,
                                      checker):
    """(schedule is the voxel methods'; the default hybrid reads far_stride and near_checker:
    stride 1 without the checkerboard chains the near rays and the far field per chunk, the
    others chunk them apart around the plans.)"""
    import voxao_cl as vx
    from voxao_cl import ao
    from voxao_cl.shapes import demo_scene
    scene = vx.Scene(demo_scene(), resolution=32, device=runtime, skip=skip,
                     far_field=2.0 if skip else 0.0, schedule=schedule, far_stride=far_stride,
                     near_checker=checker, denoise_px=1)
    cam = scene.default_camera(64, 48)
    monkeypatch.setattr(ao, 'AO_FIRST_CHUNK', 1 << 30)
    one = scene.render(cam)
    monkeypatch.setattr(ao, 'AO_FIRST_CHUNK', 32)
    monkeypatch.setattr(ao, 'AO_CHUNK_MS', 1e-3)  # every chunk as small as allowed
    chunked = scene.render(cam)
    # sparse: one near-ray and one far-field launch, then the map, the plan and the blend
    # (and the checkerboard's plan)
    chained = far_stride == 1 and not checker
    assert one.stats['ao_launches'] == (1 if chained else 5 + checker)
    assert chunked.stats['ao_launches'] >= (4 if chained else 11)
    assert np.array_equal(one.visibility, chunked.visibility, equal_nan=True)
    for key in ('voxel_lookups', 'far_terms', 'nodes_skipped_empty', 'nodes_visited'):
        assert one.stats[key] == chunked.stats[key], key


def _run_with_env(tmp_path, args, **env_changes):
    env = {k: v for k, v in os.environ.items()
           if k not in ('POCL_CACHE_DIR', 'XDG_CACHE_HOME', 'HOME')}
    env.update({k: v for k, v in env_changes.items() if v is not None})
    return subprocess.run([sys.executable, '-m', 'voxao_cl.cli', *args], cwd=tmp_path,
                          env=env, capture_output=True, text=True, timeout=600)


@pytest.mark.parametrize('where', ['home', 'xdg'])
def test_unwritable_cache_folder_falls_back_and_says_so(runtime, tmp_path, where):
    """A HOME or XDG_CACHE_HOME below a regular file can be created by nobody, root included
    (as root a read-only or missing HOME would simply be created or written)."""
    blocker = tmp_path / 'a-file'
    blocker.write_text('')
    env = {'HOME': str(blocker / 'home')}
    if where == 'xdg':
        env = {'HOME': os.environ.get('HOME', str(tmp_path)), 'XDG_CACHE_HOME': str(blocker / 'xdg')}
    proc = _run_with_env(tmp_path, ['devices', '--json'], **env)
    assert proc.returncode == 0, proc.stderr
    assert 'no OpenCL' not in proc.stderr and proc.stdout.strip().startswith('[{')
    warn = [line for line in proc.stderr.splitlines() if line.strip()]
    assert len(warn) == 1 and warn[0].startswith('voxao: warning:') and 'cache' in warn[0]
    proc = _run_with_env(tmp_path, ['render', '--size', '24x16', '--resolution', '12',
                                    '--out', 'a.png'], **env)
    assert proc.returncode == 0, proc.stderr
    assert (tmp_path / 'a.png').exists()


HALF_BUILT = """
import sys
from voxao_cl import cli
class HalfBuilt:
    def __del__(self):
        raise AttributeError("'HalfBuilt' object has no attribute 'mutex'")
def interrupted(args):
    obj = HalfBuilt()  # freed with this frame, after the interrupt
    raise KeyboardInterrupt
cli.COMMANDS['devices'] = interrupted
sys.exit(cli.main(['devices']))
"""


def test_an_interrupt_prints_one_line_even_when_a_half_built_object_fails_in_del(tmp_path):
    """Ctrl-C inside a constructor (pytools' cache, as a fault-injection run caught) leaves an
    object whose __del__ raises; the user still sees only 'voxao: interrupted'. In a fresh
    interpreter: pytest's own hook would swallow the report."""
    proc = subprocess.run([sys.executable, '-c', HALF_BUILT], capture_output=True, text=True,
                          cwd=tmp_path, timeout=120)
    assert proc.returncode == 130, proc.stderr
    assert proc.stderr == 'voxao: interrupted\n', proc.stderr
