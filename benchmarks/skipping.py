"""Measurements of issue 7 (empty-space skipping, far field, view-limited voxelization, frame
reuse), all configurations side by side in one run; fills the generated blocks of
docs/skipping.md (the prose around them is written in the doc) and writes its figures.

    python benchmarks/skipping.py --ref /tmp/ref/bunny_512.npz [--mesh BUNNY.obj]
        [--out docs/skipping.md] [--images docs/images] [--json results.json] [--quick]

REF.npz: a converged ray-traced reference (keys V and se) of the default bunny view at
--size x --size (Camera.default_for_bounds(bunny.bounds, size, size), R = 0.1 x diagonal),
e.g. from `voxao reference BUNNY --size 512x512 --target-se ...`. ``--quick`` runs every item
at toy sizes (a smoke test of the script; its numbers mean nothing).

Items (docs/skipping.md has one table each):
 1. default bunny view, resolution 256, default radius: full neighbourhood sum vs exact
    skipping vs far field kappa 1.5 / 2 / 3 - AO kernel time, speed-up, RMSE / SSIM;
 2. cost against the radius in voxels (doubling), full sum / exact skipping / far field 2, each
    against its own per-radius reference (figure skip_radius.png);
 3. cost against occupancy: a small object in a large, mostly empty domain (figure
    skip_occupancy.png), skipping on and off, identical output;
 4. voxel-lookup rate of the AO kernel against a bare kernel with the same receivers and rows
    and no arithmetic (benchmarks/skipping_kernels.cl, built against the packaged cl/ folder);
 5. equal-RMSE comparison: best voxel configuration vs the project's ray-traced AO and Embree
    (embreex through trimesh, cosine-weighted, one core, its time halved);
 6. frame reuse (first vs next frame) and view-limited voxelization of the field scene.

Timing: OpenCL profiling events for the kernels (wall clock for Scene set-up, frames and
Embree); a warm-up (kernel build) at a tiny image first, then the median of up to --repeats
runs (a single run once one takes longer than --max-run-s).
"""
import argparse
import math
import os
import statistics
import sys
import time

import numpy as np

import pyopencl as cl
import pyopencl.array as cla

from voxao_cl import load_mesh
from voxao_cl.analysis import equal_error_time
from voxao_cl.ao import ITEM_LOCAL_SIZE
from voxao_cl.camera import Camera
from voxao_cl.metrics import compare
from voxao_cl.mesh import Mesh
from voxao_cl.reference import reference_ao
from voxao_cl.runtime import event_ms, round_up, spliced_source
from voxao_cl.scene import Scene
from voxao_cl.report import write_json
from voxao_cl.sweep import timed

from skipping_embree import embree_ao
from skipping_report import COLORS, write_report

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
BARE_KERNEL = os.path.join(HERE, 'skipping_kernels.cl')
DOC = os.path.join(ROOT, 'docs', 'skipping.md')
DEFAULT_MESH = os.path.join(ROOT, '..', 'shared', 'meshes', 'stanford-bunny.obj')

FULL = dict(skip=False, far_field=0.0)
EXACT = dict(skip=True, far_field=0.0)


def far(kappa):
    return dict(skip=True, far_field=float(kappa))


# -- helpers ----------------------------------------------------------------------------------
def log(*a):
    print(time.strftime('%H:%M:%S'), *a, flush=True)


def med(values):
    return float(statistics.median(values))


def small(camera, size=32):
    return Camera(camera.eye, camera.target, camera.up, camera.fov_deg, size, size)


def render_cfg(scene, cam, settings, args, ref=None, ref_se=None):
    """Warm-up at a tiny image, then timed renders; medians and metrics of the last one."""
    est = scene.with_settings(**settings)
    scene.render(small(cam), est)
    runs = timed(lambda: scene.render(cam, est), args.repeats, args.max_run_s)
    s = runs[-1].stats
    row = dict(runs=len(runs), ao_ms=med([r.stats['ao_ms'] for r in runs]),
               unproject_ms=med([r.stats['compact_ms'] + r.stats['unproject_ms'] for r in runs]),
               pixels=s['pixels_shaded'], radius_voxels=s['radius_voxels'],
               lookups=s['voxel_lookups'], far_terms=s['far_terms'],
               nodes_skipped_empty=s['nodes_skipped_empty'], nodes_visited=s['nodes_visited'])
    row['lookups_per_s'] = row['lookups'] / (row['ao_ms'] * 1e-3)
    row['method_ms'] = row['ao_ms'] + row['unproject_ms']
    if ref is not None:
        row.update({k: v for k, v in compare(runs[-1].visibility, ref, ref_se).items()
                    if k in ('rmse', 'ssim', 'bias', 'noise_floor', 'rmse_corrected')})
    return row, runs[-1].visibility


def maxdiff(a, b):
    same_mask = bool(np.array_equal(np.isfinite(a), np.isfinite(b)))
    m = np.isfinite(a) & np.isfinite(b)
    return float(np.max(np.abs(a[m] - b[m]))) if m.any() else 0.0, same_mask


# -- item 1 -----------------------------------------------------------------------------------
ITEM1 = [('full sum (skip off)', FULL), ('skipping, exact', EXACT),
         ('far field kappa 1.5', far(1.5)), ('far field kappa 2', far(2.0)),
         ('far field kappa 3', far(3.0))]


def item1(scene, cam, ref, args):
    rows = []
    for label, st in ITEM1:
        row, _ = render_cfg(scene, cam, st, args, ref['V'], ref['se'])
        row['config'] = label
        rows.append(row)
        log('item1', label, f"{row['ao_ms']:.0f} ms rmse {row['rmse']:.4f}")
    t_full = rows[0]['ao_ms']
    for r in rows:
        r['speedup'] = t_full / r['ao_ms']
        r['rmse_excess'] = r['rmse'] - rows[0]['rmse']
        r['target_met'] = bool(r['speedup'] >= 10 and r['rmse_excess'] <= 0.005)
    return rows


# -- item 2 -----------------------------------------------------------------------------------
def item2(scene, args):
    cam = Camera.default_for_bounds(scene.mesh.bounds, args.radius_size, args.radius_size)
    h = scene.grid.voxel_size
    rows = []
    for r_vox in args.radii:
        R = r_vox * h
        t0 = time.perf_counter()
        ref = reference_ao(scene.bvh, cam, radius=R, samples=1 << 15, target_se=args.radius_se,
                           seed=0, runtime=scene.runtime, progress=False)
        ref_info = dict(ref_spp=ref.samples, ref_mean_se=ref.stats['mean_se'],
                        ref_s=time.perf_counter() - t0)
        log('item2 ref', r_vox, ref_info)
        for label, st in (('full sum', FULL), ('skipping, exact', EXACT),
                          ('far field kappa 2', far(2.0))):
            row, _ = render_cfg(scene, cam, dict(st, radius_world=R), args, ref.visibility,
                                ref.std_error)
            row.update(config=label, r_vox=r_vox, radius_world=R, **ref_info)
            rows.append(row)
            log('item2', r_vox, label, f"{row['ao_ms']:.1f} ms rmse {row['rmse']:.4f}")
    return cam, rows


def per_doubling(rows, config):
    rs = sorted((r for r in rows if r['config'] == config), key=lambda r: r['r_vox'])
    steps = [(b['r_vox'], b['ao_ms'] / a['ao_ms']) for a, b in zip(rs, rs[1:])]
    n_doublings = math.log2(rs[-1]['r_vox'] / rs[0]['r_vox'])
    geo = (rs[-1]['ao_ms'] / rs[0]['ao_ms']) ** (1.0 / n_doublings)
    return steps, geo


# -- item 3 -----------------------------------------------------------------------------------
def occupancy_mesh(k):
    """A sphere resting above a small slab (the object, about 1 x 0.75 x 1), plus 8 specks
    (small cubes) at the corners of a cube k times the object's size around it."""
    import trimesh
    import trimesh.creation as tc
    slab = tc.box((1.0, 0.05, 1.0))
    slab.apply_translation((0.0, -0.025, 0.0))
    ball = tc.icosphere(subdivisions=4, radius=0.3)
    ball.apply_translation((0.0, 0.4, 0.0))
    parts = [slab, ball]
    centre = np.array([0.0, 0.35, 0.0])
    half = 0.5 * k
    s = 0.01 * k
    for sx in (-1, 1):
        for sy in (-1, 1):
            for sz in (-1, 1):
                speck = tc.box((s, s, s))
                speck.apply_translation(centre + (half - s / 2) * np.array([sx, sy, sz]))
                parts.append(speck)
    m = trimesh.util.concatenate(parts)
    return Mesh(np.asarray(m.vertices), np.asarray(m.faces), name=f'occupancy_k{k:g}')


def item3(args, runtime):
    rows = []
    for k in args.occupancy_k:
        mesh = occupancy_mesh(k)
        scene = Scene(mesh, resolution=args.occupancy_res, device=runtime)
        obj_bounds = np.array([[-0.5, -0.05, -0.5], [0.5, 0.7, 0.5]])
        cam = Camera.default_for_bounds(obj_bounds, args.occupancy_size, args.occupancy_size)
        dims = scene.grid.dims
        total = int(np.prod(dims))
        occ = scene.setup_stats['occupied_voxels']
        out = {}
        for label, st in (('full sum', FULL), ('skipping, exact', EXACT),
                          ('far field kappa 2', far(2.0))):
            row, vis = render_cfg(scene, cam, st, args)
            out[label] = vis
            row.update(config=label, k=k, grid=list(map(int, dims)), occupied=occ,
                       occupancy=occ / total,
                       surface_fraction=scene.setup_stats['surface_elements'] / total,
                       bricks_empty_fraction=scene.setup_stats['bricks_empty']
                       / scene.setup_stats['bricks'])
            rows.append(row)
        base = rows[-3]['ao_ms']
        for r, label in zip(rows[-3:], out):
            r['speedup'] = base / r['ao_ms']
            r['max_diff'], r['same_mask'] = maxdiff(out[label], out['full sum'])
            r['mean_vis'] = float(np.nanmean(out[label]))
        log('item3', k, [(r['config'], round(r['ao_ms'], 1), r['max_diff']) for r in rows[-3:]])
    return rows


# -- item 4 -----------------------------------------------------------------------------------
def item4(scene, cam, args):
    """Full-sum AO kernel and bare kernel on the same receivers (every --lookup-stride-th
    foreground pixel of the default view)."""
    from voxao_cl.gbuffer import render_gbuffer
    rt, queue = scene.runtime, scene.runtime.queue
    gb = render_gbuffer(scene.bvh, cam, runtime=rt)
    normals = gb.normal_world
    _, pos, nrm, n, _ = scene.unprojector.run(cam, gb.distance, normals, scene.grid, 'distance',
                                             gb.near, gb.far)
    sel = np.arange(0, n, args.lookup_stride)
    pos_h = pos.get().reshape(-1, 4)[:n][sel]
    nrm_h = nrm.get().reshape(-1, 4)[:n][sel]
    m = len(sel)
    pos_d, nrm_d = cla.to_device(queue, pos_h), cla.to_device(queue, nrm_h)
    est = scene.with_settings(**FULL)
    # the AO kernel's own -D values, so the bare kernel reads the same storage the same way
    defines = est.program_defines(ITEM_LOCAL_SIZE)
    with open(BARE_KERNEL) as fh:
        source = spliced_source(os.path.basename(BARE_KERNEL), source=fh.read())
    prg = rt.build(source, 'bare_rows', **defines)
    bare = cl.Kernel(prg, 'bare_rows')
    local = rt.local_size(ITEM_LOCAL_SIZE, bare)
    out = cla.zeros(queue, m, np.float32)
    count = cla.zeros(queue, m, np.uint32)
    storage = scene.volume.storage

    def run_bare():
        evt = bare(queue, (round_up(m, local),), (local,), pos_d.data,
                   nrm_d.data, np.int32(m), storage.mem, np.asarray(storage.dims4, np.int32),
                   np.float32(est.radius_vox), out.data, count.data)
        evt.wait()
        return event_ms(evt)

    def run_ao(e):
        _, st = e.run(pos_d, nrm_d, m)
        return st

    rows = []
    run_bare()  # warm-up
    bare_ms = timed(run_bare, args.repeats, args.max_run_s)
    bare_lookups = int(count.get().astype(np.int64).sum())
    checksum = float(out.get().sum())
    for label, st in (('AO kernel, full sum (voxao_ao, VOXAO_SKIP 0)', FULL),
                      ('AO kernel, skipping exact (voxao_ao, VOXAO_SKIP 1)', EXACT),
                      ('AO kernel, far field 2 (voxao_ao, VOXAO_SKIP 1)', far(2.0))):
        e = scene.with_settings(**st)
        run_ao(e)  # warm-up
        stats = timed(lambda: run_ao(e), args.repeats, args.max_run_s)
        ms = med([s['ao_ms'] for s in stats])
        rows.append(dict(kernel=label, receivers=m, ms=ms, lookups=stats[-1]['voxel_lookups'],
                         rate=stats[-1]['voxel_lookups'] / (ms * 1e-3), runs=len(stats)))
    ms = med(bare_ms)
    rows.append(dict(kernel='bare kernel (same receivers and rows, loads only)', receivers=m,
                     ms=ms, lookups=bare_lookups, rate=bare_lookups / (ms * 1e-3),
                     runs=len(bare_ms), checksum=checksum))
    for r in rows:
        r['ratio_to_bare'] = r['rate'] / rows[-1]['rate']
    log('item4', [(r['kernel'][:20], round(r['rate'] / 1e6, 1)) for r in rows])
    return rows


# -- item 5 -----------------------------------------------------------------------------------
def item5(scene, cam, ref, item1_rows, args):
    from voxao_cl.gbuffer import render_gbuffer
    gb = render_gbuffer(scene.bvh, cam, runtime=scene.runtime)
    R = scene.radius
    rt_rows = []
    reference_ao(scene.bvh, small(cam), radius=R, samples=8, seed=1, runtime=scene.runtime,
                 progress=False)  # warm-up
    for spp in args.rt_spp:
        res = reference_ao(scene.bvh, cam, radius=R, samples=spp, seed=1, runtime=scene.runtime,
                           gbuffer=gb, progress=False)
        c = compare(res.visibility, ref['V'], ref['se'])
        rt_rows.append(dict(spp=spp, config=f'{spp} spp', time_ms=res.stats['ms'], rmse=c['rmse'], ssim=c['ssim'],
                            rays_per_s=res.stats['rays_per_s'], error=c['rmse']))
        log('item5 rt', spp, round(res.stats['ms']), round(c['rmse'], 4))
    em_rows = embree_ao(scene.mesh, gb, scene.bvh, R, args.embree_spp, 12345, args)
    for r in em_rows:
        V = r.pop('V')
        c = compare(V, ref['V'], ref['se'])
        r.update(rmse=c['rmse'], ssim=c['ssim'], error=c['rmse'])
        log('item5 embree', r['spp'], round(r['wall_ms_1core']), round(c['rmse'], 4))
    cands = []
    for v in item1_rows:
        if v['config'].startswith('full'):
            continue
        t_rt, ex_rt = equal_error_time(rt_rows, v['rmse'])
        t_em, ex_em = equal_error_time(em_rows, v['rmse'])
        cands.append(dict(config=v['config'], time_ms=v['method_ms'], rmse=v['rmse'],
                          rt_ms=t_rt, rt_extrapolated=ex_rt, embree_ms=t_em,
                          embree_extrapolated=ex_em, vs_rt=t_rt / v['method_ms'],
                          vs_embree=t_em / v['method_ms']))
    best = max(cands, key=lambda c: c['vs_rt'])
    return dict(raytrace=rt_rows, embree=em_rows, candidates=cands, best=best['config'])


# -- item 6 -----------------------------------------------------------------------------------
def item6(mesh, runtime, args):
    out = {}
    cam = Camera.default_for_bounds(mesh.bounds, args.size, args.size)
    t0 = time.perf_counter()
    scene = Scene(mesh, resolution=args.resolution, device=runtime)
    t1 = time.perf_counter()
    first = scene.render(cam)
    t2 = time.perf_counter()
    nxt = []
    for k in range(1, args.orbit_frames + 1):
        ta = time.perf_counter()
        r = scene.render(cam.orbit(360.0 * k / (args.orbit_frames + 1)))
        nxt.append(dict(wall_ms=1e3 * (time.perf_counter() - ta), ao_ms=r.stats['ao_ms'],
                        gbuffer_ms=r.stats['gbuffer_ms']))
    s = scene.setup_stats
    out['reuse'] = dict(setup_ms=1e3 * (t1 - t0), first_render_ms=1e3 * (t2 - t1),
                        first_frame_ms=1e3 * (t2 - t0), voxelize_ms=s['voxelize_wall_ms'],
                        normals_ms=s['normals_wall_ms'], pyramid_ms=s.get('pyramid_ms'),
                        bvh_ms=s['bvh_build_ms'], first_ao_ms=first.stats['ao_ms'],
                        next_frame_ms=med([x['wall_ms'] for x in nxt]),
                        next_ao_ms=med([x['ao_ms'] for x in nxt]), frames=len(nxt))
    out['reuse']['ratio'] = out['reuse']['first_frame_ms'] / out['reuse']['next_frame_ms']
    log('item6 reuse', out['reuse'])
    from voxao_cl.shapes import field_camera, field_scene
    fmesh = field_scene(count=args.field_count)
    fcam = field_camera(count=args.field_count, width=args.field_size, height=args.field_size)
    rows = {}
    vis = {}
    for label, view in (('full grid', None), ('view-limited', fcam)):
        t0 = time.perf_counter()
        sc = Scene(fmesh, resolution=args.field_res, radius=args.field_radius, device=runtime,
                   view=view)
        setup = 1e3 * (time.perf_counter() - t0)
        ss = sc.setup_stats
        row = dict(grid=ss['grid_dims'], voxels=int(np.prod(ss['grid_dims'])),
                   occupied=ss['occupied_voxels'], setup_ms=setup,
                   voxelize_ms=ss['voxelize_wall_ms'], normals_ms=ss['normals_wall_ms'],
                   pyramid_ms=ss.get('pyramid_ms'),
                   not_voxelized=ss.get('voxelize_voxels_not_voxelized'))
        for fl in (0.0, 2.0):
            est = sc.with_settings(far_field=fl)
            sc.render(small(fcam), est)
            r = sc.render(fcam, est)
            vis[(label, fl)] = r.visibility
            row[f'ao_ms_ff{fl:g}'] = r.stats['ao_ms']
        rows[label] = row
        log('item6', label, row)
    for fl in (0.0, 2.0):
        d, same = maxdiff(vis[('view-limited', fl)], vis[('full grid', fl)])
        rows['view-limited'][f'max_diff_ff{fl:g}'] = d
        rows['view-limited'][f'same_mask_ff{fl:g}'] = same
    out['field'] = rows
    return out


# -- the run ----------------------------------------------------------------------------------
def source_state():
    """The commit measured and the kernel / package files that differed from it."""
    import subprocess
    try:
        head = subprocess.run(['git', 'rev-parse', '--short', 'HEAD'], cwd=ROOT,
                              capture_output=True, text=True).stdout.strip()
        dirty = subprocess.run(['git', 'status', '--short', '--', 'cl', 'voxao_cl'], cwd=ROOT,
                               capture_output=True, text=True).stdout.split('\n')
        dirty = [d.strip().split()[-1] for d in dirty if d.strip()]
    except OSError:
        return 'unknown'
    return head + (f" with uncommitted changes to {', '.join(dirty)}" if dirty else '')


QUICK = dict(resolution=64, repeats=2, size=64, out='/tmp/skip_quick/skipping.md',
             images='/tmp/skip_quick/images', radii=[2, 4, 8], radius_size=32, radius_se=0.02,
             occupancy_k=[1.5, 4.0], occupancy_res=64, occupancy_size=32, lookup_stride=1,
             rt_spp=[8, 16, 32], embree_spp=[8, 16], orbit_frames=2, field_count=4,
             field_size=48, field_res=96)


def parse_args(argv):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument('--ref', default='/tmp/ref/bunny_512.npz')
    p.add_argument('--mesh', default=DEFAULT_MESH)
    p.add_argument('--size', type=int, default=512)
    p.add_argument('--resolution', type=int, default=256)
    p.add_argument('--repeats', type=int, default=3)
    p.add_argument('--max-run-s', type=float, default=15.0)
    p.add_argument('--out', default=DOC, help='the doc to fill (its generated blocks; '
                   'default docs/skipping.md, which is also the template of a new one)')
    p.add_argument('--images', default=os.path.join(ROOT, 'docs', 'images'))
    p.add_argument('--json', help='also write all measurements as JSON here')
    p.add_argument('--quick', action='store_true', help='toy sizes (smoke test; writes '
                   'under /tmp/skip_quick)')
    p.add_argument('--items', default='1,2,3,4,5,6')
    args = p.parse_args(argv)
    args.radii = [5, 10, 20, 40, 80]
    args.radius_size, args.radius_se = 128, 0.005
    args.occupancy_k, args.occupancy_res, args.occupancy_size = [1.2, 2.2, 4.5, 10.0], 256, 96
    args.lookup_stride = 16
    args.rt_spp = [8, 16, 32, 64, 128, 256, 512, 1024]
    args.embree_spp = [8, 16, 32, 64, 128, 256]
    args.orbit_frames = 3
    args.field_count, args.field_size, args.field_res, args.field_radius = 8, 256, 512, 0.5
    if args.quick:
        vars(args).update(QUICK)
    return args


def load_reference(args, scene, cam):
    ref = dict(np.load(args.ref)) if os.path.exists(args.ref) or not args.quick else {}
    if ref.get('V') is None or ref['V'].shape != (cam.height, cam.width):
        if not args.quick:
            sys.exit(f"reference is {ref['V'].shape}, the view is {args.size}x{args.size}")
        log('quick: no reference of this size; making a rough one')
        rr = reference_ao(scene.bvh, cam, radius=scene.radius, samples=256, seed=0,
                          progress=False)
        ref = dict(V=rr.visibility, se=rr.std_error)
        args.ref = 'a rough 256-spp reference (quick mode)'
    return ref


def run_items(items, mesh, scene, cam, ref, args):
    res = {}
    if 1 in items or 5 in items:
        res['item1'] = item1(scene, cam, ref, args)
    if 4 in items:
        res['item4'] = item4(scene, cam, args)
    if 5 in items:
        res['item5'] = item5(scene, cam, ref, res['item1'], args)
    if 2 in items:
        _, res['item2'] = item2(scene, args)
        res['item2_doubling'] = {}
        for cfg in COLORS:
            steps, geo = per_doubling(res['item2'], cfg)
            res['item2_doubling'][cfg] = dict(steps=steps, geomean=geo)
    if 3 in items:
        res['item3'] = item3(args, scene.runtime)
    if 6 in items:
        res['item6'] = item6(mesh, scene.runtime, args)
    return res


def main(argv=None):
    args = parse_args(argv)
    items = {int(i) for i in args.items.split(',')}
    started = time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())
    t_start = time.perf_counter()
    mesh = load_mesh(args.mesh)
    scene = Scene(mesh, resolution=args.resolution)
    cam = Camera.default_for_bounds(mesh.bounds, args.size, args.size)
    ref = load_reference(args, scene, cam)
    props = scene.runtime.properties
    cmd = 'python benchmarks/skipping.py' + ''.join(
        f' {a}' for a in (argv if argv is not None else sys.argv[1:]))
    kind = next((k for k in ('GPU', 'CPU', 'ACCELERATOR') if k in props['type']), props['type'])
    res = dict(meta=dict(device=scene.runtime.name, device_type=kind,
                         compute_units=props['compute_units'], started=started, command=cmd,
                         source=source_state(),
                         load_before=' / '.join(f'{x:.2f}' for x in os.getloadavg()),
                         grid='x'.join(map(str, scene.grid.dims)),
                         ref_mean_se=float(np.nanmean(ref['se'])),
                         storage=scene.volume.storage.kind))
    log('device', scene.runtime.name, 'grid', scene.grid.dims)
    res.update(run_items(items, mesh, scene, cam, ref, args))
    res['meta']['run_s'] = time.perf_counter() - t_start
    log(f"done in {res['meta']['run_s']:.0f} s")
    if args.json:
        write_json(args.json, res)
    if items == {1, 2, 3, 4, 5, 6}:
        template = open(args.out if os.path.exists(args.out) else DOC).read()
        log('wrote', write_report(res, args, template))
    return 0


if __name__ == '__main__':
    sys.exit(main())
