"""The converged ray-traced reference of a bench view, cached on disk.

One ``.npz`` per (mesh content, camera, radius, image size) in a cache folder: V (H, W)
float32 visibility (NaN background), se (H, W) its standard error, the sample count and
mean standard error. An entry is reused when it is at least as converged as asked;
a damaged one is removed and recomputed. Used by ``voxao bench`` and by the scripts in
``benchmarks/``.
"""
from __future__ import annotations

import hashlib
import os
import time

import numpy as np

from .errors import VoxaoError

DEFAULT_REF_SE = 0.004
#: The benchmarks' references (benchmarks/accuracy.py, levers.py, vs_embree.py): 8192 rays per
#: pixel. Why: the default estimator's error, 0.0001-0.0012 on the nine scenes, is smaller than
#: that of a reference stopped at DEFAULT_REF_SE (848-3338 spp): those differed from 8192
#: spp's by an RMS of 0.0010 (the bunny, homer) to 0.0016 (the spot, the teapot), which hid
#: half the estimator's error gain (the thirteenth session).
BENCH_REF_SAMPLES = 8192
#: rays per pixel the progressive reference may spend to reach its standard error
REF_BUDGET = 1 << 15
#: the reference uses seed 0; the bench's ray-traced configurations use seed 1
REF_SEED = 0


def mesh_hash(mesh) -> str:
    """sha1 of the mesh's vertices and faces (float64 / int64 bytes)."""
    h = hashlib.sha1()
    h.update(np.ascontiguousarray(mesh.vertices, np.float64).tobytes())
    h.update(np.ascontiguousarray(mesh.faces, np.int64).tobytes())
    return h.hexdigest()


def _camera_key(camera):
    return '|'.join(f'{x:.9g}' for x in (*camera.eye, *camera.target, *camera.up,
                                         camera.fov_deg)) + f'|{camera.width}x{camera.height}'


def reference_path(cache_dir, mesh_name, digest, camera, radius_world):
    key = hashlib.sha1(f'{digest}|{_camera_key(camera)}|{radius_world:.9g}'.encode()).hexdigest()
    safe = ''.join(c if c.isalnum() or c in '-_' else '_' for c in mesh_name)[:40]
    return os.path.join(cache_dir, f'{safe}_{camera.width}x{camera.height}_{key[:16]}.npz')


def _good_enough(z, ref_samples, ref_se):
    if ref_se is not None:
        return float(z['mean_se']) <= ref_se * 1.0001
    return int(z['samples']) >= ref_samples


def cached_reference(cache_dir, mesh_name, digest, bvh, camera, radius_world, gbuffer,
                     ref_samples=None, ref_se=DEFAULT_REF_SE, runtime=None, log=print):
    """(V, se, info) of the converged reference for this view: from the cache when an entry
    at least as converged exists, else computed (seed 0) and stored."""
    from .reference import reference_ao
    path = reference_path(cache_dir, mesh_name, digest, camera, radius_world)
    if os.path.exists(path):
        entry = read_cache_entry(path, camera, log)
        if entry is not None and _good_enough(entry, ref_samples, ref_se):
            return entry['V'], entry['se'], {'ref_samples': int(entry['samples']),
                                             'ref_mean_se': float(entry['mean_se']),
                                             'ref_cached': True}
    t0 = time.perf_counter()
    budget = REF_BUDGET if ref_se is not None else int(ref_samples)
    res = reference_ao(bvh, camera, radius=radius_world, samples=max(budget, ref_samples or 0),
                       target_se=ref_se, seed=REF_SEED, runtime=runtime, gbuffer=gbuffer,
                       progress=False)
    os.makedirs(cache_dir, exist_ok=True)
    tmp = path + '.tmp.npz'
    np.savez_compressed(tmp, V=res.visibility, se=res.std_error, samples=res.samples,
                        mean_se=res.stats['mean_se'], seed=REF_SEED, radius=radius_world,
                        ms=res.stats['ms'], eye=camera.eye, target=camera.target)
    os.replace(tmp, path)
    log(f'  reference {os.path.basename(path)}: {res.samples} spp, mean se '
        f'{res.stats["mean_se"]:.4f}, {time.perf_counter() - t0:.1f} s')
    return res.visibility, res.std_error, {'ref_samples': int(res.samples),
                                           'ref_mean_se': float(res.stats['mean_se']),
                                           'ref_cached': False}


CACHE_KEYS = ('V', 'se', 'samples', 'mean_se')


def bench_reference(cache_dir, mesh_name, mesh, bvh, camera, radius_world, gbuffer,
                    ref_se=None, runtime=None, log=print):
    """:func:`cached_reference` as the benchmarks take it: BENCH_REF_SAMPLES rays per pixel,
    or stopped at the mean standard error ``ref_se`` when one is given."""
    return cached_reference(cache_dir, mesh_name, mesh_hash(mesh), bvh, camera, radius_world,
                            gbuffer, ref_samples=None if ref_se else BENCH_REF_SAMPLES,
                            ref_se=ref_se, runtime=runtime, log=log)


def read_cache_entry(path, camera, log=print):
    """The arrays of one cached reference as a dict, or None (after removing the file) when
    the entry is damaged: truncated or not a zip, keys missing, or images of the wrong shape
    (an interrupted or foreign write must not break every later run)."""
    shape = (camera.height, camera.width)
    try:
        with np.load(path, allow_pickle=False) as z:
            entry = {k: z[k] for k in CACHE_KEYS}
        problem = None
        if entry['V'].shape != shape or entry['se'].shape != shape:
            problem = f'images are {entry["V"].shape}, the view is {shape}'
        elif not (np.isfinite(float(entry['mean_se'])) and int(entry['samples']) > 0):
            problem = 'no valid sample count or standard error'
    except Exception as exc:  # noqa: BLE001 - zipfile, numpy and OS errors all mean damaged
        problem = f'{type(exc).__name__}: {str(exc).strip().splitlines()[0] if str(exc) else ""}'
    if problem is None:
        return entry
    log(f'  reference cache entry {path} is damaged ({problem}); recomputing it')
    try:
        os.remove(path)
    except OSError:
        pass
    return None


def seed_reference(cache_dir, mesh, camera, radius_world, npz_path) -> str:
    """Put an existing converged reference (.npz with V and se) into the cache for this
    mesh, camera and radius; its sample count is taken from the file or inferred from
    se^2 = p (1 - p) / S. Returns the cache path."""
    with np.load(npz_path) as z:
        V, se = z['V'].astype(np.float32), z['se'].astype(np.float32)
        if 'samples' in z.files:
            samples = int(z['samples'])
        else:
            p = 1.0 - V.astype(np.float64)
            ok = np.isfinite(se) & (se > 0)
            samples = int(np.median(p[ok] * (1 - p[ok]) / se[ok] ** 2)) if ok.any() else 0
    if V.shape != (camera.height, camera.width):
        raise VoxaoError(f'{npz_path}: reference is {V.shape}, camera is '
                         f'{(camera.height, camera.width)}')
    path = reference_path(cache_dir, mesh.name, mesh_hash(mesh), camera, radius_world)
    os.makedirs(cache_dir, exist_ok=True)
    np.savez_compressed(path, V=V, se=se, samples=samples,
                        mean_se=float(np.nanmean(se)), seed=REF_SEED, radius=radius_world,
                        ms=float('nan'), eye=camera.eye, target=camera.target)
    return path
