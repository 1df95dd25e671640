"""Per-frame results (voxao_cl.results): FrameStats is a typed, documented dataclass that
reads and writes as the former stats dicts did, and the render JSON is generated from it."""
import dataclasses
import json
import os

import numpy as np
import pytest

from voxao_cl import AOResult, FrameStats
from voxao_cl.cli import main
from voxao_cl.scene import Scene
from voxao_cl.shapes import demo_scene


def test_every_field_is_documented():
    doc = FrameStats.__doc__
    for name in FrameStats.field_names() + ('setup', 'extra'):
        assert f'``{name}``' in doc, name


def test_mapping_behaviour():
    s = FrameStats.from_dict({'ao_ms': 2.0, 'samples': 16, 'pixels_shaded': 3},
                             setup={'device': 'cpu'})
    assert s.ao_ms == 2.0 and s['ao_ms'] == 2.0 and s.extra == {'samples': 16}
    assert s['device'] == 'cpu' and s.setup == {'device': 'cpu'}
    assert list(s) == ['pixels_shaded', 'ao_ms', 'device', 'samples']  # fields, setup, extra
    assert s == {'pixels_shaded': 3, 'ao_ms': 2.0, 'device': 'cpu', 'samples': 16}
    assert 'warning' not in s and s.get('warning') is None
    with pytest.raises(KeyError):
        s['voxel_lookups']
    s['warning'] = 'w'
    s.update(wall_ms=1.5)
    assert s.warning == 'w' and s.extra['wall_ms'] == 1.5
    assert s.setdefault('voxel_lookups', 0) == 0 and s.voxel_lookups == 0
    del s['warning'], s['wall_ms']
    assert 'warning' not in s and 'wall_ms' not in s
    assert FrameStats.from_dict(s.as_dict(), setup=s.setup) == s
    assert isinstance(AOResult(np.zeros((2, 2), np.float32), None, {'ao_ms': 1.0}).stats,
                      FrameStats)


@pytest.mark.parametrize('method', ['hybrid', 'binned', 'gtao'])
def test_render_stats_are_typed(method, runtime):
    # N = 64: R is 9.5 voxels, beyond the hybrid's near rays of 8 voxels (at N = 32, 4.7
    # voxels, they cover R and no voxel is read); the demo's few triangles would otherwise
    # take the whole radius by default (constants.HYBRID_WHOLE_RADIUS_TRIS), and far_mesh_vox 0
    # asks the voxels beyond the rays
    reach = dict(near_radius_vox=8.0, far_mesh_vox=0) if method == 'hybrid' else {}
    scene = Scene(demo_scene(), resolution=64, device=runtime, method=method, **reach)
    s = scene.render(scene.default_camera(40, 32)).stats
    assert isinstance(s, FrameStats) and s.method == method
    assert isinstance(s.pixels_shaded, int) and s.pixels_shaded > 0
    assert s.pixels_shaded == s['pixels_shaded']
    for name in ('ao_ms', 'gbuffer_ms', 'frame_wall_ms', 'radius_world'):
        assert isinstance(getattr(s, name), float), name
    assert s.setup == scene.setup_stats and s['grid_dims'] == scene.setup_stats['grid_dims']
    if method != 'gtao':
        assert isinstance(s.voxel_lookups, int) and s.voxel_lookups > 0
        assert s.schedule == 'item' and not s.extra
    else:
        assert s.voxel_lookups is None and s.extra['slices'] == 4
    if method == 'hybrid':
        assert s.near_ms > 0 and s.near_rays > 0


def test_render_json_is_the_frame_stats(runtime, tmp_path):
    out = tmp_path / 's.json'
    device = os.environ.get('VOXAO_TEST_DEVICE')
    argv = ['render', '--method', 'binned', '--size', '40x32', '--resolution', '32',
            '--no-png', '--json', str(out)]
    assert main(argv + (['--device', device] if device else [])) == 0
    data = json.loads(out.read_text())
    scene = Scene(demo_scene(), resolution=32, device=runtime, method='binned')
    want = scene.render(scene.default_camera(40, 32)).stats.as_dict()
    assert list(data) == list(want)
    for key in ('pixels_shaded', 'voxel_lookups', 'far_terms', 'method', 'grid_dims',
                'radius_world'):
        assert data[key] == want[key], key
    fields = [f.name for f in dataclasses.fields(FrameStats)]
    assert list(data)[:4] == [k for k in fields if k in data][:4]  # fields come first
