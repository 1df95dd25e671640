"""The report and plot toolkit of ``voxao bench`` and every script in ``benchmarks/``.

Markdown: :func:`fmt` (a number or '-'), :func:`table` (a pipe table), :func:`verdict`
(a target met or not), :func:`fill_sections` (generated blocks inside a hand-written doc),
:func:`write_text`. Data: :func:`write_json` and :func:`write_csv` (NaN written as null /
empty); :func:`write_results` (a benchmark's JSON and Markdown side by side). Figures: :func:`figures_available`, :func:`pyplot` (matplotlib, headless),
:func:`subplots`, :func:`save_figure`. Files are written through
:func:`voxao_cl.files.atomic_path`: a run that fails leaves the previous file whole.
"""
from __future__ import annotations

import csv
import os
import re

import numpy as np

from .errors import VoxaoError
from .files import atomic_path, jsonable, write_json  # noqa: F401 - part of the toolkit

FIGURES_HINT = 'install matplotlib (`pip install ".[plot]"`) to get them'


# -- Markdown ----------------------------------------------------------------------------------
def fmt(value, spec='') -> str:
    """``format(value, spec)``, or '-' for None and NaN / infinite numbers."""
    if value is None or (isinstance(value, (float, np.floating)) and not np.isfinite(value)):
        return '-'
    return format(value, spec)


def table(header, rows) -> list:
    """A Markdown pipe table as a list of lines: ``header`` (column titles), ``rows`` (lists
    of cells, already formatted, or anything ``str`` takes)."""
    header = list(header)
    lines = ['| ' + ' | '.join(header) + ' |', '|' + '---|' * len(header)]
    for row in rows:
        cells = [str(c) for c in row]
        if len(cells) != len(header):
            raise ValueError(f'table row has {len(cells)} cells, the header {len(header)}')
        lines.append('| ' + ' | '.join(cells) + ' |')
    return lines


def verdict(ok, met='**met**', missed='**not met**') -> str:
    """How a report says whether a target was reached."""
    return met if ok else missed


def _marker(name, end=False):
    return f"<!-- {'/' if end else ''}generated: {name} -->"


def fill_sections(text, sections) -> str:
    """Replace the body of each ``<!-- generated: NAME -->`` ... ``<!-- /generated: NAME -->``
    block of ``text`` with ``sections[NAME]`` (a string or a list of lines); the prose around
    the blocks, written by hand in the doc, is kept as it is. A name without its block is an
    error (the doc and the script have drifted apart)."""
    for name, body in sections.items():
        body = '\n'.join(body) if isinstance(body, (list, tuple)) else str(body)
        pattern = re.compile(re.escape(_marker(name)) + r'\n.*?' + re.escape(_marker(name, True)),
                             re.S)
        if not pattern.search(text):
            raise VoxaoError(f'the document has no block {_marker(name)} ... '
                             f'{_marker(name, True)}; add one where the {name!r} output goes')
        text = pattern.sub(lambda _: f'{_marker(name)}\n{body.rstrip()}\n{_marker(name, True)}',
                           text)
    return text


def write_text(path, text) -> str:
    """Write ``text`` (one trailing newline) to ``path``, creating its folder; returns path."""
    folder = os.path.dirname(os.fspath(path))
    if folder:
        os.makedirs(folder, exist_ok=True)
    with atomic_path(path, os.path.splitext(os.fspath(path))[1]) as tmp:
        with open(tmp, 'w') as fh:
            fh.write(text.rstrip('\n') + '\n')
    return os.fspath(path)


def write_results(folder, name, data, markdown) -> tuple:
    """A benchmark's results: ``folder/name.json`` (``data``) and ``folder/name.md``
    (``markdown``), the folder created; returns the two paths."""
    os.makedirs(folder, exist_ok=True)
    json_path = os.path.join(folder, f'{name}.json')
    write_json(json_path, data)
    return json_path, write_text(os.path.join(folder, f'{name}.md'), markdown)


def write_csv(path, rows, first=()) -> str:
    """One CSV row per dict of ``rows``: the columns ``first`` in order, then every other key
    sorted; None and NaN become empty cells. Returns path."""
    first = list(first)
    cols = first + sorted({k for r in rows for k in r} - set(first))
    with atomic_path(path, '.csv') as tmp:
        with open(tmp, 'w', newline='') as fh:
            w = csv.DictWriter(fh, cols)
            w.writeheader()
            for r in rows:
                w.writerow({k: ('' if jsonable(r.get(k)) is None else r.get(k)) for k in cols})
    return os.fspath(path)


# -- figures -----------------------------------------------------------------------------------
def figures_available() -> bool:
    """Is matplotlib importable (the figures need it; the tables do not)?"""
    try:
        import matplotlib  # noqa: F401
    except ImportError:
        return False
    return True


def pyplot():
    """matplotlib.pyplot on the headless Agg backend (raises ImportError without it)."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    return plt


def subplots(rows=1, cols=1, panel=(5.0, 4.0), **kwargs):
    """(figure, axes) with ``rows`` x ``cols`` panels of ``panel`` inches each; axes as
    matplotlib gives them (pass ``squeeze=False`` for a 2-D array)."""
    return pyplot().subplots(rows, cols, figsize=(panel[0] * cols, panel[1] * rows), **kwargs)


def save_figure(fig, path, dpi=None) -> str:
    """Lay out, write (PNG by the extension) and close ``fig``; creates the folder."""
    folder = os.path.dirname(os.fspath(path))
    if folder:
        os.makedirs(folder, exist_ok=True)
    fig.tight_layout()
    kwargs = {} if dpi is None else {'dpi': dpi}
    fig.savefig(path, **kwargs)
    pyplot().close(fig)
    return os.fspath(path)
