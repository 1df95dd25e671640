"""The `voxao` command: outputs, summaries, exit codes and one-line errors."""
import json
import subprocess
import sys

import numpy as np
import pytest

from voxao_cl.cli import main

SMALL = ['--size', '64x48', '--resolution', '32']


def test_render_builtin_scene_writes_png_npy_json(tmp_path, capsys):
    out, npy, js = tmp_path / 'ao.png', tmp_path / 'ao.npy', tmp_path / 's.json'
    assert main(['render', *SMALL, '--out', str(out), '--npy', str(npy), '--json', str(js),
                 '--composite', str(tmp_path / 'c.png')]) == 0
    import imageio.v3 as iio
    img = iio.imread(out)
    v = np.load(npy)
    assert img.shape == (48, 64) and v.shape == (48, 64) and v.dtype == np.float32
    assert np.all(img[~np.isfinite(v)] == 255)  # background white
    assert np.nanmin(v) < 0.8  # the demo scene shows AO
    stats = json.loads(js.read_text())
    assert stats['pixels_shaded'] == int(np.isfinite(v).sum())
    for key in ('grid_dims', 'ao_ms', 'normals_ms', 'gbuffer_ms', 'unproject_ms', 'device'):
        assert key in stats
    assert 'pixels shaded' in capsys.readouterr().out


def test_vector_flags_accept_negative_values(tmp_path):
    args = ['render', *SMALL, '--out', str(tmp_path / 'a.png'), '--npy']
    assert main(args + [str(tmp_path / 'a.npy'), '--eye', '-2.5,1.5,2', '--target=0,0.3,0']) == 0
    assert main(args + [str(tmp_path / 'b.npy'), '--eye=-2.5,1.5,2', '--target', '0,0.3,0']) == 0
    assert np.array_equal(np.load(tmp_path / 'a.npy'), np.load(tmp_path / 'b.npy'),
                          equal_nan=True)


def test_voxelize_writes_binvox(tmp_path):
    import trimesh
    trimesh.creation.icosphere(radius=1.0).export(tmp_path / 's.obj')
    out = tmp_path / 's.binvox'
    assert main(['voxelize', str(tmp_path / 's.obj'), '--resolution', '24', '--out', str(out),
                 '--solid']) == 0
    from voxao_cl.voxels import VoxelGrid
    grid = VoxelGrid.load_binvox(out)
    assert grid.occupancy.sum() * grid.voxel_size ** 3 == pytest.approx(4 / 3 * np.pi, rel=0.2)


def test_devices_lists_something(capsys):
    assert main(['devices', '--json']) == 0
    devices = json.loads(capsys.readouterr().out)
    assert devices and {'name', 'image_support', 'max_work_group_size'} <= set(devices[0])


@pytest.mark.parametrize('args,message', [
    (['render', 'missing.obj'], 'not found'),
    (['render', '--size', '0x10'], 'size'),
    (['render', '--radius', '-1'], 'positive'),
    (['render', '--resolution', '0'], 'positive'),
    (['render', '--eye', '0,0,0', '--target', '0,0,0'], 'coincide'),
    (['render', '--fov', '190'], 'field of view'),
    (['render', '--eye', '1,2'], 'three'),
    (['render', '--device', 'no-such-device'], 'no OpenCL device matches'),
    (['voxelize', 'missing.stl', '--out', 'x.binvox'], 'not found'),
])
def test_bad_input_is_one_line_and_nonzero(tmp_path, monkeypatch, capsys, args, message):
    monkeypatch.chdir(tmp_path)
    assert main(args) != 0
    err = capsys.readouterr().err.strip().splitlines()
    assert err and err[-1].startswith('voxao: error:') and message in err[-1], err
    assert 'Traceback' not in '\n'.join(err)


def test_failed_run_keeps_existing_output(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    keep = tmp_path / 'ao.png'
    keep.write_bytes(b'precious')
    assert main(['render', 'missing.obj', '--out', str(keep)]) != 0
    assert keep.read_bytes() == b'precious'
    assert main(['render', *SMALL, '--out', str(tmp_path / 'nofolder' / 'x.png')]) != 0


def test_console_script_exit_code(tmp_path):
    proc = subprocess.run([sys.executable, '-m', 'voxao_cl.cli', 'render', 'nope.ply'],
                          cwd=tmp_path, capture_output=True, text=True)
    assert proc.returncode == 2 and proc.stderr.count('\n') == 1


def test_orbit_writes_an_animation_and_frame_times(tmp_path):
    gif, js = tmp_path / 'o.gif', tmp_path / 'o.json'
    assert main(['render', *SMALL, '--orbit', '3', '--anim', str(gif), '--out',
                 str(tmp_path / 'o.png'), '--json', str(js), '--view-limited']) == 0
    import imageio.v3 as iio
    frames = iio.imread(gif, index=None)
    assert frames.shape[:3] == (3, 48, 64)
    orbit = json.loads(js.read_text())['orbit']
    assert orbit['frames'] == 3 and orbit['first_frame_ms'] > orbit['next_frame_ms_median'] > 0
    assert main(['render', *SMALL, '--orbit', '2', '--anim', str(tmp_path / 'x.mp4')]) == 2
