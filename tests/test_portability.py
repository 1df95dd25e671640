"""Portability: host-spliced headers (paths with spaces), device-limit-aware local sizes,
local memory per build, and the device choice (real GPUs first, simulators only by name)."""
import importlib.resources
import shutil
from types import SimpleNamespace

import numpy as np
import pytest

from voxao_cl import VoxaoError


def _kernel_folder_copy(tmp_path):
    """The packaged cl/ folder copied under a path holding spaces."""
    dest = tmp_path / 'My Projects' / 'kernel folder'
    dest.mkdir(parents=True)
    with importlib.resources.as_file(importlib.resources.files('voxao_cl.cl')) as src:
        for f in src.iterdir():
            if f.suffix in ('.cl', '.h'):
                shutil.copy(f, dest / f.name)
    return dest


# -- header splicing --------------------------------------------------------------------------
def test_kernels_build_from_a_folder_whose_path_has_spaces(runtime, tmp_path):
    from voxao_cl.runtime import spliced_source
    folder = _kernel_folder_copy(tmp_path)
    for name in ('ao.cl', 'trace.cl', 'reference.cl'):  # common.h, and bvh.h + common.h
        source = spliced_source(name, folder=folder)
        assert '#include' not in source.replace('#include "ao.cl"', '')
        prg = runtime.build(source, name)
        assert prg.all_kernels()
    # the same text as the installed package's: spliced from the copy, not from the package
    assert spliced_source('ao.cl', folder=folder) == spliced_source('ao.cl')


def test_each_header_is_spliced_once_and_changes_the_source(tmp_path):
    from voxao_cl.runtime import spliced_source
    folder = _kernel_folder_copy(tmp_path)
    (folder / 'twice.cl').write_text('#include "common.h"\n#include "bvh.h"\n'
                                     '#include "common.h"\nint one;\n')
    text = spliced_source('twice.cl', folder=folder)
    assert text.count('#define VOXAO_COMMON_H') == 1 and text.count('#define VOXAO_BVH_H') == 1
    # line numbers resume after each header: the repeated include keeps its own line 3
    assert text.endswith('#line 3 "twice.cl"\n/* common.h already spliced */\nint one;\n')
    before = spliced_source('unproject.cl', folder=folder)
    with open(folder / 'common.h', 'a') as fh:
        fh.write('/* edited */\n')
    assert spliced_source('unproject.cl', folder=folder) != before  # pyopencl's cache key moves


def test_build_errors_name_the_header_and_its_line(runtime, tmp_path):
    from voxao_cl.runtime import spliced_source
    folder = _kernel_folder_copy(tmp_path)
    lines = (folder / 'common.h').read_text().split('\n')
    at = next(i for i, line in enumerate(lines) if line.startswith('#define VOXAO_COMMON_H'))
    lines.insert(at + 1, 'int broken_here = undefined_identifier_x;')
    (folder / 'common.h').write_text('\n'.join(lines))
    with pytest.raises(VoxaoError, match='undefined_identifier_x') as info:
        runtime.build(spliced_source('unproject.cl', folder=folder), 'unproject.cl')
    assert f'common.h:{at + 2}' in str(info.value)  # 1-based line of the inserted error


# -- work-group sizes ---------------------------------------------------------------------------
@pytest.fixture(scope='module')
def capped(runtime):
    """A second runtime on the same device acting as one whose work-group limit is 8."""
    from voxao_cl.runtime import Runtime
    return Runtime(runtime.device, max_work_group_size=8)


def test_local_sizes_respect_the_cap_and_axis_limits(runtime, capped):
    assert capped.work_group_limit == 8
    assert capped.local_size(64) == 8 and capped.local_size(5) == 4
    for wanted in ((8, 4, 2), (4, 4, 4), (16, 4, 1), (8, 8)):
        shape = capped.local_shape(wanted)
        assert np.prod(shape) <= 8 and len(shape) == len(wanted)
        assert all(s <= w for s, w in zip(shape, wanted))
    assert runtime.local_shape((8, 4, 2)) == (8, 4, 2)


def test_work_group_cap_from_the_environment(runtime, monkeypatch):
    from voxao_cl.runtime import Runtime
    monkeypatch.setenv('VOXAO_MAX_WORK_GROUP_SIZE', '16')
    assert Runtime(context=runtime.context).work_group_limit == 16
    monkeypatch.setenv('VOXAO_MAX_WORK_GROUP_SIZE', 'lots')
    with pytest.raises(VoxaoError, match='work-group size cap'):
        Runtime(context=runtime.context)


def test_a_small_work_group_limit_gives_the_same_images(runtime, capped):
    """Every stage (voxelizer, gradient volume, pyramid, compaction, unprojection, G-buffer,
    AO item and group schedules, GTAO, reference) under a limit of 8 against the device's own
    limit. Per-pixel results are bitwise equal; the group schedule's tree reduction sums in
    another order, so it agrees to float32 rounding."""
    from voxao_cl.baselines import gtao
    from voxao_cl.camera import Camera
    from voxao_cl.reference import reference_ao
    from voxao_cl.scene import Scene
    from voxao_cl.shapes import demo_scene
    cam = Camera.default_for_bounds(demo_scene().bounds, width=40, height=30)
    small_cam = Camera.default_for_bounds(demo_scene().bounds, width=8, height=6)
    out = {}
    for label, rt in (('full', runtime), ('capped', capped)):
        for schedule in ('item', 'group'):
            scene = Scene(demo_scene(), resolution=40, device=rt, schedule=schedule,
                          storage='buffer', method='binned')
            res = scene.render(cam)
            out[label, schedule] = res
        out[label, 'hybrid'] = Scene(demo_scene(), resolution=40, device=rt,
                                     storage='buffer').render(cam).visibility
        out[label, 'grid'] = scene.grid.occupancy
        out[label, 'elements'] = scene.volume.elements_host
        out[label, 'count'] = scene.volume.pyramid.count.get()
        out[label, 'gtao'] = gtao(_gbuffer(scene, cam, rt), 0.5, runtime=rt).visibility
        out[label, 'ref'] = reference_ao(scene.bvh, small_cam, radius=0.5, samples=32,
                                         runtime=rt).visibility
    for key in ('grid', 'elements', 'count'):
        assert np.array_equal(out['full', key], out['capped', key]), key
    for key in ('gtao', 'ref', 'hybrid'):
        assert np.array_equal(out['full', key], out['capped', key], equal_nan=True), key
    assert np.array_equal(out['full', 'item'].visibility, out['capped', 'item'].visibility,
                          equal_nan=True)
    full, small = out['full', 'group'], out['capped', 'group']
    assert small.stats['group_size'] == 8 < full.stats['group_size']
    assert np.array_equal(np.isnan(full.visibility), np.isnan(small.visibility))
    assert np.nanmax(np.abs(full.visibility - small.visibility)) < 1e-5
    assert np.isfinite(full.visibility).sum() > 300


def _gbuffer(scene, cam, rt):
    from voxao_cl.gbuffer import render_gbuffer
    return render_gbuffer(scene.bvh, cam, runtime=rt)


def test_compile_time_local_sizes_follow_the_built_kernels_limit(runtime, monkeypatch):
    """A kernel whose CL_KERNEL_WORK_GROUP_SIZE is below the device limit (register use) is
    rebuilt for what it accepts: the compaction and the group AO, with reqd_work_group_size."""
    from voxao_cl.ao import Unprojector
    from voxao_cl.camera import Camera
    from voxao_cl.gbuffer import render_gbuffer
    from voxao_cl.runtime import Runtime
    from voxao_cl.shapes import demo_scene
    rt = Runtime(context=runtime.context)
    monkeypatch.setattr(rt, 'kernel_work_group_size', lambda kernel: 16)
    kern, local = rt.fitted_kernel('unproject.cl', 'voxao_compact_pixels', 64,
                                   lambda l: dict(VOXAO_DEPTH_KIND=0, VOXAO_LOCAL_SIZE=l))
    assert local == 16
    cam = Camera.default_for_bounds(demo_scene().bounds, width=24, height=20)
    gb = render_gbuffer(demo_scene(), cam, runtime=runtime)
    from voxao_cl.voxels import voxelize
    grid = voxelize(demo_scene(), 24, runtime=runtime)
    lists = [Unprojector(r).run(cam, gb.distance, gb.normal_world, grid)
             for r in (runtime, rt)]
    assert lists[0][3] == lists[1][3] > 0
    # the same pixels with the same positions, bit for bit; work-groups append their pixels
    # in the order they finish (cl/unproject.cl), so the lists are compared pixel by pixel
    n = lists[0][3]
    by_pixel = []
    for pixel_list, pos, _, _, _ in lists:
        pixels = pixel_list.get()[:n]
        order = np.argsort(pixels)
        by_pixel.append((pixels[order], pos.get().reshape(-1, 4)[:n][order]))
    assert np.array_equal(by_pixel[0][0], by_pixel[1][0])
    assert np.array_equal(by_pixel[0][1], by_pixel[1][1])


# -- local memory -----------------------------------------------------------------------------
def test_item_build_leaves_the_group_kernels_and_their_local_arrays_out(runtime):
    from voxao_cl.ao import AOEstimator, AOSettings, GradientVolume
    from voxao_cl.voxels import voxelize
    from voxao_cl.shapes import demo_scene
    grid = voxelize(demo_scene(), 24, runtime=runtime)
    volume = GradientVolume(runtime, grid, 'buffer')
    est = AOEstimator(runtime, volume, AOSettings(radius_world=0.5, rings=16, sectors=16,
                                                  schedule='item'))
    occ, stats = est.occlusion_voxel(np.array([[12.0, 12.0, 12.0]]), np.array([[0, 1.0, 0]]))
    assert stats['schedule'] == 'item' and np.isfinite(occ).all()
    key = next(k for k in runtime._programs if k[0] == 'ao.cl'
               and ('VOXAO_BIN_RINGS', 16) in k[1] and ('VOXAO_SCHEDULE_GROUP', 0) in k[1])
    names = {k.function_name for k in runtime._programs[key].all_kernels()}
    assert names == {'voxao_ao'}
    kern = runtime.kernel('ao.cl', 'voxao_ao', **dict(key[1]))
    import pyopencl as cl
    used = kern.get_work_group_info(cl.kernel_work_group_info.LOCAL_MEM_SIZE, runtime.device)
    assert used < 16 * 1024  # was 256 bins x 64 items x 4 bytes = 64 KiB with the group kernels


def test_local_memory_beyond_the_device_is_refused_by_name(runtime):
    from voxao_cl.runtime import Runtime
    rt = Runtime(context=runtime.context)
    rt.properties = dict(rt.properties, local_mem_bytes=64)  # a device with 64 bytes
    with pytest.raises(VoxaoError, match='local memory'):
        rt.kernel('unproject.cl', 'voxao_compact_pixels', VOXAO_DEPTH_KIND=0,
                  VOXAO_LOCAL_SIZE=64)


# -- device choice ----------------------------------------------------------------------------
def _fake(name, platform, kind):
    import pyopencl as cl
    return SimpleNamespace(name=name, type=getattr(cl.device_type, kind),
                           platform=SimpleNamespace(name=platform))


@pytest.mark.parametrize('devices, spec, expected', [
    ([('Oclgrind Simulator', 'Oclgrind', 'GPU'), ('cpu-x', 'Portable Computing Language', 'CPU')],
     None, 'cpu-x'),
    ([('cpu-x', 'Portable Computing Language', 'CPU'), ('Oclgrind Simulator', 'Oclgrind', 'GPU'),
      ('NVIDIA H100', 'NVIDIA CUDA', 'GPU')], None, 'NVIDIA H100'),
    ([('Oclgrind Simulator', 'Oclgrind', 'GPU')], None, 'Oclgrind Simulator'),
    ([('Oclgrind Simulator', 'Oclgrind', 'GPU'), ('cpu-x', 'Portable Computing Language', 'CPU')],
     'oclgrind', 'Oclgrind Simulator'),
    ([('Oclgrind Simulator', 'Oclgrind', 'GPU'), ('NVIDIA H100', 'NVIDIA CUDA', 'GPU')],
     'gpu', 'NVIDIA H100'),
])
def test_device_choice_ranks_real_gpus_first_and_skips_simulators(monkeypatch, devices, spec,
                                                                  expected):
    from voxao_cl import runtime as rtmod
    pairs = [(d.platform, d) for d in (_fake(*args) for args in devices)]
    monkeypatch.setattr(rtmod, 'all_devices', lambda: pairs)
    monkeypatch.delenv('PYOPENCL_CTX', raising=False)
    assert rtmod.choose_device(spec).name == expected


def test_a_gpu_spec_does_not_fall_back_to_a_simulator(monkeypatch):
    from voxao_cl import runtime as rtmod
    pairs = [(d.platform, d) for d in (_fake('Oclgrind Simulator', 'Oclgrind', 'GPU'),
                                       _fake('cpu-x', 'PoCL', 'CPU'))]
    monkeypatch.setattr(rtmod, 'all_devices', lambda: pairs)
    with pytest.raises(VoxaoError, match='Oclgrind Simulator skipped'):
        rtmod.choose_device('gpu')


def test_render_names_the_device_and_its_platform(runtime):
    from voxao_cl.camera import Camera
    from voxao_cl.scene import Scene
    from voxao_cl.shapes import demo_scene
    res = Scene(demo_scene(), resolution=24, device=runtime).render(
        Camera.default_for_bounds(demo_scene().bounds, width=8, height=8))
    assert res.stats['device'] == runtime.name
    assert res.stats['device_platform'] == runtime.properties['platform']
