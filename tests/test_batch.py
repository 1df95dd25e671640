"""`voxao batch`: job files, a real 2-process Dask LocalCluster, resuming, a killed run."""
import json
import os
import pathlib
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from voxao_cl import VoxaoError
from voxao_cl import batch
from voxao_cl.cli import main

# `python -m` puts the working directory first on sys.path: run the subprocesses from here,
# not from the checkout, whose source tree would shadow the installed package
HERE = os.path.dirname(os.path.abspath(__file__))

REPO = pathlib.Path(__file__).resolve().parents[1]
DEMO = REPO / 'data' / 'demo_scene.obj'
DEVICE = os.environ.get('VOXAO_TEST_DEVICE')
SMALL = {'resolution': 32}


def _meshes(folder):
    import trimesh
    trimesh.creation.box(extents=(1.0, 0.6, 0.8)).export(folder / 'box.obj')
    parts = [trimesh.creation.icosphere(2, radius=0.4),
             trimesh.creation.box(extents=(2.0, 0.1, 2.0))]
    parts[0].apply_translation((0.0, 0.5, 0.0))
    trimesh.util.concatenate(parts).export(folder / 'ball.obj')
    return {'demo': str(DEMO), 'box': 'box.obj', 'ball': 'ball.obj'}


def _write_jobs(path, rows):
    path.write_text(''.join(json.dumps(r) + '\n' for r in rows))
    return path


def _eight_jobs(folder):
    m = _meshes(folder)
    rows = [
        {'id': 'demo-default', 'mesh': m['demo'], 'size': '64x64', 'settings': SMALL},
        {'id': 'demo-orbit', 'mesh': m['demo'], 'orbit': 3, 'size': [64, 48],
         'settings': SMALL},
        {'id': 'demo-eye', 'mesh': m['demo'], 'size': '64x64', 'settings': SMALL,
         'camera': {'eye': [1.0, 1.5, 3.0], 'fov': 50}},
        {'id': 'demo-vertices', 'kind': 'bake', 'mesh': m['demo'], 'bake': 'vertex',
         'settings': SMALL},
        {'id': 'box-vertices', 'kind': 'bake', 'mesh': m['box'], 'bake': 'vertex',
         'settings': dict(SMALL, method='formfactor', format='glb')},
        {'id': 'ball-texture', 'kind': 'bake', 'mesh': m['ball'], 'bake': 'texture',
         'texture_size': 64, 'settings': dict(SMALL, unwrap=True)},
        {'id': 'ball-eye', 'mesh': m['ball'], 'size': '64x64', 'settings': SMALL,
         'camera': {'eye': [0.0, 2.0, 2.5], 'target': [0.0, 0.3, 0.0]}},
        {'id': 'broken', 'mesh': 'no-such-mesh.obj', 'size': '64x64', 'settings': SMALL},
    ]
    return batch.load_jobs(_write_jobs(folder / 'jobs.jsonl', rows))


def _arrays(folder):
    """{file name: array} of every .npy in a job folder."""
    return {p.name: np.load(p) for p in sorted(pathlib.Path(folder).glob('*.npy'))}


def _manifest(out):
    return [json.loads(line) for line in (pathlib.Path(out) / 'manifest.jsonl').open()]


@pytest.fixture(scope='module')
def cluster_run(tmp_path_factory, runtime):
    pytest.importorskip('distributed')
    folder = tmp_path_factory.mktemp('batch')
    jobs = _eight_jobs(folder)
    summary = batch.run_batch(jobs, folder / 'out', workers=2, device=DEVICE, progress=False)
    return folder, jobs, summary


def test_cluster_outputs_match_one_by_one(cluster_run, runtime):
    folder, jobs, summary = cluster_run
    assert (summary.done, summary.skipped, summary.failed) == (7, 0, 1)
    records = {r['job']: r for r in _manifest(folder / 'out')}
    assert list(records) == [j.id for j in jobs]
    assert records['broken']['status'] == 'failed'
    assert 'no-such-mesh.obj' in records['broken']['error']
    assert '\n' not in records['broken']['error']
    assert not (folder / 'out' / 'broken').exists()
    workers = {r['worker'] for r in records.values() if r['status'] == 'done'}
    assert len(workers) == 2, 'both worker processes took jobs'
    serial = folder / 'serial'
    serial.mkdir()
    for job in jobs:  # the same jobs one by one in this process, each with a fresh Scene
        rec = batch.run_job(job, str(serial), DEVICE)
        assert rec['status'] == records[job.id]['status']
        if rec['status'] != 'done':
            continue
        got = _arrays(folder / 'out' / job.id)
        want = _arrays(serial / job.id)
        assert list(got) == list(want)
        assert len(got) == {'render': job.orbit or 1, 'vertex': 1, 'texture': 2}[
            job.bake or job.kind]
        for name in want:
            assert got[name].dtype == np.float32
            assert np.array_equal(got[name], want[name], equal_nan=True), (job.id, name)
        assert sorted(records[job.id]['outputs']) == sorted(
            f'{job.id}/{n}' for n in os.listdir(serial / job.id) if n != 'stats.json')


def test_cluster_job_equals_the_api(cluster_run, runtime):
    """One batch output against the plain API call, so the batch path cannot drift."""
    from voxao_cl import Camera, Scene
    folder, jobs, _ = cluster_run
    scene = Scene(str(DEMO), resolution=32, device=runtime)
    camera = Camera.default_for_bounds(scene.mesh.bounds, 64, 64, 50.0, eye=[1.0, 1.5, 3.0])
    want = scene.render(camera).visibility
    got = np.load(folder / 'out' / 'demo-eye' / 'ao.npy')
    assert np.isfinite(got).sum() > 100
    assert np.array_equal(got, want, equal_nan=True)


def test_cluster_bakes_equal_the_api(cluster_run, runtime):
    from voxao_cl.bake import bake_texture, bake_vertices, textured_mesh
    folder, _, _ = cluster_run
    out = folder / 'out'
    want = bake_vertices(str(DEMO), resolution=32, device=runtime, progress=False)
    got = np.load(out / 'demo-vertices' / 'ao_vertices.npy')
    assert got.shape == want.shape and np.array_equal(got, want)
    assert 0.2 < float(got.mean()) < 1.0
    assert sorted(os.listdir(out / 'box-vertices')) == ['ao_vertices.npy', 'mesh.glb',
                                                        'stats.json']
    mesh, uv = textured_mesh(folder / 'ball.obj', unwrap=True)
    tex = np.load(out / 'ball-texture' / 'ao_texture.npy')
    assert tex.shape == (64, 64) and np.isfinite(tex).sum() > 500
    assert len(np.load(out / 'ball-texture' / 'ao_vertices.npy')) == len(mesh.vertices)
    assert sorted(os.listdir(out / 'ball-texture')) == ['ao_texture.npy', 'ao_texture.png',
                                                        'ao_vertices.npy', 'mesh.glb',
                                                        'stats.json']


def test_cluster_reuses_scenes_per_mesh(cluster_run):
    folder, _, _ = cluster_run
    records = _manifest(folder / 'out')
    reused = {r['job']: r['times']['scene_reused'] for r in records if r['status'] == 'done'}
    # the three demo renders and the demo vertex bake share a Scene (one group, one worker)
    assert sum(reused[j] for j in ('demo-default', 'demo-orbit', 'demo-eye',
                                   'demo-vertices')) == 3
    # box-vertices has other settings, so its own Scene
    assert reused['box-vertices'] is False


def test_rerun_does_no_work(cluster_run):
    folder, jobs, _ = cluster_run
    out = folder / 'out'
    done = [j for j in jobs if j.id != 'broken']
    before = {j.id: os.stat(out / j.id / 'stats.json') for j in done}
    # every job complete: nothing is scheduled (an unreachable scheduler is never contacted)
    summary = batch.run_batch(done, out, scheduler='tcp://127.0.0.1:9', progress=False)
    assert (summary.done, summary.skipped, summary.failed) == (0, 7, 0)
    for j in done:
        st = os.stat(out / j.id / 'stats.json')
        assert (st.st_ino, st.st_mtime_ns) == (before[j.id].st_ino, before[j.id].st_mtime_ns)
    assert {r['status'] for r in _manifest(out)} == {'skipped'}


def test_rerun_retries_only_the_failed_job(cluster_run):
    folder, jobs, _ = cluster_run
    out = folder / 'out'
    before = {j.id: os.stat(out / j.id / 'stats.json').st_mtime_ns for j in jobs
              if j.id != 'broken'}
    summary = batch.run_batch(jobs, out, workers=1, device=DEVICE, progress=False)
    assert (summary.done, summary.skipped, summary.failed) == (0, 7, 1)
    assert all(os.stat(out / k / 'stats.json').st_mtime_ns == v for k, v in before.items())


def test_killed_run_resumes(tmp_path, runtime):
    pytest.importorskip('distributed')
    rows = [{'id': f'view{k:02d}', 'mesh': str(DEMO), 'size': '96x96',
             'settings': {'resolution': 48},
             'camera': {'eye': [3.0 * np.cos(k / 2.0), 1.5, 3.0 * np.sin(k / 2.0)]}}
            for k in range(14)]
    jobs_path = _write_jobs(tmp_path / 'jobs.jsonl', rows)
    jobs = batch.load_jobs(jobs_path)
    out = tmp_path / 'out'
    cmd = [sys.executable, '-m', 'voxao_cl.cli', 'batch', str(jobs_path), '--out', str(out),
           '--workers', '1', '--chunk', '20', '--no-progress']
    if DEVICE:
        cmd += ['--device', DEVICE]
    proc = subprocess.Popen(cmd, start_new_session=True, stdout=subprocess.DEVNULL, cwd=HERE,
                            stderr=subprocess.PIPE)
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and proc.poll() is None:
            if sum(batch.completed(str(out), j) is not None for j in jobs) >= 3:
                break
            time.sleep(0.02)
        assert proc.poll() is None, 'the run ended before it could be killed: ' + \
            proc.stderr.read().decode()[-500:]
        os.killpg(proc.pid, signal.SIGKILL)  # the client, its cluster and its worker
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
    finished = {j.id for j in jobs if batch.completed(str(out), j) is not None}
    assert 3 <= len(finished) < len(jobs)
    for name in os.listdir(out):  # no half-written job: every visible folder is complete
        if (out / name).is_dir() and not name.startswith('.'):
            assert name in finished
    summary = batch.run_batch(jobs, out, workers=2, device=DEVICE, progress=False)
    assert summary.skipped == len(finished)
    assert summary.done == len(jobs) - len(finished) and summary.failed == 0
    assert not [n for n in os.listdir(out) if n.startswith('.')]
    serial = tmp_path / 'serial'
    serial.mkdir()
    for job in (jobs[0], jobs[-1]):
        assert batch.run_job(job, str(serial), DEVICE)['status'] == 'done'
        assert np.array_equal(np.load(out / job.id / 'ao.npy'),
                              np.load(serial / job.id / 'ao.npy'), equal_nan=True)


# -- the job file (no cluster) ------------------------------------------------------------------
def test_jsonl_and_csv_give_the_same_jobs(tmp_path):
    (tmp_path / 'm').mkdir()
    for name in ('a.obj', 'b.obj'):
        (tmp_path / 'm' / name).write_text('v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n')
    _write_jobs(tmp_path / 'jobs.jsonl', [
        {'mesh': 'm/a.obj', 'size': '64x32', 'camera': {'eye': [1, 2, 3], 'fov': 30},
         'settings': {'resolution': 16, 'method': 'formfactor'}},
        {'glob': 'm/*.obj', 'orbit': 4, 'settings': {'radius': 0.2}},
    ])
    (tmp_path / 'jobs.csv').write_text(
        'mesh,glob,size,eye,fov,orbit,resolution,method,radius\n'
        'm/a.obj,,64x32,"1 2 3",30,,16,formfactor,\n'
        ',m/*.obj,,,,4,,,0.2\n')
    a = batch.load_jobs(tmp_path / 'jobs.jsonl')
    b = batch.load_jobs(tmp_path / 'jobs.csv')
    assert [j.spec() for j in a] == [j.spec() for j in b]
    assert [j.id for j in a] == [j.id for j in b]
    assert [j.mesh for j in a] == ['m/a.obj', 'm/a.obj', 'm/b.obj']
    assert a[0].size == (64, 32) and a[0].camera == {'eye': [1.0, 2.0, 3.0], 'fov': 30.0}
    assert a[1].orbit == 4 and a[1].size == batch.DEFAULT_SIZE
    assert a[1].mesh_path == str(tmp_path / 'm' / 'a.obj')
    assert len({j.id for j in a}) == 3


@pytest.mark.parametrize('line, message', [
    ('{"mesh": "a.obj", "size": "64"}', 'line 2: "size" must be WIDTHxHEIGHT'),
    ('{"mesh": "a.obj", "colour": 1}', "line 2: unknown field 'colour'"),
    ('{"mesh": "a.obj", "settings": {"resolution": 0}}', 'line 2: "resolution" must be a '
     'positive whole number'),
    ('{"mesh": "a.obj", "settings": {"method": "magic"}}', 'line 2: "method" must be one of'),
    ('{"mesh": "a.obj", "settings": {"colour": 1}}', "unknown render setting 'colour'"),
    ('{"mesh": "a.obj", "camera": {"eye": [1, 2]}}', 'camera "eye" must be three numbers'),
    ('{"mesh": "a.obj", "orbit": -2}', '"orbit" must be a positive whole number'),
    ('{"glob": "nothing/*.obj"}', "line 2: glob 'nothing/*.obj' matches no file"),
    ('{"mesh": "a.obj", "glob": "*.obj"}', 'either "mesh"'),
    ('{"kind": "bake", "mesh": "a.obj", "bake": "faces"}', '"bake" must be vertex or texture'),
    ('{"kind": "bake", "mesh": "a.obj", "bake": "vertex", "orbit": 3}',
     '"orbit" belongs to render jobs'),
    ('{"kind": "render", "mesh": "a.obj", "bake": "vertex"}', '"bake" belongs to bake jobs'),
    ('{"bake": "vertex", "mesh": "a.obj", "settings": {"samples": 8}}',
     '"samples" and "seed" are for "method": "reference"'),
    ('{"bake": "vertex", "mesh": "a.obj", "settings": {"method": "reference", '
     '"resolution": 8}}', '"resolution" is for the voxel methods'),
    ('{"bake": "vertex", "mesh": "a.obj", "settings": {"unwrap": true}}',
     '"margin" and "unwrap" are for texture bakes'),
    ('{"bake": "texture", "mesh": "a.obj", "settings": {"format": "stl"}}',
     '"format" must be one of ply, glb, obj'),
    ('{"bake": "texture", "mesh": "a.obj", "texture_size": 0}',
     '"texture_size" must be a positive whole number'),
    ('{"id": "../x", "mesh": "a.obj"}', "job id '../x' must be a file name"),
    ('{"id": "one", "mesh": "a.obj"}', "job id 'one' is also used on line 1"),
    ('{"mesh": "a.obj",', 'line 2: not valid JSON'),
    ('["a.obj"]', 'line 2: expected a JSON object'),
])
def test_bad_job_file_names_the_line(tmp_path, line, message):
    path = tmp_path / 'jobs.jsonl'
    path.write_text('{"id": "one", "mesh": "a.obj"}\n' + line + '\n')
    with pytest.raises(VoxaoError, match=None) as info:
        batch.load_jobs(path)
    assert message in str(info.value) and str(path) in str(info.value)
    assert '\n' not in str(info.value)


def test_cli_bad_job_file_one_line_exit_2(tmp_path, capsys):
    path = tmp_path / 'jobs.csv'
    path.write_text('mesh,size\na.obj,64x64\nb.obj,big\n')
    assert main(['batch', str(path), '--out', str(tmp_path / 'out')]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f'voxao: error: {path} line 3: "size" must be WIDTHxHEIGHT such as 256x256, '
                   "got 'big'"]
    assert not (tmp_path / 'out').exists()
    assert main(['batch', str(tmp_path / 'none.jsonl'), '--out', str(tmp_path / 'o')]) == 2


def test_failed_jobs_are_isolated_in_process(tmp_path, runtime):
    """run_group (the task body) records a bad camera and a missing mesh and goes on."""
    _write_jobs(tmp_path / 'jobs.jsonl', [
        {'id': 'same-point', 'mesh': str(DEMO), 'size': '32x32', 'settings': SMALL,
         'camera': {'eye': [0, 0, 0], 'target': [0, 0, 0]}},
        {'id': 'missing', 'mesh': 'gone.obj', 'size': '32x32'},
        {'id': 'good', 'mesh': str(DEMO), 'size': '32x32', 'settings': SMALL},
    ])
    jobs = batch.load_jobs(tmp_path / 'jobs.jsonl')
    records = batch.run_group(jobs, str(tmp_path), DEVICE)
    assert [r['status'] for r in records] == ['failed', 'failed', 'done']
    assert 'eye and target coincide' in records[0]['error']
    assert 'mesh file not found' in records[1]['error']
    assert sorted(os.listdir(tmp_path / 'good')) == ['ao.npy', 'ao.png', 'stats.json']
    assert not [n for n in os.listdir(tmp_path) if n.startswith('.')]
    # the task run again (a retry after its worker died) skips what is complete
    again = batch.run_group(jobs, str(tmp_path), DEVICE)
    assert [r['status'] for r in again] == ['failed', 'failed', 'skipped']


def test_changed_job_is_redone(tmp_path, runtime):
    rows = [{'id': 'view', 'mesh': str(DEMO), 'size': '32x32', 'settings': SMALL}]
    jobs = batch.load_jobs(_write_jobs(tmp_path / 'jobs.jsonl', rows))
    out = tmp_path / 'out'
    out.mkdir()
    assert batch.run_job(jobs[0], str(out), DEVICE)['status'] == 'done'
    assert batch.completed(str(out), jobs[0]) is not None
    rows[0]['size'] = '40x32'  # same id, other job: the old folder is not complete for it
    changed = batch.load_jobs(_write_jobs(tmp_path / 'jobs.jsonl', rows))
    assert batch.completed(str(out), changed[0]) is None
    assert batch.run_job(changed[0], str(out), DEVICE)['status'] == 'done'
    assert np.load(out / 'view' / 'ao.npy').shape == (32, 40)
    (out / 'view' / 'ao.png').unlink()  # a folder missing an output is not complete
    assert batch.completed(str(out), changed[0]) is None


def test_groups_by_mesh_and_settings():
    def job(i, mesh, res=32):
        return batch.Job(id=f'j{i}', kind='render', mesh=mesh, mesh_path='/' + mesh, line=i,
                         settings={'resolution': res})
    jobs = [job(0, 'a'), job(1, 'b'), job(2, 'a'), job(3, 'a', 64), job(4, 'a'), job(5, 'b')]
    groups = batch.group_jobs(jobs, chunk=2)
    assert [[j.id for j in g] for g in groups] == [['j0', 'j2'], ['j1', 'j5'], ['j4'], ['j3']]
