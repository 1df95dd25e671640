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
 * occupancy. Written to a buffer; the host copies it into the chosen storage (writing to 3D
 * images is an extension some drivers lack).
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

__kernel void voxao_gradient_volume(VOXAO_U8_VOLUME occ, const int4 dims,
                                    __global half *elements) {
    const int4 v = (int4)(get_global_id(0), get_global_id(1), get_global_id(2), 0);
    if (!voxao_inside(v, dims)) return;
    const int4 ex = (int4)(1, 0, 0, 0), ey = (int4)(0, 1, 0, 0), ez = (int4)(0, 0, 1, 0);
    const float3 g = (float3)(voxao_axis_gradient(occ, v, ex, ey, ez, dims),
                              voxao_axis_gradient(occ, v, ey, ex, ez, dims),
                              voxao_axis_gradient(occ, v, ez, ex, ey, dims));
    const float occupied = (float)voxao_read_u8(occ, v, dims);
    /* phi rises inwards, so the outward normal is -g; |g| is the area in h^2. */
    vstore_half4((float4)(-g, occupied), voxao_linear(v, dims), elements);
}
