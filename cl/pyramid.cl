/* The element pyramid: what each brick of the gradient volume holds, level by level.
 *
 * Level 0 nodes are bricks of VOXAO_BRICK^3 voxels; a level l node covers 2^l level-0 bricks
 * per axis. Per node: the number of surface elements (0 = empty space or interior, which the
 * AO traversal skips without touching a voxel) and, per octant of element normals, the summed
 * area-weighted normal and the area-weighted centroid. Grouping by octant keeps elements that
 * face different ways apart, so a far node's aggregate still shows each side only from where
 * it can be seen (one summed vector would cancel the two sides of a thin part).
 *
 * Layout: level l has dims (nx, ny, nz) and starts at node offset `off` (level_info[l] =
 * (nx, ny, nz, off)); node i's group o lives at [VOXAO_GROUPS i + o] in oct_vec (xyz: sum of e, w: sum
 * of |e|) and oct_pos (xyz: centroid in voxel coordinates, w: 0); count[i] is its element
 * count. Positions are continuous voxel coordinates (voxel centres at i + 0.5).
 * Element lists (voxao_pyramid_lists): every brick's elements, packed one after another in the
 * brick's z, y, x order from elem_first[brick]: two float4 each, (position on its face in voxel
 * coordinates, the index of the voxel in the brick (16 z + 4 y + x for 4^3) XORed with
 * VOXAO_INT_TAG of voxao_cl/constants.py) and (area-weighted outward normal, 0). The AO sums read a brick's list (cl/ao.h voxao_sum_brick) instead of
 * scanning its voxels: no empty voxel, no half floats to convert, no position to work out.
 */
#include "common.h"

/* VOXAO_BRICK, VOXAO_GROUPS, VOXAO_GROUPING and VOXAO_MIN_AREA: voxao_cl/constants.py. */
#if VOXAO_GROUPING == 0 && VOXAO_GROUPS != 8
#error "octant grouping needs VOXAO_GROUPS 8"
#endif
/* Which group an element joins. 0: the octant of its normal (8 groups, normals within 90
 * degrees of each other); 1: its dominant axis and sign (6 groups, one per cube face, so the
 * faces of axis-aligned boxes, floors and walls never mix). */
inline int voxao_octant(float3 e) {
#if VOXAO_GROUPING == 0
    return (e.x < 0.0f ? 1 : 0) | (e.y < 0.0f ? 2 : 0) | (e.z < 0.0f ? 4 : 0);
#else
    const float3 a = fabs(e);
    if (a.x >= a.y && a.x >= a.z) return e.x < 0.0f ? 1 : 0;
    if (a.y >= a.z) return e.y < 0.0f ? 3 : 2;
    return e.z < 0.0f ? 5 : 4;
#endif
}

/* Does voxel v hold an element (its summed |e| at least VOXAO_MIN_AREA)? Then *e4 is its
 * element. A voxel whose three halves are +-0 (most of the volume: empty space and interior)
 * is passed over on its bits, without converting them: its |e| sum is 0 either way. Both
 * level-0 kernels take their voxels from here, so the lists hold what the counts count. */
inline int voxao_holds_element(__global const half *elements, int4 v, int4 dims, float4 *e4) {
    const ushort4 bits = ((__global const ushort4 *)elements)[voxao_linear(v, dims)];
    if (((bits.x | bits.y | bits.z) & 0x7FFFu) == 0u) return 0;
    *e4 = vload_half4(voxao_linear(v, dims), elements);
    return fabs(e4->x) + fabs(e4->y) + fabs(e4->z) >= VOXAO_MIN_AREA;
}

/* Voxel `slot` of brick b (slot = x + VOXAO_BRICK (y + VOXAO_BRICK z) inside the brick: z,
 * then y, then x, the order of the lists): 0 when it lies outside the grid. Both level-0
 * kernels walk a brick's voxels through it. */
inline int voxao_brick_voxel(int4 b, int slot, int4 dims, int4 *v) {
    *v = b * VOXAO_BRICK + (int4)(slot % VOXAO_BRICK, (slot / VOXAO_BRICK) % VOXAO_BRICK,
                                  slot / (VOXAO_BRICK * VOXAO_BRICK), 0);
    return v->x < dims.x && v->y < dims.y && v->z < dims.z;
}

/* Elements of a brick's list below VOXAO_FOLD_AREA (|e|, in voxel faces) are folded into the
 * brick's others: left out of the list, the others' areas scaled so that the list keeps the
 * brick's total area. Why: the gradient spreads a surface over two or three voxel layers, and
 * the inner layers' elements carry little area each (on the nine scenes a third of the
 * elements held a tenth of the area), but every one of them costs the far field a read and a
 * term. A brick with no element that large keeps all of its own. 0: every element listed.
 * The aggregates (voxao_pyramid_bricks) are summed from every element either way. */
#ifndef VOXAO_FOLD_AREA
#define VOXAO_FOLD_AREA 0.0f
#endif

/* The listed elements of brick b (returned), the least area listed (*min_area: 0 when the
 * brick keeps all of its elements) and the factor on the listed areas (*scale). */
inline uint voxao_brick_fold(__global const half *elements, int4 b, int4 dims, float *min_area,
                             float *scale) {
    float total = 0.0f, kept_area = 0.0f;
    uint all = 0u, kept = 0u;
    for (int slot = 0; slot < VOXAO_BRICK * VOXAO_BRICK * VOXAO_BRICK; ++slot) {
        int4 v;
        float4 e4;
        if (!voxao_brick_voxel(b, slot, dims, &v) || !voxao_holds_element(elements, v, dims, &e4))
            continue;
        const float w = length(e4.xyz);
        total += w;
        ++all;
        if (w >= VOXAO_FOLD_AREA) {
            kept_area += w;
            ++kept;
        }
    }
    *min_area = kept > 0u ? VOXAO_FOLD_AREA : 0.0f;
    *scale = kept > 0u ? total / kept_area : 1.0f;
    return kept > 0u ? kept : all;
}

/* With VOXAO_FOLD_AREA > 0: list_count[brick] = the elements its list keeps. */
__kernel void voxao_pyramid_fold_counts(__global const half *elements, const int4 dims,
                                        const int4 level0, __global uint *list_count) {
    const int4 b = (int4)(get_global_id(0), get_global_id(1), get_global_id(2), 0);
    if (b.x >= level0.x || b.y >= level0.y || b.z >= level0.z) return;
    float min_area, scale;
    list_count[b.x + level0.x * (b.y + level0.y * b.z)] =
        voxao_brick_fold(elements, b, dims, &min_area, &scale);
}

/* Level 0: one work-item per brick, summing its voxels' elements. */
__kernel void voxao_pyramid_bricks(__global const half *elements, const int4 dims,
                                   const int4 level0, __global float4 *oct_vec,
                                   __global float4 *oct_pos, __global uint *count) {
    const int4 b = (int4)(get_global_id(0), get_global_id(1), get_global_id(2), 0);
    if (b.x >= level0.x || b.y >= level0.y || b.z >= level0.z) return;
    float4 vec[VOXAO_GROUPS], pos[VOXAO_GROUPS];
    for (int o = 0; o < VOXAO_GROUPS; ++o) vec[o] = pos[o] = (float4)(0.0f);
    uint n = 0;
    for (int slot = 0; slot < VOXAO_BRICK * VOXAO_BRICK * VOXAO_BRICK; ++slot) {
        int4 v;
        float4 e4;
        if (!voxao_brick_voxel(b, slot, dims, &v) || !voxao_holds_element(elements, v, dims, &e4))
            continue;
        const float3 e = e4.xyz;
        const float w = length(e);
        const int o = voxao_octant(e);
        vec[o] += (float4)(e, w);
        pos[o].xyz += w * voxao_element_position(v, e4);
        ++n;
    }
    const int node = level0.w + b.x + level0.x * (b.y + level0.y * b.z);
    for (int o = 0; o < VOXAO_GROUPS; ++o) {
        oct_vec[VOXAO_GROUPS * node + o] = vec[o];
        oct_pos[VOXAO_GROUPS * node + o] =
            (float4)(vec[o].w > 0.0f ? pos[o].xyz / vec[o].w : (float3)(0.0f), 0.0f);
    }
    count[node] = n;
}

/* Level l + 1 from level l: one work-item per parent, summing its (up to) 8 children. */
__kernel void voxao_pyramid_parents(const int4 child_level, const int4 parent_level,
                                    __global float4 *oct_vec, __global float4 *oct_pos,
                                    __global uint *count) {
    const int4 p = (int4)(get_global_id(0), get_global_id(1), get_global_id(2), 0);
    if (p.x >= parent_level.x || p.y >= parent_level.y || p.z >= parent_level.z) return;
    float4 vec[VOXAO_GROUPS], pos[VOXAO_GROUPS];
    for (int o = 0; o < VOXAO_GROUPS; ++o) vec[o] = pos[o] = (float4)(0.0f);
    uint n = 0;
    for (int c = 0; c < 8; ++c) {
        const int4 q = 2 * p + (int4)(c & 1, (c >> 1) & 1, (c >> 2) & 1, 0);
        if (q.x >= child_level.x || q.y >= child_level.y || q.z >= child_level.z) continue;
        const int child = child_level.w + q.x + child_level.x * (q.y + child_level.y * q.z);
        n += count[child];
        for (int o = 0; o < VOXAO_GROUPS; ++o) {
            const float4 cv = oct_vec[VOXAO_GROUPS * child + o];
            vec[o] += cv;
            pos[o].xyz += cv.w * oct_pos[VOXAO_GROUPS * child + o].xyz;
        }
    }
    const int node = parent_level.w + p.x + parent_level.x * (p.y + parent_level.y * p.z);
    for (int o = 0; o < VOXAO_GROUPS; ++o) {
        oct_vec[VOXAO_GROUPS * node + o] = vec[o];
        oct_pos[VOXAO_GROUPS * node + o] =
            (float4)(vec[o].w > 0.0f ? pos[o].xyz / vec[o].w : (float3)(0.0f), 0.0f);
    }
    count[node] = n;
}

/* elem_first from the bricks' counts, without the host: each row of bricks (along x) sums its
 * counts into row_total, one item scans the rows, each row then writes its bricks' offsets.
 * Rows, not bricks, for the sequential scan: a few thousand of them. */
__kernel void voxao_pyramid_row_totals(__global const uint *count, const int4 level0,
                                       __global uint *row_total) {
    const int row = get_global_id(0);
    if (row >= level0.y * level0.z) return;
    uint total = 0u;
    for (int x = 0; x < level0.x; ++x) total += count[level0.w + row * level0.x + x];
    row_total[row] = total;
}

__kernel void voxao_pyramid_scan_rows(__global uint *row_total, const int n_rows) {
    if (get_global_id(0) != 0) return;
    uint run = 0u;
    for (int row = 0; row < n_rows; ++row) {
        const uint here = row_total[row];
        row_total[row] = run;
        run += here;
    }
    row_total[n_rows] = run;
}

__kernel void voxao_pyramid_offsets(__global const uint *count, const int4 level0,
                                    __global const uint *row_first, __global uint *elem_first) {
    const int row = get_global_id(0), n_rows = level0.y * level0.z;
    if (row > n_rows) return;
    if (row == n_rows) { elem_first[n_rows * level0.x] = row_first[n_rows]; return; }
    uint run = row_first[row];
    for (int x = 0; x < level0.x; ++x) {
        elem_first[row * level0.x + x] = run;
        run += count[level0.w + row * level0.x + x];
    }
}

/* Level 0 again, one work-item per brick: its elements' records at elem[2 elem_first[brick]]
 * (layout above; elem_first is the exclusive prefix sum of the bricks' list counts). The same
 * voxels in the same order as voxao_pyramid_bricks, but for the folded ones. */
__kernel void voxao_pyramid_lists(__global const half *elements, const int4 dims,
                                  const int4 level0, __global const uint *elem_first,
                                  __global float4 *elem) {
    const int4 b = (int4)(get_global_id(0), get_global_id(1), get_global_id(2), 0);
    if (b.x >= level0.x || b.y >= level0.y || b.z >= level0.z) return;
    uint j = elem_first[b.x + level0.x * (b.y + level0.y * b.z)];
    float min_area = 0.0f, scale = 1.0f;
    if (VOXAO_FOLD_AREA > 0.0f) voxao_brick_fold(elements, b, dims, &min_area, &scale);
    for (int slot = 0; slot < VOXAO_BRICK * VOXAO_BRICK * VOXAO_BRICK; ++slot) {
        int4 v;
        float4 e4;
        if (!voxao_brick_voxel(b, slot, dims, &v) || !voxao_holds_element(elements, v, dims, &e4))
            continue;
        if (length(e4.xyz) < min_area) continue; /* folded */
        elem[2 * j] = (float4)(voxao_element_position(v, e4), as_float(slot ^ VOXAO_INT_TAG));
        elem[2 * j + 1] = (float4)(scale * e4.xyz, 0.0f);
        ++j;
    }
}
