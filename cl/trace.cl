/* voxao_cl ray tracing kernels: ray batches (closest / any hit) and the primary-ray G-buffer.
 *
 * All positions are in the BVH's local frame (world minus voxao_cl.bvh.BVH.origin_world);
 * the host pads global sizes to the local size, so every kernel checks its index.
 */
#include "common.h"
#include "bvh.h"

/* origins[i] = (origin.xyz, tmin), dirs[i] = (direction.xyz, tmax). Writes t (INFINITY on a
 * miss), the original face index (-1 on a miss) and, when bary != 0, the barycentrics
 * (weights of v1 and v2). */
__kernel void voxao_trace_closest(__global const float4 *nodes, __global const float4 *tris,
                                  __global const float4 *origins, __global const float4 *dirs,
                                  const int n, __global float *out_t, __global int *out_tri,
                                  __global float2 *out_bary) {
    int i = get_global_id(0);
    if (i >= n) return;
    float4 o = origins[i], d = dirs[i];
    float t = d.w;
    float2 bary = (float2)(0.0f);
    int tri = voxao_bvh_closest(nodes, tris, o.xyz, d.xyz, o.w, &t, &bary);
    out_t[i] = tri >= 0 ? t : INFINITY;
    out_tri[i] = tri;
    if (out_bary) out_bary[i] = bary;
}

/* Same ray layout; out_hit[i] = 1 when anything is hit with tmin < t < tmax. */
__kernel void voxao_trace_any(__global const float4 *nodes, __global const float4 *tris,
                              __global const float4 *origins, __global const float4 *dirs,
                              const int n, __global uchar *out_hit) {
    int i = get_global_id(0);
    if (i >= n) return;
    float4 o = origins[i], d = dirs[i];
    out_hit[i] = (uchar)voxao_bvh_any(nodes, tris, o.xyz, d.xyz, o.w, d.w);
}

/* One work-item per pixel (i = column, j = row from the top). eye is relative to the BVH
 * origin; right_s/up_s/forward as Camera.kernel_frame() (pinhole or orthographic). Writes per
 * pixel: distance along the unit ray from its origin (INFINITY on background), original face index (-1), the unit geometric normal
 * facing the camera (xyz, w = 0; NaN on background) and the hit position in the local frame
 * (xyz, w = distance; NaN on background). */
__kernel void voxao_primary(__global const float4 *nodes, __global const float4 *tris,
                            const int width, const int height, const float4 eye,
                            const float4 right_s, const float4 up_s, const float4 forward,
                            const float tmin, const float tmax,
                            __global float *out_dist, __global int *out_tri,
                            __global float4 *out_normal, __global float4 *out_pos) {
    int i = get_global_id(0), j = get_global_id(1);
    if (i >= width || j >= height) return;
    size_t p = (size_t)j * (size_t)width + (size_t)i;
    float3 dir = voxao_ray_dir(i, j, width, height, right_s, up_s, forward);
    float3 org = voxao_ray_origin(i, j, eye, right_s, up_s, forward);
    float t = tmax;
    int slot = voxao_bvh_closest_slot(nodes, tris, org, dir, tmin, &t, (float2 *)0);
    if (slot < 0) {
        out_dist[p] = INFINITY;
        out_tri[p] = -1;
        out_normal[p] = (float4)(NAN, NAN, NAN, 0.0f);
        out_pos[p] = (float4)(NAN, NAN, NAN, INFINITY);
        return;
    }
    float3 nrm = voxao_bvh_normal(tris, slot);
    if (dot(nrm, dir) > 0.0f) nrm = -nrm;
    out_dist[p] = t;
    out_tri[p] = voxao_bvh_face(tris, slot);
    out_normal[p] = (float4)(nrm, 0.0f);
    out_pos[p] = (float4)(org + t * dir, t);
}
