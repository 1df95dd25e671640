"""Throughput of `voxao batch` (issue 16): 1 and 2 local workers against a plain loop.

    python benchmarks/batch.py [--views 4] [--size 256] [--resolution 128] [--repeats 2]
        [--json benchmarks/results/batch.json] [--quick]

Jobs: 3 meshes (the demo scene, and spot and the Stanford bunny from ../shared/meshes when
present, else two generated ones) x --views single-view render jobs, so each job is one
frame of about a second on a 2-core PoCL machine; the same set at 64x64, resolution 32
(jobs of tens of milliseconds) shows where the fixed costs dominate.

Compared, side by side and alternating (--repeats rounds; the minimum of each is kept):

* plain loop: a fresh Python process that does what a user would write with the public API:
  per mesh one ``Scene``, per view ``render`` and the same three files (PNG, npy, JSON);
  timed inside the process from the first OpenCL call to the last file;
* ``run_batch`` with a LocalCluster of 1 and of 2 worker processes into an empty folder,
  timed around the call (cluster start and stop included) and as the span from the first
  job's start to the last job's end (from the manifest).

Overhead per job = (batch time - loop time) / jobs, as a fraction of the loop's time per
job. The per-job times of the manifest (scene set-up of each mesh's first job, frame, write)
feed the cost model in docs/batch.md. ``--quick``: toy sizes, one round (a smoke test of
the script; its numbers mean nothing).
"""
import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
SHARED = os.path.join(ROOT, '..', 'shared', 'meshes')


def log(*a):
    print(*a, file=sys.stderr, flush=True)


def meshes(folder):
    """Three mesh paths: the demo scene plus two shared meshes (or generated stand-ins)."""
    out = [os.path.join(ROOT, 'data', 'demo_scene.obj')]
    shared = [os.path.join(SHARED, n) for n in ('spot.obj', 'stanford-bunny.obj')]
    if all(os.path.exists(p) for p in shared):
        return out + [os.path.abspath(p) for p in shared]
    import trimesh
    ball = trimesh.util.concatenate([trimesh.creation.icosphere(4, radius=0.4),
                                     trimesh.creation.box(extents=(2.0, 0.1, 2.0))])
    ring = trimesh.creation.annulus(r_min=0.3, r_max=0.5, height=0.4, sections=96)
    for name, mesh in (('ball.obj', ball), ('ring.obj', ring)):
        mesh.export(os.path.join(folder, name))
        out.append(os.path.join(folder, name))
    return out


def write_jobs(path, mesh_paths, views, size, resolution):
    """One single-view render job per (mesh, view): the default view orbited."""
    from voxao_cl import Camera, load_mesh
    rows = []
    for mesh_path in mesh_paths:
        mesh = load_mesh(mesh_path)
        base = Camera.default_for_bounds(mesh.bounds, size, size)
        stem = os.path.splitext(os.path.basename(mesh_path))[0]
        for k in range(views):
            cam = base.orbit(360.0 * k / views)
            rows.append({'id': f'{stem}-{k}', 'mesh': mesh_path, 'size': [size, size],
                         'camera': {'eye': cam.eye.tolist(), 'target': cam.target.tolist()},
                         'settings': {'resolution': resolution}})
    with open(path, 'w') as fh:
        fh.writelines(json.dumps(r) + '\n' for r in rows)
    return len(rows)


def plain_loop(jobs_path, out):
    """The loop a user writes with the public API (runs in its own process)."""
    t0 = time.perf_counter()
    from voxao_cl import Camera, Scene, get_runtime, save_npy, save_png
    with open(jobs_path) as fh:
        rows = [json.loads(line) for line in fh]
    t1 = time.perf_counter()
    runtime = get_runtime(os.environ.get('VOXAO_BENCH_DEVICE'))
    scene = scene_mesh = None
    frames = []
    for row in rows:
        if row['mesh'] != scene_mesh:
            scene, scene_mesh = None, row['mesh']
            scene = Scene(row['mesh'], resolution=row['settings']['resolution'], device=runtime)
        w, h = row['size']
        cam = Camera(eye=row['camera']['eye'], target=row['camera']['target'], width=w,
                     height=h)
        t = time.perf_counter()
        res = scene.render(cam)
        frames.append(time.perf_counter() - t)
        folder = os.path.join(out, row['id'])
        os.makedirs(folder)
        save_png(os.path.join(folder, 'ao.png'), res.visibility)
        save_npy(os.path.join(folder, 'ao.npy'), res.visibility)
        with open(os.path.join(folder, 'stats.json'), 'w') as fh:
            json.dump({k: v for k, v in res.stats.items() if isinstance(v, (int, float, str))},
                      fh)
    t2 = time.perf_counter()
    print(json.dumps({'import_s': t1 - t0, 'loop_s': t2 - t1, 'jobs': len(rows),
                      'frame_ms': 1e3 * float(np.median(frames))}))


def run_loop(jobs_path, work):
    out = tempfile.mkdtemp(dir=work)
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, __file__, '--_loop', jobs_path, out],
                          capture_output=True, text=True, check=True)
    wall = time.perf_counter() - t0
    res = json.loads(proc.stdout.strip().splitlines()[-1])
    shutil.rmtree(out)
    return {'loop_s': res['loop_s'], 'process_s': wall, 'frame_ms': res['frame_ms']}


def run_batch(jobs_path, work, workers):
    from voxao_cl import batch
    jobs = batch.load_jobs(jobs_path)
    out = tempfile.mkdtemp(dir=work)
    t0 = time.perf_counter()
    summary = batch.run_batch(jobs, out, workers=workers, progress=False,
                              device=os.environ.get('VOXAO_BENCH_DEVICE'))
    wall = time.perf_counter() - t0
    assert summary.done == len(jobs), summary
    recs = summary.records
    span = max(r['times']['end'] for r in recs) - min(r['times']['start'] for r in recs)
    first = [r['times'] for r in recs if not r['times']['scene_reused']]
    later = [r['times'] for r in recs if r['times']['scene_reused']]
    shutil.rmtree(out)
    busy = sum(r['times']['total_ms'] for r in recs) / 1e3 / workers
    return {'batch_s': wall, 'span_s': span, 'scenes_built': len(first),
            'idle_per_job_s': (span - busy) / len(recs),
            'scene_ms': float(np.median([t['scene_ms'] for t in first])),
            'frame_ms': float(np.median([r['times']['compute_ms'] for r in recs])),
            'write_ms': float(np.median([r['times']['write_ms'] for r in recs])),
            'job_ms_reused': float(np.median([t['total_ms'] for t in later])) if later else None}


def measure(label, jobs_path, n_jobs, work, repeats):
    rows = {'loop': [], 1: [], 2: []}
    for r in range(repeats):
        for key in ('loop', 1, 2):
            log(f'{label}: round {r + 1}, {"plain loop" if key == "loop" else f"{key} worker(s)"}')
            rows[key].append(run_loop(jobs_path, work) if key == 'loop'
                             else run_batch(jobs_path, work, key))
    loop = min(x['loop_s'] for x in rows['loop'])
    out = {'label': label, 'jobs': n_jobs, 'loop_s': loop,
           'loop_frame_ms': float(np.median([x['frame_ms'] for x in rows['loop']])),
           'loop_process_s': min(x['process_s'] for x in rows['loop']),
           'loop_job_s': loop / n_jobs}
    for workers in (1, 2):
        best = min(rows[workers], key=lambda x: x['batch_s'])
        span = min(x['span_s'] for x in rows[workers])
        out[f'w{workers}'] = dict(
            best, span_s=span, all_batch_s=[x['batch_s'] for x in rows[workers]], jobs_per_min=60.0 * n_jobs / best['batch_s'],
            jobs_per_min_span=60.0 * n_jobs / span,
            overhead_per_job_s=(best['batch_s'] - loop) / n_jobs,
            overhead_frac=(best['batch_s'] - loop) / loop,
            span_overhead_frac=(span - loop) / loop)
    out['loop_jobs_per_min'] = 60.0 * n_jobs / loop
    out['all_loop_s'] = [x['loop_s'] for x in rows['loop']]
    return out


def _table(header, cells):
    from voxao_cl.report import table  # late, as voxao_cl everywhere in this script
    return table(header, cells)


def overhead_table(results):
    cells = [[r['label'], w, f"{r[f'w{w}']['batch_s'] - r[f'w{w}']['span_s']:.1f}",
              f"{1e3 * r[f'w{w}']['idle_per_job_s']:.0f}",
              f"{r[f'w{w}']['frame_ms']:.0f} / {r['loop_frame_ms']:.0f}"]
             for r in results for w in (1, 2)]
    return '\n'.join(_table(['jobs', 'workers', 'start-up + stop (s)',
                            'idle per job, worker side (ms)',
                            'frame in the worker / in the loop (ms)'], cells))


def _pct(x, key):
    return f"{100 * x[key]:+.1f}%"


def throughput_table(results):
    cells = [[f"{r['label']} ({r['jobs']})", f"{r['loop_job_s']:.3f}",
              f"{r['loop_jobs_per_min']:.1f}",
              f"{r['w1']['jobs_per_min']:.1f} ({r['w1']['jobs_per_min_span']:.1f})",
              f"{r['w2']['jobs_per_min']:.1f} ({r['w2']['jobs_per_min_span']:.1f})",
              f"{_pct(r['w1'], 'overhead_frac')} ({_pct(r['w1'], 'span_overhead_frac')})",
              f"{_pct(r['w2'], 'overhead_frac')} ({_pct(r['w2'], 'span_overhead_frac')})"]
             for r in results]
    return '\n'.join(_table(['jobs', 'loop: s/job', 'loop jobs/min', '1 worker jobs/min (span)',
                            '2 workers jobs/min (span)',
                            'overhead/job, 1 worker: total (span)', '2 workers: total (span)'],
                           cells))


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument('--views', type=int, default=4)
    p.add_argument('--size', type=int, default=256)
    p.add_argument('--resolution', type=int, default=128)
    p.add_argument('--repeats', type=int, default=2)
    p.add_argument('--json', default=os.path.join(HERE, 'results', 'batch.json'))
    p.add_argument('--quick', action='store_true')
    p.add_argument('--_loop', nargs=2, help=argparse.SUPPRESS)
    args = p.parse_args()
    if args._loop:
        return plain_loop(*args._loop)
    if args.quick:
        args.views, args.size, args.resolution, args.repeats = 2, 32, 16, 1
    load_before = os.getloadavg()[0]
    work = tempfile.mkdtemp(prefix='voxao-bench-batch-')
    try:
        paths = meshes(work)
        results = []
        configs = [(f'{args.size}x{args.size}, resolution {args.resolution}', args.size,
                    args.resolution)]
        if not args.quick:
            configs.append(('64x64, resolution 32', 64, 32))
        for label, size, res in configs:
            jobs_path = os.path.join(work, f'jobs-{size}-{res}.jsonl')
            n = write_jobs(jobs_path, paths, args.views, size, res)
            results.append(measure(label, jobs_path, n, work, args.repeats))
    finally:
        shutil.rmtree(work, ignore_errors=True)
    from voxao_cl import get_runtime
    from voxao_cl.report import write_json
    report = {'meshes': [os.path.basename(p) for p in paths], 'views': args.views,
              'cpus': os.cpu_count(), 'load_average_1min': [load_before, os.getloadavg()[0]],
              'device': get_runtime(os.environ.get(
                  'VOXAO_BENCH_DEVICE')).name, 'results': results}
    if not args.quick:
        write_json(args.json, report)
    print(throughput_table(results))
    print()
    print(overhead_table(results))
    print(json.dumps(report, indent=1))


if __name__ == '__main__':
    main()
