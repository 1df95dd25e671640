"""Faults that need the library patched: no OpenCL platform, a kernel that does not build, a
disk that fails mid-write, a device with little local memory. Each is set up with pytest's
``monkeypatch`` (undone after the test) and writes only into ``tmp_path``; these used to be
rows of ``voxao stress``, which now runs the numerical cases only."""
import contextlib
import os
import sys

import numpy as np
import pytest

from voxao_cl import VoxaoError, stress
from voxao_cl.cli import main

from clirun import cli_error_ok, run_cli

TRI = 'v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n'
BROKEN_KERNEL = '__kernel void voxao_broken(__global float *x) { x[0] = undefined_identifier; }'


@pytest.fixture
def tri(tmp_path):
    path = tmp_path / 'tri.obj'
    path.write_text(TRI)
    return str(path)


@pytest.fixture
def no_opencl_platform(monkeypatch):
    """pyopencl.get_platforms() raising as with no ICD installed, and no cached runtime."""
    import pyopencl as cl
    from voxao_cl import runtime as rtmod

    def none():
        raise cl.LogicError('clGetPlatformIDs failed: PLATFORM_NOT_FOUND_KHR')
    monkeypatch.setattr(cl, 'get_platforms', none)
    monkeypatch.setattr(rtmod, '_DEFAULT', {})


@pytest.fixture
def broken_kernel_source(monkeypatch):
    """Runtime.program builds :data:`BROKEN_KERNEL` whatever file it is asked for."""
    from voxao_cl import runtime as rtmod
    monkeypatch.setattr(rtmod, 'kernel_source', lambda filename: BROKEN_KERNEL)


@contextlib.contextmanager
def native_stderr_silenced():
    """File descriptor 2 pointed at /dev/null: the OpenCL compiler (PoCL's clang) prints its
    diagnostics there directly, below Python's sys.stderr; the build log reaches the user
    in the VoxaoError instead. A context manager, not a fixture: pytest's own capture
    re-points descriptor 2 between a fixture's setup and the test's call."""
    sys.stderr.flush()
    saved = os.dup(2)
    try:
        with open(os.devnull, 'wb') as null:
            os.dup2(null.fileno(), 2)
        yield
    finally:
        os.dup2(saved, 2)
        os.close(saved)


def test_no_opencl_platform_says_how_to_install_pocl(no_opencl_platform, monkeypatch, capsys):
    from voxao_cl.runtime import get_runtime
    with pytest.raises(VoxaoError, match='pocl-binary-distribution'):
        get_runtime()
    assert main(['devices']) == 2
    assert main(['devices', '--json']) == 0  # an empty list is an answer
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and 'pocl' in err[0]
    monkeypatch.undo()
    get_runtime()  # restored afterwards


def test_no_opencl_platform_render_is_one_line(no_opencl_platform, tri, tmp_path):
    status, lines = run_cli(['render', tri, '--out', str(tmp_path / 'o.png')])
    assert cli_error_ok(status, lines, 'pocl'), (status, lines)
    assert not (tmp_path / 'o.png').exists()


def test_kernel_build_failure_carries_the_build_log(runtime, broken_kernel_source,
                                                    monkeypatch):
    from voxao_cl import runtime as rtmod
    from voxao_cl.runtime import Runtime
    fresh = Runtime(context=runtime.context)
    with pytest.raises(VoxaoError, match='undefined_identifier') as info:
        fresh.program('broken.cl')
    assert 'broken.cl' in str(info.value) and '\n' not in str(info.value)
    monkeypatch.undo()
    assert rtmod.kernel_source('unproject.cl') != BROKEN_KERNEL
    fresh.program('unproject.cl')  # the real source builds again


def test_kernel_build_failure_prints_no_compiler_chatter(capfd, runtime, broken_kernel_source,
                                                         monkeypatch):
    """With the compiler's own stderr silenced, the build log is in the one-line error and
    no compiler output reaches the terminal; the stress command's bad-input case prints none
    either."""
    from voxao_cl.runtime import Runtime
    with native_stderr_silenced():
        with pytest.raises(VoxaoError, match='undefined_identifier'):
            Runtime(context=runtime.context).program('broken.cl')
    monkeypatch.undo()  # the real kernel sources again
    rows = stress.run_case('bad_input', runtime)
    assert rows and all(r.ok for r in rows), stress.format_table([r for r in rows if not r.ok])
    captured = capfd.readouterr()
    assert 'error generated' not in captured.err + captured.out


def test_failed_write_never_truncates_existing_output(tri, tmp_path, monkeypatch):
    """The existing output survives a write that fails half way (temp file + rename)."""
    import imageio.v3 as iio
    target = tmp_path / 'keep.png'
    target.write_bytes(b'precious')

    def failing(path, *args, **kwargs):
        with open(path, 'wb') as fh:
            fh.write(b'\x89PNG half')
        raise OSError(28, 'No space left on device')
    monkeypatch.setattr(iio, 'imwrite', failing)
    status, lines = run_cli(['render', tri, '--size', '16x16', '--resolution', '8', '--out',
                             str(target)])
    assert target.read_bytes() == b'precious'
    assert not [f for f in os.listdir(tmp_path) if f.startswith('.voxao-')]
    assert cli_error_ok(status, lines, 'No space'), (status, lines)


@pytest.mark.parametrize('res, px', [(40, 32), pytest.param(64, 48, marks=pytest.mark.slow)])
def test_large_group_with_little_local_memory_is_clipped(runtime, monkeypatch, res, px):
    """A device with 48 KiB of local memory: binned groups of 1024 are clipped, not failed,
    and give the item schedule's AO."""
    from voxao_cl.runtime import Runtime
    from voxao_cl.scene import Scene
    from voxao_cl.shapes import demo_scene
    from voxao_cl.stress.checks import render_checked
    small = Runtime(context=runtime.context)
    monkeypatch.setattr(small, 'properties', dict(small.properties, local_mem_bytes=48 * 1024))
    scene = Scene(demo_scene(), resolution=res, device=small)
    cam = scene.default_camera(px, px)
    v, mask, bad, result = render_checked(scene, cam,
                                          scene.with_settings(schedule='group', group_size=1024))
    ref = scene.render(cam, scene.with_settings(schedule='item')).visibility
    d = float(np.nanmax(np.abs(v - ref))) if mask.any() else 0.0
    assert mask.any() and bad == 0
    assert d <= 1e-5, f'ran with {result.stats.get("group_size")} items: {d}'
    # the binned method's groups really are clipped by the faked local memory, and still agree
    binned = scene.with_settings(method='binned', schedule='group', group_size=1024)
    assert binned.group_local_size() < 1024
    v, mask, bad, _ = render_checked(scene, cam, binned)
    item = scene.render(cam, scene.with_settings(method='binned', schedule='item')).visibility
    assert bad == 0 and float(np.nanmax(np.abs(v - item))) <= 1e-5
