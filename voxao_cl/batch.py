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

Modules: this one schedules and records (the client side and the command);
:mod:`voxao_cl.batch_jobs` reads and checks the job file, :mod:`voxao_cl.batch_run` runs a
job into its folder (the worker side), :mod:`voxao_cl.batch_worker` is the Dask plugin. Their
public names are importable from here too.
"""
from __future__ import annotations

import json
import os
import sys
import time
from collections import OrderedDict
from dataclasses import dataclass, field

from .batch_jobs import (BAKE_SETTINGS, BAKE_TARGETS, CAMERA_KEYS, DEFAULT_FORMAT,  # noqa: F401
                         DEFAULT_SIZE, DEFAULT_TEXTURE_SIZE, EXPORT_FORMATS, JOB_KEYS, KINDS,
                         RENDER_SETTINGS, Job, _positive_int, load_jobs)
from .batch_run import (SCENES_PER_WORKER, STATS, TMP_PREFIX, TRASH_PREFIX,  # noqa: F401
                        SceneCache, _skipped_record, clean_leftovers, completed, describe,
                        job_cameras, job_folder, publish_folder, run_group, run_job)
from .errors import VoxaoError
from .files import jsonable

HELP = 'run a job file of renders and bakes on Dask distributed (local cluster by default)'

MANIFEST = 'manifest.jsonl'
DEFAULT_CHUNK = 8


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
        self.fh.write(json.dumps(jsonable(record)) + '\n')
        self.fh.flush()

    def finish(self, jobs):
        from .files import atomic_path
        self.fh.close()
        with atomic_path(self.path, '.jsonl') as tmp:
            with open(tmp, 'w') as fh:
                for job in jobs:
                    if job.id in self.records:
                        fh.write(json.dumps(jsonable(self.records[job.id])) + '\n')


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
