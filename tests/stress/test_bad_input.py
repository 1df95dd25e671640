"""Bad input at the CLI and the Python API: one clear line, non-zero exit, no traceback.
Extends tests/test_cli.py and tests/test_camera_mesh.py (those cases are not repeated here).
The damaged files are written by tests/stress/badfiles.py into each test's tmp_path; the
faults that need patching are in test_faults.py."""
import numpy as np
import pytest

from voxao_cl import VoxaoError, stress

from clirun import cli_error_ok, run_cli
from .badfiles import bad_input_cli_cases, write_bad_input_files

CLI_LABELS = [label for label, _, _ in bad_input_cli_cases('.')]


@pytest.mark.parametrize('label', CLI_LABELS)
def test_cli_bad_input_is_one_line(tmp_path, monkeypatch, label):
    monkeypatch.chdir(tmp_path)
    write_bad_input_files(str(tmp_path))
    _, argv, pattern = next(c for c in bad_input_cli_cases(str(tmp_path)) if c[0] == label)
    status, lines = run_cli(argv)
    assert cli_error_ok(status, lines, pattern), (status, lines)


def test_latin1_obj_comment_renders(tmp_path):
    """A Latin-1 comment is not an error: the mesh renders."""
    write_bad_input_files(str(tmp_path))
    out = tmp_path / 'latin1.png'
    status, lines = run_cli(['render', str(tmp_path / 'latin1.obj'), '--size', '16x16',
                             '--resolution', '8', '--out', str(out)])
    assert status == 0 and out.exists(), (status, lines)


def test_api_bad_input(runtime):
    rows = stress.run_case('bad_input', runtime)
    api = [r for r in rows if r.case.startswith('bad_input/api')]
    bad = [r for r in api if not r.ok]
    assert api and len(api) == len(rows) and not bad, stress.format_table(bad or rows)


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
