/* The voxel AO sums shared by every estimator that reads the gradient volume: the receiver
 * and its bias, the form factor, the direction bins, the neighbourhood sum and the pyramid
 * traversal. cl/ao.cl (the pure voxel estimators) and cl/hybrid.cl (exact near field plus
 * this far field) include it. */
#ifndef VOXAO_AO_H
#define VOXAO_AO_H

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
 * Self-occlusion bias (all in voxels): conservative surface voxels reach up to about one voxel
 * beyond the true surface, so a receiver on the surface would be darkened by its own voxel
 * staircase. The receiver is lifted by VOXAO_LIFT (1.5) along n, out of its own band (the lift
 * adapts to the free space along n, see voxao_receiver), and elements closer than
 * VOXAO_TANGENT_SLAB to the lifted tangent plane are excluded (0 by default: the lift alone
 * suffices). A flat plane and a convex sphere then come out unoccluded at every resolution.
 *
 * Methods (VOXAO_METHOD):
 *   0 "formfactor": the plain sum, faithful to the report; over-darkens where several elements
 *     lie in one direction (thick or layered occluders count twice).
 *   1 "binned": the hemisphere is split into VOXAO_BIN_RINGS x VOXAO_BIN_SECTORS bins of equal
 *     cosine-weighted measure (equal-area cells of the unit disk the hemisphere projects onto,
 *     Malley's method). Each bin's summed form factor is capped at the bin's own share
 *     1 / (rings * sectors), so a direction already fully covered is not counted again.
 *
 * Schedules (ao.cl's voxao_ao, VOXAO_SCHEDULE_GROUP): one work-item per pixel looping over the
 * neighbourhood (many pixels, small neighbourhoods), or one work-group per pixel whose items split the rows of
 * the neighbourhood and combine their partial sums with a local-memory tree reduction (few pixels
 * or large neighbourhoods). Both use compensated (Kahan) sums, so they agree to ~1e-7.
 * Do not build with -cl-fast-relaxed-math: it reorders and defeats the compensation.
 */
#include "common.h"

/* Every value below that the host shares (methods, bins, lift, element area, pyramid) is a -D
 * option from voxao_cl/constants.py or from the estimator's build (voxao_cl/ao.py). */
#ifndef VOXAO_METHOD
#define VOXAO_METHOD VOXAO_METHOD_BINNED
#endif
#if VOXAO_METHOD == VOXAO_METHOD_BINNED
#define VOXAO_BINS (VOXAO_BIN_RINGS * VOXAO_BIN_SECTORS)
#else
#define VOXAO_BINS 1
#endif
#ifndef VOXAO_LOCAL_SIZE
#define VOXAO_LOCAL_SIZE 64
#endif
/* Bias in voxels: VOXAO_LIFT (with VOXAO_LIFT_STEP, VOXAO_LIFT_MAX, VOXAO_ESCAPE) and the slab. */
#ifndef VOXAO_TANGENT_SLAB
#define VOXAO_TANGENT_SLAB 0.0f
#endif
/* Elements with area below VOXAO_MIN_AREA (in h^2) are empty space or interior. */
/* Elements closer than this (voxels) to the receiver are left to an exact near field; 0 for
 * the pure voxel estimators. */
#ifndef VOXAO_FAR_START
#define VOXAO_FAR_START 0.0f
#endif
#define VOXAO_PI 3.14159265358979f

/* Azimuth sector of (u, v) among VOXAO_BIN_SECTORS equal sectors starting at angle -pi. With
 * 1, 2, 4 or 8 sectors every boundary is an axis or a diagonal, so sign and magnitude tests
 * give the exact sector without atan2 (the inner loop's most expensive call). */
VOXAO_INLINE int voxao_sector(float u, float v) {
#if VOXAO_BIN_SECTORS == 1
    return 0;
#elif VOXAO_BIN_SECTORS == 2 || VOXAO_BIN_SECTORS == 4 || VOXAO_BIN_SECTORS == 8
    /* octant counted from angle -pi: 0..3 for v < 0, 4..7 for v >= 0 */
    int octant;
    if (v < 0.0f) octant = u < 0.0f ? (-u >= -v ? 0 : 1) : (u < -v ? 2 : 3);
    else octant = u >= 0.0f ? (u > v ? 4 : 5) : (-u <= v ? 6 : 7);
    return octant / (8 / VOXAO_BIN_SECTORS);
#elif VOXAO_BIN_SECTORS == 16
    /* the angle from the u axis folded into [0, pi/2] (a = |u|, c = |v|), counted in sixteenths of
     * a turn by comparisons with tan(pi/8) and tan(3 pi/8), then unfolded: the quadrants
     * from -pi are (u < 0, v < 0), (u >= 0, v < 0), (u >= 0, v >= 0), (u < 0, v >= 0), and
     * in the second and fourth the angle from -pi runs against the folded one */
    const float a = voxao_absf(u), c = voxao_absf(v);
    const int s = c < 0.41421356f * a ? 0 : (c < a ? 1 : (c < 2.41421356f * a ? 2 : 3));
    const int quadrant = v < 0.0f ? (u < 0.0f ? 0 : 1) : (u >= 0.0f ? 2 : 3);
    return 4 * quadrant + ((quadrant & 1) ? 3 - s : s);
#else
    const float phi = atan2(v, u); /* [-pi, pi] */
    return clamp((int)((phi + VOXAO_PI) * (VOXAO_BIN_SECTORS / (2.0f * VOXAO_PI))), 0,
                 VOXAO_BIN_SECTORS - 1);
#endif
}

/* Equal-measure direction bin of the direction d (any length): rings in
 * rho^2 = 1 - cos^2(theta), from cos2_x = (n.d)^2 / |d|^2, sectors in azimuth (which the
 * length of d does not change). */
VOXAO_INLINE int voxao_bin_uv(float cos2_x, float u, float v) {
#if VOXAO_METHOD == VOXAO_METHOD_BINNED
    const float rho2 = voxao_maxf(1.0f - cos2_x, 0.0f);
    const int ring = voxao_mini((int)(rho2 * VOXAO_BIN_RINGS), VOXAO_BIN_RINGS - 1);
    return ring * VOXAO_BIN_SECTORS + voxao_sector(u, v);
#else
    return 0;
#endif
}

VOXAO_INLINE void voxao_kahan_add(float *sum, float *comp, float value) {
    const float y = value - *comp;
    const float t = *sum + y;
    *comp = (t - *sum) - y;
    *sum = t;
}

/* Is the voxel holding p (continuous voxel coordinates) empty? Outside the grid is empty. */
inline int voxao_free(VOXAO_H4_VOLUME elements, float3 p, int4 dims) {
    if (any(p < 0.0f) || any(p >= convert_float3(dims.xyz))) return 1;
    return voxao_read_h4(elements, (int4)(convert_int3(floor(p)), 0), dims).w < 0.5f;
}

/* The free voxel centre nearest `target` within VOXAO_ESCAPE voxels, on the open side of the
 * surface point p with normal n; 0 if there is none. */
inline int voxao_escape(VOXAO_H4_VOLUME elements, float3 p, float3 n, float3 target, int4 dims,
                        float3 *x) {
    const int4 c = (int4)(convert_int3(floor(target)), 0);
    float best = INFINITY;
    for (int dz = -VOXAO_ESCAPE; dz <= VOXAO_ESCAPE; ++dz)
        for (int dy = -VOXAO_ESCAPE; dy <= VOXAO_ESCAPE; ++dy)
            for (int dx = -VOXAO_ESCAPE; dx <= VOXAO_ESCAPE; ++dx) {
                const float3 q = convert_float3((c + (int4)(dx, dy, dz, 0)).xyz) + 0.5f;
                const float dist2 = dot(q - target, q - target);
                if (dist2 < best && dot(q - p, n) > 0.0f && voxao_free(elements, q, dims)) {
                    best = dist2;
                    *x = q;
                }
            }
    return best < INFINITY;
}

/* Where the receiver at surface point p with normal n sits after the self-occlusion bias;
 * returns 0 when it is enclosed.
 *
 * The lift must end in free space, away from other surfaces. It is VOXAO_LIFT when that ends
 * in an empty voxel (the common case, where the receiver moves continuously with p).
 * Otherwise march along n: the receiver's own voxel band ends at the first empty sample
 * (l_free), another surface starts at the next occupied one (l_next), e.g. the floor under a
 * resting object; the lift is at least l_free (a thick band on a diagonal surface) and at most
 * the middle of the gap (so the nearby surface is not seen edge-on). With no empty sample up
 * to VOXAO_LIFT_MAX the conservative voxels of another surface cover the normal (the foot of
 * a wall, a contact line): step sideways to the nearest free voxel on the open side. With
 * none within VOXAO_ESCAPE voxels the receiver is enclosed. */
inline int voxao_lifted(VOXAO_H4_VOLUME elements, float3 p, float3 n, int4 dims, float3 *x) {
    *x = p + VOXAO_LIFT * n;
    if (VOXAO_LIFT <= 0.0f || voxao_free(elements, *x, dims)) return 1;
    float l_free = -1.0f, l_next = -1.0f;
    for (float l = VOXAO_LIFT_STEP; l <= VOXAO_LIFT_MAX && l_next < 0.0f; l += VOXAO_LIFT_STEP) {
        const int free_here = voxao_free(elements, p + l * n, dims);
        if (l_free < 0.0f && free_here) l_free = l;
        else if (l_free >= 0.0f && !free_here) l_next = l;
    }
    if (l_free < 0.0f) return voxao_escape(elements, p, n, p + VOXAO_LIFT * n, dims, x);
    float lift = max(VOXAO_LIFT, l_free);
    if (l_next > 0.0f) lift = min(lift, 0.5f * (l_free + l_next));
    *x = p + lift * n;
    return 1;
}

/* The receiver after the bias and the inclusive voxel box of its neighbourhood. Returns 0 when
 * nothing can occlude it (no grid in reach, non-finite input), 1 for a receiver to sum, 2 for
 * an enclosed one (fully occluded; with a radius below the lift's reach, unoccluded). */
inline int voxao_receiver(VOXAO_H4_VOLUME elements, float4 pos, float4 nrm, float radius,
                          int4 dims, float3 *x, float3 *n, int4 *lo, int4 *hi) {
    *n = nrm.xyz;
    if (!all(isfinite(pos.xyz)) || !all(isfinite(*n)) || !(radius > 0.0f)) return 0;
    if (!voxao_lifted(elements, pos.xyz, *n, dims, x)) {
        if (radius >= VOXAO_LIFT) return 2;
        *x = pos.xyz;
    }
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
        /* strictly above the slab, as the y/z rows and the tree: the first index > edge */
        if (n.x > 0.0f) a = max(a, floor(edge) + 1.0f); else b = min(b, ceil(edge) - 1.0f);
    } else if (s >= 0.0f) {
        return 0;
    }
    if (!(a <= b)) return 0;
    *i0 = max(lo.x, (int)ceil(a));
    *i1 = min(hi.x, (int)floor(b));
    return *i0 <= *i1;
}

/* Aggregates spread over VOXAO_SPREAD_RINGS x VOXAO_SPREAD_SECTORS bins (the hybrid's bins
 * being that many times finer than the voxel methods', voxao_cl/hybrid.py): a node's group
 * aggregate lands in the coarse bin of its centroid, in equal parts in each of the fine bins
 * that make it up; cl/hybrid.cl voxao_resolve_hybrid caps the far field per coarse bin. Why:
 * an aggregate stands for a node a good part of a fine bin wide, and one fine bin per
 * aggregate left some bins holding two (capped at one share) and their neighbours none, where
 * a wall filled both (the demo at 96 voxels, R = 31 voxels, against the ray-traced reference:
 * RMSE 0.0197 for the exact sum, 0.0275 with the aggregates, in fine bins capped one by one;
 * spread and capped per coarse bin, 0.0203 and 0.0208). */
#ifndef VOXAO_SPREAD_RINGS
#define VOXAO_SPREAD_RINGS 1
#endif
#ifndef VOXAO_SPREAD_SECTORS
#define VOXAO_SPREAD_SECTORS 1
#endif
#define VOXAO_SPREAD (VOXAO_SPREAD_RINGS * VOXAO_SPREAD_SECTORS)

/* Form factor ff into its bin (cos2_x, u, v as voxao_bin_uv), or, spread (an aggregate),
 * into the fine bins of its coarse bin. */
VOXAO_INLINE void voxao_bin_add(float cos2_x, float u, float v, float ff, int spread,
                                float *sum, float *comp) {
#if VOXAO_SPREAD > 1 && VOXAO_METHOD == VOXAO_METHOD_BINNED
    if (spread) {
        const int coarse_rings = VOXAO_BIN_RINGS / VOXAO_SPREAD_RINGS;
        const float rho2 = voxao_maxf(1.0f - cos2_x, 0.0f);
        const int r0 = voxao_mini((int)(rho2 * coarse_rings), coarse_rings - 1) *
                       VOXAO_SPREAD_RINGS;
        const int s0 = voxao_sector(u, v) / VOXAO_SPREAD_SECTORS * VOXAO_SPREAD_SECTORS;
        const float part = ff * (1.0f / VOXAO_SPREAD);
        for (int i = 0; i < VOXAO_SPREAD_RINGS; ++i)
            for (int j = 0; j < VOXAO_SPREAD_SECTORS; ++j) {
                const int k = (r0 + i) * VOXAO_BIN_SECTORS + s0 + j;
                voxao_kahan_add(&sum[k], &comp[k], part);
            }
        return;
    }
#endif
    const int k = voxao_bin_uv(cos2_x, u, v);
    voxao_kahan_add(&sum[k], &comp[k], ff);
}

/* Add the form factor of one element (area-weighted outward normal e, in h^2) seen along d;
 * spread: it is a group aggregate (voxao_bin_add). lift: the receiver minus its surface point
 * (used only with VOXAO_FAR_START). */
VOXAO_INLINE void voxao_add_element(float3 d, float3 e, float3 n, float3 t, float3 b,
                                    float3 lift, int spread, float *sum, float *comp) {
    /* the exact near field (hybrid.cl) owns everything closer than VOXAO_FAR_START to the
     * surface point, which sits `lift` below the receiver */
    if (VOXAO_FAR_START > 0.0f &&
        voxao_dot(d + lift, d + lift) < VOXAO_FAR_START * VOXAO_FAR_START)
        return;
    /* F_P = (n.psi)(-N_P.psi) A_P / (pi r^2) with psi = d / r is (n.d)(-e.d) / (pi r^4): one
     * division and no square root per element (the root and two divisions were the element
     * loop's slowest instructions) */
    const float n_d = voxao_dot(n, d);
    const float e_d = -voxao_dot(e, d); /* r cos(theta_P) A_P */
    /* written so a NaN (an element at the receiver itself: d = 0) is rejected too */
    if (!(n_d > 0.0f && e_d > 0.0f)) return;
    const float inv_r2 = 1.0f / voxao_dot(d, d);
    voxao_bin_add(n_d * n_d * inv_r2, voxao_dot(d, t), voxao_dot(d, b),
                  n_d * e_d * (inv_r2 * inv_r2) * (1.0f / VOXAO_PI), spread, sum, comp);
}

/* Add the form factors of one row of voxels [i0, i1] to the bins; returns the lookups made. */
inline uint voxao_sum_row(VOXAO_H4_VOLUME elements, int4 dims, float3 x, float3 n, float3 t,
                          float3 b, float3 lift, int y, int z, int i0, int i1, float *sum, float *comp) {
    for (int i = i0; i <= i1; ++i) {
        const float4 e = voxao_read_h4(elements, (int4)(i, y, z, 0), dims);
        if (fabs(e.x) + fabs(e.y) + fabs(e.z) < VOXAO_MIN_AREA) continue;
        const float3 d = voxao_element_position((int4)(i, y, z, 0), e) - x;
        voxao_add_element(d, e.xyz, n, t, b, lift, 0, sum, comp);
    }
    return (uint)(i1 - i0 + 1);
}

/* All rows of the inclusive box [lo, hi] inside the sphere and above the tangent slab. */
inline uint voxao_sum_box(VOXAO_H4_VOLUME elements, int4 dims, float3 x, float3 n, float3 t,
                          float3 b, float3 lift, float radius, int4 lo, int4 hi, int first_row,
                          int row_step, float *sum, float *comp) {
    const int rows_y = hi.y - lo.y + 1;
    const int rows = rows_y * (hi.z - lo.z + 1);
    uint lookups = 0;
    for (int row = first_row; row < rows; row += row_step) {
        const int y = lo.y + row % rows_y, z = lo.z + row / rows_y;
        int i0, i1;
        if (voxao_row_range(x, n, radius, y, z, lo, hi, &i0, &i1))
            lookups += voxao_sum_row(elements, dims, x, n, t, b, lift, y, z, i0, i1, sum, comp);
    }
    return lookups;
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

/* ---- Skipping what the scene does not need: traversal of the element pyramid -------------
 *
 * pyramid.cl sums the elements per brick of VOXAO_BRICK^3 voxels (4^3: measured 2-4x faster
 * than 8^3 on the bunny at 128-256, same error) and up a pyramid of 2x
 * coarser levels. The traversal starts at the VOXAO_START_LEVEL nodes overlapping the
 * neighbourhood box and descends; a node is dropped without touching its voxels when it holds
 * no element (empty space or solid interior), lies outside the radius, or lies entirely below
 * the tangent slab. At level 0 the brick's voxels are summed exactly as above.
 *
 * Far field (VOXAO_FAR_KAPPA > 0, the error control): a node whose nearest point is farther
 * than kappa times its size is summed as its group aggregates (summed area-weighted normal at
 * the area-weighted centroid, one per group of similarly facing elements), a Barnes-Hut opening criterion: the node subtends at most
 * ~1/kappa radians, so its elements share nearly one direction and distance. Each doubling of
 * the radius then adds a constant number of nodes instead of 8x the voxels.
 * VOXAO_FAR_KAPPA == 0 keeps the sum exact: only empty and unreachable nodes are skipped.
 */
#ifndef VOXAO_FAR_KAPPA
#define VOXAO_FAR_KAPPA 0.0f
#endif
/* The opening parameter of the level-0 bricks alone (default: kappa). 1.75 with kappa 2 cut
 * the hybrid's frame by about 10% more but broke the resting-sphere contact bound
 * (docs/accuracy.md, "Cost"), so it is only a knob for measurements. */
#ifndef VOXAO_FAR_KAPPA0
#define VOXAO_FAR_KAPPA0 VOXAO_FAR_KAPPA
#endif
#ifndef VOXAO_START_LEVEL
#define VOXAO_START_LEVEL 0
#endif
/* DFS stack: a popped inner node pushes at most 8 children, so 7 per level plus one. The host
 * keeps the number of levels at most 9. */
#define VOXAO_STACK_SIZE 64
/* The CPU build keeps each stacked node's coordinates beside its code, so a popped node needs
 * no three integer divisions (far field 0.89x on four meshes, same images); a GPU keeps its
 * private memory at 4 bytes per entry and divides. */
#ifndef VOXAO_STACK_COORDS
#define VOXAO_STACK_COORDS VOXAO_CPU
#endif

VOXAO_INLINE void voxao_sum_aggregate(__global const float4 *oct_vec, __global const float4 *oct_pos,
                                int node, float3 x, float3 n, float3 t, float3 b, float3 lift,
                                float radius, float *sum, float *comp) {
    for (int o = 0; o < VOXAO_GROUPS; ++o) {
        const float4 v = oct_vec[VOXAO_GROUPS * node + o];
        if (v.w <= 0.0f) continue;
        const float3 d = oct_pos[VOXAO_GROUPS * node + o].xyz - x;
        if (voxao_dot(d, d) > radius * radius || voxao_dot(n, d) <= VOXAO_TANGENT_SLAB)
            continue;
        voxao_add_element(d, v.xyz, n, t, b, lift, 1, sum, comp);
    }
}

/* Aggregates that fill their direction bin are opened (VOXAO_AGGREGATE_FILL > 0: the share of
 * one bin above which a group aggregate's form factor opens its node; 0 keeps every aggregate
 * the opening criterion accepts). Why: an aggregate lands in one bin and is capped at that
 * bin's share however many bins its node spans, so a large occluder summed as aggregates is
 * under-counted (the floating sphere's shadow, two parallel slabs: docs/accuracy.md). Its
 * children, nearer the receiver's resolution of directions, spread over the bins they cover. */
#ifndef VOXAO_AGGREGATE_FILL
#define VOXAO_AGGREGATE_FILL 0.0f
#endif

/* Does one group aggregate of `node` reach VOXAO_AGGREGATE_FILL of its bin's share? The same
 * form factor as voxao_add_element, of the aggregates voxao_sum_aggregate would sum. */
VOXAO_INLINE int voxao_aggregate_fills_bin(__global const float4 *oct_vec,
                                           __global const float4 *oct_pos, int node, float3 x,
                                           float3 n, float radius) {
    /* the share of the (coarse, spread) bin the aggregate lands in */
    const float limit = VOXAO_AGGREGATE_FILL * VOXAO_PI * VOXAO_SPREAD / (float)VOXAO_BINS;
    if (!(limit > 0.0f)) return 0; /* off: folded away at build time */
    for (int o = 0; o < VOXAO_GROUPS; ++o) {
        const float4 v = oct_vec[VOXAO_GROUPS * node + o];
        if (v.w <= 0.0f) continue;
        const float3 d = oct_pos[VOXAO_GROUPS * node + o].xyz - x;
        const float r2 = voxao_dot(d, d);
        const float n_d = voxao_dot(n, d), e_d = -voxao_dot(v.xyz, d);
        if (r2 > radius * radius || n_d <= VOXAO_TANGENT_SLAB || !(e_d > 0.0f)) continue;
        if (n_d * e_d > limit * r2 * r2) return 1;
    }
    return 0;
}

/* An exact speed-up, switchable only so benchmarks/levers.py can time it against the kernels
 * without it: no empty child pushed (sum_tree). */
#ifndef VOXAO_PUSH_CHECK
#define VOXAO_PUSH_CHECK 1
#endif

/* As voxao_sum_box over the level-0 brick `brick` (its index among the bricks) whose first
 * voxel is origin, from the brick's element list (cl/pyramid.cl): every element whose voxel
 * centre lies within the radius of x and strictly above the tangent slab, as the row ranges
 * of voxao_sum_box select them (up to the rounding at the sphere's edge), in the same order.
 * Why: scanning the brick's voxels, their occupancy and their rows was about a third of the
 * far field's time, and working out each element's position from its half floats a good part
 * of the rest. Returns the elements read. */
VOXAO_INLINE uint voxao_sum_brick(__global const uint *elem_first, __global const float4 *elem,
                            int brick, int4 origin, float3 x, float3 n, float3 t, float3 b,
                            float3 lift, float radius, float *sum, float *comp) {
    const uint j0 = elem_first[brick], j1 = elem_first[brick + 1];
    const float3 base = convert_float3(origin.xyz) + 0.5f - x; /* centre of voxel 0, from x */
    for (uint j = j0; j < j1; ++j) {
        const float4 p = elem[2 * j];
        const int slot = as_int(p.w) ^ VOXAO_INT_TAG;
        const float3 centre = base + (float3)((float)(slot % VOXAO_BRICK),
                                              (float)((slot / VOXAO_BRICK) % VOXAO_BRICK),
                                              (float)(slot / (VOXAO_BRICK * VOXAO_BRICK)));
        if (voxao_dot(centre, centre) > radius * radius ||
            voxao_dot(n, centre) <= VOXAO_TANGENT_SLAB)
            continue;
        voxao_add_element(p.xyz - x, elem[2 * j + 1].xyz, n, t, b, lift, 0, sum, comp);
    }
    return j1 - j0;
}

/* Four elements of a brick list at a time: voxao_sum_brick's selection and form factors in
 * the four lanes of float4 (elements j .. j + 3; lanes past the list's end repeat its last
 * element and are masked off), then each selected lane's bin and compensated sum, in list
 * order, as voxao_sum_brick adds them. Why: the loop then makes one vector division and
 * one branch per four elements, where the scalar loop's tests and divisions were most of the
 * far field's time on the CPU (PoCL does not vectorise across work-items here: the
 * traversal diverges). The CPU build's loop (VOXAO_ELEMENT_LANES, VOXAO_CPU by default); a
 * GPU keeps voxao_sum_brick, one element per step, as its lanes are its work-items. */
#ifndef VOXAO_ELEMENT_LANES
#define VOXAO_ELEMENT_LANES VOXAO_CPU
#endif
VOXAO_INLINE void voxao_add_lane(int ok, float cos2_x, float u, float v, float ff, int spread,
                                 float *sum, float *comp) {
    if (ok) voxao_bin_add(cos2_x, u, v, ff, spread, sum, comp);
}

/* voxao_add_element for four elements at (dx, dy, dz) from x with area-weighted normals
 * (nx, ny, nz), in lanes, those of ok only; then the selected lanes' bins and compensated sums
 * in lane order. */
VOXAO_INLINE void voxao_add_lanes4(float4 dx, float4 dy, float4 dz, float4 nx, float4 ny,
                                   float4 nz, int4 ok, float3 n, float3 t, float3 b,
                                   float3 lift, int spread, float *sum, float *comp) {
    /* the same tests as voxao_add_element, negated where it skips */
    if (VOXAO_FAR_START > 0.0f) {
        const float4 sx = dx + lift.x, sy = dy + lift.y, sz = dz + lift.z;
        ok &= !(sx * sx + sy * sy + sz * sz < VOXAO_FAR_START * VOXAO_FAR_START);
    }
    const float4 n_d = n.x * dx + n.y * dy + n.z * dz;
    const float4 e_d = -(nx * dx + ny * dy + nz * dz);
    ok &= n_d > 0.0f & e_d > 0.0f;
    if (!(ok.x | ok.y | ok.z | ok.w)) return;
    const float4 inv_r2 = 1.0f / (dx * dx + dy * dy + dz * dz);
    const float4 cos2_x = n_d * n_d * inv_r2;
    const float4 ff = n_d * e_d * (inv_r2 * inv_r2) * (1.0f / VOXAO_PI);
    const float4 u = t.x * dx + t.y * dy + t.z * dz, v = b.x * dx + b.y * dy + b.z * dz;
    voxao_add_lane(ok.x, cos2_x.x, u.x, v.x, ff.x, spread, sum, comp);
    voxao_add_lane(ok.y, cos2_x.y, u.y, v.y, ff.y, spread, sum, comp);
    voxao_add_lane(ok.z, cos2_x.z, u.z, v.z, ff.z, spread, sum, comp);
    voxao_add_lane(ok.w, cos2_x.w, u.w, v.w, ff.w, spread, sum, comp);
}

/* voxao_aggregate_fills_bin, then voxao_sum_aggregate unless a group fills its bin, in one
 * pass over the node's groups in the lanes of float8 (lane o: group o; lanes from
 * VOXAO_GROUPS on repeat the last group and are masked off): returns 1, having summed
 * nothing, when the node is to be opened, else adds the groups' form factors in group order,
 * lane by lane the arithmetic of the two loops (voxao_add_lanes4 on each half), and returns
 * 0. Why: those loops worked out the same distances and products twice, one group at a time
 * in scalar code (the aggregates were about 30% of the hybrid's far field on the bunny; in
 * lanes the far field is 0.91x). The CPU build's (VOXAO_AGGREGATE_LANES, VOXAO_CPU by
 * default); a GPU keeps the loops, its lanes being its work-items. */
#ifndef VOXAO_AGGREGATE_LANES
#define VOXAO_AGGREGATE_LANES VOXAO_CPU
#endif
#if VOXAO_GROUPS > 8
#error "the aggregate lanes hold at most 8 groups"
#endif
#define VOXAO_GROUP_SLOT(o) (VOXAO_GROUPS * node + ((o) < VOXAO_GROUPS ? (o) : VOXAO_GROUPS - 1))
VOXAO_INLINE int voxao_aggregate_lanes(__global const float4 *oct_vec,
                                       __global const float4 *oct_pos, int node, float3 x,
                                       float3 n, float3 t, float3 b, float3 lift, float radius,
                                       float *sum, float *comp) {
    float4 v[8], p[8];
    for (int o = 0; o < 8; ++o) { /* unrolled: the slots are constants but for node */
        v[o] = oct_vec[VOXAO_GROUP_SLOT(o)];
        p[o] = oct_pos[VOXAO_GROUP_SLOT(o)];
    }
    const float8 dx = (float8)(p[0].x, p[1].x, p[2].x, p[3].x, p[4].x, p[5].x, p[6].x,
                                 p[7].x) - x.x;
    const float8 dy = (float8)(p[0].y, p[1].y, p[2].y, p[3].y, p[4].y, p[5].y, p[6].y,
                                 p[7].y) - x.y;
    const float8 dz = (float8)(p[0].z, p[1].z, p[2].z, p[3].z, p[4].z, p[5].z, p[6].z,
                                 p[7].z) - x.z;
    const float8 ex = (float8)(v[0].x, v[1].x, v[2].x, v[3].x, v[4].x, v[5].x, v[6].x, v[7].x);
    const float8 ey = (float8)(v[0].y, v[1].y, v[2].y, v[3].y, v[4].y, v[5].y, v[6].y, v[7].y);
    const float8 ez = (float8)(v[0].z, v[1].z, v[2].z, v[3].z, v[4].z, v[5].z, v[6].z, v[7].z);
    const float8 ew = (float8)(v[0].w, v[1].w, v[2].w, v[3].w, v[4].w, v[5].w, v[6].w, v[7].w);
    const float8 r2 = dx * dx + dy * dy + dz * dz;
    const float8 n_d = n.x * dx + n.y * dy + n.z * dz;
    const float8 e_d = -(ex * dx + ey * dy + ez * dz);
    /* the groups both loops consider: held, within the radius, above the tangent slab */
    int8 ok = (int8)(0, 1, 2, 3, 4, 5, 6, 7) < (int8)(VOXAO_GROUPS);
    ok &= !(ew <= 0.0f) & !(r2 > radius * radius) & !(n_d <= VOXAO_TANGENT_SLAB);
    /* the share of the (coarse, spread) bin the aggregate lands in */
    const float limit = VOXAO_AGGREGATE_FILL * VOXAO_PI * VOXAO_SPREAD / (float)VOXAO_BINS;
    if (limit > 0.0f && any(ok & (e_d > 0.0f) & (n_d * e_d > limit * r2 * r2))) return 1;
    /* the rest is voxao_add_lanes4's (the near field's start, the facing tests, the terms),
     * groups 0-3 then 4-7, so the groups are added in order */
    voxao_add_lanes4(dx.lo, dy.lo, dz.lo, ex.lo, ey.lo, ez.lo, ok.lo, n, t, b, lift, 1, sum,
                     comp);
    voxao_add_lanes4(dx.hi, dy.hi, dz.hi, ex.hi, ey.hi, ez.hi, ok.hi, n, t, b, lift, 1, sum,
                     comp);
    return 0;
}
#undef VOXAO_GROUP_SLOT

VOXAO_INLINE uint voxao_sum_brick4(__global const uint *elem_first, __global const float4 *elem,
                                   int brick, int4 origin, float3 x, float3 n, float3 t,
                                   float3 b, float3 lift, float radius, float *sum,
                                   float *comp) {
    const uint j0 = elem_first[brick], j1 = elem_first[brick + 1];
    const float3 base = convert_float3(origin.xyz) + 0.5f - x; /* centre of voxel 0, from x */
    const uint last = j1 - 1u; /* lanes past the end repeat it */
    for (uint j = j0; j < j1; j += 4) {
        const uint ja = j, jb = j + 1u < last ? j + 1u : last, jc = j + 2u < last ? j + 2u : last,
                   jd = j + 3u < last ? j + 3u : last;
        const float4 pa = elem[2 * ja], pb = elem[2 * jb], pc = elem[2 * jc], pd = elem[2 * jd];
        const float4 ea = elem[2 * ja + 1], eb = elem[2 * jb + 1], ec = elem[2 * jc + 1],
                     ed = elem[2 * jd + 1];
        const int4 slot = (int4)(as_int(pa.w), as_int(pb.w), as_int(pc.w), as_int(pd.w)) ^
                          VOXAO_INT_TAG;
        const float4 cx = base.x + convert_float4(slot % VOXAO_BRICK);
        const float4 cy = base.y + convert_float4((slot / VOXAO_BRICK) % VOXAO_BRICK);
        const float4 cz = base.z + convert_float4(slot / (VOXAO_BRICK * VOXAO_BRICK));
        /* voxao_sum_brick's voxel-centre tests, negated where it skips */
        int4 ok = (int4)(0, 1, 2, 3) < (int4)(j1 - j);
        ok &= !(cx * cx + cy * cy + cz * cz > radius * radius);
        ok &= !(n.x * cx + n.y * cy + n.z * cz <= VOXAO_TANGENT_SLAB);
        voxao_add_lanes4((float4)(pa.x, pb.x, pc.x, pd.x) - x.x,
                         (float4)(pa.y, pb.y, pc.y, pd.y) - x.y,
                         (float4)(pa.z, pb.z, pc.z, pd.z) - x.z,
                         (float4)(ea.x, eb.x, ec.x, ed.x), (float4)(ea.y, eb.y, ec.y, ed.y),
                         (float4)(ea.z, eb.z, ec.z, ed.z), ok, n, t, b, lift, 0, sum, comp);
    }
    return j1 - j0;
}

/* What the traversal does with a node: pass over it, sum its aggregates, or open it (sum a
 * brick's elements, or push an inner node's children); UNTESTED: not judged yet. */
#define VOXAO_NODE_SKIP 0
#define VOXAO_NODE_AGGREGATE 1
#define VOXAO_NODE_OPEN 2
#define VOXAO_NODE_UNTESTED 3

/* The verdict on a node holding elements, of size `size` voxels and opening parameter kappa,
 * whose voxel centres span [c_lo, c_hi]: skipped when it lies outside the radius, wholly
 * inside the exact near field or wholly below the tangent slab. Only the aggregate test must
 * be exact: every element and aggregate a node passes on is tested again on its own. */
VOXAO_INLINE int voxao_node_verdict(float3 c_lo, float3 c_hi, int size, float kappa, float3 x,
                                    float3 n, float3 lift, float radius) {
    const float3 gap = voxao_max3(voxao_max3(c_lo - x, x - c_hi), (float3)(0.0f));
    const float d2 = voxao_dot(gap, gap);
    if (d2 > radius * radius) return VOXAO_NODE_SKIP;
    if (VOXAO_FAR_START > 1.0f) { /* all within the exact near field (elements sit up to a
                                     voxel from their voxel centres) */
        const float3 far_corner = voxao_max3(voxao_abs3(c_lo - (x - lift)),
                                             voxao_abs3(c_hi - (x - lift)));
        if (voxao_dot(far_corner, far_corner) <
            (VOXAO_FAR_START - 1.0f) * (VOXAO_FAR_START - 1.0f))
            return VOXAO_NODE_SKIP;
    }
    const float3 mid = 0.5f * (c_lo + c_hi), half_ext = 0.5f * (c_hi - c_lo);
    if (voxao_dot(n, mid - x) + voxao_dot(voxao_abs3(n), half_ext) <= VOXAO_TANGENT_SLAB)
        return VOXAO_NODE_SKIP;
    if (VOXAO_FAR_KAPPA > 0.0f && d2 > (kappa * size) * (kappa * size))
        return VOXAO_NODE_AGGREGATE;
    return VOXAO_NODE_OPEN;
}

/* The voxel-centre span [c_lo, c_hi] of the node at coordinates c of size `size`, clipped
 * to the grid. */
VOXAO_INLINE void voxao_node_span(int4 c, int size, int4 dims, float3 *c_lo, float3 *c_hi) {
    const int4 box_lo = c * size;
    const int4 box_hi = (int4)(voxao_mini(box_lo.x + size, dims.x),
                               voxao_mini(box_lo.y + size, dims.y),
                               voxao_mini(box_lo.z + size, dims.z), 0) - 1; /* inclusive */
    *c_lo = convert_float3(box_lo.xyz) + 0.5f;
    *c_hi = convert_float3(box_hi.xyz) + 0.5f;
}

/* The CPU build judges an inner node's eight children together, in the lanes of int8/float8,
 * before pushing only those to sum or open (VOXAO_CHILD_LANES: it keeps the verdict in the
 * stacked coordinates' w). Why: one by one, each child was pushed, popped, and judged in
 * scalar code, and most were then passed over. */
#ifndef VOXAO_CHILD_LANES
#define VOXAO_CHILD_LANES VOXAO_STACK_COORDS
#endif
#if VOXAO_CHILD_LANES && !VOXAO_STACK_COORDS
#error "VOXAO_CHILD_LANES keeps its verdicts on the coordinate stack (VOXAO_STACK_COORDS)"
#endif

VOXAO_INLINE float8 voxao_abs8(float8 v) { return as_float8(as_uint8(v) & 0x7fffffffu); }
VOXAO_INLINE int voxao_lanes8(int8 mask) { /* lanes set (-1) in mask */
    return -(mask.s0 + mask.s1 + mask.s2 + mask.s3 + mask.s4 + mask.s5 + mask.s6 + mask.s7);
}

/* voxao_node_verdict of the children of the inner node at coordinates c (lane k: the child
 * at 2 c + (k & 1, (k >> 1) & 1, k >> 2), of level `level`, whose dims and first node are ci),
 * lane by lane the same arithmetic; SKIP for a child outside the grid or empty. Adds the
 * children inside the grid to *visited and the empty ones to *empty, as the one-by-one
 * traversal counts them. */
VOXAO_INLINE int8 voxao_child_verdicts(int4 c, int level, int4 ci, int4 dims,
                                       __global const uint *count, float3 x, float3 n,
                                       float3 lift, float radius, uint *visited, uint *empty) {
    const int8 k = (int8)(0, 1, 2, 3, 4, 5, 6, 7);
    const int8 ccx = 2 * c.x + (k & 1), ccy = 2 * c.y + ((k >> 1) & 1), ccz = 2 * c.z + (k >> 2);
    const int8 inside = ccx < ci.x & ccy < ci.y & ccz < ci.z;
    const int8 child = inside ? ci.w + ccx + ci.x * (ccy + ci.y * ccz) : (int8)(ci.w);
    const int8 held = (int8)(count[child.s0], count[child.s1], count[child.s2],
                             count[child.s3], count[child.s4], count[child.s5],
                             count[child.s6], count[child.s7]) != (int8)(0);
    *visited += (uint)voxao_lanes8(inside);
    *empty += (uint)voxao_lanes8(inside & ~held);
    const int size = VOXAO_BRICK << level;
    const int8 lox = ccx * size, loy = ccy * size, loz = ccz * size;
    const int8 hix = (lox + size < dims.x ? lox + size : (int8)(dims.x)) - 1;
    const int8 hiy = (loy + size < dims.y ? loy + size : (int8)(dims.y)) - 1;
    const int8 hiz = (loz + size < dims.z ? loz + size : (int8)(dims.z)) - 1;
    const float8 clx = convert_float8(lox) + 0.5f, chx = convert_float8(hix) + 0.5f;
    const float8 cly = convert_float8(loy) + 0.5f, chy = convert_float8(hiy) + 0.5f;
    const float8 clz = convert_float8(loz) + 0.5f, chz = convert_float8(hiz) + 0.5f;
    float8 gx = clx - x.x > x.x - chx ? clx - x.x : x.x - chx;
    float8 gy = cly - x.y > x.y - chy ? cly - x.y : x.y - chy;
    float8 gz = clz - x.z > x.z - chz ? clz - x.z : x.z - chz;
    gx = gx > 0.0f ? gx : 0.0f;
    gy = gy > 0.0f ? gy : 0.0f;
    gz = gz > 0.0f ? gz : 0.0f;
    const float8 d2 = gx * gx + gy * gy + gz * gz;
    int8 live = inside & held & !(d2 > radius * radius);
    if (VOXAO_FAR_START > 1.0f) {
        const float3 s = x - lift;
        const float8 fx = voxao_abs8(clx - s.x) > voxao_abs8(chx - s.x) ? voxao_abs8(clx - s.x)
                                                                       : voxao_abs8(chx - s.x);
        const float8 fy = voxao_abs8(cly - s.y) > voxao_abs8(chy - s.y) ? voxao_abs8(cly - s.y)
                                                                       : voxao_abs8(chy - s.y);
        const float8 fz = voxao_abs8(clz - s.z) > voxao_abs8(chz - s.z) ? voxao_abs8(clz - s.z)
                                                                       : voxao_abs8(chz - s.z);
        live &= !(fx * fx + fy * fy + fz * fz <
                  (VOXAO_FAR_START - 1.0f) * (VOXAO_FAR_START - 1.0f));
    }
    const float3 an = voxao_abs3(n);
    const float8 mx = 0.5f * (clx + chx), my = 0.5f * (cly + chy), mz = 0.5f * (clz + chz);
    const float8 hx = 0.5f * (chx - clx), hy = 0.5f * (chy - cly), hz = 0.5f * (chz - clz);
    live &= !((n.x * (mx - x.x) + n.y * (my - x.y) + n.z * (mz - x.z)) +
                  (an.x * hx + an.y * hy + an.z * hz) <= VOXAO_TANGENT_SLAB);
    const float kappa = level == 0 ? VOXAO_FAR_KAPPA0 : VOXAO_FAR_KAPPA;
    const int8 aggregate = VOXAO_FAR_KAPPA > 0.0f ? d2 > (kappa * size) * (kappa * size)
                                                  : (int8)(0);
    return live ? (aggregate ? (int8)(VOXAO_NODE_AGGREGATE) : (int8)(VOXAO_NODE_OPEN))
                : (int8)(VOXAO_NODE_SKIP);
}

/* Traverse from the start-level nodes first, first + step, ... overlapping [lo, hi]. */
inline uint4 voxao_sum_tree(int4 dims, __global const int4 *levels,
                            __global const float4 *oct_vec, __global const float4 *oct_pos,
                            __global const uint *count, __global const uint *elem_first,
                            __global const float4 *elem, float3 x, float3 n, float3 t, float3 b,
                            float3 lift, float radius, int4 lo, int4 hi, int first, int step,
                            float *sum, float *comp) {
    uint4 work = (uint4)(0u);
    const int start_size = VOXAO_BRICK << VOXAO_START_LEVEL;
    const int4 s_lo = lo / start_size, s_hi = hi / start_size;
    const int4 s_n = s_hi - s_lo + 1;
    const int n_start = s_n.x * s_n.y * s_n.z;
    int stack[VOXAO_STACK_SIZE];
#if VOXAO_STACK_COORDS
    int4 stack_c[VOXAO_STACK_SIZE];
#endif
    for (int q = first; q < n_start; q += step) {
        const int4 sc = s_lo + (int4)(q % s_n.x, (q / s_n.x) % s_n.y, q / (s_n.x * s_n.y), 0);
        const int4 si = levels[VOXAO_START_LEVEL];
        int sp = 0;
#if VOXAO_STACK_COORDS
        stack_c[sp] = (int4)(sc.xyz, VOXAO_NODE_UNTESTED);
#endif
        stack[sp++] = (sc.x + si.x * (sc.y + si.y * sc.z)) * 16 + VOXAO_START_LEVEL;
        while (sp > 0) {
            const int code = stack[--sp];
            const int level = code & 15, idx = code >> 4;
            const int4 info = levels[level];
            const int size = VOXAO_BRICK << level;
#if VOXAO_STACK_COORDS
            const int4 c = stack_c[sp];
#else
            const int4 c = (int4)(idx % info.x, (idx / info.x) % info.y, idx / (info.x * info.y),
                                  VOXAO_NODE_UNTESTED);
#endif
            int verdict = c.w; /* children judged with their siblings come with a verdict */
            if (verdict == VOXAO_NODE_UNTESTED) {
                work.w++;
                if (count[info.w + idx] == 0u) { work.z++; continue; }
                float3 c_lo, c_hi;
                voxao_node_span(c, size, dims, &c_lo, &c_hi);
                verdict = voxao_node_verdict(c_lo, c_hi, size,
                                             level == 0 ? VOXAO_FAR_KAPPA0 : VOXAO_FAR_KAPPA, x,
                                             n, lift, radius);
            }
            if (verdict == VOXAO_NODE_SKIP) continue;
            if (verdict == VOXAO_NODE_AGGREGATE &&
#if VOXAO_AGGREGATE_LANES
                !voxao_aggregate_lanes(oct_vec, oct_pos, info.w + idx, x, n, t, b, lift, radius,
                                       sum, comp)) {
#else
                !voxao_aggregate_fills_bin(oct_vec, oct_pos, info.w + idx, x, n, radius)) {
                voxao_sum_aggregate(oct_vec, oct_pos, info.w + idx, x, n, t, b, lift, radius, sum,
                                    comp);
#endif
                work.y++;
                continue;
            } /* else opened, as a node nearer than the criterion */
            if (level == 0) {
                const int4 box_lo = c * size;
#if VOXAO_ELEMENT_LANES
                work.x += voxao_sum_brick4(elem_first, elem, idx, box_lo, x, n, t, b, lift,
                                           radius, sum, comp);
#else
                work.x += voxao_sum_brick(elem_first, elem, idx, box_lo, x, n, t, b, lift,
                                          radius, sum, comp);
#endif
                continue;
            }
            const int4 ci = levels[level - 1];
#if VOXAO_CHILD_LANES
            uint visited = 0u, empty = 0u;
            const int8 judged = voxao_child_verdicts(c, level - 1, ci, dims, count, x, n, lift,
                                                     radius, &visited, &empty);
            work.w += visited;
            work.z += empty;
            /* pushed from the last child down, as below, so the first child is summed first */
#define VOXAO_PUSH_CHILD(k, lane)                                                          \
            if (judged.lane != VOXAO_NODE_SKIP) {                                          \
                const int4 cc = 2 * c + (int4)((k) & 1, ((k) >> 1) & 1, (k) >> 2, 0);      \
                stack_c[sp] = (int4)(cc.xyz, judged.lane);                                 \
                stack[sp++] = (cc.x + ci.x * (cc.y + ci.y * cc.z)) * 16 + level - 1;       \
            }
            VOXAO_PUSH_CHILD(7, s7) VOXAO_PUSH_CHILD(6, s6) VOXAO_PUSH_CHILD(5, s5)
            VOXAO_PUSH_CHILD(4, s4) VOXAO_PUSH_CHILD(3, s3) VOXAO_PUSH_CHILD(2, s2)
            VOXAO_PUSH_CHILD(1, s1) VOXAO_PUSH_CHILD(0, s0)
#undef VOXAO_PUSH_CHILD
#else
            for (int k = 7; k >= 0; --k) {
                const int4 cc = 2 * c + (int4)(k & 1, (k >> 1) & 1, (k >> 2) & 1, 0);
                if (!(cc.x < ci.x && cc.y < ci.y && cc.z < ci.z)) continue;
                const int child = cc.x + ci.x * (cc.y + ci.y * cc.z);
                /* an empty child is counted as visited and skipped, as if popped */
                if (VOXAO_PUSH_CHECK && count[ci.w + child] == 0u) {
                    work.w++;
                    work.z++;
                    continue;
                }
#if VOXAO_STACK_COORDS
                stack_c[sp] = (int4)(cc.xyz, VOXAO_NODE_UNTESTED);
#endif
                stack[sp++] = child * 16 + level - 1;
            }
#endif
        }
    }
    return work;
}
#endif /* VOXAO_AO_H */
