/* voxao_cl shared header: camera convention, grid transform, voxel storage access.
 *
 * Portable OpenCL C 1.2, no extensions. Every constant a kernel needs arrives as a -D define
 * from the host (voxao_cl/runtime.py); the defaults below only keep a file compilable alone.
 */
#ifndef VOXAO_COMMON_H
#define VOXAO_COMMON_H

#include "inline_math.h"

/* Voxel storage, chosen on the host (voxao_cl/storage.py; ids in voxao_cl/constants.py):
 *   VOXAO_STORAGE_IMAGE3D        image3d_t (the GPU's texture path, 3D)
 *   VOXAO_STORAGE_IMAGE2D_ARRAY  image2d_array_t (one layer per z slice; layered textures)
 *   VOXAO_STORAGE_BUFFER         __global buffer (x fastest, then y, then z; no images) */
#ifndef VOXAO_STORAGE
#define VOXAO_STORAGE VOXAO_STORAGE_BUFFER
#endif

#if VOXAO_STORAGE == VOXAO_STORAGE_IMAGE3D
#define VOXAO_U8_VOLUME __read_only image3d_t
#define VOXAO_H4_VOLUME __read_only image3d_t
#elif VOXAO_STORAGE == VOXAO_STORAGE_IMAGE2D_ARRAY
#define VOXAO_U8_VOLUME __read_only image2d_array_t
#define VOXAO_H4_VOLUME __read_only image2d_array_t
#else
#define VOXAO_U8_VOLUME __global const uchar *
#define VOXAO_H4_VOLUME __global const half *
#endif

/* Unnormalised integer coordinates, no filtering: one texel per voxel. Bounds are checked
 * in code, not by the sampler, because image2d_array_t clamps the layer index. */
__constant sampler_t voxao_sampler =
    CLK_NORMALIZED_COORDS_FALSE | CLK_ADDRESS_CLAMP_TO_EDGE | CLK_FILTER_NEAREST;

inline int voxao_inside(int4 v, int4 dims) {
    return v.x >= 0 && v.y >= 0 && v.z >= 0 && v.x < dims.x && v.y < dims.y && v.z < dims.z;
}

inline size_t voxao_linear(int4 v, int4 dims) {
    return (size_t)v.x + (size_t)dims.x * ((size_t)v.y + (size_t)dims.y * (size_t)v.z);
}

/* Occupancy (0 or 1) of voxel v; 0 outside the grid. */
inline uint voxao_read_u8(VOXAO_U8_VOLUME vol, int4 v, int4 dims) {
    if (!voxao_inside(v, dims)) return 0u;
#if VOXAO_STORAGE == VOXAO_STORAGE_BUFFER
    return (uint)vol[voxao_linear(v, dims)];
#else
    return read_imageui(vol, voxao_sampler, (int4)(v.x, v.y, v.z, 0)).x;
#endif
}

/* A four-channel half-float voxel (surface element); zero outside the grid. */
inline float4 voxao_read_h4(VOXAO_H4_VOLUME vol, int4 v, int4 dims) {
    if (!voxao_inside(v, dims)) return (float4)(0.0f);
#if VOXAO_STORAGE == VOXAO_STORAGE_BUFFER
    return vload_half4(voxao_linear(v, dims), vol);
#else
    return read_imagef(vol, voxao_sampler, (int4)(v.x, v.y, v.z, 0));
#endif
}

/* Camera convention of voxao_cl/camera.py (Camera.kernel_frame): pixel (i, j), row 0 at the
 * top. right_s = (r / fx, cx), up_s = (u / fy, cy), forward = (f, ortho) with ortho 1 for an
 * orthographic camera, 0 for a pinhole. The pixel's offset x r + y u, with
 * x = ((i + 0.5) - cx) / fx and y = (cy - (j + 0.5)) / fy, bends a pinhole ray and shifts an
 * orthographic ray's origin. */
inline float3 voxao_pixel_offset(int i, int j, float4 right_s, float4 up_s) {
    const float x = ((float)i + 0.5f) - right_s.w;
    const float y = up_s.w - ((float)j + 0.5f);
    return x * right_s.xyz + y * up_s.xyz;
}

/* Unit direction of pixel (i, j)'s primary ray. (width, height are kept for the callers'
 * signature; the mapping lives in right_s/up_s.) */
inline float3 voxao_ray_dir(int i, int j, int width, int height,
                            float4 right_s, float4 up_s, float4 forward) {
    if (forward.w > 0.5f) return forward.xyz;
    return normalize(forward.xyz + voxao_pixel_offset(i, j, right_s, up_s));
}

/* Origin of pixel (i, j)'s primary ray: the eye, or its point on the eye plane (orthographic). */
inline float3 voxao_ray_origin(int i, int j, float4 eye, float4 right_s, float4 up_s,
                               float4 forward) {
    if (forward.w > 0.5f) return eye.xyz + voxao_pixel_offset(i, j, right_s, up_s);
    return eye.xyz;
}

/* World <-> continuous voxel coordinates: grid.xyz = world position of voxel (0,0,0)'s
 * corner, grid.w = voxel size. Voxel (i,j,k) covers [i, i+1) x [j, j+1) x [k, k+1). */
inline float3 voxao_world_to_voxel(float3 p_world, float4 grid) {
    return (p_world - grid.xyz) / grid.w;
}

inline float3 voxao_voxel_to_world(float3 p_voxel, float4 grid) {
    return grid.xyz + p_voxel * grid.w;
}

/* Duff et al. 2017 (JCGT 6(1)): a branch-light orthonormal basis (t, b) around unit n. */
inline void voxao_tangent_frame(float3 n, float3 *t, float3 *b) {
    const float sign = n.z >= 0.0f ? 1.0f : -1.0f;
    const float a = -1.0f / (sign + n.z);
    const float c = n.x * n.y * a;
    *t = (float3)(1.0f + sign * n.x * n.x * a, sign * c, -sign * n.x);
    *b = (float3)(c, sign + n.y * n.y * a, -n.y);
}

/* Where a surface element of voxel v sits (normals.cl): on the voxel face it stands for. The
 * element of an occupied voxel is the inner half of a boundary face, that of an empty voxel
 * the outer half; shifting each by VOXAO_FACE_OFFSET voxel along its outward normal (outwards
 * for occupied, inwards for empty) puts both halves on the face between them, the boundary of
 * the voxel solid, instead of half a voxel on either side of it. VOXAO_ELEMENT_INSET then
 * moves every element that far back along its normal, into the solid: the conservative voxel
 * solid stands in front of the true surface (voxao_cl/constants.py, HYBRID_ELEMENT_INSET_VOX). */
#ifndef VOXAO_ELEMENT_INSET
#define VOXAO_ELEMENT_INSET 0.0f
#endif
inline float3 voxao_element_position(int4 v, float4 e) {
    const float len = length(e.xyz);
    const float3 centre = convert_float3(v.xyz) + 0.5f;
    if (len <= 0.0f) return centre;
    const float offset = e.w > 0.5f ? VOXAO_FACE_OFFSET : -VOXAO_FACE_OFFSET;
    return centre + (offset - VOXAO_ELEMENT_INSET) * (e.xyz / len);
}

/* Integer hash ("lowbias32", C. Wellons): good avalanche, cheap. */
inline uint voxao_hash(uint x) {
    x ^= x >> 16;
    x *= 0x7feb352du;
    x ^= x >> 15;
    x *= 0x846ca68bu;
    x ^= x >> 16;
    return x;
}

#endif /* VOXAO_COMMON_H */
