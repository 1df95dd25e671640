/* Written-out forms of the few built-ins that the innermost loops call.
 *
 * Why: PoCL (pocl-binary-distribution 3.0, LLVM 14, this project's x86-64 machines) leaves
 * the functions of its kernel library as calls, even dot, fabs, min and max. Its inliner
 * refuses them for "conflicting attributes" (POCL_VECTORIZER_REMARKS=1 prints that), and the
 * built kernels hold the calls (objdump of the .so in POCL_CACHE_DIR). A call in a loop
 * spills every vector register the loop keeps live, since x86-64 saves none across a call.
 * The far field's element loop made 9 such calls per element; its own form-factor helper was
 * a call too ("too costly to inline"). Written out here, nothing in those loops is a call.
 *
 * Only the hot loops use these; elsewhere the built-ins stay. They compute what the built-ins
 * compute, for the finite inputs they get: dot as a.x b.x + a.y b.y + a.z b.z may differ from
 * the built-in by rounding only (the built-in's order is unspecified), and min/max return
 * their second argument where the built-ins' NaN rules differ. Portable OpenCL C 1.2: the
 * attribute and __builtin_sqrtf (the correctly rounded instruction) are only for the CPU
 * build (VOXAO_CPU, set by voxao_cl/runtime.py) of a clang-based compiler; other devices keep
 * plain inline and their own (possibly faster, 3-ulp) sqrt and rsqrt. */
#ifndef VOXAO_INLINE_MATH_H
#define VOXAO_INLINE_MATH_H

#ifndef VOXAO_CPU
#define VOXAO_CPU 0
#endif

/* Forced inlining for the CPU build only: GPU compilers inline these anyway, and Oclgrind
 * (which builds with -cl-opt-disable) cannot run the llvm.experimental.noalias.scope.decl
 * that forced inlining leaves at -O0. */
#if VOXAO_CPU && defined(__clang__)
#define VOXAO_INLINE inline __attribute__((always_inline))
#else
#define VOXAO_INLINE inline
#endif

VOXAO_INLINE float voxao_dot(float3 a, float3 b) {
    return a.x * b.x + a.y * b.y + a.z * b.z;
}

VOXAO_INLINE float voxao_minf(float a, float b) { return a < b ? a : b; }
VOXAO_INLINE float voxao_maxf(float a, float b) { return a > b ? a : b; }
VOXAO_INLINE int voxao_mini(int a, int b) { return a < b ? a : b; }

VOXAO_INLINE float voxao_absf(float x) { return as_float(as_uint(x) & 0x7fffffffu); }
VOXAO_INLINE float3 voxao_abs3(float3 v) { return as_float3(as_uint3(v) & 0x7fffffffu); }
VOXAO_INLINE float3 voxao_max3(float3 a, float3 b) { return a > b ? a : b; }
/* |x| with the sign of y (copysign) */
VOXAO_INLINE float voxao_copysignf(float x, float y) {
    return as_float((as_uint(x) & 0x7fffffffu) | (as_uint(y) & 0x80000000u));
}

#if VOXAO_CPU && defined(__clang__)
VOXAO_INLINE float voxao_sqrt(float x) { return __builtin_sqrtf(x); }
VOXAO_INLINE float voxao_rsqrt(float x) { return 1.0f / __builtin_sqrtf(x); }
#else
VOXAO_INLINE float voxao_sqrt(float x) { return sqrt(x); }
VOXAO_INLINE float voxao_rsqrt(float x) { return rsqrt(x); }
#endif

VOXAO_INLINE float voxao_length(float3 v) { return voxao_sqrt(voxao_dot(v, v)); }

VOXAO_INLINE float3 voxao_cross(float3 a, float3 b) {
    return (float3)(a.y * b.z - a.z * b.y, a.z * b.x - a.x * b.z, a.x * b.y - a.y * b.x);
}

/* floor(x) as an int for x > -1024 (no library call: PoCL does not inline floor) */
VOXAO_INLINE int voxao_floori(float x) { return (int)(x + 1024.0f) - 1024; }

#endif /* VOXAO_INLINE_MATH_H */
