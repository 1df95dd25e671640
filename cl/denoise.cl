/* The per-frame image stages after the AO sums: the visibility image from the receivers'
 * occlusion (scatter), and the hybrid's edge-aware joint bilateral denoise (the maths of
 * voxao_cl/denoise.py, which stays the reference: see its docstrings).
 *
 * The denoise weighs neighbours by their distance off the pixel's tangent plane in pixel
 * footprints: a difference of two surface points a footprint apart at the eye's distance, so
 * float32 loses ~1e-4 of it. Where the device has doubles the positions and weights are
 * computed in double, as the host reference is (cl_khr_fp64 is optional in OpenCL C 1.2;
 * without it the same code runs in float).
 *
 * Build defines: VOXAO_DEPTH_KIND (cl/unproject.cl's kinds), VOXAO_DENOISE_RADIUS,
 * VOXAO_NORMAL_POWER (and VOXAO_NORMAL_SQUARINGS when it is a power of two),
 * VOXAO_PLANE_FOOTPRINTS (voxao_cl/denoise.py). */
#include "common.h"

#ifdef cl_khr_fp64
#pragma OPENCL EXTENSION cl_khr_fp64 : enable
typedef double real;
typedef double3 real3;
#define VOXAO_REAL3(v) convert_double3(v)
#else
typedef float real;
typedef float3 real3;
#define VOXAO_REAL3(v) (v)
#endif

#ifndef VOXAO_DEPTH_KIND
#define VOXAO_DEPTH_KIND VOXAO_DEPTH_DISTANCE
#endif
#ifndef VOXAO_DENOISE_RADIUS
#define VOXAO_DENOISE_RADIUS 1
#endif
/* A receiver's pixel that holds no estimate of its own (cl/hybrid.cl's checkerboard): the
 * denoise fills it from its neighbours. Negative, so no visibility is ever taken for it. */
#define VOXAO_HOLE (-1.0f)

/* One work-item per receiver: visibility = 1 - clamp(occlusion) at its pixel (the image is
 * filled with NaN first: background). */
__kernel void voxao_scatter_visibility(__global const int *pixel_list,
                                       __global const float *occlusion, const int n_list,
                                       __global float *visibility) {
    const int k = get_global_id(0);
    if (k >= n_list) return;
    const float occ = occlusion[k];
#ifdef VOXAO_SCATTER_HOLES
    /* a receiver with no estimate of its own (NaN: the hybrid's checkerboard leaves it to
     * the denoise, voxao_denoise): VOXAO_HOLE, no sample and no background */
    if (isnan(occ)) {
        visibility[pixel_list[k]] = VOXAO_HOLE;
        return;
    }
#endif
    visibility[pixel_list[k]] = 1.0f - clamp(occ, 0.0f, 1.0f);
}

#ifdef VOXAO_NORMAL_POWER  /* the denoise build (voxao_cl/denoise.py gives its constants) */
/* The pixel's surface point relative to the eye (world units) and its ray direction, from
 * the stored depth (camera.unproject on the host). */
inline real3 voxao_dn_point(int i, int j, float d, float4 right_s, float4 up_s, float4 forward,
                            float near, float far, real3 *dir_out) {
    const real x = ((real)i + (real)0.5) - (real)right_s.w;
    const real y = (real)up_s.w - ((real)j + (real)0.5);
    const real3 offset = x * VOXAO_REAL3(right_s.xyz) + y * VOXAO_REAL3(up_s.xyz);
    const real3 f = VOXAO_REAL3(forward.xyz);
    const int ortho = forward.w > 0.5f;
    const real3 dir = ortho ? f : normalize(f + offset);
    const real3 origin = ortho ? offset : (real3)(0.0);
    const real dd = (real)d, n = (real)near, fa = (real)far;
    real z = dd;
#if VOXAO_DEPTH_KIND == VOXAO_DEPTH_WINDOW
    z = ortho ? n + dd * (fa - n) : 2.0 * fa * n / ((fa + n) - (2.0 * dd - 1.0) * (fa - n));
#elif VOXAO_DEPTH_KIND == VOXAO_DEPTH_REVERSE
    z = ortho ? n + (1.0 - dd) * (fa - n) : (isinf(far) ? n / dd : n * fa / (dd * (fa - n) + n));
#endif
#if VOXAO_DEPTH_KIND == VOXAO_DEPTH_DISTANCE
    const real t = dd;
#else
    const real t = z / dot(dir, f);
#endif
    *dir_out = dir;
    return origin + t * dir;
}

/* The normal a pixel is shaded with: its own, or back along its ray when it has none. */
inline real3 voxao_dn_normal(float4 n, real3 dir) {
    if (!isfinite(n.x) || !isfinite(n.y) || !isfinite(n.z) ||
        fabs(n.x) + fabs(n.y) + fabs(n.z) == 0.0f) return -VOXAO_REAL3(convert_float3(dir));
    return VOXAO_REAL3(n.xyz);
}

/* c^VOXAO_NORMAL_POWER: by VOXAO_NORMAL_SQUARINGS squarings when the power is 2^squarings
 * (the default 64: 6 multiplications where pow took about a fifth of the denoise), else pow. */
inline real voxao_dn_normal_weight(real c) {
#ifdef VOXAO_NORMAL_SQUARINGS
    for (int k = 0; k < VOXAO_NORMAL_SQUARINGS; ++k) c *= c;
    return c;
#else
    return pow(c, (real)VOXAO_NORMAL_POWER);
#endif
}

/* The geometric weight of the neighbour q = (i2, j2) (inside the image) for the pixel at p
 * with normal n. */
inline real voxao_dn_geometry(int i2, int j2, int q, real3 p, real3 n, real sigma,
                              __global const float *depth, __global const float4 *normal,
                              float4 right_s, float4 up_s, float4 forward, float near,
                              float far) {
    real3 dir2;
    const real3 p2 = voxao_dn_point(i2, j2, depth[q], right_s, up_s, forward, near, far, &dir2);
    const real3 n2 = voxao_dn_normal(normal[q], dir2);
    const real c = clamp(dot(n, n2), (real)0.0, (real)1.0);
    const real off = dot(p2 - p, n) / sigma;
    return voxao_dn_normal_weight(c) * exp(-off * off);
}

/* Weight of the neighbour (i2, j2) for the pixel at p with normal n, and its value: 0 off
 * the image, on the background (NaN) and on a hole (VOXAO_HOLE: no sample). */
inline real voxao_dn_weight(int i2, int j2, int width, int height, real3 p, real3 n,
                            real sigma, __global const float *vis, __global const float *depth,
                            __global const float4 *normal, float4 right_s, float4 up_s,
                            float4 forward, float near, float far, real *value) {
    *value = 0.0;
    if (i2 < 0 || j2 < 0 || i2 >= width || j2 >= height) return 0.0;
    const int q = j2 * width + i2;
    const float v = vis[q];
    if (!(v >= 0.0f) || !isfinite(v)) return 0.0;
    *value = (real)v;
    return voxao_dn_geometry(i2, j2, q, p, n, sigma, depth, normal, right_s, up_s, forward,
                             near, far);
}

/* The pixel (i, j)'s surface point relative to the eye, its normal and the width sigma of
 * its plane weight (fx: focal length in pixels). */
inline real3 voxao_dn_pixel(int i, int j, __global const float *depth,
                            __global const float4 *normal, int width, float4 right_s,
                            float4 up_s, float4 forward, float near, float far, float fx,
                            real3 *n, real *sigma) {
    real3 dir;
    const int pixel = j * width + i;
    const real3 p = voxao_dn_point(i, j, depth[pixel], right_s, up_s, forward, near, far, &dir);
    *n = voxao_dn_normal(normal[pixel], dir);
    const real footprint = forward.w > 0.5f ? (real)1.0 / (real)fx
                                            : fabs(dot(p, VOXAO_REAL3(forward.xyz))) / (real)fx;
    *sigma = (real)VOXAO_PLANE_FOOTPRINTS * footprint;
    return p;
}

/* One work-item per pixel: the symmetric joint bilateral average of voxao_cl/denoise.py
 * (neighbours at +d and -d share the smaller of their weights). fx: focal length in pixels.
 * A hole (VOXAO_HOLE) takes the average of its neighbours alone. */
__kernel void voxao_denoise(__global const float *vis, __global const float *depth,
                            __global const float4 *normal, const int width, const int height,
                            const float4 right_s, const float4 up_s, const float4 forward,
                            const float near, const float far, const float fx,
                            __global float *out) {
    const int i = get_global_id(0), j = get_global_id(1);
    if (i >= width || j >= height) return;
    const int pixel = j * width + i;
    const float v = vis[pixel];
    if (!isfinite(v)) {
        out[pixel] = v;
        return;
    }
    real3 n;
    real sigma;
    const real3 p = voxao_dn_pixel(i, j, depth, normal, width, right_s, up_s, forward, near,
                                   far, fx, &n, &sigma);
    const int hole = v < 0.0f;
    real total = hole ? (real)0.0 : (real)v, weight = hole ? (real)0.0 : (real)1.0;
    const int r = VOXAO_DENOISE_RADIUS;
    for (int dy = 0; dy <= r; ++dy) {
        for (int dx = -r; dx <= r; ++dx) {
            if (dy == 0 && dx <= 0) continue;  /* one of each +d / -d pair */
            real v_fwd, v_bwd;
            const real w_fwd = voxao_dn_weight(i + dx, j + dy, width, height, p, n, sigma, vis,
                                               depth, normal, right_s, up_s, forward, near,
                                               far, &v_fwd);
            const real w_bwd = voxao_dn_weight(i - dx, j - dy, width, height, p, n, sigma, vis,
                                               depth, normal, right_s, up_s, forward, near,
                                               far, &v_bwd);
            const real wt = fmin(w_fwd, w_bwd);
            total += wt * (v_fwd + v_bwd);
            weight += 2.0 * wt;
        }
    }
    /* a hole's weight is at least VOXAO_CHECKER_MIN_WEIGHT (voxao_checker_plan traces every
     * receiver with less), so it is never 0 here */
    out[pixel] = weight > (real)0.0 ? (float)(total / weight) : NAN;
}

/* The hybrid's checkerboard (cl/hybrid.cl): which receivers trace near rays. One item per
 * receiver k (pixel_list[k]; receiver_at: the receiver of each pixel, -1 for none). Those on
 * the even squares, (i + j) even, always do; one on an odd square only when its neighbours
 * on the even squares weigh less than VOXAO_CHECKER_MIN_WEIGHT in voxao_denoise (with the
 * same pair rule and weights), since the denoise then fills it from them. traced[k]: 1 or 0;
 * *traced_count counts the 1s. */
#ifndef VOXAO_CHECKER_MIN_WEIGHT
#define VOXAO_CHECKER_MIN_WEIGHT 0.5f
#endif
inline real voxao_dn_even_weight(int i2, int j2, int width, int height, real3 p, real3 n,
                                 real sigma, __global const int *receiver_at,
                                 __global const float *depth, __global const float4 *normal,
                                 float4 right_s, float4 up_s, float4 forward, float near,
                                 float far) {
    if (i2 < 0 || j2 < 0 || i2 >= width || j2 >= height || ((i2 + j2) & 1)) return 0.0;
    const int q = j2 * width + i2;
    if (receiver_at[q] < 0) return 0.0;
    return voxao_dn_geometry(i2, j2, q, p, n, sigma, depth, normal, right_s, up_s, forward,
                             near, far);
}

__kernel void voxao_checker_plan(__global const int *pixel_list, const int n_list,
                                 __global const int *receiver_at, __global const float *depth,
                                 __global const float4 *normal, const int width,
                                 const int height, const float4 right_s, const float4 up_s,
                                 const float4 forward, const float near, const float far,
                                 const float fx, __global uchar *traced,
                                 volatile __global int *traced_count) {
    const int k = get_global_id(0);
    if (k >= n_list) return;
    const int i = pixel_list[k] % width, j = pixel_list[k] / width;
    if (((i + j) & 1) == 0) {
        traced[k] = 1;
        atomic_inc(traced_count); /* the stats' count (core 32-bit atomics, OpenCL 1.1) */
        return;
    }
    real3 n;
    real sigma;
    const real3 p = voxao_dn_pixel(i, j, depth, normal, width, right_s, up_s, forward, near,
                                   far, fx, &n, &sigma);
    real weight = 0.0;
    const int r = VOXAO_DENOISE_RADIUS;
    for (int dy = 0; dy <= r; ++dy)
        for (int dx = -r; dx <= r; ++dx) {
            if (dy == 0 && dx <= 0) continue;
            weight += 2.0 * fmin(voxao_dn_even_weight(i + dx, j + dy, width, height, p, n,
                                                      sigma, receiver_at, depth, normal,
                                                      right_s, up_s, forward, near, far),
                                 voxao_dn_even_weight(i - dx, j - dy, width, height, p, n,
                                                      sigma, receiver_at, depth, normal,
                                                      right_s, up_s, forward, near, far));
        }
    traced[k] = !(weight >= (real)VOXAO_CHECKER_MIN_WEIGHT);
    if (traced[k]) atomic_inc(traced_count);
}
#endif

/* The estimators' work counters (uint4 per receiver: lookups, far terms, empty and visited
 * nodes) summed over n receivers by one work-group, so 32 bytes come back instead of 16 per
 * receiver. Each item sums a strided share in ulong; four items add up the shares. */
#ifndef VOXAO_SUM_LOCAL
#define VOXAO_SUM_LOCAL 64
#endif
__kernel __attribute__((reqd_work_group_size(VOXAO_SUM_LOCAL, 1, 1)))
void voxao_sum_work(__global const uint4 *work, const int n, __global ulong *totals) {
    __local ulong part[4 * VOXAO_SUM_LOCAL];
    const int lid = get_local_id(0);
    ulong a = 0, b = 0, c = 0, d = 0;
    for (int k = lid; k < n; k += VOXAO_SUM_LOCAL) {
        const uint4 w = work[k];
        a += w.x; b += w.y; c += w.z; d += w.w;
    }
    part[4 * lid] = a; part[4 * lid + 1] = b; part[4 * lid + 2] = c; part[4 * lid + 3] = d;
    barrier(CLK_LOCAL_MEM_FENCE);
    if (lid < 4) {  /* any group size (a device cap need not be a power of two) */
        ulong sum = 0;
        for (int k = 0; k < VOXAO_SUM_LOCAL; ++k) sum += part[4 * k + lid];
        totals[lid] = sum;
    }
}
