"""Ray-traced reference AO: the ground truth every AO method is measured against.

Monte Carlo on the device (``cl/reference.cl``) against the triangle mesh itself, with the
project's definition of visibility::

    V(x) = 1 - (1/pi) * integral over the hemisphere of n of occluded(x, w, R) cos(theta) dw

``occluded`` = a ray from x in direction w hits geometry (either side of any triangle) at a
distance below the AO radius R; n = the geometric normal facing the camera
(``GBuffer.normal_world``).

Estimator: S cosine-weighted directions per point from the 2D Sobol sequence with a
per-point Cranley-Patterson rotation (seeded hash), so every ray is an unbiased Bernoulli
sample of the occluded fraction and V = 1 - hits / S. Hit counts are integers and sample
indices global: a given (device, seed, S) gives the same bits however the work was batched
or resumed.

Standard error: the Bernoulli / i.i.d. formula ``sqrt(p (1 - p) / S)`` with p = hits / S
(``std_error``; the progressive stop uses p = (hits + 1/2) / (S + 1) instead, see
:func:`stopping_se`, so it never stops on pixels that merely have not been hit yet).
Randomised QMC usually does better than i.i.d. sampling, so this is a conservative estimate
of the per-pixel error; it is 0 where all S rays agree (p = 0 or 1), which is honest only for
S large enough (a pixel with true p = 1e-3 gives p = 0 on most runs of S = 64).

Ray origin offset (``offset``): origin = x + eps n with
``eps = offset * diagonal + 8 * 2^-24 * (distance to the eye, for unrefined G-buffer points)``;
the default ``offset = 1e-5`` is about 200x the float32 rounding of a position in the BVH's
local frame (|p| <= diagonal / 2, so half an ulp is < 3e-8 diagonal) and biases V only by
occluders closer than eps. G-buffer positions are first re-intersected in float64 with the
plane of the hit triangle (when the G-buffer has triangle ids), so their error does not grow
with the camera distance.
"""
from __future__ import annotations

import math
import sys
import time
from dataclasses import dataclass, field

import numpy as np

from .bvh import TRACE_LEAF_SIZE, as_bvh
from .errors import VoxaoError

REFERENCE_FILE = 'reference.cl'
REFERENCE_LOCAL = 64
#: samples one work-item traces per launch (the kernel loops over them)
PER_ITEM = 32
#: default relative ray-origin offset (times the scene diagonal)
DEFAULT_OFFSET = 1e-5
#: rays per kernel launch (CPU device / others); about 1 s at PoCL's rate on 2 cores
BATCH_RAYS_CPU = 1 << 21
BATCH_RAYS_GPU = 1 << 24
#: first pass of a progressive run (samples per point)
FIRST_PASS = 64
#: most samples per point in one pass (bounds one launch's time and hit buffer)
MAX_PASS = 1 << 16
#: rays above which the progress bar shows by default (on a terminal)
PROGRESS_MIN_RAYS = 1 << 25


@dataclass
class ReferenceResult:
    """Output of :func:`reference_ao` / :func:`reference_points`.

    * ``visibility``: float32 V, (H, W) with NaN on background (or (N,) for points).
    * ``std_error``: float32 standard error of V, same shape (NaN on background).
    * ``hits``: int64 occluded-ray counts, same shape (-1 on background).
    * ``samples``: rays per pixel/point actually traced (equal for all of them).
    * ``stats``: ``rays``, ``ms`` (summed kernel time), ``wall_ms``, ``rays_per_s``
      (kernel time), ``passes``, ``mean_se``, ``max_se``, ``radius``, ``offset_world``
      (median eps), ``seed``, ``device``, ``target_se`` and ``stopped`` ('target' or
      'budget').
    """

    visibility: np.ndarray
    std_error: np.ndarray
    hits: np.ndarray
    samples: int
    stats: dict = field(default_factory=dict)


def bernoulli_se(hits, samples):
    """sqrt(p (1 - p) / S) with p = hits / S (float64; NaN where hits < 0)."""
    hits = np.asarray(hits, np.float64)
    p = hits / max(int(samples), 1)
    with np.errstate(invalid='ignore'):
        se = np.sqrt(np.clip(p * (1.0 - p), 0.0, None) / max(int(samples), 1))
    return np.where(hits >= 0, se, np.nan)


def stopping_se(hits, samples):
    """The standard error the progressive stop tests: Bernoulli with p = (hits + 1/2) /
    (S + 1) (the Jeffreys prior's posterior mean), so that pixels where all rays agree so far
    do not count as exact after a handful of samples."""
    hits = np.asarray(hits, np.float64)
    s = max(int(samples), 1)
    p = (hits + 0.5) / (s + 1.0)
    return np.sqrt(p * (1.0 - p) / s)


def _se_stat(se, which):
    if se.size == 0:
        return 0.0
    return float(se.max() if which == 'max' else se.mean())


def _check_samples(samples, target_se):
    try:
        samples = int(samples)
    except (TypeError, ValueError):
        raise VoxaoError(f'samples must be a whole number, got {samples!r}') from None
    if samples <= 0 or samples >= 2 ** 31:
        raise VoxaoError(f'samples must be between 1 and 2^31 - 1, got {samples}')
    if target_se is not None and not (np.isfinite(target_se) and 0 < target_se < 0.5):
        raise VoxaoError(f'target standard error must be in (0, 0.5), got {target_se}')
    return samples


def _trace_points(bvh, p_local, normals, eps, radius, samples, target_se, se_of, seed,
                  runtime, progress, batch_rays, label):
    """Core loop. p_local (N, 3) float32, normals (N, 3), eps (N,). Returns (hits, S, stats)."""
    from .runtime import get_runtime
    rt = get_runtime(runtime)
    n = len(p_local)
    radius = float(radius)
    if not (np.isfinite(radius) and radius > 0):
        raise VoxaoError(f'AO radius must be a positive number, got {radius}')
    seed = int(seed) & 0xFFFFFFFF
    if batch_rays is None:
        batch_rays = BATCH_RAYS_CPU if rt.is_cpu else BATCH_RAYS_GPU
    batch_rays = max(int(batch_rays), PER_ITEM)
    hits = np.zeros(n, np.int64)
    stats = {'rays': 0, 'ms': 0.0, 'passes': 0, 'radius': radius, 'seed': seed,
             'device': rt.name, 'target_se': target_se,
             'offset_world': float(np.median(eps)) if n else 0.0}
    t_start = time.perf_counter()
    if n == 0:
        stats.update(wall_ms=0.0, rays_per_s=0.0, mean_se=0.0, max_se=0.0, stopped='budget')
        return hits, samples, stats

    launcher = _Launcher(rt, bvh, p_local, normals, eps, radius, seed)
    bar = _progress_bar(progress, n * samples, label)
    done = 0           # samples per point traced so far
    try:
        while done < samples:
            todo = _pass_size(hits, done, samples, target_se, se_of)
            if todo is None:
                break
            launcher.trace_pass(hits, done, todo, batch_rays, stats, bar)
            done += todo
            stats['passes'] += 1
    except BaseException:
        rt.queue.finish()   # no kernel may still write into buffers being released
        raise
    finally:
        if bar is not None:
            bar.close()
    se = bernoulli_se(hits, done)
    wall = (time.perf_counter() - t_start) * 1e3
    stats.update(wall_ms=wall, rays_per_s=stats['rays'] / max(stats['ms'], 1e-9) * 1e3,
                 mean_se=_se_stat(se, 'mean'), max_se=_se_stat(se, 'max'),
                 samples=done)
    stats['stopped'] = ('target' if target_se is not None
                        and _se_stat(stopping_se(hits, done), se_of) <= target_se
                        else 'budget')
    return hits, done, stats


def _progress_bar(progress, rays, label):
    """A tqdm bar over ``rays`` (None: only on a terminal for long runs), or None."""
    if progress is None:
        progress = sys.stderr.isatty() and rays >= PROGRESS_MIN_RAYS
    if not progress:
        return None
    from tqdm import tqdm
    return tqdm(total=rays, unit='ray', unit_scale=True, desc=label, dynamic_ncols=True,
                leave=False)


def _pass_size(hits, done, samples, target_se, se_of):
    """Samples per point of the next pass, or None when the target error is reached."""
    if target_se is None:
        return min(samples - done, MAX_PASS)
    if done == 0:
        return min(samples, FIRST_PASS)
    cur = _se_stat(stopping_se(hits, done), se_of)
    if cur <= target_se:
        return None
    need = int(math.ceil(done * (cur / target_se) ** 2 * 1.1)) - done
    return int(min(max(need, FIRST_PASS), done, samples - done, MAX_PASS))


class _Launcher:
    """The reference kernel and its inputs on the device, for the passes of one run."""

    def __init__(self, rt, bvh, p_local, normals, eps, radius, seed):
        import pyopencl as cl
        n = len(p_local)
        pts = np.zeros((n, 4), np.float32)
        pts[:, :3] = p_local
        pts[:, 3] = eps
        nrm = np.zeros((n, 4), np.float32)
        nrm[:, :3] = normals
        mf = cl.mem_flags
        self.rt, self.n, self.seed = rt, n, seed
        self.nodes, self.tris = bvh.to_device(rt)
        self.b_pts = cl.Buffer(rt.context, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=pts)
        self.b_nrm = cl.Buffer(rt.context, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=nrm)
        self.kern = rt.kernel(REFERENCE_FILE, 'voxao_reference_ao')
        self.local = rt.local_size(REFERENCE_LOCAL, self.kern)
        # beyond float32 a radius is infinite for the rays (every hit counts), not an overflow
        self.ray_radius = np.float32(min(radius, float(np.finfo(np.float32).max)))

    def trace_pass(self, hits, done, todo, batch_rays, stats, bar):
        """Samples [done, done + todo) of every point, added to ``hits`` (N,) int64; the
        launches each take a chunk of points x the whole pass."""
        import pyopencl as cl
        from .runtime import event_ms
        rt = self.rt
        groups_total = -(-todo // PER_ITEM)
        pts_per_launch = max(1, batch_rays // max(todo, 1))
        for k0 in range(0, self.n, pts_per_launch):
            k1 = min(self.n, k0 + pts_per_launch)
            m = k1 - k0
            b_hits = cl.Buffer(rt.context, cl.mem_flags.WRITE_ONLY, 4 * m * groups_total)
            ev = rt.launch(self.kern, (m, groups_total), (self.local, 1), self.nodes,
                           self.tris, self.b_pts, self.b_nrm, np.int32(m), np.uint32(k0),
                           np.uint32(done), np.int32(todo), np.int32(PER_ITEM),
                           self.ray_radius, np.uint32(self.seed), b_hits)
            stats['ms'] += event_ms(ev)
            out = np.empty((groups_total, m), np.uint32)
            cl.enqueue_copy(rt.queue, out, b_hits)
            hits[k0:k1] += out.sum(axis=0, dtype=np.int64)
            stats['rays'] += m * todo
            if bar is not None:
                bar.update(m * todo)



def _default_radius(bvh, radius):
    return 0.1 * bvh.diagonal if radius is None else float(radius)


def reference_points(mesh_or_bvh, points, normals, radius=None, samples=256, target_se=None,
                     se_of='mean', seed=0, runtime=None, offset=DEFAULT_OFFSET,
                     progress=False, batch_rays=None) -> ReferenceResult:
    """Reference visibility at arbitrary world points (N, 3) with unit normals (N, 3).

    The normals define the hemisphere (give them facing the side you want: a point on a thin
    sheet has two answers). ``radius`` defaults to 0.1 x the mesh's bounding-box diagonal.
    ``samples`` is the number of rays per point, or the budget when ``target_se`` is given:
    then passes run until the ``se_of`` ('mean' or 'max') standard error over the points is
    at most ``target_se``. ``offset``: eps = offset x diagonal along the normal.
    """
    bvh = as_bvh(mesh_or_bvh, leaf_size=TRACE_LEAF_SIZE)
    samples = _check_samples(samples, target_se)
    p = np.asarray(points, np.float64).reshape(-1, 3)
    nrm = np.asarray(normals, np.float64).reshape(-1, 3)
    if len(p) != len(nrm):
        raise VoxaoError(f'{len(p)} points but {len(nrm)} normals; give one normal per point')
    length = np.linalg.norm(nrm, axis=1, keepdims=True)
    if not (np.isfinite(p).all() and np.isfinite(nrm).all() and (length > 0).all()):
        raise VoxaoError('points and normals must be finite, normals non-zero')
    nrm = nrm / length
    eps = np.full(len(p), float(offset) * bvh.diagonal)
    hits, s, stats = _trace_points(bvh, bvh.to_local(p), nrm, eps, _default_radius(bvh, radius),
                                   samples, target_se, se_of, seed, runtime, progress,
                                   batch_rays, 'reference')
    vis = (1.0 - hits / max(s, 1)).astype(np.float32)
    return ReferenceResult(visibility=vis, std_error=bernoulli_se(hits, s).astype(np.float32),
                           hits=hits, samples=s, stats=stats)


def refine_positions(bvh, gbuffer):
    """(P (M, 3) float64 world positions, exact) for the G-buffer's foreground pixels,
    re-intersecting each pixel ray with the plane of its triangle in float64; also a bool
    (M,) telling which were refined (pixels without a triangle id, or rays nearly parallel
    to the plane, keep the G-buffer position)."""
    mask = gbuffer.mask
    pos = gbuffer.pos_world[mask].astype(np.float64)
    refined = np.zeros(len(pos), bool)
    if gbuffer.tri_id is None:
        return pos, refined
    tri = gbuffer.tri_id[mask]
    faces = bvh.mesh.faces if hasattr(bvh.mesh, 'faces') else None
    if faces is None or (tri < 0).any() or (tri >= len(faces)).any():
        return pos, refined
    verts = np.asarray(bvh.mesh.vertices, np.float64)
    v = verts[np.asarray(faces)[tri]]                               # (M, 3, 3)
    nrm = np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0])
    eye = gbuffer.camera.ray_origins()[mask]
    d = gbuffer.camera.ray_directions()[mask]
    denom = (d * nrm).sum(1)
    num = ((v[:, 0] - eye) * nrm).sum(1)
    ok = np.abs(denom) > 1e-6 * np.linalg.norm(nrm, axis=1)
    with np.errstate(invalid='ignore', divide='ignore'):
        t = num / denom
    dist = gbuffer.distance[mask].astype(np.float64)
    # accept only a small correction (the plane the kernel hit, not a far-off one)
    ok &= np.isfinite(t) & (np.abs(t - dist) <= 1e-4 * np.maximum(dist, 1e-30) + 1e-6 * bvh.diagonal)
    pos[ok] = eye[ok] + t[ok, None] * d[ok]
    refined[ok] = True
    return pos, refined


def reference_ao(mesh_or_bvh, camera, radius=None, samples=256, target_se=None, se_of='mean',
                 seed=0, runtime=None, gbuffer=None, progress=None, offset=DEFAULT_OFFSET,
                 batch_rays=None) -> ReferenceResult:
    """Reference AO image for ``camera``: (H, W) float32 V, NaN on background.

    ``gbuffer``: a G-buffer of this camera (else primary rays through the BVH make one); it
    needs normals. ``samples``: rays per pixel, or the budget with ``target_se`` (progressive
    passes until the mean (``se_of='mean'``) or max standard error over the foreground is at
    most ``target_se``). ``progress``: a tqdm bar; None = on a terminal for long runs only.
    A KeyboardInterrupt propagates and no partial result is returned.
    """
    from .gbuffer import render_gbuffer
    bvh = as_bvh(mesh_or_bvh, leaf_size=TRACE_LEAF_SIZE)
    samples = _check_samples(samples, target_se)
    if se_of not in ('mean', 'max'):
        raise VoxaoError(f"se_of must be 'mean' or 'max', got {se_of!r}")
    if gbuffer is None:
        gbuffer = render_gbuffer(bvh, camera, runtime)
    elif gbuffer.shape != (camera.height, camera.width):
        raise VoxaoError(f'G-buffer shape {gbuffer.shape} does not match the camera '
                         f'({camera.height}, {camera.width})')
    if gbuffer.normal_world is None:
        raise VoxaoError('the G-buffer has no normals; the reference needs the geometric '
                         'normal per pixel (render it with render_gbuffer)')
    mask = gbuffer.mask
    pos, refined = refine_positions(bvh, gbuffer)
    nrm = gbuffer.normal_world[mask].astype(np.float64)
    dist = gbuffer.distance[mask].astype(np.float64)
    eps = float(offset) * bvh.diagonal + np.where(refined, 0.0, 8.0 * 2.0 ** -24 * dist)
    hits, s, stats = _trace_points(bvh, bvh.to_local(pos), nrm, eps,
                                   _default_radius(bvh, radius), samples, target_se, se_of,
                                   seed, runtime, progress, batch_rays,
                                   f'reference {camera.width}x{camera.height}')
    shape = gbuffer.shape
    vis = np.full(shape, np.nan, np.float32)
    se = np.full(shape, np.nan, np.float32)
    h = np.full(shape, -1, np.int64)
    vis[mask] = 1.0 - hits / max(s, 1)
    se[mask] = bernoulli_se(hits, s)
    h[mask] = hits
    stats['foreground'] = int(mask.sum())
    stats['refined_fraction'] = float(refined.mean()) if len(refined) else 1.0
    return ReferenceResult(visibility=vis, std_error=se, hits=h, samples=s, stats=stats)


def sample_directions(normal, count, key=0, seed=0, sample_start=0, runtime=None):
    """The (count, 3) unit directions the reference traces for a point with rotation key
    ``key`` around ``normal`` (for checking the sampler)."""
    import pyopencl as cl
    from .runtime import get_runtime, to_float4
    rt = get_runtime(runtime)
    n = np.asarray(normal, np.float64)
    n = n / np.linalg.norm(n)
    count = int(count)
    buf = cl.Buffer(rt.context, cl.mem_flags.WRITE_ONLY, 16 * max(count, 1))
    kern = rt.kernel(REFERENCE_FILE, 'voxao_reference_dirs')
    local = rt.local_size(REFERENCE_LOCAL, kern)
    rt.launch(kern, count, local, to_float4(n), np.uint32(key),
              np.uint32(int(seed) & 0xFFFFFFFF), np.uint32(sample_start), np.int32(count), buf)
    out = np.empty((max(count, 1), 4), np.float32)
    cl.enqueue_copy(rt.queue, out, buf)
    rt.queue.finish()
    return out[:count, :3]
