"""`voxao stress`: try to break every stage, and report what each case measured.

Every case is a function ``case(runtime, full, mesh_dir=None) -> [Row]`` registered in
:data:`CASES`, one module per case family (``scale``, ``depth``, ``tiny``, ``accumulation``,
``grids``, ``radii``, ``cameras``, ``meshes``, ``variants``, ``bad_input``); the command
prints their rows (case, measured error, bound, pass/fail, time) and the tests in
``tests/stress/`` call the very same functions, so the two never diverge. The cases use the
public API only and patch nothing; the faults that need patching (no OpenCL platform, a
broken kernel, a failing disk, a device with little local memory) and the CLI's damaged input
files are tests in ``tests/stress/``.

Default sizes are small (the whole suite runs in a couple of minutes on two CPU cores);
``--full`` runs the sizes the issue names (one million triangles, larger grids and
neighbourhoods). Cases that need the shared test meshes read them from ``--mesh-dir`` (or
the ``VOXAO_MESH_DIR`` environment variable) and report a skipped row without one.

Invariants checked on every rendered frame: foreground finite and in [0, 1], background NaN
(foreground = what the primary rays hit), no exception. A case that raises becomes a failed
row carrying the exception's first line.

Errors are absolute unless the row says otherwise: AO rows in visibility units, depth rows in
voxels (world-space position error / voxel size), accumulation rows relative to the sum.
"""
from __future__ import annotations

import os
import time

import numpy as np

from ..errors import VoxaoError
from .core import CASES, Row, case, expect_error, format_table, row, run_case, skipped_row
from .checks import frame_violations
# the case families, in report order (importing a module registers its cases)
from . import scale, depth, tiny, accumulation, grids, radii, cameras, meshes  # noqa: F401,E402
from . import variants, bad_input  # noqa: F401,E402

__all__ = ['CASES', 'Row', 'case', 'expect_error', 'format_table', 'frame_violations', 'row',
           'run_case', 'skipped_row', 'mesh_dir_from', 'add_arguments', 'run']

HELP = ('numerical stress suite: scale, depth precision, tiny distances, accumulation, extreme '
        'grids/radii/cameras/meshes, variant agreement, bad input')
MESH_DIR_ENV = 'VOXAO_MESH_DIR'


def mesh_dir_from(option=None):
    """The folder of the shared test meshes: ``option`` (--mesh-dir), else $VOXAO_MESH_DIR,
    else None (the cases that need it report skipped rows). A folder that does not exist is
    an error."""
    folder, source = (option, '--mesh-dir') if option else (os.environ.get(MESH_DIR_ENV),
                                                            MESH_DIR_ENV)
    if not folder:
        return None
    if not os.path.isdir(folder):
        raise VoxaoError(f'{source} {folder!r} is not a folder; give the folder holding the '
                         'test meshes (e.g. stanford-bunny.obj)')
    return folder


def add_arguments(parser):
    parser.add_argument('--full', action='store_true',
                        help='full sizes (a million triangles, 2048 grids, larger '
                        'neighbourhoods); minutes on a CPU')
    parser.add_argument('--case', action='append', choices=sorted(CASES), metavar='NAME',
                        help=f'run only this case (repeatable): {", ".join(CASES)}')
    parser.add_argument('--device', help='OpenCL device (as for render)')
    parser.add_argument('--json', help='also write the rows as JSON')
    parser.add_argument('--mesh-dir', metavar='DIR',
                        help='folder of the test meshes (stanford-bunny.obj, ...) for the '
                        f'mesh cases; default ${MESH_DIR_ENV}; without one those rows are '
                        'skipped')


def write_json(path, rows):
    """The rows as a JSON list (non-finite errors as null), written atomically."""
    import json
    from ..files import atomic_path
    with atomic_path(path, '.json') as tmp:
        with open(tmp, 'w') as fh:
            json.dump([dict(case=r.case, error=None if not np.isfinite(r.error) else r.error,
                            bound=r.bound, ok=r.ok, seconds=r.seconds, note=r.note)
                       for r in rows], fh, indent=1)


def run(args) -> int:
    from ..runtime import get_runtime
    mesh_dir = mesh_dir_from(getattr(args, 'mesh_dir', None))
    rt = get_runtime(args.device)
    names = args.case or list(CASES)
    t0 = time.perf_counter()
    all_rows = []
    print(f'voxao stress on {rt.name} ({"full" if args.full else "default"} sizes)')
    for name in names:
        rows = run_case(name, rt, args.full, mesh_dir=mesh_dir)
        all_rows += rows
        print(format_table(rows), flush=True)
    failed = [r for r in all_rows if not r.ok]
    print(f'{len(all_rows) - len(failed)}/{len(all_rows)} rows pass in '
          f'{time.perf_counter() - t0:.0f} s' + (f'; FAILED: {", ".join(r.case for r in failed)}'
                                                  if failed else ''))
    if args.json:
        write_json(args.json, all_rows)
    return 1 if failed else 0
