"""docs/examples run, and a real renderer's depth buffer shades like voxao's own G-buffer
(issue 14's targets: masks agree on >= 99.9% of pixels, AO RMSE <= 0.005; the full 512x512
bunny figure is benchmarks/renderer_depth.py)."""
import pathlib
import sys

import numpy as np
import pytest

from conftest import shared_mesh

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / 'docs' / 'examples'))
sys.path.insert(0, str(ROOT / 'benchmarks'))


def test_trimesh_example(tmp_path, runtime):
    import trimesh_depth
    result, scene, camera = trimesh_depth.main(['--size', '64x48', '--resolution', '48',
                                                '--out', str(tmp_path / 'a.png')])
    assert (tmp_path / 'a.png').exists()
    ref = scene.render(camera).visibility
    fg = np.isfinite(ref)
    assert fg.sum() > 500
    assert (np.isfinite(result.visibility) == fg).mean() >= 0.999
    both = fg & np.isfinite(result.visibility)
    assert np.sqrt(np.mean((result.visibility[both] - ref[both]) ** 2)) <= 0.005


def test_pyvista_example(tmp_path, runtime):
    pytest.importorskip('pyvista')
    import pyvista_depth
    result = pyvista_depth.main(['--size', '64', '--resolution', '32',
                                 '--out', str(tmp_path / 'b.png')])
    assert (tmp_path / 'b.png').exists() and result.mask.sum() > 500


def test_pyvista_bunny_depth_matches_the_gbuffer(runtime):
    """The benchmark at 160x160: PyVista's depth through Scene.shade_depth and `voxao render
    --depth` against Scene.render."""
    pytest.importorskip('pyvista')
    import renderer_depth
    res = renderer_depth.run(shared_mesh('stanford-bunny.obj'), size=160, resolution=64)
    assert res['depth_mask_agreement'] >= 0.999
    for name, row in res['rows'].items():
        assert row['mask_agreement'] >= 0.999, name
        if 'derived' not in name:
            assert row['rmse'] <= 0.005, (name, row)
