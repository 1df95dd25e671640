"""The estimator registry (voxao_cl.estimators): every method reached by name from Scene, the
CLI and the bench; the screen-space methods through the registry give the images of calling
them directly on the same G-buffer."""
import os

import numpy as np
import pytest

from voxao_cl import VoxaoError, estimators
from voxao_cl.baselines import GTAO, SSAO
from voxao_cl.cli import main
from voxao_cl.gbuffer import gbuffer_from_depth, render_gbuffer
from voxao_cl.scene import Scene
from voxao_cl.shapes import demo_scene

SIZE = 64
DIRECT = {'gtao': GTAO, 'ssao': SSAO}


@pytest.fixture(scope='module')
def demo(runtime):
    return Scene(demo_scene(), resolution=48, device=runtime, method='binned')


def test_registry_entries_resolve():
    assert estimators.names()[:5] == ('hybrid', 'binned', 'formfactor', 'ssao', 'gtao')
    assert estimators.DEFAULT_METHOD == estimators.names()[0]
    assert set(estimators.names(estimators.VOXEL)) == {'hybrid', 'binned', 'formfactor'}
    assert set(estimators.names(estimators.SCREEN)) == {'ssao', 'gtao'}
    for name in estimators.names():
        cls = estimators.get(name).resolve()
        assert callable(getattr(cls, 'for_scene')), name
    with pytest.raises(VoxaoError, match='unknown method .*hybrid, binned, formfactor, ssao'):
        estimators.get('nope')


@pytest.mark.parametrize('name', ['gtao', 'ssao'])
def test_cli_render_screen_method_equals_direct_call(name, runtime, tmp_path, capsys):
    out = tmp_path / f'{name}.npy'
    device = os.environ.get('VOXAO_TEST_DEVICE')
    argv = ['render', '--method', name, '--size', f'{SIZE}x{SIZE}', '--resolution', '32',
            '--no-png', '--npy', str(out), '--json', str(tmp_path / 's.json')]
    assert main(argv + (['--device', device] if device else [])) == 0
    assert f'method {name} (screen space)' in capsys.readouterr().out
    mesh = demo_scene()
    scene_cam = Scene(mesh, resolution=32, device=runtime).default_camera(SIZE, SIZE)
    gb = render_gbuffer(mesh, scene_cam, runtime=runtime)
    want = DIRECT[name](runtime=runtime).run(gb, 0.1 * mesh.diagonal).visibility
    got = np.load(out)
    assert np.isfinite(want).sum() > 1000
    np.testing.assert_array_equal(got, want)


@pytest.mark.parametrize('name', ['gtao', 'ssao'])
def test_scene_screen_methods_on_render_and_depth(name, demo, runtime):
    cam = demo.default_camera(SIZE, SIZE)
    gb = render_gbuffer(demo.bvh, cam, runtime=runtime)
    direct = DIRECT[name](runtime=runtime)
    est = demo.with_settings(method=name)
    res = demo.render(cam, est)
    np.testing.assert_array_equal(res.visibility, direct.run(gb, demo.radius).visibility)
    assert res.stats['method'] == name and res.stats['pixels_shaded'] == gb.mask.sum()
    # a user depth buffer: the G-buffer made from it by gbuffer_from_depth
    from_depth = demo.shade_depth(cam, gb.depth, 'window', gb.near, gb.far, estimator=est)
    gb_depth = gbuffer_from_depth(cam, gb.depth.astype(np.float32), 'window', gb.near, gb.far)
    np.testing.assert_array_equal(from_depth.visibility,
                                  direct.run(gb_depth, demo.radius).visibility)


def test_scene_method_argument_reaches_screen_space(runtime):
    scene = Scene(demo_scene(), resolution=32, device=runtime, method='gtao')
    assert scene.settings.method == 'gtao'
    res = scene.render(scene.default_camera(32, 32))
    assert res.stats['method'] == 'gtao' and 'slices' in res.stats


class _Flat:
    """A stand-in method for the registry test: visibility 0.5 on the G-buffer's
    foreground."""

    def __init__(self, settings, volume):
        self.settings, self.volume = settings, volume

    @classmethod
    def for_scene(cls, inputs, settings):
        return cls(settings, inputs.volume)

    def shade(self, frame):
        mask = frame.gbuffer.mask
        return np.where(mask, 0.5, np.nan).astype(np.float32), {
            'pixels_shaded': int(mask.sum()), 'ao_ms': 0.0}


def test_one_registry_line_adds_a_method(runtime, monkeypatch):
    """What docs/architecture.md promises: a class plus one registry entry, and Scene (and
    with it the CLI and the bench, which read the same registry) reach the method."""
    monkeypatch.setitem(estimators.REGISTRY, 'flat',
                        estimators.Method('flat', estimators.SCREEN, _Flat, 'constant 0.5'))
    scene = Scene(demo_scene(), resolution=32, device=runtime, method='flat')
    res = scene.render(scene.default_camera(32, 32))
    fg = np.isfinite(res.visibility)
    assert fg.any() and np.all(res.visibility[fg] == 0.5)
    assert res.stats['method'] == 'flat'
    assert 'flat' in estimators.names(estimators.SCREEN)
