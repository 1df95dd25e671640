/* Analytic voxel ambient occlusion (Geil & Copos 2012, done with the form factor of
 * Baum et al. 1989).
 *
 * A receiver X with unit normal n is occluded by the surface element P (centre c_P, outward
 * normal N_P, area A_P; see normals.cl) by the point-to-patch form factor
 *
 *     F_P = max(0, n.psi) * max(0, -N_P.psi) * A_P / (pi r^2),   psi = (c_P - X) / r.
 *
 * Why 1/pi (the report's rho / (2 pi) with rho = 2): the occluded fraction of the
 * cosine-weighted hemisphere is (1/pi) * integral of cos(theta) over the occluded solid angle,
 * and a patch subtends A_P cos(theta_P) / r^2 of solid angle. With that constant a surface that
 * covers the whole hemisphere gives exactly 1, with no per-scene tuning.
 *
 * Self-occlusion bias (all in voxels): the voxelized surface lies up to about one voxel from the
 * true one, so a receiver would be darkened by its own staircase. The receiver is lifted by
 * VOXAO_LIFT along n, and elements closer than VOXAO_TANGENT_SLAB to its tangent plane are
 * excluded. A flat plane and a convex sphere then come out unoccluded.
 *
 * Methods (VOXAO_METHOD):
 *   0 "formfactor": the plain sum, faithful to the report; over-darkens where several elements
 *     lie in one direction (thick or layered occluders count twice).
 *   1 "binned": the hemisphere is split into VOXAO_BIN_RINGS x VOXAO_BIN_SECTORS bins of equal
 *     cosine-weighted measure (equal-area cells of the unit disk the hemisphere projects onto,
 *     Malley's method). Each bin's summed form factor is capped at the bin's own share
 *     1 / (rings * sectors), so a direction already fully covered is not counted again.
 *
 * Schedules: voxao_ao_item, one work-item per pixel looping over the neighbourhood (many pixels,
 * small neighbourhoods); voxao_ao_group, one work-group per pixel whose items split the rows of
 * the neighbourhood and combine their partial sums with a local-memory tree reduction (few pixels
 * or large neighbourhoods). Both use compensated (Kahan) sums, so they agree to ~1e-7.
 * Do not build with -cl-fast-relaxed-math: it reorders and defeats the compensation.
 */
#include "common.h"

#ifndef VOXAO_METHOD
#define VOXAO_METHOD 1
#endif
#define VOXAO_METHOD_FORMFACTOR 0
#define VOXAO_METHOD_BINNED 1
#ifndef VOXAO_BIN_RINGS
#define VOXAO_BIN_RINGS 4
#endif
#ifndef VOXAO_BIN_SECTORS
#define VOXAO_BIN_SECTORS 8
#endif
#if VOXAO_METHOD == VOXAO_METHOD_BINNED
#define VOXAO_BINS (VOXAO_BIN_RINGS * VOXAO_BIN_SECTORS)
#else
#define VOXAO_BINS 1
#endif
#ifndef VOXAO_LOCAL_SIZE
#define VOXAO_LOCAL_SIZE 64
#endif
/* Bias in voxels, set by the host (voxao_cl/ao.py documents the defaults). */
#ifndef VOXAO_LIFT
#define VOXAO_LIFT 1.5f
#endif
#ifndef VOXAO_TANGENT_SLAB
#define VOXAO_TANGENT_SLAB 0.5f
#endif
/* Elements with area below this (in h^2) are empty space or interior. */
#define VOXAO_MIN_AREA 1e-4f
#define VOXAO_PI 3.14159265358979f

/* Duff et al. 2017: a branch-light orthonormal basis (t, b) around the unit vector n. */
inline void voxao_tangent_frame(float3 n, float3 *t, float3 *b) {
    const float sign = n.z >= 0.0f ? 1.0f : -1.0f;
    const float a = -1.0f / (sign + n.z);
    const float c = n.x * n.y * a;
    *t = (float3)(1.0f + sign * n.x * n.x * a, sign * c, -sign * n.x);
    *b = (float3)(c, sign + n.y * n.y * a, -n.y);
}

/* Equal-measure direction bin of psi: rings in rho^2 = 1 - (n.psi)^2, sectors in azimuth. */
inline int voxao_bin(float3 psi, float cos_x, float3 t, float3 b) {
#if VOXAO_METHOD == VOXAO_METHOD_BINNED
    const float rho2 = max(0.0f, 1.0f - cos_x * cos_x);
    const int ring = min((int)(rho2 * VOXAO_BIN_RINGS), VOXAO_BIN_RINGS - 1);
    const float phi = atan2(dot(psi, b), dot(psi, t)); /* [-pi, pi] */
    const int sector =
        min((int)((phi + VOXAO_PI) * (VOXAO_BIN_SECTORS / (2.0f * VOXAO_PI))), VOXAO_BIN_SECTORS - 1);
    return ring * VOXAO_BIN_SECTORS + max(sector, 0);
#else
    return 0;
#endif
}

inline void voxao_kahan_add(float *sum, float *comp, float value) {
    const float y = value - *comp;
    const float t = *sum + y;
    *comp = (t - *sum) - y;
    *sum = t;
}

/* The receiver after the bias, and the inclusive voxel box of its neighbourhood. Returns 0 when
 * nothing of the grid can be reached (or the input is not finite). */
inline int voxao_receiver(float4 pos, float4 nrm, float radius, int4 dims, float3 *x, float3 *n,
                          int4 *lo, int4 *hi) {
    *n = nrm.xyz;
    *x = pos.xyz + VOXAO_LIFT * nrm.xyz;
    if (!all(isfinite(*x)) || !all(isfinite(*n)) || !(radius > 0.0f)) return 0;
    const float3 dimf = convert_float3(dims.xyz);
    if (any(*x + radius < 0.0f) || any(*x - radius > dimf)) return 0;
    /* voxel centres at i + 0.5 within the radius */
    const float3 lo_f = clamp(ceil(*x - radius - 0.5f), 0.0f, dimf - 1.0f);
    const float3 hi_f = clamp(floor(*x + radius - 0.5f), 0.0f, dimf - 1.0f);
    *lo = (int4)(convert_int3(lo_f), 0);
    *hi = (int4)(convert_int3(hi_f), 0);
    return 1;
}

/* The x-range of one row (y, z) inside the sphere and above the tangent slab; 0 if empty. */
inline int voxao_row_range(float3 x, float3 n, float radius, int y, int z, int4 lo, int4 hi,
                           int *i0, int *i1) {
    const float dy = (float)y + 0.5f - x.y;
    const float dz = (float)z + 0.5f - x.z;
    const float rem = radius * radius - dy * dy - dz * dz;
    if (rem < 0.0f) return 0;
    const float half_w = sqrt(rem);
    float a = x.x - half_w - 0.5f, b = x.x + half_w - 0.5f;
    /* tangent slab: n.x (i + 0.5 - x.x) > s */
    const float s = VOXAO_TANGENT_SLAB - n.y * dy - n.z * dz;
    if (fabs(n.x) > 1e-6f) {
        const float edge = x.x - 0.5f + s / n.x;
        if (n.x > 0.0f) a = max(a, edge); else b = min(b, edge);
    } else if (s >= 0.0f) {
        return 0;
    }
    if (!(a <= b)) return 0;
    *i0 = max(lo.x, (int)ceil(a));
    *i1 = min(hi.x, (int)floor(b));
    return *i0 <= *i1;
}

/* Add the form factors of one row to the bins. */
inline void voxao_sum_row(VOXAO_H4_VOLUME elements, int4 dims, float3 x, float3 n, float3 t,
                          float3 b, int y, int z, int i0, int i1, float *sum, float *comp) {
    for (int i = i0; i <= i1; ++i) {
        const float4 e = voxao_read_h4(elements, (int4)(i, y, z, 0), dims);
        if (fabs(e.x) + fabs(e.y) + fabs(e.z) < VOXAO_MIN_AREA) continue;
        const float3 d = (float3)((float)i + 0.5f, (float)y + 0.5f, (float)z + 0.5f) - x;
        const float r2 = dot(d, d);
        const float inv_r = rsqrt(r2);
        const float3 psi = d * inv_r;
        const float cos_x = dot(n, psi);
        const float cos_p_area = -dot(e.xyz, psi); /* cos(theta_P) * A_P, A_P in h^2 */
        if (cos_x <= 0.0f || cos_p_area <= 0.0f) continue;
        const float f = cos_x * cos_p_area / (VOXAO_PI * r2);
        const int k = voxao_bin(psi, cos_x, t, b);
        voxao_kahan_add(&sum[k], &comp[k], f);
    }
}

/* Occlusion from the bins: capped per bin (binned) or the plain sum (formfactor). */
inline float voxao_resolve(const float *bins) {
#if VOXAO_METHOD == VOXAO_METHOD_BINNED
    const float share = 1.0f / (float)VOXAO_BINS;
    float total = 0.0f;
    for (int k = 0; k < VOXAO_BINS; ++k) total += min(bins[k], share);
    return total;
#else
    return bins[0];
#endif
}

__kernel void voxao_ao_item(__global const float4 *pos_voxel, __global const float4 *normal,
                            const int n_list, VOXAO_H4_VOLUME elements, const int4 dims,
                            const float radius, __global float *occlusion) {
    const int k = get_global_id(0);
    if (k >= n_list) return;
    float sum[VOXAO_BINS], comp[VOXAO_BINS];
    for (int q = 0; q < VOXAO_BINS; ++q) sum[q] = comp[q] = 0.0f;
    float3 x, n, t, b;
    int4 lo, hi;
    if (voxao_receiver(pos_voxel[k], normal[k], radius, dims, &x, &n, &lo, &hi)) {
        voxao_tangent_frame(n, &t, &b);
        for (int z = lo.z; z <= hi.z; ++z)
            for (int y = lo.y; y <= hi.y; ++y) {
                int i0, i1;
                if (voxao_row_range(x, n, radius, y, z, lo, hi, &i0, &i1))
                    voxao_sum_row(elements, dims, x, n, t, b, y, z, i0, i1, sum, comp);
            }
    }
    for (int q = 0; q < VOXAO_BINS; ++q) sum[q] -= comp[q];
    occlusion[k] = voxao_resolve(sum);
}

/* One work-group per listed pixel; get_group_id(0) is the list entry. */
__kernel __attribute__((reqd_work_group_size(VOXAO_LOCAL_SIZE, 1, 1)))
void voxao_ao_group(__global const float4 *pos_voxel, __global const float4 *normal,
                    const int n_list, VOXAO_H4_VOLUME elements, const int4 dims,
                    const float radius, __global float *occlusion) {
    __local float partial[VOXAO_BINS * VOXAO_LOCAL_SIZE];
    const int k = get_group_id(0);
    const int lid = get_local_id(0);
    float sum[VOXAO_BINS], comp[VOXAO_BINS];
    for (int q = 0; q < VOXAO_BINS; ++q) sum[q] = comp[q] = 0.0f;
    float3 x, n, t, b;
    int4 lo, hi;
    if (k < n_list && voxao_receiver(pos_voxel[k], normal[k], radius, dims, &x, &n, &lo, &hi)) {
        voxao_tangent_frame(n, &t, &b);
        const int rows_y = hi.y - lo.y + 1;
        const int rows = rows_y * (hi.z - lo.z + 1);
        for (int row = lid; row < rows; row += VOXAO_LOCAL_SIZE) {
            const int y = lo.y + row % rows_y, z = lo.z + row / rows_y;
            int i0, i1;
            if (voxao_row_range(x, n, radius, y, z, lo, hi, &i0, &i1))
                voxao_sum_row(elements, dims, x, n, t, b, y, z, i0, i1, sum, comp);
        }
    }
    for (int q = 0; q < VOXAO_BINS; ++q) partial[q * VOXAO_LOCAL_SIZE + lid] = sum[q] - comp[q];
    barrier(CLK_LOCAL_MEM_FENCE);
    /* Tree reduction over the items, every bin at once; uniform control flow for barriers. */
    for (int stride = VOXAO_LOCAL_SIZE / 2; stride > 0; stride >>= 1) {
        if (lid < stride)
            for (int q = 0; q < VOXAO_BINS; ++q)
                partial[q * VOXAO_LOCAL_SIZE + lid] += partial[q * VOXAO_LOCAL_SIZE + lid + stride];
        barrier(CLK_LOCAL_MEM_FENCE);
    }
    if (lid == 0 && k < n_list) {
        float bins[VOXAO_BINS];
        for (int q = 0; q < VOXAO_BINS; ++q) bins[q] = partial[q * VOXAO_LOCAL_SIZE];
        occlusion[k] = voxao_resolve(bins);
    }
}
