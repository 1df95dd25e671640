"""The benchmark harness: a tiny sweep end to end, its outputs, the CLI, the analysis helpers.
(The real sweep is benchmarks/run_all.py, not part of the suite.)"""
import csv
import json
import math

import numpy as np
import pytest

from voxao_cl.analysis import equal_error_time, pareto_front
from voxao_cl.bench_report import CSV_FIRST, write_outputs
from voxao_cl.errors import VoxaoError
from voxao_cl.sweep import VOXEL_METHODS, parse_methods, run_sweep
from voxao_cl.cli import main

TINY = dict(views=1, resolutions=[32], size=(48, 48), repeats=1, ref_samples=64, ref_se=None)
METHODS = ['binned', 'formfactor', 'binned-exact', 'ssao=8', 'gtao=2x4', 'raytrace=4,16',
           'objectspace']


@pytest.fixture(scope='module')
def sweep(tmp_path_factory, runtime):
    tmp = tmp_path_factory.mktemp('bench')
    lines = []
    rows = run_sweep(None, methods=METHODS, cache_dir=str(tmp / 'cache'),
                           device=runtime, log=lambda *a, **k: lines.append(a[0]), **TINY)
    return rows, tmp, lines


def test_tiny_sweep_rows(sweep):
    rows, tmp, lines = sweep
    methods = [r['method'] for r in rows]
    assert methods.count('raytrace') == 2 and methods.count('objectspace') == 1
    assert len(rows) == 8 and len(lines) >= 8 and '[8/8]' in lines[-1]
    for r in rows:
        assert r['device'] and r['mesh'] == 'demo' and r['time_ms'] > 0
        assert r['mem_bytes_est'] > 0
        if r['method'] != 'objectspace':
            assert 0 <= r['rmse'] < 0.5 and np.isfinite(r['bias']) and r['pixels'] > 0
    vox = [r for r in rows if r['method'] in VOXEL_METHODS]
    for r in vox:
        for key in ('voxelize_ms', 'normals_ms', 'bvh_ms', 'gbuffer_ms', 'unproject_ms',
                    'ao_ms', 'host_ms', 'voxel_lookups', 'mlookups_per_s'):
            assert np.isfinite(r[key]), key
        assert r['voxel_lookups'] > 0 and r['resolution'] == 32
    os_row = rows[methods.index('objectspace')]
    assert os_row['points'] > 0 and os_row['cost_ratio'] > 0
    # the exact variant computes the same sum as the far-field one within its tolerance
    b, e = (next(r for r in vox if r['method'] == m) for m in ('binned', 'binned-exact'))
    assert abs(b['rmse'] - e['rmse']) < 0.05


def test_reference_is_cached(sweep, runtime):
    rows, tmp, _ = sweep
    cached = list((tmp / 'cache').glob('*.npz'))
    assert len(cached) == 1
    again = run_sweep(None, methods=['ssao=8'], cache_dir=str(tmp / 'cache'),
                            device=runtime, log=None, **TINY)
    assert again[0]['ref_cached'] is True and len(list((tmp / 'cache').glob('*.npz'))) == 1
    assert again[0]['ref_samples'] == 64


def test_outputs(sweep):
    rows, tmp, _ = sweep
    out = tmp / 'out'
    paths = write_outputs(rows, str(out))
    for name in ('results.json', 'results.csv', 'results.md', 'bench_pareto.png',
                 'bench_scaling.png'):
        assert (out / name).stat().st_size > 0, name
    data = json.loads((out / 'results.json').read_text())
    assert len(data['rows']) == len(rows) and data['summary']['front']
    with open(paths['csv']) as fh:
        table = list(csv.DictReader(fh))
    assert len(table) == len(rows)
    assert list(table[0])[:len(CSV_FIRST)] == CSV_FIRST
    md = (out / 'results.md').read_text()
    assert '| method | config | time ms | RMSE | bias | SSIM | Mlookups/s |' in md
    assert 'Object space' in md and 'Per-stage' in md
    import imageio.v3 as iio
    img = iio.imread(out / 'bench_pareto.png')
    assert img.ndim == 3 and img.shape[0] > 100 and img.shape[1] > 100


def test_cli_bench(tmp_path, capsys):
    out = tmp_path / 'b'
    assert main(['bench', '--quick', '--size', '40x40', '--resolutions', '32', '--methods',
                 'binned', 'ssao=8', 'raytrace=4,8', '--out', str(out), '--no-figures']) == 0
    text = capsys.readouterr().out
    assert '4 configurations' in text and 'results.csv' in text
    assert (out / 'results.md').exists() and (out / 'refcache').is_dir()
    assert not (out / 'bench_pareto.png').exists()


def test_cli_bench_rejects_unknown_method(tmp_path, capsys):
    assert main(['bench', '--methods', 'nope', '--out', str(tmp_path)]) == 2
    assert 'unknown bench method' in capsys.readouterr().err


def test_parse_methods():
    m = parse_methods(['binned,ssao', 'gtao=2x4,8x16', 'binned-full=64'])
    assert m == {'binned': None, 'ssao': None, 'gtao': ['2x4', '8x16'], 'binned-full': [64]}
    with pytest.raises(VoxaoError):
        parse_methods(['gtao=4'])


def test_pareto_front_and_equal_error_time():
    pts = [dict(time_ms=1, error=0.1), dict(time_ms=2, error=0.2), dict(time_ms=3, error=0.05),
           dict(time_ms=4, error=0.05)]
    assert [p['time_ms'] for p in pareto_front(pts)] == [1, 3]
    # Monte Carlo: time ~ spp, error ~ spp^-1/2 -> exact in log-log
    curve = [dict(params=str(s), config=f'{s} spp', time_ms=2.0 * s, error=0.4 / math.sqrt(s))
             for s in (4, 16, 64)]
    t, extra = equal_error_time(curve, 0.4 / math.sqrt(32))
    assert not extra and t == pytest.approx(64.0)
    t, extra = equal_error_time(curve, 0.4 / math.sqrt(256))
    assert extra and t == pytest.approx(512.0)
