"""Measurements of issue 7 (empty-space skipping, far field, view-limited voxelization, frame
reuse), all configurations side by side in one run; writes docs/skipping.md and its figures.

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
    and no arithmetic (source below, built against the packaged cl/ folder);
 5. equal-RMSE comparison: best voxel configuration vs the project's ray-traced AO and Embree
    (embreex through trimesh, cosine-weighted, one core, its time halved);
 6. frame reuse (first vs next frame) and view-limited voxelization of the field scene.

Timing: OpenCL profiling events for the kernels (wall clock for Scene set-up, frames and
Embree); a warm-up (kernel build) at a tiny image first, then the median of up to --repeats
runs (a single run once one takes longer than --max-run-s).
"""
import argparse
import json
import math
import os
import statistics
import sys
import time

import numpy as np

import pyopencl as cl
import pyopencl.array as cla

from voxao_cl import load_mesh
from voxao_cl.ao import ITEM_LOCAL_SIZE
from voxao_cl.bench import equal_error_time, timed
from voxao_cl.camera import Camera
from voxao_cl.metrics import compare
from voxao_cl.mesh import Mesh
from voxao_cl.reference import reference_ao, refine_positions
from voxao_cl.runtime import event_ms, round_up, spliced_source
from voxao_cl.scene import Scene

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
DEFAULT_MESH = os.path.join(ROOT, '..', 'shared', 'meshes', 'stanford-bunny.obj')

FULL = dict(skip=False, far_field=0.0)
EXACT = dict(skip=True, far_field=0.0)


def far(kappa):
    return dict(skip=True, far_field=float(kappa))


#: The bare kernel of item 4: the AO kernel's receivers (voxao_receiver, adaptive lift
#: included) and rows (voxao_row_range: sphere and tangent half-space), one element read per
#: voxel with voxao_read_h4, e.x summed to keep the loads alive; no form factor, no bins.
BARE_SOURCE = r'''
#include "ao.cl"
__kernel void bare_rows(__global const float4 *pos_voxel, __global const float4 *normal,
                        const int n_list, VOXAO_H4_VOLUME elements, const int4 dims,
                        const float radius, __global float *out, __global uint *count) {
    const int k = get_global_id(0);
    if (k >= n_list) return;
    float3 x, n;
    int4 lo, hi;
    float acc = 0.0f;
    uint lookups = 0;
    if (voxao_receiver(elements, pos_voxel[k], normal[k], radius, dims, &x, &n, &lo, &hi) == 1) {
        const int rows_y = hi.y - lo.y + 1;
        const int rows = rows_y * (hi.z - lo.z + 1);
        for (int row = 0; row < rows; ++row) {
            const int y = lo.y + row % rows_y, z = lo.z + row / rows_y;
            int i0, i1;
            if (!voxao_row_range(x, n, radius, y, z, lo, hi, &i0, &i1)) continue;
            for (int i = i0; i <= i1; ++i)
                acc += voxao_read_h4(elements, (int4)(i, y, z, 0), dims).x;
            lookups += (uint)(i1 - i0 + 1);
        }
    }
    out[k] = acc;
    count[k] = lookups;
}
'''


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
    defines = dict(est._defines(ITEM_LOCAL_SIZE), VOXAO_GROUP_KERNELS=0)
    prg = rt.build(spliced_source('bare_rows.cl', source=BARE_SOURCE), 'bare_rows', **defines)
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
    for label, st in (('AO kernel, full sum (voxao_ao_item)', FULL),
                      ('AO kernel, skipping exact (voxao_ao_tree_item)', EXACT),
                      ('AO kernel, far field 2 (voxao_ao_tree_item)', far(2.0))):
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
def embree_ao(mesh, gb, bvh, radius, spp_list, seed, args):
    """Cosine-weighted AO with Embree (embreex through trimesh.ray.ray_pyembree): rays of length
    R from the refined G-buffer positions offset 1e-5 x diagonal along the normal. Returns
    rows with V and the summed wall time of the occlusion queries only (one core)."""
    from trimesh.ray.ray_pyembree import RayMeshIntersector
    inter = RayMeshIntersector(mesh.to_trimesh())
    wrap = inter._scene  # _EmbreeWrap: scaled coordinates for precision
    mask = gb.mask
    pos, _ = refine_positions(bvh, gb)
    nrm = gb.normal_world[mask].astype(np.float64)
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    org = pos + 1e-5 * mesh.diagonal * nrm
    # tangent frame per pixel
    a = np.where(np.abs(nrm[:, :1]) < 0.9, np.array([[1.0, 0, 0]]), np.array([[0, 1.0, 0]]))
    t = np.cross(nrm, a)
    t /= np.linalg.norm(t, axis=1, keepdims=True)
    b = np.cross(nrm, t)
    n_pix = len(org)
    rng = np.random.default_rng(seed)
    wrap.run(org[:64], nrm[:64], dists=np.full(64, radius * wrap.scale, np.float32),
             query='OCCLUDED')  # warm-up: embree builds its BVH on the first query
    rows = []
    batch = 16
    for spp in spp_list:
        hits = np.zeros(n_pix, np.int64)
        t_q = 0.0
        done = 0
        # Hammersley set (i / S, radical inverse of i) with a per-pixel Cranley-Patterson
        # rotation: stratified like the project's rotated Sobol sampler, fair to Embree
        i_all = np.arange(spp, dtype=np.uint64)
        rev = np.zeros(spp)
        for bit in range(32):
            rev += ((i_all >> np.uint64(bit)) & np.uint64(1)) * 2.0 ** -(bit + 1)
        h1, h2 = (i_all + 0.5) / spp, rev
        rot = rng.random((n_pix, 2))
        while done < spp:
            s = min(batch, spp - done)
            u1 = (h1[done:done + s][None] + rot[:, :1]) % 1.0
            u2 = (h2[done:done + s][None] + rot[:, 1:]) % 1.0
            r = np.sqrt(u1)
            phi = 2 * np.pi * u2
            lx, ly, lz = r * np.cos(phi), r * np.sin(phi), np.sqrt(1.0 - u1)
            d = (lx[..., None] * t[:, None] + ly[..., None] * b[:, None]
                 + lz[..., None] * nrm[:, None]).reshape(-1, 3)
            o = np.repeat(org, s, axis=0)
            dists = np.full(len(d), radius * wrap.scale, np.float32)
            t0 = time.perf_counter()
            occ = wrap.run(o, d, dists=dists, query='OCCLUDED')
            t_q += time.perf_counter() - t0
            hits += (np.asarray(occ).reshape(n_pix, s) >= 0).sum(axis=1)  # geomID; -1: free
            done += s
        vis = np.full(gb.shape, np.nan, np.float32)
        vis[mask] = 1.0 - hits / spp
        rows.append(dict(spp=spp, config=f'{spp} spp', wall_ms_1core=1e3 * t_q, time_ms=0.5 * 1e3 * t_q,
                         rays=n_pix * spp, rays_per_s_1core=n_pix * spp / t_q, V=vis))
    return rows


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
    from voxao_cl.scenes import field_camera, field_scene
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


# -- figures ----------------------------------------------------------------------------------
COLORS = {'full sum': 'tab:red', 'skipping, exact': 'tab:blue', 'far field kappa 2': 'tab:green'}


def plot_radius(rows, path):
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(10, 4))
    for label, c in COLORS.items():
        rs = sorted((r for r in rows if r['config'] == label), key=lambda r: r['r_vox'])
        x = [r['r_vox'] for r in rs]
        a1.loglog(x, [r['ao_ms'] for r in rs], 'o-', color=c, label=label)
        a2.semilogx(x, [r['rmse'] for r in rs], 'o-', color=c, label=label)
    x = np.array(sorted({r['r_vox'] for r in rows}), float)
    base = min(r['ao_ms'] for r in rows if r['config'] == 'far field kappa 2' and r['r_vox'] == x[0])
    a1.loglog(x, base * 1.5 ** np.log2(x / x[0]), 'k:', label='1.5x per doubling')
    full0 = min(r['ao_ms'] for r in rows if r['config'] == 'full sum' and r['r_vox'] == x[0])
    a1.loglog(x, full0 * 8.0 ** np.log2(x / x[0]), 'k--', lw=0.8, label='8x per doubling')
    a1.set_xlabel('AO radius (voxels)')
    a1.set_ylabel('AO kernel time (ms)')
    a1.set_title('cost against radius (bunny)')
    a1.legend(fontsize=8)
    a2.set_xlabel('AO radius (voxels)')
    a2.set_ylabel('RMSE vs per-radius reference')
    a2.set_title('error against radius')
    for a in (a1, a2):
        a.grid(True, which='both', alpha=0.3)
        a.set_xticks(x)
        a.set_xticks([], minor=True)
        a.set_xticklabels([f'{v:g}' for v in x])
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_occupancy(rows, path):
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(10, 4))
    for label, c in COLORS.items():
        rs = sorted((r for r in rows if r['config'] == label), key=lambda r: r['occupancy'])
        x = [100 * r['occupancy'] for r in rs]
        a1.loglog(x, [r['ao_ms'] for r in rs], 'o-', color=c, label=label)
        if label != 'full sum':
            a2.semilogx(x, [r['speedup'] for r in rs], 'o-', color=c, label=label)
    a2.axhline(10, color='k', ls=':', label='target 10x')
    a1.set_xlabel('occupied voxels (% of grid)')
    a1.set_ylabel('AO kernel time (ms)')
    a1.set_title('cost against occupancy (skipping on / off)')
    a2.set_xlabel('occupied voxels (% of grid)')
    a2.set_ylabel('speed-up over the full sum')
    a2.set_yscale('log')
    for a in (a1, a2):
        a.grid(True, which='both', alpha=0.3)
        a.legend(fontsize=8)
        occ = sorted({100 * r['occupancy'] for r in rows})
        a.set_xticks(occ)
        a.set_xticks([], minor=True)
        a.set_xticklabels([f'{v:.2g}' for v in occ])
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


# -- report -----------------------------------------------------------------------------------
def met(ok):
    return '**met**' if ok else '**not met**'


def markdown(res, args):
    L = []
    m = res['meta']
    L += ['# Skipping: empty space, far field, view-limited voxelization, frame reuse', '',
          'Measurements for issue 7. Regenerate (figures included) with', '',
          f"    {m['command']}", '',
          f"* Device: **{m['device']}**, an OpenCL **CPU** device (PoCL) with **2 cores**, a "
          'machine shared with another engineer\'s benchmark during this session (load average '
          f"{m['load_before']} at the start of this run): absolute times are noisy; all "
          'configurations of a table were measured side by side in the same run. No GPU was measured.',
          f"* Run started {m['started']}, took {m['run_s'] / 60:.1f} min; source: "
          f"{m['source']}.",
          f"* Kernel times are OpenCL profiling events (AO kernel only unless stated); a warm-up "
          f"at a 32x32 image (kernel build) first, then the median of up to {args.repeats} "
          f"runs (one run only once a run took more than {args.max_run_s:g} s; the `runs` "
          'column says how many).',
          '* Error: RMSE and foreground SSIM (`voxao_cl.metrics.compare`) against a converged '
          'ray-traced reference of the same view.', '']
    # item 1
    r1 = res['item1']
    full = r1[0]
    L += ['## 1. Default bunny view', '',
          f"Stanford bunny, default camera, {args.size}x{args.size} ({full['pixels']} "
          f"foreground pixels), resolution {args.resolution} (grid {m['grid']}), default radius "
          f"R = 0.1 x diagonal = {full['radius_voxels']:.1f} voxels, method binned, one "
          f"work-item per pixel. Reference: `{os.path.basename(args.ref)}` (mean SE "
          f"{m['ref_mean_se']:.4f}).", '',
          '| configuration | runs | AO ms | speed-up vs full sum | voxel lookups (M) | '
          'far-field terms (M) | nodes skipped empty (M) | RMSE | RMSE - full | SSIM | '
          'target (>= 10x, RMSE <= full + 0.005) |', '|' + '---|' * 11]
    for r in r1:
        tgt = '-' if r is full else f"{met(r['target_met'])} ({r['speedup']:.1f}x, " \
              f"{r['rmse_excess']:+.4f})"
        L.append(f"| {r['config']} | {r['runs']} | {r['ao_ms']:.0f} | {r['speedup']:.1f}x | "
                 f"{r['lookups'] / 1e6:.1f} | {r['far_terms'] / 1e6:.2f} | "
                 f"{r['nodes_skipped_empty'] / 1e6:.2f} | {r['rmse']:.4f} | "
                 f"{r['rmse_excess']:+.4f} | {r['ssim']:.3f} | {tgt} |")
    L.append('')
    # item 2
    r2 = res['item2']
    L += ['## 2. Cost against the radius', '',
          f"Bunny, resolution {args.resolution}, default camera at {args.radius_size}x"
          f"{args.radius_size} ({r2[0]['pixels']} foreground pixels), radius doubling in voxels "
          '(R = r x voxel size). Each radius has its own reference (`reference_ao`, seed 0, '
          f'progressive until the mean SE <= {args.radius_se}).', '',
          '![cost against radius](images/skip_radius.png)', '',
          '| r (voxels) | reference spp / mean SE | configuration | runs | AO ms | x previous '
          'radius | lookups (M) | RMSE | RMSE - full sum |', '|' + '---|' * 9]
    prev = {}
    fullr = {r['r_vox']: r['rmse'] for r in r2 if r['config'] == 'full sum'}
    for r in r2:
        p = prev.get(r['config'])
        step = f"{r['ao_ms'] / p:.2f}x" if p else '-'
        prev[r['config']] = r['ao_ms']
        L.append(f"| {r['r_vox']:g} | {r['ref_spp']} / {r['ref_mean_se']:.4f} | {r['config']} | "
                 f"{r['runs']} | {r['ao_ms']:.1f} | {step} | {r['lookups'] / 1e6:.2f} | "
                 f"{r['rmse']:.4f} | {r['rmse'] - fullr[r['r_vox']]:+.4f} |")
    L += ['', '| configuration | time per doubling, each step | geometric mean over the sweep |'
          ' target (far field <= 1.5x per doubling) |', '|---|---|---|---|']
    for cfg, d in res['item2_doubling'].items():
        steps = ', '.join(f"{s:.2f}x" for _, s in d['steps'])
        if cfg == 'far field kappa 2':
            worst = max(s for _, s in d['steps'])
            excess = max(r['rmse'] - fullr[r['r_vox']] for r in r2 if r['config'] == cfg)
            tgt = (f"every step: {met(worst <= 1.5)} (worst {worst:.2f}x); mean: "
                   f"{met(d['geomean'] <= 1.5)} ({d['geomean']:.2f}x); RMSE within 0.005 of "
                   f"the full sum at every radius: {met(excess <= 0.005)} (worst {excess:+.4f})")
        else:
            tgt = '-'
        L.append(f"| {cfg} | {steps} | {d['geomean']:.2f}x | {tgt} |")
    L.append('')
    # item 3
    r3 = res['item3']
    L += ['## 3. Cost against occupancy', '',
          'A small object (a sphere of radius 0.3 resting above a 1 x 0.05 x 1 slab) and 8 '
          'specks (cubes of 0.01 k) at the corners of a cube k times the object size around '
          f"it, voxelized at resolution {args.occupancy_res} along the cube: the grid is the "
          'cube, the object takes a small part of it. Default radius (0.1 x the diagonal of '
          'everything, specks included: the same number of voxels at every k); camera: the '
          f"default view of the object alone, {args.occupancy_size}x{args.occupancy_size}. "
          'Occupancy = solid voxels set / grid voxels. "max |diff|": largest difference of the '
          'visibility from the full sum over the foreground (marked "masks differ" where the '
          'foreground pixels are not the same).', '',
          '![cost against occupancy](images/skip_occupancy.png)', '',
          '| k | grid | occupied | surface elements | empty 4^3 bricks | configuration | runs | '
          'AO ms | speed-up | max abs diff vs full sum | target (exact: >= 10x, diff <= 1e-6) |',
          '|' + '---|' * 11]
    for r in r3:
        if r['config'] == 'skipping, exact':
            ok = r['speedup'] >= 10 and r['max_diff'] <= 1e-6 and r['same_mask']
            tgt = f"{met(ok)} ({r['speedup']:.1f}x, {r['max_diff']:.1e})"
        else:
            tgt = '-'
        tgt += '' if r['same_mask'] else ' (masks differ)'
        L.append(f"| {r['k']:g} | {'x'.join(map(str, r['grid']))} | {100 * r['occupancy']:.3f}% | "
                 f"{100 * r['surface_fraction']:.3f}% | {100 * r['bricks_empty_fraction']:.1f}% | "
                 f"{r['config']} | {r['runs']} | {r['ao_ms']:.1f} | {r['speedup']:.1f}x | "
                 f"{r['max_diff']:.1e} | {tgt} |")
    L.append('')
    # item 4
    r4 = res['item4']
    bare = r4[-1]
    L += ['## 4. Voxel-lookup rate', '',
          f"The default bunny view of item 1 (resolution {args.resolution}, default radius), "
          f"every {args.lookup_stride}th foreground pixel ({bare['receivers']} receivers), the "
          'same receivers for every kernel. The bare kernel (source in `benchmarks/skipping.py`, '
          'built against the packaged `cl/` folder with the AO kernel\'s defines) uses the AO '
          "kernel's own receiver (`voxao_receiver`) and row ranges (`voxao_row_range`) and only "
          'loads each element (`voxao_read_h4`), summing `e.x`. Rate = voxel lookups / kernel '
          f"time. Element storage: {m['storage']}.", '',
          '| kernel | runs | kernel ms | voxel lookups (M) | Mlookups/s | ratio to bare | '
          'target (>= 0.5) |', '|' + '---|' * 7]
    for r in r4:
        tgt = met(r['ratio_to_bare'] >= 0.5) + f" ({r['ratio_to_bare']:.2f})" \
            if r is r4[0] else '-'
        L.append(f"| {r['kernel']} | {r['runs']} | {r['ms']:.0f} | {r['lookups'] / 1e6:.1f} | "
                 f"{r['rate'] / 1e6:.0f} | {r['ratio_to_bare']:.2f} | {tgt} |")
    L += ['', 'The target is read on the full-sum kernel (the same lookups as the bare kernel). '
          'The tree kernels make far fewer lookups and spend their time on traversal and '
          'far-field terms, so their lookup rate is lower by construction; it is shown for '
          'completeness.', '']
    # item 5
    r5 = res['item5']
    L += ['## 5. Equal RMSE: voxels vs ray tracing', '',
          "Same view, reference and G-buffer as item 1. Voxel time: unprojection + AO "
          'kernels (profiling events). Project ray tracing: `voxao_cl.reference.reference_ao`, '
          'seed 1 (the reference used seed 0), its summed kernel time (`stats["ms"]`). Embree: '
          'embreex through `trimesh.ray.ray_pyembree` (its scaled embreex scene, `OCCLUDED` '
          'queries with tfar = R), cosine-weighted directions (numpy: a Hammersley set with a per-pixel Cranley-Patterson rotation, seed 12345, stratified like the project\'s rotated Sobol sampler) from the '
          'refined G-buffer positions offset 1e-5 x diagonal along the normal; the time is the '
          'wall time of the occlusion queries only (direction generation and scene build '
          'excluded), traced on **one core, halved** to credit a second core.', '',
          '| ray tracer | spp | time ms | RMSE | SSIM | Mrays/s |', '|---|---|---|---|---|---|']
    for r in r5['raytrace']:
        L.append(f"| project (reference_ao) | {r['spp']} | {r['time_ms']:.0f} | {r['rmse']:.4f} | "
                 f"{r['ssim']:.3f} | {r['rays_per_s'] / 1e6:.2f} |")
    for r in r5['embree']:
        L.append(f"| Embree, halved (1-core wall {r['wall_ms_1core']:.0f} ms) | {r['spp']} | "
                 f"{r['time_ms']:.0f} | {r['rmse']:.4f} | {r['ssim']:.3f} | "
                 f"{r['rays_per_s_1core'] / 1e6:.2f} (1 core) |")
    L += ['', 'Ray-traced time at the voxel RMSE: log-log interpolation along each curve '
          '(`voxao_cl.bench.equal_error_time`; "extrap." = outside the measured spp range).', '',
          '| voxel configuration | time ms | RMSE | project RT ms at that RMSE | ratio | '
          'Embree ms (halved) at that RMSE | ratio | targets (>= 10x RT, >= 3x Embree) |',
          '|' + '---|' * 8]
    for c in r5['candidates']:
        best = c['config'] == r5['best']
        tgt = (f"RT: {met(c['vs_rt'] >= 10)}, Embree: {met(c['vs_embree'] >= 3)}"
               if best else '-')
        L.append(f"| {c['config']}{' (best)' if best else ''} | {c['time_ms']:.0f} | "
                 f"{c['rmse']:.4f} | {c['rt_ms']:.0f}{' extrap.' if c['rt_extrapolated'] else ''} "
                 f"| {c['vs_rt']:.2f}x | {c['embree_ms']:.0f}"
                 f"{' extrap.' if c['embree_extrapolated'] else ''} | {c['vs_embree']:.2f}x | {tgt} |")
    L.append('')
    # item 6
    r6 = res['item6']
    u = r6['reuse']
    L += ['## 6. Frame reuse and view-limited voxelization', '',
          f"Bunny, resolution {args.resolution}, default settings (skipping, far field 2), "
          f"{args.size}x{args.size}. First frame = `Scene(...)` (BVH, voxelize, normals, pyramid) "
          f"+ first `render`; next frame = `render` of a new camera (`Camera.orbit`), median of "
          f"{u['frames']} orbit views. Wall clock, in the same process after the kernels were "
          'built (kernel compilation excluded).', '',
          '| first frame ms | of which set-up ms (BVH / voxelize / normals / pyramid) | first '
          'render ms | next frame ms (AO kernel ms) | first / next |', '|---|---|---|---|---|',
          f"| {u['first_frame_ms']:.0f} | {u['setup_ms']:.0f} ({u['bvh_ms']:.0f} / "
          f"{u['voxelize_ms']:.0f} / {u['normals_ms']:.0f} / {u['pyramid_ms'] or 0:.0f}) | "
          f"{u['first_render_ms']:.0f} | {u['next_frame_ms']:.0f} ({u['next_ao_ms']:.0f}) | "
          f"{u['ratio']:.1f}x |", '']
    f = r6['field']
    fg, vl = f['full grid'], f['view-limited']
    L += [f"View-limited voxelization: `field_scene(count={args.field_count})` (a floor with "
          f"{args.field_count ** 2} objects) seen by `field_camera` at {args.field_size}x"
          f"{args.field_size}, resolution {args.field_res}, R = {args.field_radius}; the same "
          'voxel size and lattice for both grids. Set-up = `Scene(...)` wall time (the '
          'view-limited one includes the G-buffer that finds the region).', '',
          '| grid | dims | voxels | occupied | set-up ms | voxelize ms | AO ms exact / far 2 | '
          'max abs diff vs full, exact | max abs diff vs full, far field 2 |',
          '|' + '---|' * 9]
    for label, r in f.items():
        d0 = f"{r['max_diff_ff0']:.1e}" + ('' if r['same_mask_ff0'] else ' (masks differ)') \
            if 'max_diff_ff0' in r else '-'
        d2 = f"{r['max_diff_ff2']:.1e}" if 'max_diff_ff2' in r else '-'
        L.append(f"| {label} | {'x'.join(map(str, r['grid']))} | {r['voxels']:,} | "
                 f"{r['occupied']:,} | {r['setup_ms']:.0f} | {r['voxelize_ms']:.0f} | "
                 f"{r['ao_ms_ff0']:.0f} / {r['ao_ms_ff2']:.0f} | {d0} | {d2} |")
    saved = 1 - vl['voxels'] / fg['voxels']
    L += ['', f"Saved: {fg['voxels'] - vl['voxels']:,} voxels ({100 * saved:.1f}% of the full "
          f"grid), {fg['setup_ms'] - vl['setup_ms']:.0f} ms of set-up "
          f"({100 * (1 - vl['setup_ms'] / fg['setup_ms']):.0f}%). Exact output: "
          f"{met(vl['max_diff_ff0'] <= 1e-6 and vl['same_mask_ff0'])} (max abs diff "
          f"{vl['max_diff_ff0']:.1e}).", '']
    return '\n'.join(L)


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


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument('--ref', default='/tmp/ref/bunny_512.npz')
    p.add_argument('--mesh', default=DEFAULT_MESH)
    p.add_argument('--size', type=int, default=512)
    p.add_argument('--resolution', type=int, default=256)
    p.add_argument('--repeats', type=int, default=3)
    p.add_argument('--max-run-s', type=float, default=15.0)
    p.add_argument('--out', default=os.path.join(ROOT, 'docs', 'skipping.md'))
    p.add_argument('--images', default=os.path.join(ROOT, 'docs', 'images'))
    p.add_argument('--json', help='also write all measurements as JSON here')
    p.add_argument('--quick', action='store_true', help='toy sizes (smoke test)')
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
        args.resolution, args.repeats, args.size = 64, 2, 64
        args.out = '/tmp/skip_quick/skipping.md'
        args.images = '/tmp/skip_quick/images'
        args.radii = [2, 4, 8]
        args.radius_size, args.radius_se = 32, 0.02
        args.occupancy_k, args.occupancy_res, args.occupancy_size = [1.5, 4.0], 64, 32
        args.lookup_stride = 1
        args.rt_spp = [8, 16, 32]
        args.embree_spp = [8, 16]
        args.orbit_frames = 2
        args.field_count, args.field_size, args.field_res = 4, 48, 96
    items = {int(i) for i in args.items.split(',')}
    started = time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())
    t_start = time.perf_counter()
    mesh = load_mesh(args.mesh)
    ref = dict(np.load(args.ref))
    scene = Scene(mesh, resolution=args.resolution)
    cam = Camera.default_for_bounds(mesh.bounds, args.size, args.size)
    if ref['V'].shape != (cam.height, cam.width):
        if not args.quick:
            sys.exit(f"reference is {ref['V'].shape}, the view is {args.size}x{args.size}")
        log('quick: reference of the wrong size; making a rough one')
        rr = reference_ao(scene.bvh, cam, radius=scene.radius, samples=256, seed=0,
                          progress=False)
        ref = dict(V=rr.visibility, se=rr.std_error)
    cmd = 'python benchmarks/skipping.py' + ''.join(
        f' {a}' for a in (argv if argv is not None else sys.argv[1:]))
    res = dict(meta=dict(device=scene.runtime.name, started=started, command=cmd,
                         source=source_state(),
                         load_before=' / '.join(f'{x:.2f}' for x in os.getloadavg()),
                         grid='x'.join(map(str, scene.grid.dims)),
                         ref_mean_se=float(np.nanmean(ref['se'])),
                         storage=scene.volume.storage.kind))
    log('device', scene.runtime.name, 'grid', scene.grid.dims)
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
    res['meta']['run_s'] = time.perf_counter() - t_start
    log(f"done in {res['meta']['run_s']:.0f} s")
    if args.json:
        with open(args.json, 'w') as fh:
            json.dump(res, fh, indent=1, default=float)
    if items == {1, 2, 3, 4, 5, 6}:
        os.makedirs(args.images, exist_ok=True)
        plot_radius(res['item2'], os.path.join(args.images, 'skip_radius.png'))
        plot_occupancy(res['item3'], os.path.join(args.images, 'skip_occupancy.png'))
        os.makedirs(os.path.dirname(args.out), exist_ok=True)
        with open(args.out, 'w') as fh:
            fh.write(markdown(res, args))
        log('wrote', args.out)
    return 0


if __name__ == '__main__':
    sys.exit(main())
