/* The gradient volume: central differences of the occupancy give every boundary voxel an
 * oriented surface element.
 *
 * For a binary occupancy phi (1 inside) and g its central difference in per-voxel units, the
 * element of voxel P is the area-weighted outward normal e = -g (in units of h^2): its outward
 * normal is N_P = e/|e|, and e.(-psi) = A_P cos(theta_P) is the area it shows in direction
 * psi, the factor the form factor needs. Each face between an occupied and an empty voxel
 * contributes half its area h^2 to each of the two voxels beside it, so the elements add up to
 * exactly the projected area of the voxel solid along every axis (the co-area formula,
 * discretely: sum |grad phi| dV is the surface area). Interior and empty-space voxels have
 * g = 0 and are skipped by the AO stage.
 *
 * Two-sided sheets: a one-voxel-thick sheet (an open surface such as a floor quad, or a thin
 * part) has g = 0 on the sheet itself, and each of its two empty neighbours would see only
 * half the occupancy step, so a receiver on either side would be half-occluded. The defined
 * treatment: an occupied neighbour that is a sheet along that axis (empty on both of its sides)
 * counts as a full step for the empty voxel next to it. Each side of the sheet then carries the
 * full area h^2 facing away from the sheet, so it occludes completely from both sides.
 *
 * Output per voxel (half4): xyz = outward normal times area (area in units of h^2), w =
 * occupancy. Written to a buffer; the device copies it into the chosen storage (writing to 3D
 * images is an extension some drivers lack). Every kernel also adds the number of elements it
 * wrote (|e.x| + |e.y| + |e.z| >= VOXAO_MIN_AREA, the test of cl/pyramid.cl) to *count, so the
 * host never reads the volume to count them.
 *
 * Two ways to the same elements. voxao_gradient_volume, the direct kernel, reads the occupancy
 * storage voxel by voxel with bounds checks (the Sobel stencil as 9 differences per axis); the
 * host keeps it for the tests. The default path reads the occupancy from a buffer padded by 3
 * empty voxels a side, with no bounds checks, and writes exact half bits:
 * - central differences: voxao_gradient_elements (VOXAO_NORMAL_STENCIL 0), one pass;
 * - the Sobel stencil, which is separable (the difference at v + b*across_a + c*across_b,
 *   smoothed by [1 2 1] along both across axes), in three passes over integers:
 *   voxao_gradient_steps writes each voxel's three weighted steps (twice the central
 *   difference, in [-2, 2]) once, voxao_gradient_smooth1 smooths each component along one
 *   axis across it, voxao_gradient_elements (VOXAO_NORMAL_STENCIL 1) along the other.
 * Every value is a multiple of 1/32 at most 1 in magnitude, exact in float32 and in half, so
 * both ways give the same elements bit for bit (tests/test_setup.py).
 */
#include "common.h"

/* VOXAO_NORMAL_STENCIL 0: plain central differences (6 neighbours);
 * 1: Sobel-like, the difference along each axis smoothed by [1 2 1]/4 across the other two. */
#ifndef VOXAO_NORMAL_STENCIL
#define VOXAO_NORMAL_STENCIL 0
#endif

/* Weight of the occupied neighbour q = v + s*axis in the difference at v: 1 normally, 2 when q
 * is a sheet along that axis (its far side v + 2 s*axis is empty and so is v). */
inline float voxao_step(VOXAO_U8_VOLUME occ, int4 v, int4 axis, int s, int4 dims, uint occ_v) {
    const int4 q = v + s * axis;
    if (voxao_read_u8(occ, q, dims) == 0u) return 0.0f;
    const int sheet = occ_v == 0u && voxao_read_u8(occ, q + s * axis, dims) == 0u;
    return sheet ? 2.0f : 1.0f;
}

/* Half the weighted occupancy difference along one axis at v, offset across by (b, c). */
inline float voxao_diff(VOXAO_U8_VOLUME occ, int4 v, int4 axis, int4 dims) {
    const uint occ_v = voxao_read_u8(occ, v, dims);
    return 0.5f * (voxao_step(occ, v, axis, 1, dims, occ_v) -
                   voxao_step(occ, v, axis, -1, dims, occ_v));
}

inline float voxao_axis_gradient(VOXAO_U8_VOLUME occ, int4 v, int4 axis, int4 across_a,
                                 int4 across_b, int4 dims) {
#if VOXAO_NORMAL_STENCIL == 1
    const float w[3] = {0.25f, 0.5f, 0.25f};
    float g = 0.0f;
    for (int b = -1; b <= 1; ++b)
        for (int c = -1; c <= 1; ++c)
            g += w[b + 1] * w[c + 1] *
                 voxao_diff(occ, v + b * across_a + c * across_b, axis, dims);
    return g;
#else
    return voxao_diff(occ, v, axis, dims);
#endif
}

/* Adds this work-group's elements to *count: one local tally, one global atomic per group
 * (every item of the group must call it; out-of-grid items pass is_element 0). */
inline void voxao_count_elements(int is_element, __local uint *tally, __global uint *count) {
    const size_t item = get_local_id(0) + get_local_size(0) *
        (get_local_id(1) + get_local_size(1) * get_local_id(2));
    if (item == 0) *tally = 0u;
    barrier(CLK_LOCAL_MEM_FENCE);
    if (is_element) atomic_inc(tally);
    barrier(CLK_LOCAL_MEM_FENCE);
    if (item == 0 && *tally != 0u) atomic_add(count, *tally);
}

/* Does a difference g make an element (the test of cl/pyramid.cl)? */
inline int voxao_is_element(float3 g) {
    return fabs(g.x) + fabs(g.y) + fabs(g.z) >= VOXAO_MIN_AREA;
}

/* Stores one element (outward normal times area, occupancy); returns whether it counts. */
inline int voxao_store_element(float3 g, float occupied, size_t index, __global half *elements) {
    /* phi rises inwards, so the outward normal is -g; |g| is the area in h^2. */
    vstore_half4((float4)(-g, occupied), index, elements);
    return voxao_is_element(g);
}

/* The direct stencil (central differences, or the Sobel stencil read voxel by voxel). */
__kernel void voxao_gradient_volume(VOXAO_U8_VOLUME occ, const int4 dims,
                                    __global half *elements, __global uint *count) {
    __local uint tally;
    const int4 v = (int4)(get_global_id(0), get_global_id(1), get_global_id(2), 0);
    int is_element = 0;
    if (voxao_inside(v, dims)) {
        const int4 ex = (int4)(1, 0, 0, 0), ey = (int4)(0, 1, 0, 0), ez = (int4)(0, 0, 1, 0);
        const float3 g = (float3)(voxao_axis_gradient(occ, v, ex, ey, ez, dims),
                                  voxao_axis_gradient(occ, v, ey, ex, ez, dims),
                                  voxao_axis_gradient(occ, v, ez, ex, ey, dims));
        const float occupied = (float)voxao_read_u8(occ, v, dims);
        is_element = voxao_store_element(g, occupied, voxao_linear(v, dims), elements);
    }
    voxao_count_elements(is_element, &tally, count);
}

/* Weighted step towards the neighbour at offset +-o of index i of the padded occupancy (the
 * voxao_step rule, read without bounds checks): 0 when it is empty, 2 when it is a sheet. */
inline int voxao_padded_step(__global const uchar *occ, int i, int o, int empty) {
    return occ[i + o] ? 1 + (empty && !occ[i + 2 * o]) : 0;
}

/* The half-float bits of -s/32 for an integer |s| <= 32 (exact; s = 0 gives -0.0, as -g
 * does in the direct kernel), built with integer operations: vstore_half's float rounding
 * is the slowest part of this pass on CPU drivers, and these values never need rounding. */
inline ushort voxao_half_bits(int s) {
    const uint a = abs(s);
    if (a == 0u) return (ushort)0x8000u;
    const uint e = 31u - clz(a);  /* a = 1.f x 2^e, and s/32 = 1.f x 2^(e - 5) */
    return (ushort)((s > 0 ? 0x8000u : 0u) | ((e + 10u) << 10) | ((a << (10u - e)) & 0x3FFu));
}

/* Twice the central difference along x, y and z at index i of the padded occupancy (odims):
 * integers in [-2, 2], the weighted steps of voxao_diff. */
inline int3 voxao_padded_steps(__global const uchar *occ, int i, int4 odims) {
    const int dy = odims.x, dz = odims.x * odims.y, empty = occ[i] == 0;
    return (int3)(
        voxao_padded_step(occ, i, 1, empty) - voxao_padded_step(occ, i, -1, empty),
        voxao_padded_step(occ, i, dy, empty) - voxao_padded_step(occ, i, -dy, empty),
        voxao_padded_step(occ, i, dz, empty) - voxao_padded_step(occ, i, -dz, empty));
}

/* Writes the element -s/32 (s: integer sums, |s| <= 32) and the occupancy at ``index`` as
 * exact half bits; returns whether it counts as an element. */
inline int voxao_store_sums(int3 s, int occupied, size_t index, __global ushort4 *elements) {
    elements[index] = (ushort4)(voxao_half_bits(s.x), voxao_half_bits(s.y),
                                voxao_half_bits(s.z), occupied ? 0x3C00u : 0u);  /* 1.0, 0.0 */
    return voxao_is_element(convert_float3(s) * (1.0f / 32.0f));
}

/* Separable Sobel, pass 1: per voxel, twice its central difference along x, y and z (the
 * weighted steps of voxao_diff, integers in [-2, 2]) and its occupancy, into a volume padded
 * by one voxel on every side (dims pdims = dims + 2), over that padded volume too. The
 * occupancy is a buffer padded by three empty voxels a side (dims odims = dims + 6), so the
 * reads need no bounds checks. A padding voxel's step along an axis that leaves the grid is
 * 0 (it reads only outside voxels), which is what the direct stencil reads there; its steps
 * along the other axes are never read (the later passes smooth a component only across its
 * own axis). */
__kernel void voxao_gradient_steps(__global const uchar *occ, const int4 odims,
                                   const int4 pdims, __global char4 *steps) {
    const int4 p = (int4)(get_global_id(0), get_global_id(1), get_global_id(2), 0);
    if (!voxao_inside(p, pdims)) return;
    const int4 shift = (odims - pdims) / 2;  /* the occupancy's extra padding: 2 a side */
    const int i = (int)voxao_linear(p + shift, odims);
    steps[voxao_linear(p, pdims)] =
        (char4)(convert_char3(voxao_padded_steps(occ, i, odims)), occ[i] != 0);
}

/* The char4 at padded index i, zero outside the padded volume of n voxels. */
inline int4 voxao_step_at(__global const char4 *steps, int i, int n) {
    return i >= 0 && i < n ? convert_int4(steps[i]) : (int4)(0);
}

/* Separable Sobel, pass 2, over the padded volume: [1 2 1] along y of the x steps, along x
 * of the y and z steps (w: the occupancy, passed on). Outside the padded volume every step
 * is 0, as in the direct stencil. A read past the end of a padded row lands on the next row,
 * but only in sums at the padded border that pass 3 never reads (it reads x sums from y and z
 * neighbours of grid voxels, and y and z sums likewise). */
__kernel void voxao_gradient_smooth1(__global const char4 *steps, const int4 pdims,
                                     __global char4 *smooth) {
    const int4 p = (int4)(get_global_id(0), get_global_id(1), get_global_id(2), 0);
    if (!voxao_inside(p, pdims)) return;
    const int n = pdims.x * pdims.y * pdims.z, i = (int)voxao_linear(p, pdims), dy = pdims.x;
    const int4 c = convert_int4(steps[i]);
    const int4 xm = voxao_step_at(steps, i - 1, n), xp = voxao_step_at(steps, i + 1, n);
    const int4 ym = voxao_step_at(steps, i - dy, n), yp = voxao_step_at(steps, i + dy, n);
    const int4 s = (int4)(ym.x + 2 * c.x + yp.x, xm.y + 2 * c.y + xp.y, xm.z + 2 * c.z + xp.z,
                          c.w);
    smooth[i] = convert_char4(s);
}

/* The last pass of both padded paths, per grid voxel v: the integer sums s (x, y, z: 32 times
 * the difference) and the occupancy (w). VOXAO_NORMAL_STENCIL 0: central differences read
 * from the padded occupancy (sdims = dims + 6), s = 16 d. 1: pass 3 of the separable Sobel,
 * [1 2 1] along z of pass 2's x and y sums and along y of its z sums (sdims = dims + 2). */
#if VOXAO_NORMAL_STENCIL == 1
#define VOXAO_SOURCE char4
#else
#define VOXAO_SOURCE uchar
#endif

inline int4 voxao_element_sums(__global const VOXAO_SOURCE *src, int4 v, int4 sdims,
                               int4 dims) {
    const int i = (int)voxao_linear(v + (sdims - dims) / 2, sdims);
#if VOXAO_NORMAL_STENCIL == 1
    const int dy = sdims.x, dz = sdims.x * sdims.y;
    const int4 c = convert_int4(src[i]);
    const int4 ym = convert_int4(src[i - dy]), yp = convert_int4(src[i + dy]);
    const int4 zm = convert_int4(src[i - dz]), zp = convert_int4(src[i + dz]);
    return (int4)(zm.x + 2 * c.x + zp.x, zm.y + 2 * c.y + zp.y, ym.z + 2 * c.z + yp.z, c.w);
#else
    return (int4)(16 * voxao_padded_steps(src, i, sdims), src[i] != 0);
#endif
}

/* The elements of the padded paths, as exact half bits, counted per work-group. */
__kernel void voxao_gradient_elements(__global const VOXAO_SOURCE *src, const int4 sdims,
                                      const int4 dims, __global ushort4 *elements,
                                      __global uint *count) {
    __local uint tally;
    const int4 v = (int4)(get_global_id(0), get_global_id(1), get_global_id(2), 0);
    int is_element = 0;
    if (voxao_inside(v, dims)) {
        const int4 s = voxao_element_sums(src, v, sdims, dims);
        is_element = voxao_store_sums(s.xyz, s.w, voxao_linear(v, dims), elements);
    }
    voxao_count_elements(is_element, &tally, count);
}
