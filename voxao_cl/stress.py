"""`voxao stress`: try to break every stage, and report what each case measured.

Every case is a function ``case(runtime, full) -> [Row]`` registered in :data:`CASES`; the
command prints their rows (case, measured error, bound, pass/fail, time) and the tests in
``tests/stress/`` call the very same functions, so the two never diverge. Default sizes are
small (the whole suite runs in a couple of minutes on two CPU cores); ``--full`` runs the
sizes the issue names (one million triangles, larger grids and neighbourhoods).

Invariants checked on every rendered frame: foreground finite and in [0, 1], background NaN
(foreground = what the primary rays hit), no exception. A case that raises becomes a failed
row carrying the exception's first line.

Errors are absolute unless the row says otherwise: AO rows in visibility units, depth rows in
voxels (world-space position error / voxel size), accumulation rows relative to the sum.
"""
from __future__ import annotations

import contextlib
import io
import os
import sys
import tempfile
import time
from dataclasses import dataclass

import numpy as np

from .errors import VoxaoError

HELP = ('numerical stress suite: scale, depth precision, tiny distances, accumulation, extreme '
        'grids/radii/cameras/meshes, variant agreement, bad input')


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


CASES = {}   # name -> (function, heavy)


def case(name, heavy=False):
    def register(fn):
        CASES[name] = (fn, heavy)
        return fn
    return register


# -- shared helpers -------------------------------------------------------------------------
def _runtime(runtime=None):
    from .runtime import get_runtime
    return get_runtime(runtime)


def frame_violations(visibility, mask) -> int:
    """Pixels breaking the invariants: foreground not finite or outside [0, 1], background not
    NaN."""
    v = np.asarray(visibility)
    fg = np.asarray(mask, bool)
    with np.errstate(invalid='ignore'):
        bad_fg = fg & ~(np.isfinite(v) & (v >= 0.0) & (v <= 1.0))
    bad_bg = ~fg & ~np.isnan(v)
    return int(bad_fg.sum() + bad_bg.sum())


def render_checked(scene, camera, estimator=None):
    """(visibility, foreground mask, invariant violations) of one rendered frame."""
    from .gbuffer import render_gbuffer
    result = scene.render(camera, estimator)
    mask = render_gbuffer(scene.bvh, camera, runtime=scene.runtime).mask
    return result.visibility, mask, frame_violations(result.visibility, mask), result


def invariant_row(name, scene, camera, estimator=None, note='') -> Row:
    v, mask, bad, _ = render_checked(scene, camera, estimator)
    return row(name, bad, 0, f'{int(mask.sum())} fg px{"; " + note if note else ""}')


def device_sums(runtime, volume, settings, pos_voxel, normals):
    """Occlusion sums (N,) float32 of the AO kernels at continuous voxel coordinates."""
    from .ao import AOEstimator
    return AOEstimator(runtime, volume, settings).occlusion_voxel(pos_voxel, normals)


def lift_is_free(occ, pos_voxel, normals, lift=1.5):
    """(N,) bool: the receiver's full lift lands in an empty voxel (or outside the grid), so
    the kernels' contact rule does not shorten it (numpy_ref lifts by the full amount)."""
    p = np.floor(np.asarray(pos_voxel, np.float64) + lift * np.asarray(normals)).astype(int)
    nz, ny, nx = occ.shape
    inside = np.all((p >= 0) & (p < [nx, ny, nz]), axis=1)
    free = np.ones(len(p), bool)
    q = p[inside]
    free[inside] = occ[q[:, 2], q[:, 1], q[:, 0]] == 0
    return free


def numpy_sums(volume, settings, pos_voxel, normals):
    from . import numpy_ref
    p = np.asarray(pos_voxel, np.float32).astype(np.float64)
    n = np.asarray(normals, np.float32).astype(np.float64)
    return numpy_ref.occlusion(p, n, volume.elements_host,
                               settings.radius_world / volume.grid.voxel_size,
                               method=settings.method, rings=settings.rings,
                               sectors=settings.sectors, lift=settings.lift_vox,
                               tangent_slab=settings.tangent_slab_vox,
                               face_offset=settings.face_offset_vox)


def _transformed(mesh, scale, shift):
    from .mesh import Mesh
    return Mesh(mesh.vertices * scale + shift, mesh.faces, name=f'{mesh.name}*{scale:g}')


def _box(size=(1.0, 1.0, 1.0), at=(0.0, 0.0, 0.0)):
    import trimesh.creation as tc
    b = tc.box(size)
    b.apply_translation(at)
    return np.asarray(b.vertices), np.asarray(b.faces)


def _merge(*parts, name='mesh'):
    from .mesh import Mesh
    verts, faces, off = [], [], 0
    for v, f in parts:
        verts.append(v)
        faces.append(np.asarray(f) + off)
        off += len(v)
    return Mesh(np.concatenate(verts), np.concatenate(faces), name=name)


def blob_occupancy(shape, seed=0, holes=6):
    """A lumpy solid with tunnels: plenty of surface in every direction."""
    rng = np.random.default_rng(seed)
    z, y, x = np.indices(shape).astype(np.float64)
    c = (np.array(shape) - 1) / 2.0
    r = np.sqrt(((z - c[0]) / (0.38 * shape[0])) ** 2 + ((y - c[1]) / (0.38 * shape[1])) ** 2
                + ((x - c[2]) / (0.38 * shape[2])) ** 2)
    occ = r + 0.1 * rng.standard_normal(shape) < 1.0
    for _ in range(holes):  # tunnels and cavities
        p = rng.uniform(0.2, 0.8, 3) * np.array(shape)
        rad = rng.uniform(0.06, 0.12) * min(shape)
        occ &= ((z - p[0]) ** 2 + (y - p[1]) ** 2 + (x - p[2]) ** 2) > rad ** 2
    occ[[0, -1]] = 0
    occ[:, [0, -1]] = 0
    occ[:, :, [0, -1]] = 0
    return occ.astype(np.uint8)


def surface_receivers(occ, count, seed=0):
    """Receivers at empty voxels next to the solid, normals pointing away from it (voxel
    coordinates, jittered inside the voxel)."""
    from . import numpy_ref
    rng = np.random.default_rng(seed)
    e = numpy_ref.gradient_volume(occ)[..., :3]
    area = np.linalg.norm(e, axis=-1)
    cand = np.argwhere((area > 0.5) & (occ == 0))
    pick = cand[rng.choice(len(cand), min(count, len(cand)), replace=False)]
    z, y, x = pick.T
    n = e[z, y, x] / area[z, y, x, None]
    pos = np.stack([x, y, z], 1) + rng.uniform(0.2, 0.8, (len(pick), 3))
    free = lift_is_free(occ, pos, n)
    return pos[free], n[free]


# -- scale ----------------------------------------------------------------------------------
@case('scale')
def case_scale(runtime=None, full=False):
    """The same scene scaled by 1e-4 and 1e4 and moved 1e5 away: G-buffer, unprojection, AO
    and the ray-traced reference must not depend on the units."""
    from .ao import Unprojector
    from .camera import Camera
    from .gbuffer import render_gbuffer
    from .reference import reference_points
    from .scene import Scene
    from .scenes import demo_scene
    rt = _runtime(runtime)
    res, px = (64, 96) if full else (32, 48)
    base_mesh = demo_scene()
    cam0 = Camera.default_for_bounds(base_mesh.bounds, px, px)
    rows, base = [], None
    # reference probes: surface points of the base view
    for scale, shift in ((1.0, 0.0), (1e-4, 0.0), (1e4, 0.0), (1.0, 1e5), (1e-4, 1e5),
                         (1e4, 1e5)):
        offset = shift * np.array([1.0, -0.5, 1.0 / 3.0])
        mesh = _transformed(base_mesh, scale, offset)
        cam = Camera(cam0.eye * scale + offset, cam0.target * scale + offset, cam0.up,
                     cam0.fov_deg, px, px)
        scene = Scene(mesh, resolution=res, device=rt)
        gbuf = render_gbuffer(scene.bvh, cam, runtime=rt)
        vis, mask, bad, _ = render_checked(scene, cam)
        plist, pos, _, n, _ = Unprojector(rt).run(cam, gbuf.distance, gbuf.normal_world,
                                                  scene.grid, 'distance')
        order = np.argsort(plist.get()[:n])  # the compaction's group order is not fixed
        pos = pos.get().reshape(-1, 4)[:n, :3][order]
        pts = gbuf.pos_world[gbuf.mask][::7]
        nrm = gbuf.normal_world[gbuf.mask][::7]
        ref = reference_points(scene.bvh, pts, nrm, radius=scene.radius, samples=128,
                               runtime=rt).visibility
        here = dict(vis=vis, mask=mask, dist=gbuf.distance / scale, pos=pos, ref=ref,
                    voxel=scene.grid.voxel_size / scale, tri=gbuf.tri_id)
        if base is None:
            base = here
            rows.append(row('scale/invariants x1', bad, 0, f'{int(mask.sum())} fg px'))
            continue
        tag = f'x{scale:g}+{shift:g}'
        both = mask & base['mask']
        mismatch = int((mask != base['mask']).sum())
        # a ray through a shared edge may hit the other triangle after rounding: another normal
        # is another input, so AO is compared where the hit triangle is the same
        same_tri = both & (here['tri'] == base['tri'])
        other = int(both.sum() - same_tri.sum())
        d_ao = float(np.nanmax(np.abs(vis - base['vis'])[same_tri])) if same_tri.any() else 0.0
        rows.append(row(f'scale/ao {tag}', d_ao, 1e-3,
                        f'{mismatch} silhouette px differ, {other} hit the neighbouring '
                        f'triangle; {bad} invariant violations',
                        ok=d_ao <= 1e-3 and bad == 0 and mismatch + other <= 0.005 * both.sum()))
        d_g = np.abs(here['dist'][both] - base['dist'][both]).max() / base['voxel']
        rows.append(row(f'scale/gbuffer {tag}', d_g, 1e-3, 'hit distance, voxels'))
        same = len(pos) == len(base['pos'])
        d_p = float(np.abs(pos - base['pos']).max()) if same else np.inf
        rows.append(row(f'scale/unproject {tag}', d_p, 1e-3, 'voxel coordinates'))
        d_r = float(np.abs(ref - base['ref']).max()) if len(ref) == len(base['ref']) else 1.0
        rows.append(row(f'scale/reference {tag}', d_r, 2.0 / 128,
                        f'{len(ref)} points x 128 rays; bound = two ray flips'))
    return rows


# -- depth precision ------------------------------------------------------------------------
DEPTH_RATIOS = (1e-1, 1e-2, 1e-3, 1e-4, 1e-5, 1e-6)
DEPTH_FORMATS = ('window24', 'window32', 'reverse32', 'reverse-inf')
DEPTH_BOUND = 0.05  # voxels


def quantized_depth(view_z, fmt, near, far):
    """(depth float32, kind, far plane) in ``fmt``: window depth quantized to 24 bits or
    stored as float32, reverse-Z float32 with a finite or infinite far plane."""
    from .camera import depth_from_view_z
    with np.errstate(invalid='ignore', divide='ignore'):
        if fmt.startswith('window'):
            d = depth_from_view_z(view_z, 'window', near, far)
            d = np.where(np.isfinite(view_z), d, 1.0)
            if fmt == 'window24':
                d = np.round(d * (2 ** 24 - 1)) / (2 ** 24 - 1)
            return d.astype(np.float32), 'window', far
        f = far if fmt == 'reverse32' else np.inf
        d = depth_from_view_z(view_z, 'reverse', near, f)
        return np.where(np.isfinite(view_z), d, 0.0).astype(np.float32), 'reverse', f


@case('depth')
def case_depth(runtime=None, full=False):
    """World position error (voxels) of unprojecting quantized depth, near/far 1e-1..1e-6.

    ``floor`` is what the format itself allows: the float64 unprojection of the stored depth.
    Where it exceeds half the bound the format, not the kernel, is the limit: the row then
    passes when the kernel adds at most 10% + 0.01 voxel to it (noted 'format limit')."""
    from . import numpy_ref
    from .ao import Unprojector
    from .gbuffer import render_gbuffer
    from .scene import Scene
    from .scenes import demo_scene
    rt = _runtime(runtime)
    res, px = (256, 128) if full else (128, 64)
    scene = Scene(demo_scene(), resolution=res, device=rt)
    cam = scene.default_camera(px, px)
    gbuf = render_gbuffer(scene.bvh, cam, runtime=rt)
    grid = scene.grid
    fg = gbuf.mask
    z = gbuf.view_z
    pix = np.flatnonzero(fg.ravel())
    exact = numpy_ref.unproject(pix, gbuf.distance.ravel()[pix], cam, grid.origin_world,
                                grid.voxel_size)
    far = float(z[fg].max()) * 1.01
    rows = []
    for ratio in DEPTH_RATIOS:
        near = far * ratio
        for fmt in DEPTH_FORMATS:
            depth, kind, f = quantized_depth(np.where(fg, z, np.inf), fmt, near, far)
            plist, pos, _, n, _ = Unprojector(rt).run(cam, depth, gbuf.normal_world, grid,
                                                      kind, near, f)
            listed = np.sort(plist.get()[:n])
            order = np.argsort(plist.get()[:n])
            got = pos.get().reshape(-1, 4)[:n][order, :3]
            stored = depth.ravel()[pix].astype(np.float64)
            lost_expected = int((stored >= 1.0).sum() if kind == 'window' else
                                (stored <= 0.0).sum())
            keep = np.isin(pix, listed)
            floor_pos = numpy_ref.unproject(pix[keep], stored[keep], cam, grid.origin_world,
                                            grid.voxel_size, kind, near, f)
            err = np.linalg.norm(got[np.isin(listed, pix)] - exact[keep], axis=1)
            floor = np.linalg.norm(floor_pos - exact[keep], axis=1)
            e, fl = float(err.max()), float(floor.max())
            lost = len(pix) - int(keep.sum())
            limit = fl > 0.5 * DEPTH_BOUND
            bound = 1.1 * fl + 0.01 if limit else DEPTH_BOUND
            note = f'floor {fl:.2g}'
            if limit:
                note += ' (format limit)'
            if lost:
                note += f'; {lost} px fall on the far plane'
            rows.append(row(f'depth/{fmt} n/f={ratio:g}', e, bound, note,
                            ok=e <= bound and lost == lost_expected))
    return rows


# -- tiny distances -------------------------------------------------------------------------
def _lattice_receivers():
    """Points exactly on voxel centres, faces, edges and corners of a box's neighbourhood, with
    axis, edge-diagonal and corner-diagonal normals (voxel coordinates)."""
    normals = np.concatenate([np.eye(3), -np.eye(3), [[1, 1, 0], [0, -1, 1], [1, 1, 1],
                                                       [-1, 1, -1]]]).astype(np.float64)
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    bases = []
    for at in ([3.0, 8.0, 8.0], [8.0, 3.0, 8.0], [8.0, 8.0, 3.0], [12.0, 8.0, 8.0]):
        for frac in ([0.5, 0.5, 0.5], [0, 0.5, 0.5], [0, 0, 0.5], [0, 0, 0]):
            bases.append(np.array(at) + frac)
    pos = np.repeat(np.array(bases), len(normals), axis=0)
    nrm = np.tile(normals, (len(bases), 1))
    return pos, nrm


@case('tiny')
def case_tiny(runtime=None, full=False):
    """Occluders adjacent to the receiver, points exactly on voxel faces/edges/corners, r -> 0
    and grazing views."""
    from .ao import AOSettings, GradientVolume
    from .camera import Camera
    from .scene import Scene
    from .scenes import plane
    from .voxels import VoxelGrid
    rt = _runtime(runtime)
    rows = []
    occ = np.zeros((16, 16, 16), np.uint8)
    occ[4:12, 4:12, 4:12] = 1            # a box
    occ[8:10, 2:14, 12:14] = 1           # a bar touching it (adjacent occluder, a crease)
    occ[4:12, 12, 4:12] = 1              # a one-voxel sheet on top of the box
    volume = GradientVolume(rt, VoxelGrid(occ, np.zeros(3), 1.0), 'buffer')
    pos, nrm = _lattice_receivers()
    for method in ('formfactor', 'binned'):
        sums = {}
        for sched in ('item', 'group'):
            for skip in (False, True):
                s = AOSettings(5.0, method=method, schedule=sched, skip=skip, far_field=0.0)
                sums[sched, skip] = device_sums(rt, volume, s, pos, nrm)[0]
        base = sums['item', False]
        if method == 'formfactor':
            free = lift_is_free(occ, pos, nrm)
            ref = numpy_sums(volume, AOSettings(5.0, method=method), pos[free], nrm[free])
            err = np.abs(base[free] - ref).max() / max(ref.max(), 1e-3)
            rows.append(row('tiny/on-lattice formfactor vs float64', err, 1e-5,
                            f'{int(free.sum())} receivers on centres/faces/edges/corners '
                            '(free lift), relative'))
        spread = max(np.abs(v - base).max() for v in sums.values())
        rows.append(row(f'tiny/on-lattice {method} variants', spread, 1e-5 * max(base.max(), 1e-3),
                        'item/group x skip agree'))
        bad = sum(int((~np.isfinite(v) | (v < 0) | (v > 1.0 + 1e-6 if method == 'binned'
                                                     else v < 0)).sum()) for v in sums.values())
        rows.append(row(f'tiny/on-lattice {method} finite', bad, 0))
    # r -> 0: below a voxel nothing reaches the lifted receiver except real contact
    free = lift_is_free(occ, pos, nrm)
    for r in (1e-6, 1e-3, 0.5):
        s = AOSettings(r, far_field=0.0)
        got = device_sums(rt, volume, s, pos[free], nrm[free])[0]
        ref = numpy_sums(volume, s, pos[free], nrm[free])
        err = float(np.abs(got - ref).max()) if np.isfinite(got).all() else np.inf
        rows.append(row(f'tiny/radius {r:g} voxel', err, 1e-5, f'max occlusion {got.max():.3g}'))
    # grazing views of a flat slab: geometric normals and derived ones
    scene = Scene(plane(1.0, thickness=0.04), resolution=48 if not full else 96, radius=0.3,
                  device=rt)
    for deg in (1.0, 0.1, 0.01):
        a = np.radians(deg)
        cam = Camera((0.0, 2.5 * np.sin(a) + 1e-9, 2.5 * np.cos(a)), (0.0, 0.0, 0.0),
                     fov_deg=20, width=64, height=64)
        v, mask, bad, _ = render_checked(scene, cam)
        inner = mask & (np.abs(np.arange(64) - 32)[None, :] < 16)
        dark = float(1.0 - np.nanmin(v[inner])) if inner.any() else 0.0
        rows.append(row(f'tiny/grazing {deg:g} deg', bad, 0,
                        f'{int(mask.sum())} fg px, darkest interior {1 - dark:.3f}'))
        if mask.any():
            from .gbuffer import render_gbuffer
            g = render_gbuffer(scene.bvh, cam, runtime=rt)
            derived = scene.shade_depth(cam, g.view_z.astype(np.float32), 'linear')
            rows.append(row(f'tiny/grazing {deg:g} deg derived normals',
                            frame_violations(derived.visibility, g.mask), 0))
    return rows


# -- accumulation ---------------------------------------------------------------------------
@case('accumulation')
def case_accumulation(runtime=None, full=False):
    """Tens of thousands of form-factor terms per receiver: the float32 (Kahan + work-group
    tree) sums against float64 numpy, and bitwise run-to-run stability."""
    from .ao import AOSettings, GradientVolume
    from .voxels import VoxelGrid
    rt = _runtime(runtime)
    shape, radius, count = ((96, 96, 96), 40.0, 24) if full else ((64, 64, 64), 26.0, 12)
    occ = blob_occupancy(shape, seed=1, holes=10)
    volume = GradientVolume(rt, VoxelGrid(occ, np.zeros(3), 1.0), 'buffer')
    pos, nrm = surface_receivers(occ, count, seed=2)
    # receivers in the tunnels see the most surface; the normal points into the cavity
    ref = numpy_sums(volume, AOSettings(radius, method='formfactor'), pos, nrm)
    el = volume.elements_host[..., :3].astype(np.float64)
    area = np.abs(el).sum(-1) >= 1e-4
    zz, yy, xx = np.nonzero(area)
    centres = np.stack([xx, yy, zz], 1) + 0.5
    terms = [int((((centres - (p + 1.5 * n)) ** 2).sum(1) <= radius ** 2).sum())
             for p, n in zip(pos, nrm)]
    rows = []
    for sched, size in (('item', 64), ('group', 64), ('group', 256)):
        for skip in (False, True):
            s = AOSettings(radius, method='formfactor', schedule=sched, group_size=size,
                           skip=skip, far_field=0.0)
            runs = [device_sums(rt, volume, s, pos, nrm)[0] for _ in range(3)]
            rel = float((np.abs(runs[0] - ref) / np.maximum(ref, 1e-12)).max())
            label = f'{sched}{size if sched == "group" else ""}{" skip" if skip else ""}'
            rows.append(row(f'accumulation/{label} vs float64', rel, 1e-5,
                            f'{min(terms)}-{max(terms)} elements in range, relative'))
            unstable = sum(int((r.view(np.uint32) != runs[0].view(np.uint32)).sum())
                           for r in runs[1:])
            rows.append(row(f'accumulation/{label} bitwise stable', unstable, 0,
                            '3 runs, differing sums'))
    return rows


# -- extreme grids --------------------------------------------------------------------------
def largest_resolution(mesh, runtime, solid=True) -> int:
    """The largest resolution whose grid, with the AO stage's gradient volume, passes the
    memory checks (bisection over the checks only; nothing is allocated)."""
    from .voxels import MAX_RESOLUTION, check_memory, grid_for_bounds

    def fits(res):
        dims = grid_for_bounds(mesh.bounds, res)[2]
        try:
            check_memory(dims, solid, len(mesh.faces), runtime, elements=True)
            return True
        except VoxaoError:
            return False
    if fits(MAX_RESOLUTION):
        return MAX_RESOLUTION
    lo, hi = 1, MAX_RESOLUTION
    while hi - lo > 1:
        mid = (lo + hi) // 2
        lo, hi = (mid, hi) if fits(mid) else (lo, mid)
    return lo


@case('grids', heavy=True)
def case_grids(runtime=None, full=False):
    """Grids 1, 2 and 3 voxels wide, non-cubic (512x8x512), non-power-of-two, and the
    largest the device allows (one larger: a clear error)."""
    from .ao import AOSettings, GradientVolume
    from .camera import Camera
    from .mesh import Mesh
    from .scene import Scene
    from .scenes import demo_scene
    from .voxels import MAX_RESOLUTION, VoxelGrid
    rt = _runtime(runtime)
    rows = []
    rng = np.random.default_rng(4)
    for n in (1, 2, 3):
        worst, bad = 0.0, 0
        for fill in ('full', 'one', 'random'):
            occ = np.ones((n, n, n), np.uint8) if fill == 'full' else (
                rng.random((n, n, n)) < 0.5).astype(np.uint8)
            if fill == 'one':
                occ[:] = 0
                occ[0, 0, 0] = 1
            for storage in ('buffer', 'image3d', 'image2d_array'):
                volume = GradientVolume(rt, VoxelGrid(occ, np.zeros(3), 1.0), storage)
                pos = rng.uniform(-1.0, n + 1.0, (16, 3))
                nrm = rng.standard_normal((16, 3))
                nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
                for r in (0.5, 3.0, 40.0):
                    ref = numpy_sums(volume, AOSettings(r, method='formfactor'), pos, nrm)
                    for skip in (False, True):
                        s = AOSettings(r, method='formfactor', skip=skip,
                                       far_field=0.0)
                        got = device_sums(rt, volume, s, pos, nrm)[0]
                        bad += int((~np.isfinite(got)).sum())
                        worst = max(worst, float(np.abs(got - ref).max()))
        rows.append(row(f'grids/{n}x{n}x{n} vs float64', worst, 1e-5,
                        f'3 fills x 3 storages x 3 radii; {bad} non-finite',
                        ok=worst <= 1e-5 and bad == 0))
    demo = demo_scene()
    for res in (1, 2, 3):
        scene = Scene(demo, resolution=res, device=rt)
        rows.append(invariant_row(f'grids/scene resolution {res}', scene,
                                  scene.default_camera(32, 32),
                                  note='grid ' + 'x'.join(map(str, scene.grid.dims))))
    # non-cubic and non-power-of-two
    for shape in ((512, 8, 512) if full else (256, 8, 256), (51, 23, 37)):  # (nz, ny, nx)
        z, y, x = np.indices(shape)
        occ = np.zeros(shape, np.uint8)
        if shape[1] == 8:  # a bumpy floor in a flat grid, y up
            occ[:, 1:3] = 1
            occ[:, 3:6] |= ((np.sin(x / 9.0) * np.cos(z / 13.0))[:, 3:6] > 0.3).astype(np.uint8)
        else:
            occ = blob_occupancy(shape, seed=5, holes=3)
        volume = GradientVolume(rt, VoxelGrid(occ, np.zeros(3), 1.0), 'auto')
        pos, nrm = surface_receivers(occ, 24, seed=6)
        ref = numpy_sums(volume, AOSettings(6.0, method='formfactor'), pos, nrm)
        worst = 0.0
        for sched in ('item', 'group'):
            for skip in (False, True):
                s = AOSettings(6.0, method='formfactor', schedule=sched, skip=skip,
                               far_field=0.0)
                got = device_sums(rt, volume, s, pos, nrm)[0]
                worst = max(worst, float(np.abs(got - ref).max() / max(ref.max(), 1e-3)))
        rows.append(row(f'grids/{shape[2]}x{shape[1]}x{shape[0]} vs float64', worst, 1e-5,
                        f'{len(volume.pyramid.levels)} pyramid levels, relative'))
    # the largest grid: a flat quad reaches MAX_RESOLUTION; one more is refused
    quad = Mesh([[0, 0, 0], [1, 0, 0], [1, 0, 1], [0, 0, 1]], [[0, 2, 1], [0, 3, 2]],
                name='quad')
    res = MAX_RESOLUTION if full else 512
    scene = Scene(quad, resolution=res, device=rt, radius=0.05)
    cam = Camera((0.5, 1.0, 1.2), (0.5, 0.0, 0.5), fov_deg=30, width=32, height=32)
    rows.append(invariant_row(f'grids/flat quad at resolution {res}', scene, cam,
                              note='grid ' + 'x'.join(map(str, scene.grid.dims))
                              + f', {scene.volume.storage.kind}'))
    for label, fn in ((f'resolution {MAX_RESOLUTION + 1}',
                       lambda: Scene(quad, resolution=MAX_RESOLUTION + 1, device=rt)),):
        rows.append(_expect_error(f'grids/{label} refused', fn, 'out of range'))
    import trimesh.creation as tc
    cube = tc.box((1.0, 1.0, 1.0))
    cube = Mesh(np.asarray(cube.vertices), np.asarray(cube.faces), name='cube')
    top = largest_resolution(cube, rt)
    if top < MAX_RESOLUTION:
        rows.append(_expect_error(f'grids/cube resolution {top + 1} (largest {top}) refused',
                                  lambda: Scene(cube, resolution=top + 1, device=rt),
                                  'memory|allocates'))
    if full:
        r = min(top, 256)
        scene = Scene(cube, resolution=r, device=rt)
        rows.append(invariant_row(f'grids/cube at resolution {r}', scene,
                                  scene.default_camera(32, 32)))
    return rows


def _expect_error(name, fn, pattern) -> Row:
    """A row that passes when ``fn`` raises a VoxaoError whose message matches ``pattern``
    (regular expression), and fails on success or on any other exception."""
    import re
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


# -- extreme radii --------------------------------------------------------------------------
@case('radii')
def case_radii(runtime=None, full=False):
    """Radius below a voxel and beyond the whole grid: invariants, and the exact variants
    agree (a neighbourhood larger than the grid is clipped, not wrapped)."""
    from .scene import Scene
    from .scenes import demo_scene
    rt = _runtime(runtime)
    mesh = demo_scene()
    res = 48 if full else 32
    voxel = float(mesh.bounds[1].__sub__(mesh.bounds[0]).max()) / res
    rows = []
    for label, radius in (('0.01 voxel', 0.01 * voxel), ('0.5 voxel', 0.5 * voxel),
                          ('grid extent', res * voxel), ('3 diagonals', 3 * mesh.diagonal)):
        scene = Scene(mesh, resolution=res, radius=radius, device=rt)
        cam = scene.default_camera(32, 32)
        base, mask, bad, _ = render_checked(scene, cam, scene.with_settings(skip=False,
                                                                            far_field=0.0))
        spread = 0.0
        for changes in (dict(far_field=0.0), dict(schedule='group', far_field=0.0),
                        dict(schedule='group', skip=False, far_field=0.0)):
            v, _, b, _ = render_checked(scene, cam, scene.with_settings(**changes))
            bad += b
            spread = max(spread, float(np.nanmax(np.abs(v - base))) if mask.any() else 0.0)
        rows.append(row(f'radii/{label}', spread, 1e-5,
                        f'{bad} invariant violations, min V {np.nanmin(base):.3f}',
                        ok=spread <= 1e-5 and bad == 0))
    # beyond the grid's reach every radius gives the same AO (clamped, no integer overflow)
    scene = Scene(mesh, resolution=res, radius=3 * mesh.diagonal, device=rt)
    cam = scene.default_camera(32, 32)
    base = scene.render(cam).visibility
    for label, radius_vox in (('1e9 voxels', 1e9), ('3e9 voxels (> 2^31)', 3e9),
                              ('1e30 voxels', 1e30)):
        far_scene = Scene(mesh, resolution=res, radius=radius_vox * voxel, device=rt)
        v = far_scene.render(cam).visibility
        d = float(np.nanmax(np.abs(v - base)))
        rows.append(row(f'radii/{label}', d, 1e-5, 'against R = 3 diagonals'))
    return rows


# -- camera ---------------------------------------------------------------------------------
@case('camera')
def case_camera(runtime=None, full=False):
    """Eye inside the geometry, looking at nothing, at the grid boundary, fov 0.01 and 179
    degrees: invariants."""
    from .camera import Camera
    from .scene import Scene
    from .scenes import demo_scene
    rt = _runtime(runtime)
    scene = Scene(demo_scene(), resolution=48 if full else 32, device=rt)
    px = 48 if full else 32
    lo, hi = scene.grid.bounds_world
    centre = scene.mesh.bounds.mean(0)
    views = {
        'inside the sphere': Camera((-0.55, 0.32, -0.15), (1.0, 0.3, 1.0), fov_deg=60,
                                    width=px, height=px),
        'inside the floor slab': Camera((0.0, -0.025, 0.0), (1.0, -0.025, 0.3), fov_deg=60,
                                        width=px, height=px),
        'looking at nothing': Camera((0.0, 0.5, 3.0), (0.0, 0.5, 10.0), width=px, height=px),
        'on the grid corner': Camera(lo, centre, width=px, height=px),
        'on the grid face': Camera((centre[0], centre[1], hi[2]), centre, width=px, height=px),
        'fov 0.01 deg': Camera((0.3, 0.4, 3.0), (0.45, 0.225, -0.45), fov_deg=0.01,
                               width=px, height=px),
        'fov 179 deg': Camera((0.3, 0.6, 1.0), centre, fov_deg=179.0, width=px, height=px),
    }
    rows = []
    for label, cam in views.items():
        for sched in ('item', 'group'):
            rows.append(invariant_row(f'camera/{label} {sched}', scene, cam,
                                      scene.with_settings(schedule=sched)))
    return rows


# -- meshes ---------------------------------------------------------------------------------
@case('meshes', heavy=True)
def case_meshes(runtime=None, full=False):
    """Degenerate triangles, duplicated faces, non-manifold edges, self-intersecting parts, an
    open surface (the bunny), a single triangle, a million triangles."""
    from .mesh import Mesh, load_mesh
    from .scene import Scene
    from .scenes import demo_scene
    rt = _runtime(runtime)
    res, px = (64, 48) if full else (40, 32)
    rows = []
    demo = demo_scene()
    base = Scene(demo, resolution=res, device=rt)
    cam = base.default_camera(px, px)
    v0, mask0, bad0, _ = render_checked(base, cam)
    rows.append(row('meshes/demo', bad0, 0))
    # degenerate triangles: repeated vertices and collinear corners added to the demo
    n = len(demo.vertices)
    # (on the floor's top face: a zero-area triangle off the surface is voxelized as the
    # segment it is, a documented choice of the voxelizer, and would add an occluder)
    extra_v = np.array([[0.1, 0.0, 0.3], [0.5, 0.0, 0.3], [0.9, 0.0, 0.3]])
    faces = np.concatenate([demo.faces, [[0, 0, 1], [5, 5, 5], [n, n + 1, n + 2]]])
    degen = Mesh(np.concatenate([demo.vertices, extra_v]), faces, name='degenerate')
    for label, mesh in (('degenerate triangles', degen),
                        ('duplicated faces', Mesh(demo.vertices,
                                                  np.concatenate([demo.faces,
                                                                  demo.faces[::-1, ::-1]]),
                                                  name='duplicated'))):
        scene = Scene(mesh, resolution=res, device=rt)
        v, mask, bad, _ = render_checked(scene, cam)
        both = mask & mask0
        diff = float(np.nanmax(np.abs(v - v0)[both])) if both.any() else 0.0
        rows.append(row(f'meshes/{label} vs clean', diff, 1e-5,
                        f'{bad} invariant violations, {int((mask != mask0).sum())} px differ',
                        ok=diff <= 1e-5 and bad == 0))
    # non-manifold: a fin on a box edge (three faces on one edge), two boxes sharing an edge
    fin_v = np.array([[0.5, 0.5, -0.5], [0.5, 0.5, 0.5], [1.2, 1.2, 0.5], [1.2, 1.2, -0.5]])
    nonmanifold = _merge(_box(), (fin_v, [[0, 1, 2], [0, 2, 3]]), _box(at=(1.0, 1.0, 0.0)),
                         name='nonmanifold')
    # self-intersecting: two interpenetrating boxes and a box through a sphere
    import trimesh.creation as tc
    ball = tc.icosphere(subdivisions=3, radius=0.6)
    selfx = _merge(_box(), _box((0.4, 2.0, 0.4), (0.3, 0.2, 0.1)),
                   (np.asarray(ball.vertices) + [0.5, 0.5, 0.5], np.asarray(ball.faces)),
                   name='self-intersecting')
    single = Mesh([[0, 0, 0], [1, 0, 0], [0, 1, 0.2]], [[0, 1, 2]], name='triangle')
    cases = [('non-manifold edges', nonmanifold), ('self-intersecting', selfx),
             ('single triangle', single)]
    from .reference import reference_ao
    for label, mesh in cases:
        scene = Scene(mesh, resolution=res, device=rt)
        c = scene.default_camera(px, px)
        v, mask, bad, _ = render_checked(scene, c)
        ref = reference_ao(scene.bvh, c, radius=scene.radius, samples=64, runtime=rt,
                           progress=False).visibility
        err = float(np.nanmean(np.abs(v - ref))) if mask.any() else 0.0
        rows.append(row(f'meshes/{label}', bad, 0,
                        f'mean |V - reference| {err:.3f}; odd columns '
                        f'{scene.grid.stats.get("odd_columns")}'))
        rows.append(row(f'meshes/{label} vs reference (mean)', err, 0.1,
                        '64 rays/px reference'))
    # open surface
    path = _shared_mesh('stanford-bunny.obj')
    if path is not None:
        bunny = load_mesh(path)
        scene = Scene(bunny, resolution=res, device=rt)
        rows.append(invariant_row('meshes/bunny (open)', scene, scene.default_camera(px, px),
                                  note=f'odd columns {scene.grid.stats.get("odd_columns")}'))
    else:
        rows.append(row('meshes/bunny (open)', 0, 0, 'skipped: mesh not available'))
    # many triangles: a field of icospheres
    sub, copies = (6, 16) if full else (4, 8)   # 1.3 M / 20 k triangles
    sph = tc.icosphere(subdivisions=sub, radius=0.4)
    parts = [(np.asarray(sph.vertices) + [i % 4, 0.0, i // 4], np.asarray(sph.faces))
             for i in range(copies)]
    many = _merge(*parts, (np.array([[-1, -0.45, -1], [4, -0.45, -1], [4, -0.45, 4],
                                     [-1, -0.45, 4]], float), [[0, 2, 1], [0, 3, 2]]),
                  name='many')
    t0 = time.perf_counter()
    scene = Scene(many, resolution=res * 2, device=rt)
    rows.append(invariant_row(f'meshes/{len(many.faces)} triangles', scene,
                              scene.default_camera(px, px),
                              note=f'setup {time.perf_counter() - t0:.1f} s'))
    return rows


def _shared_mesh(name):
    import pathlib
    here = pathlib.Path(__file__).resolve().parents[1]
    for folder in (os.environ.get('VOXAO_MESHES'), here.parent / 'shared' / 'meshes',
                   here / 'shared' / 'meshes'):
        if folder and (pathlib.Path(folder) / name).exists():
            return pathlib.Path(folder) / name
    return None


# -- variants agree -------------------------------------------------------------------------
GROUP_SIZES = (1, 16, 64, 256, 1024)
FAR_FIELD_RMSE = 0.005  # issue 7: the far field's RMSE vs the reference may exceed the exact's by this


@case('variants')
def case_variants(runtime=None, full=False):
    """Every schedule x storage x work-group size x skip/far-field: exact variants agree to
    1e-5; against a ray-traced reference the far field's RMSE is at most 0.005 above the exact
    sum's."""
    from .metrics import rmse
    from .reference import reference_ao
    from .runtime import Runtime
    from .scene import Scene
    from .scenes import demo_scene
    rt = _runtime(runtime)
    res, px = (64, 48) if full else (40, 32)
    mesh = demo_scene()
    rows = []
    for radius in (None, 1.2):
        base = {}   # per method: buffer / item / no skip
        worst_exact, worst_far, n_var, ref = 0.0, -np.inf, 0, None
        for storage in ('buffer', 'image3d', 'image2d_array'):
            scene = Scene(mesh, resolution=res, radius=radius, storage=storage, device=rt)
            cam = scene.default_camera(px, px)
            if ref is None:
                ref = reference_ao(scene.bvh, cam, radius=scene.radius, samples=512,
                                   runtime=rt, progress=False).visibility
            for method in ('binned',) if not full else ('binned', 'formfactor'):
                for sched, size in [('item', 64)] + [('group', g) for g in GROUP_SIZES]:
                    for skip, far in ((False, 0.0), (True, 0.0), (True, 2.0)):
                        est = scene.with_settings(method=method, schedule=sched,
                                                  group_size=size, skip=skip, far_field=far)
                        v, mask, bad, _ = render_checked(scene, cam, est)
                        n_var += 1
                        if bad:
                            worst_exact = np.inf
                        if method not in base:
                            base[method] = v
                            continue
                        d = np.abs(v - base[method])[mask]
                        if far == 0.0:
                            worst_exact = max(worst_exact, float(d.max()))
                        else:
                            worst_far = max(worst_far, rmse(v, ref) - rmse(base[method], ref))
        r = f'{scene.estimator.radius_vox:.0f} voxels'
        rows.append(row(f'variants/exact, radius {r}', worst_exact, 1e-5,
                        f'{n_var} variants vs buffer/item/no-skip'))
        rows.append(row(f'variants/far field RMSE - exact RMSE, radius {r}', worst_far,
                        FAR_FIELD_RMSE, 'both against a 512-sample ray-traced reference'))
    # a device with little local memory: large binned groups are clipped, not failed
    small = Runtime(context=rt.context)
    small.properties = dict(small.properties, local_mem_bytes=48 * 1024)
    scene = Scene(mesh, resolution=res, device=small)
    cam = scene.default_camera(px, px)
    est = scene.with_settings(schedule='group', group_size=1024)
    v, mask, bad, result = render_checked(scene, cam, est)
    ref = scene.render(cam, scene.with_settings(schedule='item')).visibility
    d = float(np.nanmax(np.abs(v - ref))) if mask.any() else 0.0
    rows.append(row('variants/group 1024 with 48 KiB local memory', d, 1e-5,
                    f'ran with {result.stats.get("group_size")} items',
                    ok=d <= 1e-5 and bad == 0))
    return rows


# -- bad input ------------------------------------------------------------------------------
def bad_input_cli_cases(folder):
    """(label, argv, expected message part) for bad input at the CLI; files live in
    ``folder``."""
    p = lambda name: os.path.join(folder, name)  # noqa: E731
    with open(p('garbage.ply'), 'wb') as fh:
        fh.write(b'ply\nformat binary_little_endian 1.0\nelement vertex 99\n\x00\x01')
    with open(p('empty.obj'), 'w') as fh:
        fh.write('# no faces\nv 0 0 0\n')
    with open(p('nan.obj'), 'w') as fh:
        fh.write('v 0 0 0\nv 1 nan 0\nv 0 1 0\nf 1 2 3\n')
    with open(p('inf.obj'), 'w') as fh:
        fh.write('v 0 0 0\nv 1 inf 0\nv 0 1 0\nf 1 2 3\n')
    with open(p('mesh.xyz'), 'w') as fh:
        fh.write('1 2 3\n')
    with open(p('tri.obj'), 'w') as fh:
        fh.write('v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n')
    os.makedirs(p('folder.obj'), exist_ok=True)
    _bad_input_files(folder)
    out = ['--out', p('out.png')]
    small = ['--size', '16x16', '--resolution', '8']
    return [
        ('missing mesh', ['render', p('missing.obj'), *out], 'not found'),
        ('unreadable mesh', ['render', p('garbage.ply'), *small, *out], 'cannot read'),
        ('folder as mesh', ['render', p('folder.obj'), *out], 'folder'),
        ('unsupported format', ['render', p('mesh.xyz'), *out], 'unsupported'),
        ('empty mesh', ['render', p('empty.obj'), *out], 'empty|no triangles|not a triangle'),
        ('NaN vertices', ['render', p('nan.obj'), *out], 'NaN or infinite'),
        ('inf vertices', ['render', p('inf.obj'), *out], 'NaN or infinite'),
        ('eye = target', ['render', p('tri.obj'), '--eye', '0,0,1', '--target', '0,0,1',
                          *out], 'coincide'),
        ('up parallel to view', ['render', p('tri.obj'), '--eye', '0,3,0', '--target',
                                 '0,0,0', *out], 'parallel'),
        ('size 0', ['render', p('tri.obj'), '--size', '0x16', *out], 'size'),
        ('absurd size', ['render', p('tri.obj'), '--size', '16000x16000', '--resolution',
                         '8', *out], 'memory|allocates|too large'),
        ('resolution 0', ['render', p('tri.obj'), '--resolution', '0', *out], 'positive'),
        ('absurd resolution', ['render', p('tri.obj'), '--resolution', '100000', *out],
         'out of range'),
        ('radius 0', ['render', p('tri.obj'), '--radius', '0', *out], 'positive'),
        ('radius NaN', ['render', p('tri.obj'), '--radius', 'nan', *out], 'positive'),
        ('negative radius', ['render', p('tri.obj'), '--radius=-2', *out], 'positive'),
        ('voxelize resolution 0', ['voxelize', p('tri.obj'), '--resolution', '0', '--out',
                                   p('v.binvox')], 'positive'),
        ('reference samples 0', ['reference', p('tri.obj'), '--samples', '0', '--npy',
                                 p('r.npy')], 'positive'),
        ('output folder missing', ['render', p('tri.obj'), *small, '--out',
                                   p('nowhere/x.png')], 'does not exist'),
        # non-UTF-8 and damaged files
        ('truncated binary STL', ['render', p('cut.stl'), *small, *out], 'truncated binary STL'),
        # extreme numbers
        ('mesh scaled 1e15', ['render', p('huge.obj'), *small, *out], 'rescale'),
        ('mesh scaled 1e-15', ['render', p('tiny.obj'), *small, *out], 'rescale'),
        ('tiny mesh far from the origin', ['render', p('tiny_far.obj'), *small, *out],
         'default view cannot be placed'),
        ('eye 1e300', ['render', p('tri.obj'), *small, '--eye', '1e300,1e300,1e300', *out],
         'too far'),
        ('voxelize margin 1e300', ['voxelize', p('tri.obj'), '--resolution', '8', '--margin',
                                   '1e300', '--out', p('v.binvox')], 'smaller --margin'),
        ('far field 1e300', ['render', p('tri.obj'), *small, '--far-field', '1e300', *out],
         'at most'),
        ('voxelize to .xyz', ['voxelize', p('tri.obj'), '--resolution', '8', '--out',
                              p('v.xyz')], r'\.binvox'),
        # output formats
        ('unknown image extension', ['render', p('tri.obj'), *small, '--out', p('o.xyz')],
         'unknown image extension'),
        ('16-bit JPEG', ['render', p('tri.obj'), *small, '--png-bits', '16', '--out',
                         p('o.jpg')], '16-bit'),
        # compare
        ('compare no shared foreground', ['compare', p('left.npy'), p('right.npy')],
         'share no foreground'),
        ('compare 8-bit image', ['compare', p('u8.npy'), p('right.npy')], '8-bit'),
        ('compare background 0', ['compare', p('bg0.npy'), p('right.npy')],
         'no NaN background'),
        ('compare negative se', ['compare', p('right.npy'), p('right.npy'), '--ref-se',
                                 p('negse.npy')], 'negative'),
        ('compare complex image', ['compare', p('complex.npy'), p('right.npy')],
         'real-valued'),
        ('compare damaged .npy', ['compare', p('huge.npy'), p('right.npy')],
         'not a readable .npy'),
    ]


def _bad_input_files(folder):
    """The damaged, extreme and misused files of :func:`bad_input_cli_cases`."""
    import trimesh
    p = lambda name: os.path.join(folder, name)  # noqa: E731
    box = trimesh.creation.box()
    box.export(p('box.stl'))
    with open(p('box.stl'), 'rb') as fh:
        data = fh.read()
    with open(p('cut.stl'), 'wb') as fh:
        fh.write(data[:len(data) // 2])
    with open(p('latin1.obj'), 'wb') as fh:
        fh.write(b'# caf\xe9 cr\xe8me (Latin-1)\nv 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n')
    for name, scale in (('huge.obj', 1e15), ('tiny.obj', 1e-15)):
        with open(p(name), 'w') as fh:
            fh.write(f'v 0 0 0\nv {scale} 0 0\nv 0 {scale} 0\nf 1 2 3\n')
    with open(p('tiny_far.obj'), 'w') as fh:
        fh.write('v 1e5 0 0\nv 100000.00000001 0 0\nv 1e5 1e-8 0\nf 1 2 3\n')
    left = np.full((16, 16), np.nan, np.float32)
    left[:4] = 0.5
    right = np.full((16, 16), np.nan, np.float32)
    right[8:] = np.linspace(0.1, 0.9, 128).reshape(8, 16)
    for name, arr in (('left', left), ('right', right), ('u8', np.nan_to_num(right * 255)
                                                         .astype(np.uint8)),
                      ('bg0', np.nan_to_num(right)), ('negse', -0.01 * np.nan_to_num(right)),
                      ('complex', right.astype(np.complex64))):
        np.save(p(f'{name}.npy'), arr)
    with open(p('huge.npy'), 'wb') as fh:  # a header announcing 8 TB over 64 bytes of data
        np.lib.format.write_array_header_1_0(fh, {'descr': '<f8', 'fortran_order': False,
                                                  'shape': (10 ** 6, 10 ** 6)})
        fh.write(b'\0' * 64)


def run_cli(argv):
    """(exit status, stderr lines) of ``voxao argv`` run in this process."""
    from .cli import main
    err, out = io.StringIO(), io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(out):
        try:
            status = main(list(argv))
        except SystemExit as exc:  # argparse --help and friends
            status = exc.code
    return status, err.getvalue().strip().splitlines()


def cli_error_ok(status, lines, pattern):
    import re
    return (status not in (0, None) and len(lines) >= 1
            and lines[-1].startswith('voxao: error:') and re.search(pattern, lines[-1])
            is not None and not any('Traceback' in line for line in lines))


@contextlib.contextmanager
def no_opencl_platform():
    """pyopencl.get_platforms() raising as with no ICD installed, and no cached runtime."""
    import pyopencl as cl
    from . import runtime as rtmod
    saved_get, saved_cache = cl.get_platforms, dict(rtmod._DEFAULT)

    def none():
        raise cl.LogicError('clGetPlatformIDs failed: PLATFORM_NOT_FOUND_KHR')
    cl.get_platforms = none
    rtmod._DEFAULT.clear()
    try:
        yield
    finally:
        cl.get_platforms = saved_get
        rtmod._DEFAULT.clear()
        rtmod._DEFAULT.update(saved_cache)


@contextlib.contextmanager
def native_stderr_silenced():
    """File descriptor 2 pointed at /dev/null: the OpenCL compiler (PoCL's clang) prints its
    diagnostics there directly, below Python's sys.stderr; the build log reaches the user
    in the VoxaoError instead."""
    sys.stderr.flush()
    saved = os.dup(2)
    try:
        with open(os.devnull, 'wb') as null:
            os.dup2(null.fileno(), 2)
        yield
    finally:
        os.dup2(saved, 2)
        os.close(saved)


@contextlib.contextmanager
def broken_kernel_source(text='__kernel void voxao_broken(__global float *x) '
                              '{ x[0] = undefined_identifier; }'):
    """Runtime.program builds ``text`` whatever file it is asked for."""
    from . import runtime as rtmod
    saved = rtmod.kernel_source
    rtmod.kernel_source = lambda filename: text
    try:
        yield
    finally:
        rtmod.kernel_source = saved


@case('bad_input')
def case_bad_input(runtime=None, full=False):
    """Bad input at the CLI and the Python API: one clear line, non-zero exit, no traceback;
    an existing output file is never truncated."""
    from .camera import Camera
    from .runtime import Runtime
    from .scene import Scene
    from .scenes import demo_scene
    rt = _runtime(runtime)
    rows = []
    with tempfile.TemporaryDirectory() as folder:
        for label, argv, pattern in bad_input_cli_cases(folder):
            status, lines = run_cli(argv)
            ok = cli_error_ok(status, lines, pattern)
            rows.append(row(f'bad_input/cli {label}', 0 if ok else 1, 0,
                            (lines[-1] if lines else f'exit {status}, no message')[:90]))
        # a Latin-1 comment is not an error: the mesh renders
        status, lines = run_cli(['render', os.path.join(folder, 'latin1.obj'), '--size',
                                 '16x16', '--resolution', '8', '--out',
                                 os.path.join(folder, 'latin1.png')])
        ok = status == 0 and os.path.exists(os.path.join(folder, 'latin1.png'))
        rows.append(row('bad_input/cli Latin-1 OBJ comment renders', 0 if ok else 1, 0,
                        f'exit {status}' + (f': {lines[-1][:80]}' if lines else '')))
        # no OpenCL platform at all
        with no_opencl_platform():
            status, lines = run_cli(['render', os.path.join(folder, 'tri.obj'), '--out',
                                     os.path.join(folder, 'o.png')])
        rows.append(row('bad_input/cli no OpenCL platform',
                        0 if cli_error_ok(status, lines, 'pocl') else 1, 0,
                        (lines[-1] if lines else '')[:90]))
        # kernel build failure carries the build log
        fresh = Runtime(context=rt.context)
        with broken_kernel_source(), native_stderr_silenced():
            rows.append(_expect_error('bad_input/api kernel build failure',
                                      lambda: fresh.program('broken.cl'),
                                      'undefined_identifier'))
        rows.append(_expect_error('bad_input/api missing kernel file',
                                  lambda: Runtime(context=rt.context).program('nope.cl'),
                                  'missing'))
        # existing output survives a failed write (temp file + rename)
        target = os.path.join(folder, 'keep.png')
        with open(target, 'wb') as fh:
            fh.write(b'precious')
        import imageio.v3 as iio
        saved = iio.imwrite

        def failing(path, *args, **kwargs):
            with open(path, 'wb') as fh:
                fh.write(b'\x89PNG half')
            raise OSError(28, 'No space left on device')
        iio.imwrite = failing
        try:
            status, lines = run_cli(['render', os.path.join(folder, 'tri.obj'), '--size',
                                     '16x16', '--resolution', '8', '--out', target])
        finally:
            iio.imwrite = saved
        with open(target, 'rb') as fh:
            kept = fh.read() == b'precious'
        leftovers = [f for f in os.listdir(folder) if f.startswith('.voxao-')]
        ok = kept and not leftovers and cli_error_ok(status, lines, 'No space')
        rows.append(row('bad_input/cli failed write keeps the old file', 0 if ok else 1, 0,
                        (lines[-1] if lines else '')[:90]))
    # the Python API
    scene = Scene(demo_scene(), resolution=16, device=rt)
    cam = scene.default_camera(16, 12)
    depth = np.full((12, 16), 0.5, np.float32)
    api = [
        ('depth shape mismatch', lambda: scene.shade_depth(cam, depth.T, 'linear'),
         'camera is 16x12'),
        ('window depth without planes', lambda: scene.shade_depth(cam, depth, 'window'),
         'near and far'),
        ('window depth with near 0', lambda: scene.shade_depth(
            cam, depth, 'window', 0.0, 10.0, normals=np.zeros((12, 16, 3))), 'near'),
        ('unknown depth kind', lambda: scene.shade_depth(cam, depth, 'log', 1.0, 2.0,
                                                         normals=np.zeros((12, 16, 3))),
         'unknown depth kind'),
        ('radius 0', lambda: Scene(demo_scene(), resolution=8, radius=0.0, device=rt),
         'positive'),
        ('radius inf', lambda: Scene(demo_scene(), resolution=8, radius=np.inf, device=rt),
         'positive'),
        ('resolution 0', lambda: Scene(demo_scene(), resolution=0, device=rt), 'out of range'),
        ('resolution 2.5', lambda: Scene(demo_scene(), resolution=2.5, device=rt),
         'integer'),
        ('absurd frame', lambda: scene.render(Camera((0, 0, 5), (0, 0, 0), width=16384,
                                                     height=16384)), 'memory|allocates'),
        ('unknown storage', lambda: Scene(demo_scene(), resolution=8, storage='tape',
                                          device=rt), 'storage'),
        ('group size 3', lambda: scene.with_settings(schedule='group', group_size=3),
         'power of two'),
    ]
    api += api_misuse_cases(scene, cam, rt)
    for label, fn, pattern in api:
        rows.append(_expect_error(f'bad_input/api {label}', fn, pattern))
    return rows


def api_misuse_cases(scene, cam, rt):
    """(label, call, expected message part) for Python API misuse: arrays of the wrong shape
    or type, objects of another scene, released storage, unusable depth buffers."""
    from .camera import depth_from_view_z
    from .gbuffer import render_gbuffer
    from .mesh import Mesh
    from .scene import Scene
    from .scenes import demo_scene
    verts = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0]], float)
    other = Scene(demo_scene(), resolution=8, device=rt)
    released = Scene(demo_scene(), resolution=8, device=rt)
    released.volume.storage.release()
    gb = render_gbuffer(scene.bvh, cam, runtime=rt)
    near, far = cam.near_far_for_bounds(scene.mesh.bounds)
    z = (gb.pos_world - cam.eye) @ cam.basis()[2]
    window = np.where(gb.mask, depth_from_view_z(z, 'window', near, far), 1.0)
    reverse = np.where(gb.mask, depth_from_view_z(z, 'reverse', near, far), 0.0)
    linear = np.where(gb.mask, z, np.nan)
    shade = scene.shade_depth
    return [
        ('Mesh with quads', lambda: Mesh(verts, [[0, 1, 3, 2]]), r'shape \(F, 3\)'),
        ('Mesh with (n, 2) vertices', lambda: Mesh(verts[:, :2], [[0, 1, 2]]), r'\(V, 3\)'),
        ('Mesh with (n, 4) vertices', lambda: Mesh(np.zeros((4, 4)), [[0, 1, 2]]), r'\(V, 3\)'),
        ('Mesh with fractional indices', lambda: Mesh(verts, [[0, 1.5, 2]]), 'whole-number'),
        ('Mesh scaled 1e14', lambda: Mesh(verts * 1e14, [[0, 1, 2]]), 'rescale'),
        ('Mesh scaled 1e-14', lambda: Mesh(verts * 1e-14, [[0, 1, 2]]), 'rescale'),
        ('Scene(device=0)', lambda: Scene(demo_scene(), resolution=8, device=0),
         'device must be a spec'),
        ('rings=2.5', lambda: scene.with_settings(rings=2.5), 'whole number'),
        ('estimator of another scene', lambda: scene.render(cam, estimator=other.estimator),
         'another Scene'),
        ('render after releasing the storage', lambda: released.render(
            released.default_camera(16, 12)), 'released'),
        ('negative linear depth', lambda: shade(cam, -linear, 'linear'), 'negative'),
        ('window depth above 1', lambda: shade(cam, window * 2, 'window', near, far),
         r'\[0, 1\]'),
        ('uint8 depth', lambda: shade(cam, (window * 255).astype(np.uint8), 'window', near,
                                      far), 'float32'),
        ('reverse-Z passed as window', lambda: shade(cam, reverse, 'window', near, far),
         'kind="reverse"'),
        ('depth without foreground', lambda: shade(cam, np.ones_like(window), 'window', near,
                                                   far), 'no foreground'),
        ('depth with other near/far', lambda: shade(cam, window, 'window', 50 * near,
                                                    50 * far), 'near/far'),
        ('normals of the wrong shape', lambda: shade(cam, window, 'window', near, far,
                                                     normals=np.zeros((12, 16))),
         'normals have shape'),
    ]


# -- running --------------------------------------------------------------------------------
def run_case(name, runtime=None, full=False):
    """Rows of one case, each timed; an exception becomes one failed row."""
    fn, _ = CASES[name]
    t0 = time.perf_counter()
    try:
        rows = fn(runtime, full)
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


def add_arguments(parser):
    parser.add_argument('--full', action='store_true',
                        help='full sizes (a million triangles, 2048 grids, larger '
                        'neighbourhoods); minutes on a CPU')
    parser.add_argument('--case', action='append', choices=sorted(CASES), metavar='NAME',
                        help=f'run only this case (repeatable): {", ".join(CASES)}')
    parser.add_argument('--device', help='OpenCL device (as for render)')
    parser.add_argument('--json', help='also write the rows as JSON')


def run(args) -> int:
    import json
    from .files import atomic_path
    from .runtime import get_runtime
    rt = get_runtime(args.device)
    names = args.case or list(CASES)
    t0 = time.perf_counter()
    all_rows = []
    print(f'voxao stress on {rt.name} ({"full" if args.full else "default"} sizes)')
    for name in names:
        rows = run_case(name, rt, args.full)
        all_rows += rows
        print(format_table(rows), flush=True)
    failed = [r for r in all_rows if not r.ok]
    print(f'{len(all_rows) - len(failed)}/{len(all_rows)} rows pass in '
          f'{time.perf_counter() - t0:.0f} s' + (f'; FAILED: {", ".join(r.case for r in failed)}'
                                                  if failed else ''))
    if args.json:
        with atomic_path(args.json, '.json') as tmp:
            with open(tmp, 'w') as fh:
                json.dump([dict(case=r.case, error=None if not np.isfinite(r.error) else r.error,
                                bound=r.bound, ok=r.ok, seconds=r.seconds, note=r.note)
                           for r in all_rows], fh, indent=1)
    return 1 if failed else 0
