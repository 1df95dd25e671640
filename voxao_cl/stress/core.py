"""The stress suite's registry and report: :class:`Row`, the :func:`case` decorator, running a
case and printing its rows."""
from __future__ import annotations

import re
import time
from dataclasses import dataclass

import numpy as np

from ..errors import VoxaoError


@dataclass
class Row:
    """One measured line of the report: ``ok`` is ``error <= bound`` unless a case says
    otherwise (e.g. a format limit)."""

    case: str
    error: float
    bound: float
    ok: bool
    seconds: float = 0.0
    note: str = ''


def row(case, error, bound, note='', ok=None) -> Row:
    error = float(error)
    return Row(case, error, float(bound), bool(error <= bound) if ok is None else bool(ok),
               note=note)


def skipped_row(case, why) -> Row:
    """A row for a check that could not run here (e.g. a mesh folder not given): it passes,
    and its note starts with 'skipped:'."""
    return Row(case, 0.0, 0.0, True, note=f'skipped: {why}')


# name -> (function, heavy); a case is ``fn(runtime=None, full=False, mesh_dir=None) -> [Row]``
CASES = {}


def case(name, heavy=False):
    def register(fn):
        CASES[name] = (fn, heavy)
        return fn
    return register


def expect_error(name, fn, pattern) -> Row:
    """A row that passes when ``fn`` raises a VoxaoError whose message matches ``pattern``
    (regular expression) on one line, and fails on success or on any other exception."""
    t0 = time.perf_counter()
    try:
        fn()
    except VoxaoError as exc:
        msg = str(exc)
        ok = re.search(pattern, msg) is not None and '\n' not in msg
        return row(name, 0 if ok else 1, 0, msg[:90])
    except Exception as exc:  # noqa: BLE001 - any other exception is the failure reported
        return row(name, 1, 0, f'{type(exc).__name__}: {str(exc)[:80]}')
    return row(name, 1, 0, f'no error after {time.perf_counter() - t0:.1f} s')


def run_case(name, runtime=None, full=False, mesh_dir=None):
    """Rows of one case, each timed; an exception becomes one failed row. ``mesh_dir`` is the
    folder of the shared test meshes (None: the cases that need them report skipped rows)."""
    fn, _ = CASES[name]
    t0 = time.perf_counter()
    try:
        rows = fn(runtime, full, mesh_dir=mesh_dir)
    except Exception as exc:  # noqa: BLE001 - a crash is the failure to report
        text = str(exc).strip().splitlines()
        rows = [Row(f'{name}/crashed', np.inf, 0.0, False,
                    note=f'{type(exc).__name__}: {text[0] if text else ""}'[:120])]
    per = (time.perf_counter() - t0) / max(len(rows), 1)
    for r in rows:
        r.seconds = per
    return rows


def format_table(rows) -> str:
    width = max([len(r.case) for r in rows] + [4])
    lines = [f'{"case":<{width}}  {"error":>10}  {"bound":>10}  {"":4}  {"time s":>6}  note']
    for r in rows:
        lines.append(f'{r.case:<{width}}  {r.error:>10.3g}  {r.bound:>10.3g}  '
                     f'{"pass" if r.ok else "FAIL":4}  {r.seconds:>6.2f}  {r.note}')
    return '\n'.join(lines)
