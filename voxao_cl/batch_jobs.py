"""The job file of `voxao batch`: reading it, checking every line, and the :class:`Job`.

JSON lines or CSV, one job a line (the format is described in :mod:`voxao_cl.batch`). The
whole file is checked before anything runs; a bad line raises one :class:`VoxaoError` naming
it. A job without an ``id`` is named by its content, so a rerun finds the same folders.
"""
from __future__ import annotations

import csv
import glob as globlib
import hashlib
import json
import math
import os
import re
from dataclasses import dataclass, field
from typing import Optional

from .errors import VoxaoError

KINDS = ('render', 'bake')
BAKE_TARGETS = ('vertex', 'texture')
DEFAULT_SIZE = (512, 512)
DEFAULT_TEXTURE_SIZE = 512

JOB_KEYS = ('id', 'kind', 'mesh', 'glob', 'camera', 'orbit', 'size', 'bake', 'texture_size',
            'settings')
CAMERA_KEYS = ('eye', 'target', 'up', 'fov')
_ID = re.compile(r'^[A-Za-z0-9_][A-Za-z0-9._-]*$')


# -- settings ---------------------------------------------------------------------------------
def _choices(name):
    from .settings import SCHEDULES
    from .estimators import names  # render jobs take every method of the registry
    return {'method': names(), 'schedule': SCHEDULES,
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
    from .settings import METHODS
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
    camera: Optional[dict] = None
    orbit: Optional[int] = None
    size: tuple = DEFAULT_SIZE
    bake: Optional[str] = None
    texture_size: Optional[int] = None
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

