/* voxao_cl reference AO: Monte Carlo estimate of the project's AO definition by ray tracing
 * the triangle mesh itself (voxao_cl/reference.py drives it).
 *
 *   V(x) = 1 - (1/pi) * integral over the hemisphere of n of occluded(x, w, R) cos(theta) dw
 *
 * Sampling: sample s of point k uses the 2D Sobol point (radical inverse of s in base 2, the
 * second Sobol dimension), in 32-bit fixed point, Cranley-Patterson rotated by a per-point
 * offset from a seeded integer hash (addition modulo 2^32 = rotation modulo 1 on [0,1)^2);
 * mapped to the unit disk by Shirley-Chiu's concentric map and lifted to the hemisphere
 * (Malley's method: cosine-weighted). Every sample is uniform on [0,1)^2 under the random
 * rotation, so each ray is an unbiased Bernoulli estimate of the occluded fraction; prefixes
 * of the Sobol sequence stay well stratified, so passes can continue a run (sample indices
 * are global: the result after S samples does not depend on how they were batched).
 *
 * Rays: origin = x + eps n (eps per point, chosen on the host: points[k].w), unit direction,
 * any hit with 0 < t < R (voxao_bvh_any). Hit counts are integers: bitwise reproducible.
 */
#include "bvh.h"
#include "common.h"

inline uint voxao_reverse_bits(uint x) {
    x = ((x >> 1) & 0x55555555u) | ((x & 0x55555555u) << 1);
    x = ((x >> 2) & 0x33333333u) | ((x & 0x33333333u) << 2);
    x = ((x >> 4) & 0x0F0F0F0Fu) | ((x & 0x0F0F0F0Fu) << 4);
    x = ((x >> 8) & 0x00FF00FFu) | ((x & 0x00FF00FFu) << 8);
    return (x >> 16) | (x << 16);
}

/* Second dimension of the Sobol sequence (primitive polynomial x + 1), 32-bit fixed point. */
inline uint voxao_sobol2(uint i) {
    uint r = 0u;
    for (uint v = 1u << 31; i; i >>= 1, v ^= v >> 1)
        if (i & 1u) r ^= v;
    return r;
}

/* 32-bit fixed point to [0, 1) (top 24 bits, so the float is exact and < 1). */
inline float voxao_unit(uint x) {
    return (float)(x >> 8) * (1.0f / 16777216.0f);
}

/* Cosine-weighted direction around unit n from (u1, u2) in [0,1)^2 (concentric map). */
inline float3 voxao_cosine_dir(float3 n, float u1, float u2) {
    float a = 2.0f * u1 - 1.0f, b = 2.0f * u2 - 1.0f;
    float r, phi;
    if (a == 0.0f && b == 0.0f) {
        r = 0.0f; phi = 0.0f;
    } else if (a * a > b * b) {
        r = a; phi = 0.78539816339744831f * (b / a);
    } else {
        r = b; phi = 1.57079632679489662f - 0.78539816339744831f * (a / b);
    }
    /* sin and cos, not sincos: same values, and Oclgrind (the strict checker) aborts on sincos */
    const float c = cos(phi), s = sin(phi);
    float x = r * c, y = r * s;
    float z = sqrt(fmax(0.0f, 1.0f - x * x - y * y));
    float3 t, bt;
    voxao_tangent_frame(n, &t, &bt);
    return x * t + y * bt + z * n;
}

/* The per-point rotation (two 32-bit offsets) of point key under seed. */
inline uint2 voxao_rotation(uint key, uint seed) {
    uint h = voxao_hash(key ^ voxao_hash(seed + 0x9e3779b9u));
    return (uint2)(h, voxao_hash(h ^ 0x85ebca6bu));
}

inline float3 voxao_sample_dir(float3 n, uint s, uint2 rot) {
    uint a = voxao_reverse_bits(s) + rot.x;
    uint b = voxao_sobol2(s) + rot.y;
    return voxao_cosine_dir(n, voxao_unit(a), voxao_unit(b));
}

/* Work-item (k, g): point key_start + k (k < n) of the whole set, sample group g. It traces
 * the samples sample_start + g * per_item ... (at most sample_start + sample_count,
 * exclusive) and writes the number of occluded rays to hits[g * n + k].
 *   points[p]  = (position in the BVH's local frame, eps offset along the normal)
 *   normals[p] = (unit normal, unused)
 *   p = key_start + k is also the key of the point's rotation. */
__kernel void voxao_reference_ao(__global const float4 *nodes, __global const float4 *tris,
                                 __global const float4 *points,
                                 __global const float4 *normals,
                                 const int n, const uint key_start, const uint sample_start,
                                 const int sample_count, const int per_item,
                                 const float radius, const uint seed, __global uint *hits) {
    int k = get_global_id(0), g = get_global_id(1);
    if (k >= n) return;
    int first = g * per_item;
    int last = min(first + per_item, sample_count);
    size_t p = (size_t)key_start + (size_t)k;
    float4 p4 = points[p];
    float3 nrm = normals[p].xyz;
    float3 org = p4.xyz + p4.w * nrm;
    uint2 rot = voxao_rotation(key_start + (uint)k, seed);
    uint count = 0u;
    for (int j = first; j < last; ++j) {
        float3 dir = voxao_sample_dir(nrm, sample_start + (uint)j, rot);
        count += (uint)voxao_bvh_any(nodes, tris, org, dir, 0.0f, radius);
    }
    if (first < sample_count) hits[(size_t)g * (size_t)n + (size_t)k] = count;
}

/* The directions the reference would trace for one point (for tests of the sampler):
 * dirs[j] = direction of sample sample_start + j of point key around normal. */
__kernel void voxao_reference_dirs(const float4 normal, const uint key, const uint seed,
                                   const uint sample_start, const int count,
                                   __global float4 *dirs) {
    int j = get_global_id(0);
    if (j >= count) return;
    uint2 rot = voxao_rotation(key, seed);
    dirs[j] = (float4)(voxao_sample_dir(normal.xyz, sample_start + (uint)j, rot), 0.0f);
}
