"""Issue 17, defect 5: time from SIGINT (and SIGTERM) to exit during a long AO kernel, and what
the chunked AO launches cost.

    python benchmarks/interrupts.py [--mesh BUNNY.obj] [--resolution 256] [--size 512]
        [--delays 4,8,12,16] [--json out.json]

1. Latency: `voxao render MESH --resolution N --size SxS --no-skip` (the full neighbourhood
   sum: the longest AO kernel) is started as a subprocess; after each delay (seconds from
   the start, chosen to fall inside the AO stage) SIGINT is sent and the time until the
   process has exited is measured (wall clock), and until its one-line message appeared
   (the rest is the interpreter's and PoCL's shutdown). One SIGTERM run at the middle delay checks
   that no `.voxao-*` temporary remains. The issue's target: <= 2 s.
2. Overhead: the AO kernel time (OpenCL profiling, summed over the chunks) of the default
   render (far field, resolution 128) and of the --no-skip render at resolution 64, with
   the chunked launches and with one launch (AO_FIRST_CHUNK set above the pixel count),
   side by side in one process; the visibilities must be bit-identical.
"""
import argparse
import json
import os
import pathlib
import signal
import subprocess
import sys
import tempfile
import threading
import time

import numpy as np

HERE = pathlib.Path(__file__).resolve().parent
BUNNY = HERE.parents[1] / 'shared' / 'meshes' / 'stanford-bunny.obj'


def _default_sigint():
    """A shell starts background jobs with SIGINT ignored, and the child would inherit that."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def latency(mesh, resolution, size, delay, sig, folder):
    """Seconds from sending ``sig`` ``delay`` s after the start to the process's exit and to
    its one-line message, its exit status, and the temporaries left in ``folder``."""
    cmd = [sys.executable, '-m', 'voxao_cl.cli', 'render', str(mesh), '--resolution',
           str(resolution), '--size', f'{size}x{size}', '--no-skip', '--out',
           os.path.join(folder, 'x.png'), '--npy', os.path.join(folder, 'x.npy')]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                            preexec_fn=_default_sigint)
    lines = []  # (time, line) of stderr: when the CLI printed 'interrupted'
    reader = threading.Thread(target=lambda: lines.extend(
        (time.perf_counter(), line) for line in proc.stderr), daemon=True)
    reader.start()
    time.sleep(delay)
    if proc.poll() is not None:
        return None, None, proc.returncode, []
    t0 = time.perf_counter()
    proc.send_signal(sig)
    proc.wait()
    dt = time.perf_counter() - t0
    reader.join(5)
    said = next((t - t0 for t, line in lines if b'voxao:' in line and t >= t0), None)
    left = [n for n in os.listdir(folder) if n.startswith('.voxao-')]
    return dt, said, proc.returncode, left


def overhead(mesh):
    import voxao_cl as vx
    from voxao_cl import ao
    rows = []
    for resolution, skip in ((128, True), (64, False)):
        scene = vx.Scene(mesh, resolution=resolution, skip=skip,
                         far_field=2.0 if skip else 0.0)
        cam = scene.default_camera(512, 512)
        scene.render(scene.default_camera(32, 32))  # kernel build
        first = ao.AO_FIRST_CHUNK
        out = {}
        for label, chunk in (('one launch', 1 << 30), ('chunked', first), ('one launch 2', 1 << 30),
                             ('chunked 2', first)):
            ao.AO_FIRST_CHUNK = chunk
            res = scene.render(cam)
            out[label] = res
        ao.AO_FIRST_CHUNK = first
        same = np.array_equal(out['one launch'].visibility, out['chunked'].visibility,
                              equal_nan=True)
        one = min(out['one launch'].stats['ao_ms'], out['one launch 2'].stats['ao_ms'])
        chunked = min(out['chunked'].stats['ao_ms'], out['chunked 2'].stats['ao_ms'])
        rows.append({'resolution': resolution, 'skip': skip, 'one_launch_ms': one,
                     'chunked_ms': chunked, 'launches': out['chunked'].stats['ao_launches'],
                     'ratio': chunked / one, 'identical': bool(same)})
    return rows


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--mesh', default=str(BUNNY))
    ap.add_argument('--resolution', type=int, default=256)
    ap.add_argument('--size', type=int, default=512)
    ap.add_argument('--delays', default='4,8,12,16')
    ap.add_argument('--json')
    ap.add_argument('--no-overhead', action='store_true')
    args = ap.parse_args()
    delays = [float(d) for d in args.delays.split(',')]
    report = {'latency': [], 'overhead': []}
    with tempfile.TemporaryDirectory() as folder:
        runs = [(d, signal.SIGINT) for d in delays] + [(delays[len(delays) // 2],
                                                          signal.SIGTERM)]
        for delay, sig in runs:
            dt, said, rc, left = latency(args.mesh, args.resolution, args.size, delay, sig,
                                         folder)
            row = {'signal': sig.name, 'delay_s': delay, 'exit_s': dt, 'message_s': said,
                   'status': rc, 'temporaries_left': left}
            report['latency'].append(row)
            print(json.dumps(row), flush=True)
    if not args.no_overhead:
        import voxao_cl as vx
        for row in overhead(vx.load_mesh(args.mesh)):
            report['overhead'].append(row)
            print(json.dumps(row), flush=True)
    times = [r['exit_s'] for r in report['latency'] if r['exit_s'] is not None]
    if times:
        print(f'SIGINT/SIGTERM to exit: max {max(times):.2f} s, median '
              f'{float(np.median(times)):.2f} s over {len(times)} runs (target <= 2 s)')
    if args.json:
        pathlib.Path(args.json).write_text(json.dumps(report, indent=1))


if __name__ == '__main__':
    main()
