"""Item 5 of benchmarks/skipping.py: cosine-weighted AO traced by Embree (embreex through
trimesh.ray.ray_pyembree) on one core, for the equal-RMSE comparison with the voxels.
(benchmarks/vs_embree.py is the multi-core comparison of the default estimator.)"""
import time

import numpy as np

from voxao_cl.reference import refine_positions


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
