"""The report toolkit (voxao_cl.report) and the generated blocks the benchmark scripts fill in
their docs: a doc that lost a block would make the script fail after its whole run."""
import pathlib
import re
import sys

import numpy as np
import pytest

from voxao_cl.errors import VoxaoError
from voxao_cl.report import fill_sections, fmt, table, write_csv

ROOT = pathlib.Path(__file__).resolve().parents[1]


def test_table_and_fmt():
    lines = table(['a', 'b'], [[1, fmt(float('nan'), '.2f')], ['x', fmt(np.float32(0.5), '.2f')]])
    assert lines == ['| a | b |', '|---|---|', '| 1 | - |', '| x | 0.50 |']
    with pytest.raises(ValueError):
        table(['a', 'b'], [[1]])


def test_fill_sections_keeps_the_prose():
    doc = ('# Title\n\nprose A\n\n<!-- generated: t -->\nold\n<!-- /generated: t -->\n\n'
           'prose B\n')
    out = fill_sections(doc, {'t': ['| x |', '|---|']})
    assert out == ('# Title\n\nprose A\n\n<!-- generated: t -->\n| x |\n|---|\n'
                   '<!-- /generated: t -->\n\nprose B\n')
    assert fill_sections(out, {'t': ['| x |', '|---|']}) == out  # idempotent
    with pytest.raises(VoxaoError, match='no block'):
        fill_sections(doc, {'missing': 'x'})


def test_write_csv_leaves_nan_empty(tmp_path):
    path = write_csv(tmp_path / 'r.csv', [dict(b=1.0, a=float('nan')), dict(a=2)], first=['b'])
    assert pathlib.Path(path).read_text().splitlines() == ['b,a', '1.0,', ',2']


def _blocks(doc):
    return set(re.findall(r'<!-- generated: (\S+) -->', (ROOT / 'docs' / doc).read_text()))


def test_docs_hold_the_blocks_their_scripts_fill():
    sys.path.insert(0, str(ROOT / 'benchmarks'))
    try:
        import skipping_report
    finally:
        sys.path.remove(str(ROOT / 'benchmarks'))
    assert set(skipping_report.SECTIONS) <= _blocks('skipping.md')
    assert {'regenerate', 'setup', 'result', 'tables', 'embree'} <= _blocks('benchmarks.md')


def test_write_results_writes_the_json_and_markdown_pair(tmp_path):
    import json
    from voxao_cl.report import write_results
    paths = write_results(tmp_path / 'out', 'bench', {'x': float('nan'), 'n': 2}, '| a |\n')
    assert paths == (str(tmp_path / 'out' / 'bench.json'), str(tmp_path / 'out' / 'bench.md'))
    assert json.loads((tmp_path / 'out' / 'bench.json').read_text()) == {'x': None, 'n': 2}
    assert (tmp_path / 'out' / 'bench.md').read_text() == '| a |\n'
