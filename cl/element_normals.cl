/* The hybrid's far-field elements take the mesh's own normals (voxao_cl/pyramid.py,
 * ElementPyramid.take_mesh_normals).
 *
 * Why: a gradient (Sobel) normal on the staircase of an oblique surface jitters by tens of
 * degrees from voxel to voxel. The jitter does not average out: the elements tilted towards a
 * receiver count and those tilted away are culled, so the far field comes out too dark, and
 * the more so the nearer the elements sit to the true surface (docs/accuracy.md, "Elements
 * with the mesh's normals"). The triangle the element stands for has the right normal.
 *
 * Each element of the pyramid's lists (layout in cl/pyramid.cl: position in voxel coordinates,
 * then the area-weighted normal) casts a short ray both ways along its gradient normal,
 * through the BVH of the same mesh (cl/bvh.h, positions in the BVH's local frame). The nearer
 * hit's geometric normal, turned to the gradient's side, replaces the direction; the area and
 * the position stay. An element with no triangle within VOXAO_NORMAL_REACH voxels either way,
 * or whose triangle is degenerate or edge-on to it, keeps its gradient normal.
 *
 * Build defines: VOXAO_NORMAL_REACH (voxels; voxao_cl/constants.py ELEMENT_NORMAL_REACH_VOX). */
#include "common.h"
#include "bvh.h"

#ifndef VOXAO_NORMAL_REACH
#define VOXAO_NORMAL_REACH 1.5f
#endif

/* elem: 2 float4 per element, count of them; grid_local = (grid origin in the BVH's local
 * frame, voxel size); taken: counts the elements that took a triangle's normal. */
__kernel void voxao_element_normals(__global float4 *elem, const uint count,
                                    __global const float4 *nodes, __global const float4 *tris,
                                    const float4 grid_local, __global uint *taken) {
    const uint j = get_global_id(0);
    if (j >= count) return;
    const float4 e = elem[2 * j + 1];
    const float area = length(e.xyz);
    if (!(area > 0.0f)) return;
    const float3 dir = e.xyz / area;
    const float3 org = grid_local.xyz + elem[2 * j].xyz * grid_local.w;
    float t_out = VOXAO_NORMAL_REACH * grid_local.w, t_in = t_out;
    /* both segments lie within the reach of org, padded for the rounding of the direction
     * and the triangle test: they share one descent from the root */
    const float3 pad = (float3)(1.001f * t_out) + 1e-6f * fabs(org);
    const int root = voxao_bvh_start_node(nodes, org - pad, org + pad);
    const int s_out = voxao_bvh_closest_from(nodes, tris, root, org, dir, 0.0f, &t_out, 0);
    const int s_in = voxao_bvh_closest_from(nodes, tris, root, org, -dir, 0.0f, &t_in, 0);
    const int slot = s_in >= 0 && (s_out < 0 || t_in < t_out) ? s_in : s_out;
    if (slot < 0) return;
    const float3 n = voxao_bvh_normal(tris, slot);
    const float c = dot(n, dir);
    if (!(fabs(c) > 0.0f)) return;  /* NaN from a degenerate triangle, or edge-on */
    elem[2 * j + 1] = (float4)(area * (c < 0.0f ? -n : n), e.w);
    atomic_inc(taken);
}
