/* Entry kernel of the pure voxel estimators (methods formfactor and binned); the maths is in
 * ao.h. One kernel, built per schedule and skipping mode:
 *   VOXAO_SCHEDULE_GROUP 0: one work-item per listed receiver (many pixels, small radii);
 *                        1: one work-group of VOXAO_LOCAL_SIZE items per receiver, whose items
 *                           split the neighbourhood and reduce their bins in local memory.
 *   VOXAO_SKIP 0: the exact sum over the whole box; 1: the pyramid walk (voxao_sum_tree), which
 *              skips empty bricks and, with VOXAO_FAR_KAPPA > 0, sums far nodes as aggregates.
 * The group build's __local arrays grow with bins x VOXAO_LOCAL_SIZE (64 KiB at 256 bins and 64
 * items); the item build has none, so a device with 48 KiB of local memory still builds it. */
#include "ao.h"

#ifndef VOXAO_SCHEDULE_GROUP
#define VOXAO_SCHEDULE_GROUP 0
#endif
#ifndef VOXAO_SKIP
#define VOXAO_SKIP 1
#endif

#if VOXAO_SKIP
#define VOXAO_PYRAMID_PARAMS , __global const int4 *levels, __global const float4 *oct_vec, \
                             __global const float4 *oct_pos, __global const uint *count, \
                             __global const uint *elem_first, __global const float4 *elem
#else
#define VOXAO_PYRAMID_PARAMS
#endif

#if VOXAO_SCHEDULE_GROUP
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

#define VOXAO_ENTRY __kernel __attribute__((reqd_work_group_size(VOXAO_LOCAL_SIZE, 1, 1)))
#else
#define VOXAO_ENTRY __kernel
#endif

/* Occlusion of listed receiver k (the item's id, or the group's), and its work counters
 * (uint4: voxel lookups, far-field aggregate terms, nodes skipped as empty, nodes visited). */
VOXAO_ENTRY void voxao_ao(__global const float4 *pos_voxel, __global const float4 *normal,
                          const int n_list, VOXAO_H4_VOLUME elements, const int4 dims,
                          const float radius, __global float *occlusion,
                          __global uint4 *work VOXAO_PYRAMID_PARAMS) {
#if VOXAO_SCHEDULE_GROUP
    __local float partial[VOXAO_BINS * VOXAO_LOCAL_SIZE];
    __local uint counters[4];
    const int k = get_group_id(0), first = get_local_id(0), stride = VOXAO_LOCAL_SIZE;
#else
    const int k = get_global_id(0), first = 0, stride = 1;
    if (k >= n_list) return;
#endif
    float sum[VOXAO_BINS], comp[VOXAO_BINS];
    for (int q = 0; q < VOXAO_BINS; ++q) sum[q] = comp[q] = 0.0f;
    float3 x, n, t, b;
    int4 lo, hi;
    uint4 mine = (uint4)(0u);
    const int rc = k < n_list ?
        voxao_receiver(elements, pos_voxel[k], normal[k], radius, dims, &x, &n, &lo, &hi) : 0;
    if (rc == 1) {
        voxao_tangent_frame(n, &t, &b);
#if VOXAO_SKIP
        mine = voxao_sum_tree(dims, levels, oct_vec, oct_pos, count, elem_first, elem, x, n, t,
                              b, (float3)(0.0f), radius, lo, hi, first, stride, sum, comp);
#else
        mine.x = voxao_sum_box(elements, dims, x, n, t, b, (float3)(0.0f), radius, lo, hi,
                               first, stride, sum, comp);
#endif
    }
#if VOXAO_SCHEDULE_GROUP
    voxao_group_reduce(partial, sum, comp, counters, mine, k, n_list, rc == 2, occlusion, work);
#else
    for (int q = 0; q < VOXAO_BINS; ++q) sum[q] -= comp[q];
    occlusion[k] = rc == 2 ? 1.0f : voxao_resolve(sum);
    work[k] = mine;
#endif
}
