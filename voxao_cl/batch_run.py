"""Running `voxao batch` jobs: one job into its folder, and a group of them in a worker.

Each job is computed into a scratch folder ``DIR/.tmp-<id>-...`` that becomes ``DIR/<id>`` in
one rename once all of it is written (:func:`publish_folder`); :func:`completed` tells a
finished folder of this very job from anything else. A worker process keeps its last Scenes
(:class:`SceneCache`) in ``_WORKER``, set up by :class:`voxao_cl.batch_worker.VoxaoWorker`.
"""
from __future__ import annotations

import json
import os
import shutil
import socket
import time
import uuid
from collections import OrderedDict

import numpy as np

from .batch_jobs import DEFAULT_FORMAT
from .errors import VoxaoError
from .files import jsonable, write_json

STATS = 'stats.json'
SCENES_PER_WORKER = 2
TMP_PREFIX = '.tmp-'
TRASH_PREFIX = '.old-'


# -- outputs ----------------------------------------------------------------------------------
def job_folder(out_dir, job) -> str:
    return os.path.join(out_dir, job.id)


def completed(out_dir, job):
    """The job's stats (dict) when its folder holds every output of this very job, else None."""
    try:
        with open(os.path.join(job_folder(out_dir, job), STATS)) as fh:
            stats = json.load(fh)
    except (OSError, ValueError):
        return None
    if not isinstance(stats, dict) or stats.get('spec_hash') != job.spec_hash:
        return None
    outputs = stats.get('outputs')
    if not isinstance(outputs, list) or not all(
            os.path.isfile(os.path.join(job_folder(out_dir, job), name)) for name in outputs):
        return None
    return stats


def publish_folder(tmp, final):
    """Move the finished folder ``tmp`` to ``final`` in one rename (an old one is replaced)."""
    old = None
    if os.path.lexists(final):
        old = os.path.join(os.path.dirname(final), f'{TRASH_PREFIX}{os.path.basename(final)}-'
                           f'{uuid.uuid4().hex[:8]}')
        os.rename(final, old)
    os.rename(tmp, final)
    if old:
        shutil.rmtree(old, ignore_errors=True)


def clean_leftovers(out_dir):
    """Remove the scratch folders a killed run left behind (never a finished job)."""
    for name in os.listdir(out_dir):
        if name.startswith((TMP_PREFIX, TRASH_PREFIX)):
            shutil.rmtree(os.path.join(out_dir, name), ignore_errors=True)


# -- running one job --------------------------------------------------------------------------
class SceneCache:
    """The last few Scenes of one process, keyed by mesh file and voxel settings."""

    def __init__(self, size=SCENES_PER_WORKER):
        self.size = size
        self.scenes = OrderedDict()

    def get(self, job, runtime):
        """(scene, uv, reused) for ``job``; uv (V, 2) for texture bakes, else None."""
        from .scene import Scene
        key = job.scene_key() + (_file_version(job.mesh_path),)
        if key in self.scenes:
            self.scenes.move_to_end(key)
            return self.scenes[key] + (True,)
        while self.scenes and len(self.scenes) >= self.size:
            self.scenes.popitem(last=False)  # free the device memory before the next grid
        s = job.settings
        mesh, uv = job.mesh_path, None
        if job.textured[0]:
            from .bake import textured_mesh
            mesh, uv = textured_mesh(job.mesh_path, unwrap=job.textured[1])
        options = {k: s[k] for k in ('method', 'schedule', 'skip', 'far_field') if k in s}
        scene = Scene(mesh, resolution=s.get('resolution', 128),
                      radius=s.get('radius'), storage=s.get('storage', 'auto'),
                      device=runtime, **options)
        if self.size:
            self.scenes[key] = (scene, uv)
        return scene, uv, False


def _file_version(path):
    try:
        st = os.stat(path)
    except OSError:
        return None
    return (st.st_mtime_ns, st.st_size)


def job_cameras(job, bounds) -> list:
    """The cameras of a render job: its camera (defaults from the mesh's bounds), or K orbits."""
    from .camera import Camera
    cam = job.camera or {}
    width, height = job.size
    camera = Camera.default_for_bounds(
        bounds, width, height, cam.get('fov', 40.0),
        eye=np.array(cam['eye']) if 'eye' in cam else None,
        target=np.array(cam['target']) if 'target' in cam else None,
        up=np.array(cam.get('up', (0.0, 1.0, 0.0))))
    if not job.orbit:
        return [camera]
    return [camera.orbit(360.0 * k / job.orbit) for k in range(job.orbit)]


def run_job(job, out_dir, runtime=None, scenes=None) -> dict:
    """Compute one job and publish its folder; return its manifest record (never raises for
    a failure of the job itself: the record says ``failed`` with a one-line error)."""
    from .runtime import get_runtime
    record = {'job': job.id, 'line': job.line, 'kind': job.kind, 'mesh': job.mesh,
              'status': 'failed', 'outputs': [], 'times': {}, 'device': None,
              'worker': _worker_name(), 'error': None}
    t0 = time.time()
    tmp = os.path.join(out_dir, f'{TMP_PREFIX}{job.id}-{uuid.uuid4().hex[:8]}')
    try:
        runtime = get_runtime(runtime)
        record['device'] = runtime.name
        os.mkdir(tmp)
        compute = _render if job.kind == 'render' else _bake
        outputs, details, times = compute(job, tmp, runtime, scenes or SceneCache(0))
        stats = {'id': job.id, 'spec_hash': job.spec_hash, 'job': job.spec(),
                 'outputs': outputs, 'device': runtime.name, 'worker': record['worker'],
                 'times': times, **details}
        write_json(os.path.join(tmp, STATS), stats)
        publish_folder(tmp, job_folder(out_dir, job))
        record.update(status='done', outputs=[f'{job.id}/{name}' for name in outputs],
                      times=times)
    except Exception as exc:  # one bad job must not stop the batch
        record['error'] = describe(exc)
    finally:
        if os.path.exists(tmp):
            shutil.rmtree(tmp, ignore_errors=True)
    record['times'] = dict(record['times'], start=t0, end=time.time(),
                           total_ms=1e3 * (time.time() - t0))
    return record


def _render(job, folder, runtime, scenes):
    from .images import save_npy, save_png
    t0 = time.perf_counter()
    scene, _, reused = scenes.get(job, runtime)
    t1 = time.perf_counter()
    cameras = job_cameras(job, scene.mesh.bounds)
    results = [scene.render(cam) for cam in cameras]
    t2 = time.perf_counter()
    bits = job.settings.get('png_bits', 8)
    outputs, views = [], []
    for k, (cam, res) in enumerate(zip(cameras, results)):
        stem = 'ao' if job.orbit is None else f'ao_{k:03d}'
        save_png(os.path.join(folder, stem + '.png'), res.visibility, bits)
        save_npy(os.path.join(folder, stem + '.npy'), res.visibility)
        outputs += [stem + '.png', stem + '.npy']
        views.append({'eye': cam.eye.tolist(), 'target': cam.target.tolist(),
                      'up': cam.up.tolist(), 'fov_deg': cam.fov_deg,
                      'width': cam.width, 'height': cam.height,
                      'stats': jsonable(dict(res.stats))})
    t3 = time.perf_counter()
    times = {'scene_ms': 1e3 * (t1 - t0), 'compute_ms': 1e3 * (t2 - t1),
             'write_ms': 1e3 * (t3 - t2), 'scene_reused': reused}
    return outputs, {'views': views}, times


def _bake(job, folder, runtime, scenes):
    """A vertex bake (ao_vertices.npy and the mesh with its AO) or a texture bake
    (ao_texture.npy / .png and the mesh with vertex AO and the texture), through
    :mod:`voxao_cl.bake` on the worker's Scene (a reference bake traces the mesh itself)."""
    from .bake import REFERENCE, bake_texture, bake_vertices, textured_mesh
    from .export import export
    from .images import save_npy, save_png
    s = job.settings
    t0 = time.perf_counter()
    common = dict(progress=False, return_stats=True)
    if s.get('method') == REFERENCE:
        reused = False
        mesh, uv = (textured_mesh(job.mesh_path, unwrap=job.textured[1]) if job.textured[0]
                    else (job.mesh_path, None))
        from .mesh import as_mesh
        target = mesh = as_mesh(mesh)
        common.update(method=REFERENCE, radius=s.get('radius'), samples=s.get('samples'),
                      seed=s.get('seed', 0), device=runtime)
    else:
        target, uv, reused = scenes.get(job, runtime)
        mesh = target.mesh
        from .estimators import DEFAULT_METHOD  # the API's default, as bake_vertices
        common.update(method=s.get('method', DEFAULT_METHOD))
    t1 = time.perf_counter()
    vis, stats = bake_vertices(target, **common)
    texture = None
    if job.bake == 'texture':
        texture, tstats = bake_texture(target, size=job.texture_size, margin=s.get('margin'),
                                       uv=uv, **common)
        stats['texture'] = tstats
    t2 = time.perf_counter()
    outputs = ['ao_vertices.npy']
    save_npy(os.path.join(folder, 'ao_vertices.npy'), vis)
    if texture is not None:
        save_npy(os.path.join(folder, 'ao_texture.npy'), texture)
        save_png(os.path.join(folder, 'ao_texture.png'), texture)
        outputs += ['ao_texture.npy', 'ao_texture.png']
    fmt = s.get('format', DEFAULT_FORMAT[job.bake])
    written = export(os.path.join(folder, f'mesh.{fmt}'), mesh, vis, uv, texture,
                     os.path.join(folder, 'ao_texture.png') if texture is not None
                     and fmt != 'glb' else None)
    outputs += [os.path.basename(p) for p in written if os.path.basename(p) not in outputs]
    t3 = time.perf_counter()
    times = {'scene_ms': 1e3 * (t1 - t0), 'compute_ms': 1e3 * (t2 - t1),
             'write_ms': 1e3 * (t3 - t2), 'scene_reused': reused}
    return outputs, {'bake': stats}, times


def describe(exc) -> str:
    """One line for a failed job: what went wrong (out of memory said as such)."""
    if isinstance(exc, VoxaoError):
        return str(exc).strip().splitlines()[0] if str(exc).strip() else 'VoxaoError'
    text = str(exc).strip().splitlines()
    text = text[0] if text else ''
    name = type(exc).__name__
    if ('MEM_OBJECT_ALLOCATION_FAILURE' in text or 'OUT_OF_RESOURCES' in text
            or 'OUT_OF_HOST_MEMORY' in text or isinstance(exc, MemoryError)):
        return f'out of memory ({name}: {text}); lower the resolution or size'
    return f'{name}: {text}'


def _worker_name():
    try:
        from distributed import get_worker
        return str(get_worker().address)
    except Exception:  # not inside a Dask worker
        return f'{socket.gethostname()}:{os.getpid()}'


# -- the worker side --------------------------------------------------------------------------
#: per worker process: the device spec chosen by the plugin
#: (:class:`voxao_cl.batch_worker.VoxaoWorker`) and the Scene cache
_WORKER = {'device': None, 'scenes': None}


def run_group(jobs, out_dir, device=None) -> list:
    """Run jobs on one mesh in this process (a Dask task); return their records.

    Jobs found complete on disk (a retry after a worker died) are reported as skipped.
    """
    if _WORKER['scenes'] is None:  # no plugin (run outside a Dask worker)
        _WORKER['scenes'] = SceneCache()
        _WORKER['device'] = device
    records = []
    for job in jobs:
        stats = completed(out_dir, job)
        if stats is not None:
            records.append(_skipped_record(job, stats))
            continue
        records.append(run_job(job, out_dir, _WORKER['device'], _WORKER['scenes']))
    return records


def _skipped_record(job, stats):
    return {'job': job.id, 'line': job.line, 'kind': job.kind, 'mesh': job.mesh,
            'status': 'skipped', 'outputs': [f'{job.id}/{n}' for n in stats['outputs']],
            'times': stats.get('times', {}), 'device': stats.get('device'),
            'worker': stats.get('worker'), 'error': None}

