/* Entry kernels of the pure voxel estimators (methods formfactor and binned); the maths is
 * in ao.h. */
#include "ao.h"

/* The group kernels' __local arrays grow with bins x VOXAO_LOCAL_SIZE (64 KiB at 256 bins and
 * 64 items); the host builds them only for the group schedule (VOXAO_GROUP_KERNELS 1), so a
 * device with 48 KiB of local memory still builds the item schedule. */
#ifndef VOXAO_GROUP_KERNELS
#define VOXAO_GROUP_KERNELS 1
#endif


/* Work counters per receiver (uint4): voxel lookups, far-field aggregate terms, nodes skipped
 * as empty, nodes visited. */
__kernel void voxao_ao_item(__global const float4 *pos_voxel, __global const float4 *normal,
                            const int n_list, VOXAO_H4_VOLUME elements, const int4 dims,
                            const float radius, __global float *occlusion, __global uint4 *work) {
    const int k = get_global_id(0);
    if (k >= n_list) return;
    float sum[VOXAO_BINS], comp[VOXAO_BINS];
    for (int q = 0; q < VOXAO_BINS; ++q) sum[q] = comp[q] = 0.0f;
    float3 x, n, t, b;
    int4 lo, hi;
    uint lookups = 0;
    const int rc = voxao_receiver(elements, pos_voxel[k], normal[k], radius, dims, &x, &n, &lo, &hi);
    if (rc == 1) {
        voxao_tangent_frame(n, &t, &b);
        lookups = voxao_sum_box(elements, dims, x, n, t, b, (float3)(0.0f), radius, lo, hi, 0,
                                1, sum, comp);
    }
    for (int q = 0; q < VOXAO_BINS; ++q) sum[q] -= comp[q];
    occlusion[k] = rc == 2 ? 1.0f : voxao_resolve(sum);
    work[k] = (uint4)(lookups, 0u, 0u, 0u);
}

#if VOXAO_GROUP_KERNELS
/* Tree reduction of the per-item bins in local memory, then the resolve by item 0. Called by
 * every item of the group (uniform control flow for the barriers). */
inline void voxao_group_reduce(__local float *partial, const float *sum, const float *comp,
                               __local uint *counters, uint4 mine, int k, int n_list,
                               int enclosed, __global float *occlusion, __global uint4 *work) {
    const int lid = get_local_id(0);
    for (int q = 0; q < VOXAO_BINS; ++q) partial[q * VOXAO_LOCAL_SIZE + lid] = sum[q] - comp[q];
    if (lid == 0) counters[0] = counters[1] = counters[2] = counters[3] = 0u;
    barrier(CLK_LOCAL_MEM_FENCE);
    atomic_add(&counters[0], mine.x);
    atomic_add(&counters[1], mine.y);
    atomic_add(&counters[2], mine.z);
    atomic_add(&counters[3], mine.w);
    for (int stride = VOXAO_LOCAL_SIZE / 2; stride > 0; stride >>= 1) {
        if (lid < stride)
            for (int q = 0; q < VOXAO_BINS; ++q)
                partial[q * VOXAO_LOCAL_SIZE + lid] += partial[q * VOXAO_LOCAL_SIZE + lid + stride];
        barrier(CLK_LOCAL_MEM_FENCE);
    }
    if (lid == 0 && k < n_list) {
        float bins[VOXAO_BINS];
        for (int q = 0; q < VOXAO_BINS; ++q) bins[q] = partial[q * VOXAO_LOCAL_SIZE];
        occlusion[k] = enclosed ? 1.0f : voxao_resolve(bins);
        work[k] = (uint4)(counters[0], counters[1], counters[2], counters[3]);
    }
}

/* One work-group per listed pixel; get_group_id(0) is the list entry. */
__kernel __attribute__((reqd_work_group_size(VOXAO_LOCAL_SIZE, 1, 1)))
void voxao_ao_group(__global const float4 *pos_voxel, __global const float4 *normal,
                    const int n_list, VOXAO_H4_VOLUME elements, const int4 dims,
                    const float radius, __global float *occlusion, __global uint4 *work) {
    __local float partial[VOXAO_BINS * VOXAO_LOCAL_SIZE];
    __local uint counters[4];
    const int k = get_group_id(0);
    float sum[VOXAO_BINS], comp[VOXAO_BINS];
    for (int q = 0; q < VOXAO_BINS; ++q) sum[q] = comp[q] = 0.0f;
    float3 x, n, t, b;
    int4 lo, hi;
    uint lookups = 0;
    const int rc = k < n_list ?
        voxao_receiver(elements, pos_voxel[k], normal[k], radius, dims, &x, &n, &lo, &hi) : 0;
    if (rc == 1) {
        voxao_tangent_frame(n, &t, &b);
        lookups = voxao_sum_box(elements, dims, x, n, t, b, (float3)(0.0f), radius, lo, hi,
                                get_local_id(0), VOXAO_LOCAL_SIZE, sum, comp);
    }
    voxao_group_reduce(partial, sum, comp, counters, (uint4)(lookups, 0u, 0u, 0u), k, n_list,
                       rc == 2, occlusion, work);
}
#endif /* VOXAO_GROUP_KERNELS */

__kernel void voxao_ao_tree_item(__global const float4 *pos_voxel, __global const float4 *normal,
                                 const int n_list, VOXAO_H4_VOLUME elements, const int4 dims,
                                 const float radius, __global float *occlusion,
                                 __global uint4 *work, __global const int4 *levels,
                                 __global const float4 *oct_vec, __global const float4 *oct_pos,
                                 __global const uint *count) {
    const int k = get_global_id(0);
    if (k >= n_list) return;
    float sum[VOXAO_BINS], comp[VOXAO_BINS];
    for (int q = 0; q < VOXAO_BINS; ++q) sum[q] = comp[q] = 0.0f;
    float3 x, n, t, b;
    int4 lo, hi;
    uint4 counters = (uint4)(0u);
    const int rc = voxao_receiver(elements, pos_voxel[k], normal[k], radius, dims, &x, &n, &lo, &hi);
    if (rc == 1) {
        voxao_tangent_frame(n, &t, &b);
        counters = voxao_sum_tree(elements, dims, levels, oct_vec, oct_pos, count, x, n, t, b,
                                  (float3)(0.0f), radius, lo, hi, 0, 1, sum, comp);
    }
    for (int q = 0; q < VOXAO_BINS; ++q) sum[q] -= comp[q];
    occlusion[k] = rc == 2 ? 1.0f : voxao_resolve(sum);
    work[k] = counters;
}

#if VOXAO_GROUP_KERNELS
__kernel __attribute__((reqd_work_group_size(VOXAO_LOCAL_SIZE, 1, 1)))
void voxao_ao_tree_group(__global const float4 *pos_voxel, __global const float4 *normal,
                         const int n_list, VOXAO_H4_VOLUME elements, const int4 dims,
                         const float radius, __global float *occlusion, __global uint4 *work,
                         __global const int4 *levels, __global const float4 *oct_vec,
                         __global const float4 *oct_pos, __global const uint *count) {
    __local float partial[VOXAO_BINS * VOXAO_LOCAL_SIZE];
    __local uint counters[4];
    const int k = get_group_id(0);
    float sum[VOXAO_BINS], comp[VOXAO_BINS];
    for (int q = 0; q < VOXAO_BINS; ++q) sum[q] = comp[q] = 0.0f;
    float3 x, n, t, b;
    int4 lo, hi;
    uint4 mine = (uint4)(0u);
    const int rc = k < n_list ?
        voxao_receiver(elements, pos_voxel[k], normal[k], radius, dims, &x, &n, &lo, &hi) : 0;
    if (rc == 1) {
        voxao_tangent_frame(n, &t, &b);
        mine = voxao_sum_tree(elements, dims, levels, oct_vec, oct_pos, count, x, n, t, b,
                              (float3)(0.0f), radius, lo, hi, get_local_id(0), VOXAO_LOCAL_SIZE,
                              sum, comp);
    }
    voxao_group_reduce(partial, sum, comp, counters, mine, k, n_list, rc == 2, occlusion, work);
}
#endif /* VOXAO_GROUP_KERNELS */
