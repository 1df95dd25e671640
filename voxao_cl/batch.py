"""`voxao batch`: a job file of renders and bakes on Dask distributed.

    voxao batch JOBS --out DIR [--workers N] [--scheduler tcp://host:8786] [--device SPEC]

The job file is JSON lines (``.jsonl``/``.json``) or CSV (``.csv``), one job per line::

    {"mesh": "bunny.obj", "size": "256x256", "settings": {"resolution": 64}}
    {"mesh": "bunny.obj", "camera": {"eye": [0, 0.2, 0.5], "target": [0, 0.1, 0]}}
    {"mesh": "spot.obj", "orbit": 8, "size": [128, 128]}
    {"kind": "bake", "mesh": "spot.obj", "bake": "vertex", "settings": {"resolution": 64}}
    {"glob": "assets/*.obj", "orbit": 8, "settings": {"resolution": 96}}

A render job is a mesh, a camera (``eye``, ``target``, ``up``, ``fov``; the project's default
view for what is left out) or ``orbit K`` (K views around the target), an image ``size`` and
``settings`` (resolution, radius, method, schedule, storage, far_field, skip, png_bits). A
bake job (:mod:`voxao_cl.bake`) is a mesh, ``bake`` (``vertex``, or ``texture`` with
``texture_size``) and settings (resolution, radius, method incl. ``reference`` with samples
and seed, margin and unwrap for textures, format of the exported mesh: ply, glb or obj).
A ``glob`` line makes one job per matching mesh, all with the line's settings. Paths are
relative to the job file's folder. CSV files name the same fields as columns (``eye``,
``target`` and ``up`` as ``"x y z"``); any other column is a setting. The whole file is
checked before anything is scheduled; a bad line stops the run with one error naming it.

Each job gets a folder ``DIR/<id>`` (PNG, npy and ``stats.json``) that appears in one rename
once all of it is written, so a killed run leaves no half-written job; a rerun skips the
jobs whose folders are complete and does exactly what is missing. ``DIR/manifest.jsonl``
holds one line per job: status (done, skipped, failed), outputs, times, device, error. A
failing job (missing mesh, bad camera, out of memory) is recorded and the batch goes on; the
exit status is 1 when any job failed.

Workers: every worker process holds one OpenCL context, made once by a Dask worker plugin,
and keeps its last Scenes (voxel grid, pyramid, BVH), so the jobs on one mesh, which are
grouped and scheduled together, voxelize it once. ``--device`` applies to every worker; a
comma list (``0:0,0:1``) gives local worker i the i-th device: one worker per GPU.
"""
from __future__ import annotations

import csv
import glob as globlib
import hashlib
import json
import math
import os
import re
import shutil
import socket
import sys
import time
import uuid
from collections import OrderedDict
from dataclasses import dataclass, field

import numpy as np

from .errors import VoxaoError

HELP = 'run a job file of renders and bakes on Dask distributed (local cluster by default)'

MANIFEST = 'manifest.jsonl'
STATS = 'stats.json'
KINDS = ('render', 'bake')
BAKE_TARGETS = ('vertex', 'texture')
DEFAULT_SIZE = (512, 512)
DEFAULT_TEXTURE_SIZE = 512
DEFAULT_CHUNK = 8
SCENES_PER_WORKER = 2
TMP_PREFIX = '.tmp-'
TRASH_PREFIX = '.old-'

JOB_KEYS = ('id', 'kind', 'mesh', 'glob', 'camera', 'orbit', 'size', 'bake', 'texture_size',
            'settings')
CAMERA_KEYS = ('eye', 'target', 'up', 'fov')
_ID = re.compile(r'^[A-Za-z0-9_][A-Za-z0-9._-]*$')


# -- settings ---------------------------------------------------------------------------------
def _choices(name):
    from .ao import METHODS, SCHEDULES
    return {'method': METHODS, 'schedule': SCHEDULES,
            'storage': ('auto', 'image3d', 'image2d_array', 'buffer'),
            'png_bits': (8, 16)}[name]


def _positive_int(value):
    if isinstance(value, bool) or not isinstance(value, (int, float, str)):
        raise ValueError('a positive whole number')
    number = float(value) if isinstance(value, (int, float)) else float(value.strip())
    if not number.is_integer() or number <= 0:
        raise ValueError('a positive whole number')
    return int(number)


def _positive_float(value):
    number = _number(value)
    if not number > 0:
        raise ValueError('a positive number')
    return number


def _non_negative_float(value):
    number = _number(value)
    if not number >= 0:
        raise ValueError('a number >= 0')
    return number


def _number(value):
    if isinstance(value, bool):
        raise ValueError('a number')
    try:
        number = float(value)
    except (TypeError, ValueError):
        raise ValueError('a number') from None
    if not math.isfinite(number):
        raise ValueError('a finite number')
    return number


def _boolean(value):
    if isinstance(value, bool):
        return value
    text = str(value).strip().lower()
    if text in ('1', 'true', 'yes', 'on'):
        return True
    if text in ('0', 'false', 'no', 'off'):
        return False
    raise ValueError('true or false')


def _choice(name):
    def check(value):
        allowed = _choices(name)
        if name == 'png_bits':
            value = _positive_int(value)
        if value not in allowed:
            raise ValueError('one of ' + ', '.join(map(str, allowed)))
        return value
    return check


#: settings a render job may give, with their checks (the Scene/AOSettings keywords)
RENDER_SETTINGS = {
    'resolution': _positive_int, 'radius': _positive_float, 'method': _choice('method'),
    'schedule': _choice('schedule'), 'storage': _choice('storage'),
    'far_field': _non_negative_float, 'skip': _boolean, 'png_bits': _choice('png_bits'),
}
def _bake_method(value):
    from .ao import METHODS
    from .bake import REFERENCE
    if value not in tuple(METHODS) + (REFERENCE,):
        raise ValueError('one of ' + ', '.join(tuple(METHODS) + (REFERENCE,)))
    return value


def _export_format(value):
    if value not in EXPORT_FORMATS:
        raise ValueError('one of ' + ', '.join(EXPORT_FORMATS))
    return value


def _int(value):
    number = _number(value)
    if not number.is_integer():
        raise ValueError('a whole number')
    return int(number)


#: settings a bake job may give: the keywords of voxao_cl.bake's functions (margin and
#: unwrap for texture bakes) and the export format of the baked mesh
BAKE_SETTINGS = {
    'resolution': _positive_int, 'radius': _positive_float, 'method': _bake_method,
    'samples': _positive_int, 'seed': _int, 'margin': _int, 'unwrap': _boolean,
    'format': _export_format,
}
EXPORT_FORMATS = ('ply', 'glb', 'obj')
#: the export format of a bake unless its settings name one
DEFAULT_FORMAT = {'vertex': 'ply', 'texture': 'glb'}


# -- jobs -------------------------------------------------------------------------------------
@dataclass
class Job:
    """One validated job. ``mesh`` is the path as written (relative to the job file's folder),
    ``mesh_path`` the absolute one; ``size`` is (width, height) in pixels."""

    id: str
    kind: str
    mesh: str
    mesh_path: str
    line: int
    camera: dict = None
    orbit: int = None
    size: tuple = DEFAULT_SIZE
    bake: str = None
    texture_size: int = None
    settings: dict = field(default_factory=dict)

    def spec(self) -> dict:
        """What the job computes, as plain JSON values (its outputs depend on nothing else)."""
        out = {'kind': self.kind, 'mesh': self.mesh, 'settings': dict(sorted(self.settings.items()))}
        if self.kind == 'render':
            out.update(camera=self.camera, orbit=self.orbit, size=list(self.size))
        else:
            out.update(bake=self.bake, texture_size=self.texture_size)
        return out

    @property
    def spec_hash(self) -> str:
        text = json.dumps(self.spec(), sort_keys=True, separators=(',', ':'))
        return hashlib.sha1(text.encode()).hexdigest()

    @property
    def textured(self):
        """A texture bake needs the mesh with its UVs (vertices split at seams), so another
        Scene than renders and vertex bakes; unwrapped UVs split them again."""
        return (self.bake == 'texture', bool(self.settings.get('unwrap')))

    def scene_key(self) -> tuple:
        """Jobs with equal keys can share one Scene (same mesh file, same voxel settings)."""
        s = self.settings
        return (self.mesh_path, self.textured, s.get('resolution'), s.get('radius'),
                s.get('storage'), s.get('method'), s.get('schedule'), s.get('skip'),
                s.get('far_field'))


def load_jobs(path) -> list:
    """Read and check a whole job file (JSON lines or CSV); raise VoxaoError naming the line.

    Returns the jobs in file order, glob lines expanded (sorted matches).
    """
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise VoxaoError(f'job file not found: {path}')
    base = os.path.dirname(os.path.abspath(path))
    try:
        with open(path, newline='') as fh:
            text = fh.read()
    except (OSError, UnicodeDecodeError) as exc:
        raise VoxaoError(f'cannot read the job file {path}: {exc}') from None
    rows = _csv_rows(text, path) if path.lower().endswith('.csv') else _json_rows(text, path)
    jobs = []
    for line, row in rows:
        try:
            jobs.extend(_jobs_from_row(row, line, base))
        except (ValueError, VoxaoError) as exc:
            raise VoxaoError(f'{path} line {line}: {exc}') from None
    if not jobs:
        raise VoxaoError(f'{path}: no jobs in the file; give one job per line')
    seen = {}
    for job in jobs:
        if job.id in seen:
            raise VoxaoError(f'{path} line {job.line}: job id {job.id!r} is also used on line '
                             f'{seen[job.id]}; give each job its own "id"')
        seen[job.id] = job.line
    return jobs


def _json_rows(text, path):
    rows = []
    for number, raw in enumerate(text.splitlines(), 1):
        raw = raw.strip()
        if not raw or raw.startswith('#'):
            continue
        try:
            row = json.loads(raw)
        except json.JSONDecodeError as exc:
            raise VoxaoError(f'{path} line {number}: not valid JSON ({exc.msg} at column '
                             f'{exc.colno})') from None
        if not isinstance(row, dict):
            raise VoxaoError(f'{path} line {number}: expected a JSON object {{...}}, got '
                             f'{type(row).__name__}')
        rows.append((number, row))
    return rows


def _csv_rows(text, path):
    """CSV rows as job dicts: camera columns go to "camera", unknown columns to "settings"."""
    reader = csv.DictReader(text.splitlines(keepends=True), skipinitialspace=True)
    if not reader.fieldnames:
        raise VoxaoError(f'{path}: empty CSV; the first line names the columns (mesh, size, ...)')
    rows = []
    try:
        for record in reader:
            number = reader.line_num
            if None in record:
                raise VoxaoError(f'{path} line {number}: more values than columns')
            row, camera, settings = {}, {}, {}
            for key, value in record.items():
                key = (key or '').strip()
                value = (value or '').strip()
                if not value:
                    continue
                if key in CAMERA_KEYS:
                    camera[key] = value
                elif key in JOB_KEYS:
                    row[key] = value
                else:
                    settings[key] = value
            if not row and not camera and not settings:
                continue
            if camera:
                row['camera'] = camera
            if settings:
                row['settings'] = settings
            rows.append((number, row))
    except csv.Error as exc:
        raise VoxaoError(f'{path} line {reader.line_num}: bad CSV ({exc})') from None
    return rows


def _jobs_from_row(row, line, base):
    unknown = sorted(set(row) - set(JOB_KEYS))
    if unknown:
        raise ValueError(f'unknown field {unknown[0]!r}; a job has '
                         f'{", ".join(JOB_KEYS)}')
    if ('mesh' in row) == ('glob' in row):
        raise ValueError('give either "mesh" (one file) or "glob" (a pattern over meshes)')
    kind = row.get('kind', 'bake' if 'bake' in row else 'render')
    if kind not in KINDS:
        raise ValueError(f'"kind" must be render or bake, got {kind!r}')
    fields = _check_fields(row, kind)
    if 'mesh' in row:
        mesh = _text(row['mesh'], 'mesh')
        job_id = _text(row['id'], 'id') if 'id' in row else None
        return [_make_job(job_id, kind, mesh, base, line, fields)]
    pattern = _text(row['glob'], 'glob')
    absolute = pattern if os.path.isabs(pattern) else os.path.join(base, pattern)
    matches = sorted(m for m in globlib.glob(absolute, recursive=True) if os.path.isfile(m))
    if not matches:
        raise ValueError(f'glob {pattern!r} matches no file (relative to {base})')
    prefix = _text(row['id'], 'id') + '-' if 'id' in row else ''
    jobs = []
    for match in matches:
        mesh = match if os.path.isabs(pattern) else os.path.relpath(match, base)
        job_id = prefix + _safe_stem(mesh) if prefix else None
        jobs.append(_make_job(job_id, kind, mesh.replace(os.sep, '/'), base, line, fields))
    return jobs


def _check_fields(row, kind):
    """The checked kind-specific fields of a row, as Job keywords."""
    out = {}
    if kind == 'render':
        for key in ('bake', 'texture_size'):
            if key in row:
                raise ValueError(f'"{key}" belongs to bake jobs; add "kind": "bake"')
        out['camera'] = _camera(row['camera']) if 'camera' in row else None
        out['orbit'] = _check('orbit', row['orbit'], _positive_int) if 'orbit' in row else None
        out['size'] = _image_size(row['size']) if 'size' in row else DEFAULT_SIZE
        allowed = RENDER_SETTINGS
    else:
        for key in ('camera', 'orbit', 'size'):
            if key in row:
                raise ValueError(f'"{key}" belongs to render jobs; a bake covers the whole mesh')
        target = row.get('bake')
        if target not in BAKE_TARGETS:
            raise ValueError(f'"bake" must be vertex or texture, got {target!r}')
        out['bake'] = target
        if target == 'texture':
            out['texture_size'] = (_check('texture_size', row['texture_size'], _positive_int)
                                   if 'texture_size' in row else DEFAULT_TEXTURE_SIZE)
        elif 'texture_size' in row:
            raise ValueError('"texture_size" is for texture bakes')
        allowed = BAKE_SETTINGS
    settings = row.get('settings', {})
    if not isinstance(settings, dict):
        raise ValueError('"settings" must be an object of name: value')
    checked = {}
    for key, value in settings.items():
        if key not in allowed:
            raise ValueError(f'unknown {kind} setting {key!r}; use {", ".join(allowed)}')
        checked[key] = _check(key, value, allowed[key])
    if kind == 'bake':
        _check_bake_settings(checked, out['bake'])
    out['settings'] = checked
    return out


def _check_bake_settings(settings, target):
    from .bake import REFERENCE
    reference = settings.get('method') == REFERENCE
    if reference and 'resolution' in settings:
        raise ValueError('"resolution" is for the voxel methods; the reference takes samples')
    if not reference and ('samples' in settings or 'seed' in settings):
        raise ValueError('"samples" and "seed" are for "method": "reference"')
    if target != 'texture' and ('margin' in settings or 'unwrap' in settings):
        raise ValueError('"margin" and "unwrap" are for texture bakes')
    if settings.get('margin', 0) < 0:
        raise ValueError(f'"margin" must be >= 0 texels, got {settings["margin"]}')


def _check(name, value, check):
    try:
        return check(value)
    except ValueError as exc:
        raise ValueError(f'"{name}" must be {exc}, got {value!r}') from None


def _text(value, name):
    if not isinstance(value, str) or not value.strip():
        raise ValueError(f'"{name}" must be a non-empty string, got {value!r}')
    return value.strip()


def _vec3(value, name):
    if isinstance(value, str):
        value = [v for v in re.split(r'[\s,]+', value.strip()) if v]
    if not isinstance(value, (list, tuple)) or len(value) != 3:
        raise ValueError(f'camera "{name}" must be three numbers [x, y, z], got {value!r}')
    try:
        return [_number(v) for v in value]
    except ValueError:
        raise ValueError(f'camera "{name}" must be three finite numbers, got {value!r}') from None


def _camera(value):
    if not isinstance(value, dict):
        raise ValueError('"camera" must be an object with eye, target, up, fov')
    unknown = sorted(set(value) - set(CAMERA_KEYS))
    if unknown:
        raise ValueError(f'unknown camera field {unknown[0]!r}; use {", ".join(CAMERA_KEYS)}')
    out = {k: _vec3(value[k], k) for k in ('eye', 'target', 'up') if k in value}
    if 'fov' in value:
        fov = _check('fov', value['fov'], _positive_float)
        if fov >= 180:
            raise ValueError(f'"fov" must be below 180 degrees, got {fov}')
        out['fov'] = fov
    return out


def _image_size(value):
    if isinstance(value, str):
        m = re.match(r'^\s*(\d+)\s*[xX]\s*(\d+)\s*$', value)
        if not m:
            raise ValueError(f'"size" must be WIDTHxHEIGHT such as 256x256, got {value!r}')
        value = [m.group(1), m.group(2)]
    if not isinstance(value, (list, tuple)) or len(value) != 2:
        raise ValueError(f'"size" must be "WxH" or [W, H], got {value!r}')
    return tuple(_check('size', v, _positive_int) for v in value)


def _safe_stem(mesh):
    stem = os.path.splitext(os.path.basename(mesh))[0]
    return re.sub(r'[^A-Za-z0-9._-]', '_', stem).lstrip('.') or 'mesh'


def _make_job(job_id, kind, mesh, base, line, fields):
    mesh_path = mesh if os.path.isabs(mesh) else os.path.normpath(os.path.join(base, mesh))
    job = Job(id=job_id or '', kind=kind, mesh=mesh, mesh_path=mesh_path, line=line, **fields)
    if not job_id:  # named by content, so a rerun of the same file finds the same folders
        job.id = f'{_safe_stem(mesh)}-{kind}-{job.spec_hash[:10]}'
    if not _ID.match(job.id) or len(job.id) > 200:
        raise ValueError(f'job id {job.id!r} must be a file name of letters, digits, . _ -')
    return job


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
        _write_json(os.path.join(tmp, STATS), stats)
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
                      'stats': _jsonable(res.stats)})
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
        common.update(method=s.get('method', 'hybrid'))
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


def _write_json(path, data):
    from .files import atomic_path
    with atomic_path(path, '.json') as tmp:
        with open(tmp, 'w') as fh:
            json.dump(_jsonable(data), fh, indent=1)


def _jsonable(value):
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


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


def group_jobs(jobs, chunk=DEFAULT_CHUNK) -> list:
    """Jobs grouped by Scene (mesh and voxel settings), groups cut to at most ``chunk`` jobs,
    largest first (they start first, so the last group to finish is a short one)."""
    groups = OrderedDict()
    for job in jobs:
        groups.setdefault(job.scene_key(), []).append(job)
    out = []
    for group in groups.values():
        out.extend(group[i:i + chunk] for i in range(0, len(group), chunk))
    return sorted(out, key=len, reverse=True)


# -- the client -------------------------------------------------------------------------------
class Manifest:
    """``manifest.jsonl``: a line per finished job as it arrives; at the end, rewritten as one
    line per job of the file, in file order."""

    def __init__(self, out_dir):
        self.path = os.path.join(out_dir, MANIFEST)
        self.records = {}
        self.fh = open(self.path, 'a')

    def add(self, record):
        self.records[record['job']] = record
        self.fh.write(json.dumps(_jsonable(record)) + '\n')
        self.fh.flush()

    def finish(self, jobs):
        from .files import atomic_path
        self.fh.close()
        with atomic_path(self.path, '.jsonl') as tmp:
            with open(tmp, 'w') as fh:
                for job in jobs:
                    if job.id in self.records:
                        fh.write(json.dumps(_jsonable(self.records[job.id])) + '\n')


@dataclass
class BatchSummary:
    done: int = 0
    skipped: int = 0
    failed: int = 0
    not_run: int = 0
    seconds: float = 0.0
    records: list = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return self.failed == 0 and self.not_run == 0


def run_batch(jobs, out_dir, workers=None, scheduler=None, device=None, chunk=DEFAULT_CHUNK,
              progress=None, log=None) -> BatchSummary:
    """Run ``jobs`` (from :func:`load_jobs`) into ``out_dir`` on Dask.

    workers: processes of the LocalCluster (default: one per device); scheduler: the address of
    a running scheduler instead. device: one spec for every worker or a comma list (local
    worker i takes the i-th). progress: a tqdm bar (None: only on a terminal).
    """
    t0 = time.perf_counter()
    log = log or (lambda text: print(text, file=sys.stderr))
    out_dir = os.path.abspath(os.fspath(out_dir))
    try:
        os.makedirs(out_dir, exist_ok=True)
    except OSError as exc:
        raise VoxaoError(f'cannot create the output folder {out_dir}: {exc.strerror}') from None
    clean_leftovers(out_dir)
    manifest = Manifest(out_dir)
    summary = BatchSummary()
    try:
        todo = []
        for job in jobs:
            stats = completed(out_dir, job)
            if stats is None:
                todo.append(job)
            else:
                manifest.add(_skipped_record(job, stats))
        if todo:
            _schedule(todo, out_dir, workers, scheduler, device, chunk, progress, manifest,
                      log)
    finally:
        manifest.finish(jobs)
        records = [manifest.records.get(job.id) for job in jobs]
        summary.records = [r for r in records if r is not None]
        for r in summary.records:
            setattr(summary, r['status'], getattr(summary, r['status']) + 1)
        summary.not_run = sum(r is None for r in records)
        summary.seconds = time.perf_counter() - t0
    return summary


def _schedule(todo, out_dir, workers, scheduler, device, chunk, progress, manifest, log):
    distributed = _import_distributed()
    devices = [d.strip() or None for d in device.split(',')] if device else [None]
    cluster = None
    if scheduler:
        try:
            client = distributed.Client(scheduler, timeout='20s')
        except (OSError, TimeoutError) as exc:
            raise VoxaoError(f'cannot reach the Dask scheduler at {scheduler} ({exc}); start '
                             'it with `dask scheduler` or drop --scheduler') from None
        log(f'voxao batch: {len(todo)} jobs on {scheduler}, dashboard {client.dashboard_link}')
    else:
        import logging
        import dask
        # one worker per device: a PoCL CPU device already runs its kernels on every core
        # (docs/batch.md: two workers on two cores gave no more jobs per minute than one)
        n = workers or len(devices)
        # the statistical profiler samples every worker thread 100 times a second; jobs are
        # timed by the manifest instead
        with dask.config.set({'distributed.worker.profile.enabled': False}):
            cluster = distributed.LocalCluster(n_workers=n, threads_per_worker=1,
                                               processes=True, dashboard_address=None,
                                               silence_logs=logging.ERROR)
        client = distributed.Client(cluster)
    try:
        from .batch_worker import VoxaoWorker
        client.register_plugin(VoxaoWorker(devices), name='voxao')
        _collect(client, todo, out_dir, chunk, progress, manifest, distributed)
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


def _collect(client, todo, out_dir, chunk, progress, manifest, distributed):
    from tqdm import tqdm
    groups = group_jobs(todo, chunk)
    futures = {}
    for i, group in enumerate(groups):
        fut = client.submit(run_group, group, out_dir, key=f'voxao-{group[0].id}-{i}',
                            priority=len(group), pure=False)
        futures[fut] = group
    bar = tqdm(total=len(todo), unit='job', desc='batch',
               disable=None if progress is None else not progress)
    pending = distributed.as_completed(list(futures))
    try:
        for fut in pending:
            group = futures.pop(fut)
            try:
                records = fut.result()
            except Exception as exc:  # the task itself failed: its worker died (memory?)
                if len(group) > 1:  # retry one job per task, so only the culprit fails
                    for job in group:
                        if completed(out_dir, job) is None:
                            single = client.submit(run_group, [job], out_dir, pure=False,
                                                   key=f'voxao-{job.id}-retry')
                            futures[single] = [job]
                            pending.add(single)
                        else:
                            manifest.add(_skipped_record(job, completed(out_dir, job)))
                            bar.update(1)
                    continue
                records = [_failed_record(group[0], exc)]
            for record in records:
                manifest.add(record)
            bar.update(len(records))
            bar.set_postfix(failed=sum(r['status'] == 'failed'
                                       for r in manifest.records.values()))
    finally:
        bar.close()


def _failed_record(job, exc):
    return {'job': job.id, 'line': job.line, 'kind': job.kind, 'mesh': job.mesh,
            'status': 'failed', 'outputs': [], 'times': {}, 'device': None, 'worker': None,
            'error': f'the worker running it died ({describe(exc)})'}


def _import_distributed():
    try:
        import distributed
    except ImportError:
        raise VoxaoError('voxao batch needs Dask distributed; install it with '
                         '`pip install "voxao_cl[batch]"`') from None
    return distributed


# -- command line -----------------------------------------------------------------------------
def add_arguments(p):
    p.add_argument('jobs', help='job file: JSON lines (.jsonl) or CSV (.csv), one job a line')
    p.add_argument('--out', required=True, help='output folder (one sub-folder per job and '
                   'manifest.jsonl); a rerun into it skips the completed jobs')
    p.add_argument('--workers', type=_cli_positive, help='worker processes of the local '
                   'cluster (default: one per --device entry, so 1 without a list)')
    p.add_argument('--scheduler', help='address of a running Dask scheduler, e.g. '
                   'tcp://host:8786 (workers must see the meshes and --out at the same paths)')
    p.add_argument('--device', help='OpenCL device of every worker ("P:D", cpu, gpu, a name '
                   'part), or a comma list: local worker i takes the i-th')
    p.add_argument('--chunk', type=_cli_positive, default=DEFAULT_CHUNK,
                   help=f'most jobs on one mesh per task (default {DEFAULT_CHUNK})')
    p.add_argument('--no-progress', action='store_true', help='no progress bar')


def _cli_positive(text):
    import argparse
    try:
        return _positive_int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f'expected a positive whole number, got {text!r}') \
            from None


def run(args) -> int:
    if args.scheduler and args.workers:
        raise VoxaoError('--workers starts a local cluster; with --scheduler the cluster\'s '
                         'own workers run the jobs (drop one of them)')
    jobs = load_jobs(args.jobs)
    _import_distributed()
    summary = run_batch(jobs, args.out, workers=args.workers, scheduler=args.scheduler,
                        device=args.device, chunk=args.chunk,
                        progress=False if args.no_progress else None)
    print(f'{args.out}: {len(jobs)} jobs, {summary.done} done, {summary.skipped} skipped '
          f'(complete before), {summary.failed} failed in {summary.seconds:.1f} s; '
          f'manifest {os.path.join(args.out, MANIFEST)}')
    for record in summary.records:
        if record['status'] == 'failed':
            print(f"  failed: {record['job']} (line {record['line']}): {record['error']}",
                  file=sys.stderr)
    return 0 if summary.ok else 1
