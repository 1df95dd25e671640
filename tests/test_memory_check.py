"""Issue 17, defect 4: the memory check runs before the expensive part.

Before the fix `--resolution 2048` voxelized (74 s, 7.5 GiB RSS) before refusing; the
gradient volume, the pyramid and the orbit frames were not in the estimate."""
import pytest

from voxao_cl.cli import main
from voxao_cl.errors import VoxaoError
from voxao_cl.voxels import _physical_memory, check_memory, grid_for_bounds


def _forbid_work(monkeypatch):
    def no_work(*args, **kwargs):
        raise AssertionError('the BVH or the grid was built before the memory check')
    monkeypatch.setattr('voxao_cl.voxels.voxelize', no_work)
    monkeypatch.setattr('voxao_cl.bvh.BVH', no_work)


def test_estimate_counts_every_stage(runtime):
    dims = (64, 64, 64)
    base = check_memory(dims, True, 0, runtime, elements=True)
    full = check_memory(dims, True, 0, runtime, elements=True, pyramid=True,
                        frame_pixels=512 * 512, frames=10)
    assert full['pyramid'] > 0 and full['frames'] > 0
    assert full['host'] > base['host'] and full['device_total'] > base['device_total']
    more = check_memory(dims, True, 0, runtime, elements=True, pyramid=True,
                        frame_pixels=512 * 512, frames=20)
    assert more['frames'] > full['frames']


def _too_big(mesh, resolution, runtime, **kw):
    try:
        check_memory(grid_for_bounds(mesh.bounds, resolution)[2], True, len(mesh.faces),
                     runtime, elements=True, pyramid=True, **kw)
    except VoxaoError:
        return True
    return False


def test_render_2048_refuses_at_once_with_its_estimate(runtime, capsys, monkeypatch, tmp_path):
    monkeypatch.chdir(tmp_path)
    from voxao_cl.shapes import demo_scene
    if not _too_big(demo_scene(), 2048, runtime, frame_pixels=512 * 512):
        pytest.skip('this machine holds a 2048 grid')
    _forbid_work(monkeypatch)
    assert main(['render', '--resolution', '2048', '--out', 'never.png']) == 2
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert 'GiB' in err and 'gradient volume' in err and 'resolution' in err, err


def test_scene_api_refuses_before_voxelizing(runtime, monkeypatch):
    import voxao_cl as vx
    from voxao_cl.shapes import demo_scene
    if not _too_big(demo_scene(), 2048, runtime):
        pytest.skip('this machine holds a 2048 grid')
    _forbid_work(monkeypatch)
    with pytest.raises(VoxaoError, match='GiB'):
        vx.Scene(demo_scene(), resolution=2048, device=runtime)


def test_orbit_frames_are_counted_before_rendering(runtime, capsys, monkeypatch, tmp_path):
    monkeypatch.chdir(tmp_path)
    phys = _physical_memory()
    if not phys:
        pytest.skip('physical memory unknown')
    _forbid_work(monkeypatch)
    views = int(phys / (17 * 64 * 64)) + 1  # kept frames alone exceed the machine
    assert main(['render', '--resolution', '8', '--size', '64x64', '--orbit', str(views),
                 '--anim', 'never.gif', '--out', 'never.png']) == 2
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert 'frames' in err and '--orbit' in err, err
