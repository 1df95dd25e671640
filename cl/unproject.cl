/* Visible pixels -> world -> continuous voxel coordinates.
 *
 * Two kernels: compaction of the foreground pixels into a list (so every later stage runs on
 * visible pixels only) and unprojection of each listed pixel. Sub-voxel precision is kept:
 * every pixel gets its own continuous voxel coordinate, never the centre of its voxel (the
 * blocky images of the original report came from snapping to voxel centres).
 *
 * All positions are relative to the grid origin: the host subtracts the origin from the eye in
 * float64, so a scene far from the world origin loses no float32 precision here.
 */
#include "common.h"

/* Depth kinds (ids in voxao_cl/constants.py): what the per-pixel depth value means.
 *   VOXAO_DEPTH_DISTANCE  distance along the unit ray from the eye
 *   VOXAO_DEPTH_WINDOW    OpenGL window depth in [0, 1]
 *   VOXAO_DEPTH_REVERSE   reverse-Z: near (far - z) / (z (far - near)); far may be inf
 *   VOXAO_DEPTH_LINEAR    eye-space z along the forward axis */
#ifndef VOXAO_DEPTH_KIND
#define VOXAO_DEPTH_KIND VOXAO_DEPTH_DISTANCE
#endif
#ifndef VOXAO_LOCAL_SIZE
#define VOXAO_LOCAL_SIZE 64
#endif

/* Is this depth a surface (and not background)? Mirrors gbuffer_from_depth. */
inline int voxao_depth_is_surface(float d) {
    if (!isfinite(d)) return 0;
#if VOXAO_DEPTH_KIND == VOXAO_DEPTH_WINDOW
    return d >= 0.0f && d < 1.0f;
#elif VOXAO_DEPTH_KIND == VOXAO_DEPTH_REVERSE
    return d > 0.0f && d <= 1.0f;
#else
    return d > 0.0f;
#endif
}

/* Order-preserving within a work-group (local prefix sum), groups appended atomically: every
 * pixel's result is independent of its slot, so the output stays deterministic. */
__kernel __attribute__((reqd_work_group_size(VOXAO_LOCAL_SIZE, 1, 1)))
void voxao_compact_pixels(__global const float *depth, const int n_pixels,
                          __global int *pixel_list, __global int *count) {
    __local int flags[VOXAO_LOCAL_SIZE];
    __local int base;
    const int gid = get_global_id(0);
    const int lid = get_local_id(0);
    const int keep = gid < n_pixels && voxao_depth_is_surface(depth[gid]);
    flags[lid] = keep;
    barrier(CLK_LOCAL_MEM_FENCE);
    /* Hillis-Steele inclusive scan; barriers stay in uniform control flow. */
    for (int offset = 1; offset < VOXAO_LOCAL_SIZE; offset <<= 1) {
        int add = lid >= offset ? flags[lid - offset] : 0;
        barrier(CLK_LOCAL_MEM_FENCE);
        flags[lid] += add;
        barrier(CLK_LOCAL_MEM_FENCE);
    }
    if (lid == VOXAO_LOCAL_SIZE - 1) base = atomic_add(count, flags[lid]);
    barrier(CLK_LOCAL_MEM_FENCE);
    if (keep) pixel_list[base + flags[lid] - 1] = gid;
}

/* Eye-space z along the forward axis from the stored depth (VOXAO_DEPTH_WINDOW/REVERSE/LINEAR);
 * an orthographic projection stores depth affine in z (voxao_cl/camera.py view_z_from_depth). */
inline float voxao_view_z(float d, float near, float far, int ortho) {
#if VOXAO_DEPTH_KIND == VOXAO_DEPTH_WINDOW
    if (ortho) return near + d * (far - near);
    /* = 2 f n / ((f + n) - (2d - 1)(f - n)), rearranged so no terms cancel: 1 - d is exact
     * for d in [0.5, 1], where the depth's precision goes (near/far 1e-6: 10x less error) */
    return near / ((1.0f - d) + (near / far) * d);
#elif VOXAO_DEPTH_KIND == VOXAO_DEPTH_REVERSE
    if (ortho) return far - d * (far - near);
    return isinf(far) ? near / d : near * far / (d * (far - near) + near);
#else
    return d;
#endif
}

/* One work-item per listed pixel: continuous voxel coordinate (xyz) of its surface point, and
 * its unit normal gathered from the per-pixel normal image (normals are the same in world and
 * voxel space: voxels are cubes). */
__kernel void voxao_unproject(__global const int *pixel_list, const int n_list,
                              __global const float *depth, __global const float4 *normal_image,
                              const int width, const int height, const float4 eye_grid,
                              const float4 right_s, const float4 up_s, const float4 forward,
                              const float voxel_size, const float near, const float far,
                              __global float4 *pos_voxel, __global float4 *normal_list) {
    const int k = get_global_id(0);
    if (k >= n_list) return;
    const int pixel = pixel_list[k];
    const int i = pixel % width, j = pixel / width;
    const float3 dir = voxao_ray_dir(i, j, width, height, right_s, up_s, forward);
    const float d = depth[pixel];
#if VOXAO_DEPTH_KIND == VOXAO_DEPTH_DISTANCE
    const float t = d;
#else
    /* z is measured along forward; the unit ray covers dot(dir, forward) of it per unit. */
    const float t = voxao_view_z(d, near, far, forward.w > 0.5f) / dot(dir, forward.xyz);
#endif
    /* world position minus grid origin */
    const float3 p_rel = voxao_ray_origin(i, j, eye_grid, right_s, up_s, forward) + t * dir;
    pos_voxel[k] = (float4)(p_rel / voxel_size, 0.0f);
    float3 n = normal_image[pixel].xyz;
    /* a pixel without a usable normal (unknown, degenerate face) faces the eye */
    if (!isfinite(n.x) || !isfinite(n.y) || !isfinite(n.z) ||
        fabs(n.x) + fabs(n.y) + fabs(n.z) == 0.0f) n = -dir;
    normal_list[k] = (float4)(n * rsqrt(dot(n, n)), 0.0f);
}

/* Seen air (voxao_cl/freespace.py): one work-item per pixel; counts the pixels whose seed,
 * the visible point moved backoff_vox voxels back along its ray (never past its origin),
 * may lie in an occupied voxel. Conservative: a seed within 1e-3 voxel of a voxel face
 * counts when either side is occupied, so the host (which decides in float64) never misses
 * one; a count of 0 means no seed is in the fill. occupancy: uchar (nz, ny, nx), 0 = air. */
__kernel void voxao_count_fill_seeds(__global const float *depth, const int width,
                                     const int height, const float4 eye_grid,
                                     const float4 right_s, const float4 up_s,
                                     const float4 forward, const float voxel_size,
                                     const float near, const float far, const float backoff_vox,
                                     __global const uchar *occupancy, const int4 dims,
                                     __global int *count) {
    const int i = get_global_id(0), j = get_global_id(1);
    if (i >= width || j >= height) return;
    const float d = depth[j * width + i];
    if (!voxao_depth_is_surface(d)) return;
    const float3 dir = voxao_ray_dir(i, j, width, height, right_s, up_s, forward);
#if VOXAO_DEPTH_KIND == VOXAO_DEPTH_DISTANCE
    const float t = d;
#else
    const float t = voxao_view_z(d, near, far, forward.w > 0.5f) / dot(dir, forward.xyz);
#endif
    if (!isfinite(t) || !(t > 0.0f)) return;
    const float back = fmin(backoff_vox * voxel_size, t);  /* the origin is t away */
    const float3 origin = voxao_ray_origin(i, j, eye_grid, right_s, up_s, forward);
    const float3 c = (origin + (t - back) * dir) / voxel_size;
    const float eps = 1e-3f;
    for (int corner = 0; corner < 8; ++corner) {
        const float3 s = (float3)(corner & 1 ? eps : -eps, corner & 2 ? eps : -eps,
                                  corner & 4 ? eps : -eps);
        const int3 v = convert_int3_sat(floor(c + s));
        if (any(v < (int3)(0)) || v.x >= dims.x || v.y >= dims.y || v.z >= dims.z) continue;
        if (occupancy[((size_t)v.z * dims.y + v.y) * dims.x + v.x]) {
            atomic_inc(count);
            return;
        }
    }
}
