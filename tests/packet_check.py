"""All near rays of a receiver in one traversal (cl/bvh.h voxao_bvh_any_rays) against
voxao_bvh_any ray by ray, on any device: shared by tests/test_hybrid.py and the strict suite."""
import numpy as np

from voxao_cl.shapes import sphere

NEAR_PACKET_KERNEL = r'''
#include "bvh.h"
/* receiver i: RAYS directions dir[RAYS i + j] from org[i] above its surface (normal up[i]) */
__kernel void packet_vs_single(__global const float4 *nodes, __global const float4 *tris,
                               __global const float4 *org, __global const float4 *up,
                               __global const float4 *dir, const float reach,
                               const float below, __global int *out) {
    const int i = get_global_id(0);
    const float3 o = org[i].xyz, n = up[i].xyz;
    const float3 pad = (float3)(1.001f * reach) + 1e-6f * fabs(o);
    const int root = voxao_bvh_start_node(nodes, o - pad, o + pad);
    float dx[RAYS], dy[RAYS], dz[RAYS], elevation[RAYS];
    for (int j = 0; j < RAYS; ++j) {
        const float3 d = dir[RAYS * i + j].xyz;
        dx[j] = d.x;
        dy[j] = d.y;
        dz[j] = d.z;
        elevation[j] = dot(d, n) / length(d);
    }
    const ulong hit = voxao_bvh_any_rays(nodes, tris, root, o, n, below,
                                         max(max(pad.x, pad.y), pad.z), dx, dy, dz, elevation,
                                         RAYS, reach);
    for (int j = 0; j < RAYS; ++j) {
        out[2 * (RAYS * i + j)] = (int)((hit >> j) & 1ul);
        out[2 * (RAYS * i + j) + 1] = voxao_bvh_any(nodes, tris, o, dir[RAYS * i + j].xyz,
                                                    0.0f, reach);
    }
}
'''


def two_spheres_over_a_bumpy_floor(rng):
    """Two unit-diameter spheres 0.05 apart over a 40 x 40 floor with 0.01 bumps."""
    from voxao_cl.mesh import Mesh
    a, b = sphere(0.5, centre=(0.0, 0.0, 0.0)), sphere(0.5, centre=(1.05, 0.0, 0.0))
    t = np.linspace(-1.0, 2.0, 41)
    gx, gz = np.meshgrid(t, t)
    floor_v = np.stack([gx, -0.55 + 0.01 * rng.standard_normal(gx.shape), gz], -1)
    k = np.arange(40 * 40).reshape(40, 40) + np.arange(40)[:, None]
    quads = np.stack([k, k + 1, k + 42, k + 41], -1).reshape(-1, 4)
    floor_f = np.vstack([quads[:, [0, 2, 1]], quads[:, [0, 3, 2]]])
    parts = [(a.vertices, a.faces), (b.vertices, b.faces), (floor_v.reshape(-1, 3), floor_f)]
    offsets = np.cumsum([0] + [len(v) for v, _ in parts])
    return Mesh(np.vstack([v for v, _ in parts]),
                np.vstack([f + o for (_, f), o in zip(parts, offsets)]))


def hemisphere_rays(rng, normal, rays):
    """(n, rays, 3) unit directions around each normal (n, 3): elevations uniform in [0, 1),
    a third of them below 0.05 (within 3 degrees of the horizon)."""
    n = len(normal)
    d = rng.normal(size=(n, rays, 3))
    d -= (d * normal[:, None]).sum(-1, keepdims=True) * normal[:, None]
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    low = rng.random((n, rays)) < 1 / 3
    elev = np.where(low, rng.uniform(0, 0.05, (n, rays)), rng.uniform(0, 1, (n, rays)))
    return np.sqrt(1 - elev ** 2)[..., None] * d + elev[..., None] * normal[:, None]


def packet_and_single(runtime, rays, receivers, leaf_size=None):
    """(packet, single): int arrays (receivers * rays,) of the hits of voxao_bvh_any_rays and
    of voxao_bvh_any for the same rays, from points on the surfaces of
    two_spheres_over_a_bumpy_floor (offset 1e-5 diagonals, as the hybrid's) along
    hemisphere_rays of 0.1 diagonals."""
    import pyopencl as cl
    import pyopencl.array as cla
    from voxao_cl.bvh import BVH
    from voxao_cl.runtime import spliced_source
    rng = np.random.default_rng(3)
    mesh = two_spheres_over_a_bumpy_floor(rng)
    bvh = BVH(mesh) if leaf_size is None else BVH(mesh, leaf_size=leaf_size)
    kern = cl.Kernel(runtime.build(spliced_source('packet_test.cl', source=NEAR_PACKET_KERNEL),
                                   'packet_test.cl', RAYS=rays), 'packet_vs_single')
    faces = rng.integers(0, len(mesh.faces), receivers)
    w = rng.dirichlet(np.ones(3), receivers)
    normal = mesh.face_normals()[faces]
    eps = 1e-5 * bvh.diagonal
    pos = (mesh.triangles[faces] * w[:, :, None]).sum(1) + eps * normal
    org4, up4 = np.zeros((2, receivers, 4), np.float32)
    org4[:, :3], up4[:, :3] = bvh.to_local(pos), normal
    dir4 = np.zeros((receivers, rays, 4), np.float32)
    dir4[..., :3] = hemisphere_rays(rng, normal, rays)
    q = runtime.queue
    out = cla.empty(q, 2 * rays * receivers, np.int32)
    kern(q, (receivers,), None, *bvh.to_device(runtime), cla.to_device(q, org4).data,
         cla.to_device(q, up4).data, cla.to_device(q, dir4).data,
         np.float32(0.1 * bvh.diagonal), np.float32(0.5 * eps), out.data)
    return out.get().reshape(-1, 2).T


NEAR_GRID_KERNEL = r'''
#include "bvh.h"
/* receiver i: the ROWS x COLS grid of directions of cl/bvh.h voxao_bvh_cells (per cell its
 * tx, bx and up components, in receiver i's frame tx, bx, up) from org[i] */
__kernel void cells_vs_single(__global const float4 *nodes, __global const float4 *tris,
                              __global const float4 *org, __global const float4 *frame,
                              __global const float *grid, const float tmin,
                              const float reach, const float below, __global int *out) {
    const int i = get_global_id(0);
    const float3 o = org[i].xyz, tx = frame[3 * i].xyz, bx = frame[3 * i + 1].xyz,
                 n = frame[3 * i + 2].xyz;
    __global const float *g = grid + (size_t)i * (3 * ROWS * COLS + 1);
    float dt[ROWS * COLS], db[ROWS * COLS], du[ROWS * COLS];
    for (int j = 0; j < ROWS * COLS; ++j) {
        dt[j] = g[j];
        db[j] = g[ROWS * COLS + j];
        du[j] = g[2 * ROWS * COLS + j];
    }
    const float3 pad = (float3)(1.001f * reach) + 1e-6f * fabs(o);
    const int root = voxao_bvh_start_node(nodes, o - pad, o + pad);
    uint mask[COLS];
    for (int c = 0; c < COLS; ++c) mask[c] = 0u;
    voxao_bvh_cells(nodes, tris, root, o, n, tx, bx, below, max(max(pad.x, pad.y), pad.z),
                    g[3 * ROWS * COLS], ROWS, dt, db, du, COLS, -3.14159265358979f,
                    2.0f * 3.14159265358979f / COLS, tmin, reach, CULL, mask);
    for (int c = 0; c < COLS; ++c)
        for (int r = 0; r < ROWS; ++r) {
            const int j = ROWS * COLS * i + c * ROWS + r, d = c * ROWS + r;
            const float3 dir = dt[d] * tx + db[d] * bx + du[d] * n;
            out[2 * j] = (int)((mask[c] >> r) & 1u);
            out[2 * j + 1] = voxao_bvh_any(nodes, tris, o, dir, tmin, reach);
        }
}
'''


def grid_and_single(runtime, rows, cols, receivers, tmin_frac=0.0, cull=False, floor=True,
                    side=1.0):
    """(grid, single): int arrays (receivers * rows * cols,) of the hits of
    voxao_bvh_cells and of voxao_bvh_any along the same directions, from points on
    two_spheres_over_a_bumpy_floor (offset as the hybrid's; floor False: the two spheres
    alone, closed, with outward normals) out to 0.1 diagonals, from tmin_frac of that on (the
    clustered mesh's pass beyond the near rays); cull: the grid passes over back faces; side
    -1: the points and their hemispheres on the faces' back sides (inside a sphere). Each
    direction lies anywhere in its cell (rho^2 and azimuth at random), as the hybrid's
    multi-jittered directions may."""
    import pyopencl as cl
    import pyopencl.array as cla
    from voxao_cl.bvh import BVH
    from voxao_cl.mesh import Mesh
    from voxao_cl.runtime import spliced_source
    rng = np.random.default_rng(5)
    mesh = two_spheres_over_a_bumpy_floor(rng)
    if not floor:  # the spheres' faces come first
        mesh = Mesh(mesh.vertices, mesh.faces[:2 * len(sphere(0.5).faces)])
    bvh = BVH(mesh)
    kern = cl.Kernel(runtime.build(spliced_source('grid_test.cl', source=NEAR_GRID_KERNEL),
                                   'grid_test.cl', ROWS=rows, COLS=cols, CULL=int(cull)),
                     'cells_vs_single')
    faces = rng.integers(0, len(mesh.faces), receivers)
    w = rng.dirichlet(np.ones(3), receivers)
    normal = side * mesh.face_normals()[faces]
    eps = 1e-5 * bvh.diagonal
    pos = (mesh.triangles[faces] * w[:, :, None]).sum(1) + eps * normal
    t = np.cross(normal, rng.normal(size=(receivers, 3)))
    t /= np.linalg.norm(t, axis=1, keepdims=True)
    b = np.cross(normal, t)
    org4, frame = np.zeros((receivers, 4), np.float32), np.zeros((receivers, 3, 4), np.float32)
    org4[:, :3] = bvh.to_local(pos)
    frame[:, 0, :3], frame[:, 1, :3], frame[:, 2, :3] = t, b, normal
    # (receivers, cols, rows): each direction anywhere in its cell, as the hybrid's
    # multi-jittered directions are
    rho2 = (np.arange(rows)[None, None, :] + rng.random((receivers, cols, rows))) / rows
    phi = -np.pi + 2 * np.pi * (np.arange(cols)[None, :, None] +
                                rng.random((receivers, cols, rows))) / cols
    rho = np.sqrt(rho2)
    min_elev = np.sqrt(1 - rho2.reshape(receivers, -1).max(1))
    grid = np.concatenate([(rho * np.cos(phi)).reshape(receivers, -1),
                           (rho * np.sin(phi)).reshape(receivers, -1),
                           np.sqrt(1 - rho2).reshape(receivers, -1), min_elev[:, None]],
                          axis=1).astype(np.float32)
    q = runtime.queue
    out = cla.empty(q, 2 * rows * cols * receivers, np.int32)
    kern(q, (receivers,), None, *bvh.to_device(runtime), cla.to_device(q, org4).data,
         cla.to_device(q, frame.reshape(-1, 4)).data, cla.to_device(q, grid.ravel()).data,
         np.float32(tmin_frac * 0.1 * bvh.diagonal), np.float32(0.1 * bvh.diagonal),
         np.float32(0.5 * eps), out.data)
    return out.get().reshape(-1, 2).T
