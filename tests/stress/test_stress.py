"""Every case of `voxao stress` at its default (small) size, the heavy ones at full size with
VOXAO_SLOW=1, and the command itself. The tests call the very functions the command runs.
The mesh cases read ../shared/meshes (found from the tests folder) when it is there."""
import json

import numpy as np
import pytest

from voxao_cl import VoxaoError, stress
from voxao_cl.cli import main
from voxao_cl.stress.meshes import BUNNY, bunny_row

from conftest import SHARED_MESHES, shared_mesh

MESH_DIR = str(SHARED_MESHES) if SHARED_MESHES.is_dir() else None
HEAVY = [name for name, (_, heavy) in stress.CASES.items() if heavy]


def _assert_rows(rows):
    assert rows, 'a case must measure something'
    failed = [r for r in rows if not r.ok]
    assert not failed, '\n' + stress.format_table(failed)


@pytest.mark.parametrize('name', list(stress.CASES))
def test_case(runtime, name):
    _assert_rows(stress.run_case(name, runtime, full=False, mesh_dir=MESH_DIR))


@pytest.mark.slow
@pytest.mark.parametrize('name', HEAVY)
def test_case_full_size(runtime, name):
    _assert_rows(stress.run_case(name, runtime, full=True, mesh_dir=MESH_DIR))


def test_stress_command_prints_table_and_json(tmp_path, capsys):
    out = tmp_path / 'rows.json'
    assert main(['stress', '--case', 'depth', '--case', 'radii', '--json', str(out)]) == 0
    text = capsys.readouterr().out
    assert 'depth/window24 n/f=0.1' in text and 'radii/3 diagonals' in text
    assert 'rows pass' in text.splitlines()[-1]
    rows = json.loads(out.read_text())
    assert rows and all(set(r) == {'case', 'error', 'bound', 'ok', 'seconds', 'note'}
                        for r in rows)


def test_stress_command_fails_on_a_failing_or_crashing_case(monkeypatch, capsys):
    def failing(runtime=None, full=False, mesh_dir=None):
        return [stress.row('fake/over the bound', 2.0, 1.0)]

    def crashing(runtime=None, full=False, mesh_dir=None):
        raise RuntimeError('CL_OUT_OF_RESOURCES')
    monkeypatch.setitem(stress.CASES, 'fake', (failing, False))
    monkeypatch.setitem(stress.CASES, 'crash', (crashing, False))
    assert stress.run_case('crash')[0].note.startswith('RuntimeError: CL_OUT_OF_RESOURCES')
    assert main(['stress', '--case', 'fake']) != 0
    assert main(['stress', '--case', 'crash']) != 0
    text = capsys.readouterr().out
    assert 'FAIL' in text and 'fake/over the bound' in text and 'crash/crashed' in text


def test_frame_violations_counts_every_broken_invariant():
    mask = np.array([[True, True, True, False, False]])
    vis = np.array([[0.5, np.nan, 1.5, np.nan, 0.2]])
    assert stress.frame_violations(vis, mask) == 3
    assert stress.frame_violations(np.where(mask, 0.3, np.nan), mask) == 0


def test_bunny_is_read_from_the_mesh_dir(runtime):
    shared_mesh(BUNNY)
    r = bunny_row(MESH_DIR, 40, 32, runtime)
    assert r.ok and not r.note.startswith('skipped'), r
    assert r.note.split(' fg px')[0].isdigit() and int(r.note.split(' fg px')[0]) > 0, r


def test_mesh_cases_skip_without_a_mesh_dir(tmp_path):
    for folder, why in ((None, '--mesh-dir'), (str(tmp_path), str(tmp_path / BUNNY))):
        r = bunny_row(folder, 40, 32, None)  # skipped before any device work
        assert r.ok and r.note.startswith('skipped') and why in r.note, r


def test_mesh_dir_option_and_environment(tmp_path, monkeypatch, capsys):
    monkeypatch.delenv(stress.MESH_DIR_ENV, raising=False)
    assert stress.mesh_dir_from(None) is None
    assert stress.mesh_dir_from(str(tmp_path)) == str(tmp_path)
    monkeypatch.setenv(stress.MESH_DIR_ENV, str(tmp_path))
    assert stress.mesh_dir_from(None) == str(tmp_path)
    missing = str(tmp_path / 'nowhere')
    with pytest.raises(VoxaoError, match='--mesh-dir'):
        stress.mesh_dir_from(missing)
    monkeypatch.setenv(stress.MESH_DIR_ENV, missing)
    assert main(['stress', '--case', 'depth']) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith('voxao: error:') and 'VOXAO_MESH_DIR' in err[0]
