"""Bad input at the CLI and the Python API: one clear line, non-zero exit, no traceback.
Extends tests/test_cli.py and tests/test_camera_mesh.py (those cases are not repeated here)."""
import tempfile

import numpy as np
import pytest

from voxao_cl import VoxaoError, stress
from voxao_cl.cli import main

with tempfile.TemporaryDirectory() as _folder:
    CLI_LABELS = [label for label, _, _ in stress.bad_input_cli_cases(_folder)]


@pytest.mark.parametrize('label', CLI_LABELS)
def test_cli_bad_input_is_one_line(tmp_path, monkeypatch, label):
    monkeypatch.chdir(tmp_path)
    _, argv, pattern = next(c for c in stress.bad_input_cli_cases(str(tmp_path))
                            if c[0] == label)
    status, lines = stress.run_cli(argv)
    assert stress.cli_error_ok(status, lines, pattern), (status, lines)


def test_no_opencl_platform_says_how_to_install_pocl(tmp_path, capsys):
    from voxao_cl.runtime import get_runtime
    with stress.no_opencl_platform():
        with pytest.raises(VoxaoError, match='pocl-binary-distribution'):
            get_runtime()
        assert main(['devices']) == 2
        assert main(['devices', '--json']) == 0  # an empty list is an answer
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and 'pocl' in err[0]
    get_runtime()  # restored afterwards


def test_kernel_build_failure_carries_the_build_log(runtime):
    from voxao_cl.runtime import Runtime
    fresh = Runtime(context=runtime.context)
    with stress.broken_kernel_source():
        with pytest.raises(VoxaoError, match='undefined_identifier') as info:
            fresh.program('broken.cl')
    assert 'broken.cl' in str(info.value) and '\n' not in str(info.value)
    fresh.program('unproject.cl')  # the real source builds again


def test_failed_write_never_truncates_existing_output(tmp_path):
    rows = [r for r in stress.case_bad_input() if 'failed write' in r.case]
    assert rows and rows[0].ok, rows


def test_api_bad_input(runtime):
    _ok = [r for r in stress.case_bad_input(runtime) if r.case.startswith('bad_input/api')]
    bad = [r for r in _ok if not r.ok]
    assert _ok and not bad, stress.format_table(bad)


def test_memory_is_estimated_before_allocating(runtime):
    """Grids and frames that cannot fit are refused by arithmetic, before any allocation."""
    from voxao_cl.ao import GradientVolume
    from voxao_cl.scene import check_frame_memory
    from voxao_cl.camera import Camera
    from voxao_cl.voxels import VoxelGrid, check_memory
    est = check_memory((64, 64, 64), True, 0, runtime, elements=True)
    assert est['elements'] == 8 * 64 ** 3
    with pytest.raises(VoxaoError, match='GiB'):
        check_memory((1400, 1400, 1400), False, 0, runtime, elements=True)

    class Huge(VoxelGrid):  # dims of a huge grid over a tiny array: never allocated
        @property
        def dims(self):
            return (1400, 1400, 1400)
    grid = Huge(np.zeros((2, 2, 2), np.uint8), np.zeros(3), 1.0)
    with pytest.raises(VoxaoError, match='resolution'):
        GradientVolume(runtime, grid, 'buffer')
    with pytest.raises(VoxaoError, match='--size'):
        check_frame_memory(Camera((0, 0, 5), (0, 0, 0), width=16384, height=16384), runtime)
    check_frame_memory(Camera((0, 0, 5), (0, 0, 0), width=512, height=512), runtime)


def test_duplicated_faces_keep_the_solid_filled(runtime):
    import trimesh
    from voxao_cl.mesh import Mesh
    from voxao_cl.voxels import voxelize
    box = trimesh.creation.box((1.0, 1.0, 1.0))
    clean = voxelize(Mesh(box.vertices, box.faces), 16, runtime=runtime)
    doubled = voxelize(Mesh(box.vertices, np.concatenate([box.faces, box.faces[:, ::-1]])),
                       16, runtime=runtime)
    assert np.array_equal(clean.occupancy, doubled.occupancy)
    assert doubled.stats['duplicate_triangles'] == len(box.faces)
    assert doubled.stats['inside_voxels'] == clean.stats['inside_voxels'] > 0


def test_numpy_integer_radius_is_accepted():
    from voxao_cl.ao import AOSettings
    assert AOSettings(np.int64(3)).radius_world == 3
    with pytest.raises(VoxaoError):
        AOSettings(True)
