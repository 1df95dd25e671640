/* The hybrid estimator: an exact near field by short rays against the triangles, the voxel
 * far field of ao.h beyond it, combined per direction bin so no direction counts twice.
 *
 * Why: conservative voxels fill creases and contacts narrower than a voxel, and the receiver
 * bias (lift, escape) then carries the receiver out of them, so the pure voxel estimators
 * come out bright exactly where AO matters most. Below a few voxels the triangles themselves
 * are cheap to ask: a ray of length r0 (near_world in world units, a few voxels)
 * visits only the few BVH nodes around the receiver.
 *
 * For receiver x on the true surface (the G-buffer position) with unit normal n:
 *   near:  per direction bin k (VOXAO_BIN_RINGS x VOXAO_BIN_SECTORS cells of equal
 *          cosine-weighted measure: 8 x 16 by default, voxao_cl/constants.py), the
 *          directions of a rows x columns grid in the cell (VOXAO_NEAR_GRID 0:
 *          VOXAO_NEAR_RAYS_PER_BIN random rays), any hit with 0 < t < r0:
 *          h_k = hits / directions.
 *   far:   the form factors f_k of the voxel elements at distances in [VOXAO_FAR_START, R]
 *          from x (a little inside r0: conservative voxels stand up to a voxel in front of
 *          the true surface), by the element pyramid and its far-field aggregates. The
 *          receiver is not lifted by default (VOXAO_LIFT 0): everything closer than r0, its
 *          own voxel band included, belongs to the near field.
 *   bin:   occ_k = share h_k + min(f_k, share (1 - h_k)), share = 1 / bins. The far field may
 *          only fill the part of the bin the near field left open: a direction closed below
 *          r0 adds nothing beyond it. Bins finer than the voxel methods' are capped per
 *          coarse bin instead (voxao_resolve_hybrid).
 * Rays are stratified per bin with a per-pixel Cranley-Patterson rotation from a hash of the
 * pixel index and the seed, interleaved across the pixels of an image (voxao_near_rotation):
 * deterministic per pixel, independent of the batching.
 */
#include "bvh.h"
#include "ao.h"

#ifndef VOXAO_NEAR_RAYS_PER_BIN
#define VOXAO_NEAR_RAYS_PER_BIN 1
#endif
#if VOXAO_METHOD != VOXAO_METHOD_BINNED
#error "the hybrid estimator needs the direction bins (VOXAO_METHOD 1)"
#endif

/* The near field on a grid (the near_grid setting, VOXAO_NEAR_GRID 1): each bin's cell
 * split into VOXAO_NEAR_GRID_ROWS (in rho^2) x VOXAO_NEAR_GRID_COLS (in azimuth) cells of
 * equal measure, one direction per cell (the grid turned per pixel by the rotation), all
 * tested by voxao_bvh_cells; near_hits then counts the bin's cells hit,
 * VOXAO_NEAR_RAYS_PER_BIN (= rows x columns) of them. */
#ifndef VOXAO_NEAR_GRID
#define VOXAO_NEAR_GRID 0
#endif
#ifndef VOXAO_NEAR_GRID_ROWS
#define VOXAO_NEAR_GRID_ROWS VOXAO_NEAR_GRID
#endif
#ifndef VOXAO_NEAR_GRID_COLS
#define VOXAO_NEAR_GRID_COLS VOXAO_NEAR_GRID
#endif
#if VOXAO_NEAR_GRID > 0
#define VOXAO_GRID_ROWS (VOXAO_BIN_RINGS * VOXAO_NEAR_GRID_ROWS)
#define VOXAO_GRID_COLS (VOXAO_BIN_SECTORS * VOXAO_NEAR_GRID_COLS)
#if VOXAO_GRID_COLS > 128 || VOXAO_GRID_ROWS > 32
#error "the near grid needs rings x its rows <= 32 (a column's bits), sectors x its columns <= 128"
#endif
#if VOXAO_NEAR_RAYS_PER_BIN != VOXAO_NEAR_GRID_ROWS * VOXAO_NEAR_GRID_COLS
#error "the near grid counts VOXAO_NEAR_RAYS_PER_BIN = rows x columns directions per bin"
#endif
#endif

#define VOXAO_GOLDEN 0.61803398875f
#ifndef VOXAO_NEAR_INTERLEAVE
#define VOXAO_NEAR_INTERLEAVE 1
#endif
/* The checkerboard (the near_checker setting, voxao_cl/hybrid.py HybridEstimator.checker):
 * in an image only the receivers that
 * voxao_checker_plan (cl/denoise.cl) marks trace near rays (those on the even squares, and
 * those on the odd squares with no neighbour on their surface there), and only they are
 * shaded; the denoise fills the others from their neighbours. Why: the denoise already
 * averages the 3 x 3 pixels around each one, and each receiver shaded costs its near rays and
 * (unless it borrows) its far field. Their rotations come from 5 cells: the 4 traced pixels
 * beside a hole and the 5 of a traced pixel's 3 x 3 window each hold distinct cells
 * (voxao_near_rotation). */
#ifndef VOXAO_NEAR_CHECKER
#define VOXAO_NEAR_CHECKER 0
#endif
/* The clustered meshes beyond the rays (the far_mesh_vox setting, voxao_cl/hybrid.py
 * HybridEstimator.far_levels): on the grid, the directions the triangles left open within
 * near_world are then tested, shell by shell out to the AO radius, against the mesh with
 * its vertices merged per cube (voxao_cl.mesh.Mesh.clustered), the cube doubling with each
 * shell's distance: level l is mid_levels[l] = (start, end, root as int bits), its shell's
 * distances in world units and its BVH's root in mid_nodes and mid_tris (all levels' BVHs
 * in one pair of buffers, in the local frame of nodes and tris). There is no voxel far
 * field then. Why: the rays' cost goes with the triangles within their reach, and a
 * clustered mesh holds about one per cube where a dense mesh holds many, so each shell costs
 * about the same; its corners lie within a cube of the surface, a small angle from the
 * shell's distance, where the voxel far field's form factors were off by up to 0.03 beside
 * large occluders (the bunny's ears). 0 levels: the voxel far field, and mid_nodes,
 * mid_tris and mid_levels are never read. */
#ifndef VOXAO_MID_LEVELS
#define VOXAO_MID_LEVELS 0
#endif
#define VOXAO_CHECKER_CELLS 5
/* What a receiver's rays may pass over back faces in (voxao_cull_receiver): bits */
#define VOXAO_CULL_NEAR 1
#define VOXAO_CULL_SHELLS 2

/* Is receiver k a hole of the checkerboard (traced: its plan; never read without it)? */
inline int voxao_hole(__global const uchar *traced, int k) {
#if VOXAO_NEAR_CHECKER
    return !traced[k];
#else
    return 0;
#endif
}

/* sin and cos of phi in [-pi, pi], to about 1e-7: the quadrant, then Taylor polynomials on
 * [-pi/4, pi/4] (their first omitted terms are below 3e-8 there). Why not sin and cos: the
 * library's were a third of the near rays' set-up on PoCL, and a ray direction needs no
 * correctly rounded sine. (Not sincos either: Oclgrind mis-evaluates it, as reference.cl
 * notes.) */
VOXAO_INLINE void voxao_sin_cos(float phi, float *s, float *c) {
    /* the nearest quadrant (halves away from zero: either neighbour reduces into range) */
    const float x = phi * (2.0f / VOXAO_PI);
    const float k = (float)(int)(x + (x >= 0.0f ? 0.5f : -0.5f));
    /* phi - k pi/2 in two steps (pi/2 = 1.5707963705062866 - 4.37113900018624e-8) */
    const float r = (phi - k * 1.5707963705062866f) + k * 4.37113900018624e-8f;
    const float r2 = r * r;
    const float sr = r * (1.0f + r2 * (-1.0f / 6.0f + r2 * (1.0f / 120.0f +
                                       r2 * (-1.0f / 5040.0f + r2 * (1.0f / 362880.0f)))));
    const float cr = 1.0f + r2 * (-0.5f + r2 * (1.0f / 24.0f + r2 * (-1.0f / 720.0f +
                                                               r2 * (1.0f / 40320.0f))));
    const int q = (int)k & 3; /* k in -2..2; & 3 maps -1 to 3 and -2 to 2 */
    *s = q == 0 ? sr : (q == 1 ? cr : (q == 2 ? -sr : -cr));
    *c = q == 0 ? cr : (q == 1 ? -sr : (q == 2 ? -cr : sr));
}

/* Cosine-distributed unit direction in bin (ring, sector) at (u, v) in [0, 1)^2: the bin is
 * the cell [ring, ring + 1) / rings in rho^2 and [sector, sector + 1) / sectors in azimuth
 * (from -pi, as voxao_sector) of the unit disk the hemisphere projects onto. */
VOXAO_INLINE float3 voxao_bin_direction(int bin, float u, float v, float3 n, float3 t, float3 b) {
    const int ring = bin / VOXAO_BIN_SECTORS, sector = bin % VOXAO_BIN_SECTORS;
    const float rho2 = ((float)ring + u) * (1.0f / VOXAO_BIN_RINGS);
    const float phi = -VOXAO_PI + (2.0f * VOXAO_PI / VOXAO_BIN_SECTORS) * ((float)sector + v);
    float s, c;
    voxao_sin_cos(phi, &s, &c);
    const float rho = voxao_sqrt(rho2);
    return rho * (c * t + s * b) + voxao_sqrt(voxao_maxf(1.0f - rho2, 0.0f)) * n;
}

/* 32-bit hash to [0, 1). */
inline float voxao_hash_unit(uint h) {
    return (float)(h >> 8) * (1.0f / 16777216.0f);
}

/* Ray j of bin q of the receiver with rotation (ru, rv): a rank-1 lattice in the bin's cell,
 * rotated per pixel, and by a golden-ratio step per bin (decorrelates the bins of one pixel). */
VOXAO_INLINE float3 voxao_near_direction(int q, int j, float ru, float rv, float3 n, float3 t,
                                   float3 b) {
    const float rot = (float)q * VOXAO_GOLDEN;
    float u = ((float)j + 0.5f) / VOXAO_NEAR_RAYS_PER_BIN + ru + rot;
    float v = (float)j * VOXAO_GOLDEN + rv + rot * VOXAO_GOLDEN;
    u -= (float)(int)u; /* floor: u, v >= 0 */
    v -= (float)(int)v;
    return voxao_bin_direction(q, u, v, n, t, b);
}

/* The rotation (ru, rv) in [0, 1)^2 of the rays of the receiver at `pixel`. Points
 * (pattern_width 0) take a hash of the index and the seed. The pixels of an image
 * (pattern_width: its width) are interleaved over VOXAO_NEAR_INTERLEAVE^2 cells, as wide as
 * the denoise's window (voxao_cl/hybrid.py): pixel (x, y) takes the cell
 * (x mod w, (x + y) mod w) of a w x w grid, jittered inside it by the same hash. Why: any
 * w x w block of pixels holds each cell once, so the window the denoise averages holds, for
 * every bin, rays stratified across the bin, where independent rotations leave it w^2 random
 * ones. Each pixel's rotation is still uniform on its own. */
VOXAO_INLINE void voxao_near_rotation(int pixel, int pattern_width, uint seed, float *ru,
                                      float *rv) {
    const uint h = voxao_hash((uint)pixel ^ voxao_hash(seed + 0x9e3779b9u));
    float u = voxao_hash_unit(h), v = voxao_hash_unit(voxao_hash(h ^ 0x85ebca6bu));
#if VOXAO_NEAR_CHECKER && VOXAO_NEAR_INTERLEAVE > 1
    if (pattern_width > 0) { /* the checkerboard's pattern */
        const int x = pixel % pattern_width, y = pixel / pattern_width;
        /* the squares (x + y even) as a lattice turned by 45 degrees, a = (x + y) / 2,
         * b = (x - y) / 2 (offset by an even 2^20 to stay positive: it only renumbers the
         * cells), and cell (a + 2 b) mod 5 of the rank-1 lattice (c, 2 c) / 5. A receiver
         * on an odd square that traces its own takes its left neighbour's cell (the halves
         * round down), so its window holds that cell twice: such receivers are few (at
         * silhouettes and creases) */
        const int a = (x + y) >> 1, b = (x - y + (1 << 20)) >> 1;
        const int c = (a + 2 * b) % VOXAO_CHECKER_CELLS;
        u = ((float)c + u) * (1.0f / VOXAO_CHECKER_CELLS);
        v = ((float)((2 * c) % VOXAO_CHECKER_CELLS) + v) * (1.0f / VOXAO_CHECKER_CELLS);
    }
#elif VOXAO_NEAR_INTERLEAVE > 1
    if (pattern_width > 0) {
        const int x = pixel % pattern_width, y = pixel / pattern_width;
        u = ((float)(x % VOXAO_NEAR_INTERLEAVE) + u) * (1.0f / VOXAO_NEAR_INTERLEAVE);
        v = ((float)((x + y) % VOXAO_NEAR_INTERLEAVE) + v) * (1.0f / VOXAO_NEAR_INTERLEAVE);
    }
#endif
    *ru = u;
    *rv = v;
}

#if VOXAO_NEAR_GRID > 0
#define VOXAO_GRID_CELLS (VOXAO_GRID_COLS * VOXAO_GRID_ROWS)
/* A permutation of [0, n) chosen by key: for n a power of two, i's bits reversed and XORed
 * with key's (the digital shift of a (0, m, 2)-net), else i shifted by key. */
inline int voxao_grid_perm(int i, int n, uint key) {
    if ((n & (n - 1)) != 0) return (int)(((uint)i + key % (uint)n) % (uint)n);
    uint r = 0u, x = (uint)i;
    for (int m = 1; m < n; m <<= 1) {
        r = (r << 1) | (x & 1u);
        x >>= 1;
    }
    return (int)(r ^ (key & (uint)(n - 1)));
}

/* The near grid's hits of one receiver into hits[0, VOXAO_BINS) (cells hit per bin): one
 * direction per cell of rows (rho^2) x columns (azimuth), from the rotation (ru, rv) and
 * the key, every cell tested in one traversal below root (voxao_bvh_cells) from org with
 * frame (t, b, n), rays of length near_world.
 *
 * The directions are correlated multi-jittered (Kensler 2013): in cell (c, r) the azimuth
 * sits at (perm_r + ru) / rows of its column and rho^2 at (perm_c + rv) / cols of its row,
 * so each column's directions take every one of its rows' azimuth strata and each row's
 * every one of its columns' rho^2 strata; with the bit-reversal permutations that is a
 * digitally shifted (0, m, 2)-net in base 2, as Hammersley's points. Why: with one azimuth
 * per column (a phase per column), the grid's directions lay on rows-long spokes that a
 * thin occluder met all or none of (per-pixel noise 0.0085 on the bunny with the whole
 * radius exact, against Embree's 0.0069 from 128 Hammersley rays). */
inline void voxao_near_grid_hits(__global const float4 *nodes, __global const float4 *tris,
                                 int root, float3 org, float3 n, float3 t, float3 b,
                                 float below, float reach, float near_world,
                                 __global const float4 *mid_nodes,
                                 __global const float4 *mid_tris,
                                 __global const float4 *mid_levels, float ru, float rv,
                                 uint key, int cull, __global uchar *hits) {
    float dir_t[VOXAO_GRID_CELLS], dir_b[VOXAO_GRID_CELLS], dir_u[VOXAO_GRID_CELLS];
    float rho2_in_row[VOXAO_GRID_COLS], cos_r[VOXAO_GRID_ROWS], sin_r[VOXAO_GRID_ROWS];
    const float step = 2.0f * VOXAO_PI / VOXAO_GRID_COLS;
    const uint key_row = voxao_hash(key ^ 0x9e3779b9u);
    for (int r = 0; r < VOXAO_GRID_ROWS; ++r) /* the row's turn inside each column */
        voxao_sin_cos(step * ((float)voxao_grid_perm(r, VOXAO_GRID_ROWS, key) + ru) *
                      (1.0f / VOXAO_GRID_ROWS), &sin_r[r], &cos_r[r]);
    float max_in_row = 0.0f;
    for (int c = 0; c < VOXAO_GRID_COLS; ++c) {
        rho2_in_row[c] = ((float)voxao_grid_perm(c, VOXAO_GRID_COLS, key_row) + rv) *
                         (1.0f / VOXAO_GRID_COLS);
        max_in_row = voxao_maxf(max_in_row, rho2_in_row[c]);
    }
    for (int c = 0; c < VOXAO_GRID_COLS; ++c) {
        float sin_c, cos_c;
        voxao_sin_cos(-VOXAO_PI + step * (float)c, &sin_c, &cos_c);
        for (int r = 0; r < VOXAO_GRID_ROWS; ++r) {
            const int d = c * VOXAO_GRID_ROWS + r;
            const float rho2 = ((float)r + rho2_in_row[c]) * (1.0f / VOXAO_GRID_ROWS);
            const float rho = voxao_sqrt(rho2);
            dir_t[d] = rho * (cos_c * cos_r[r] - sin_c * sin_r[r]);
            dir_b[d] = rho * (sin_c * cos_r[r] + cos_c * sin_r[r]);
            dir_u[d] = voxao_sqrt(voxao_maxf(1.0f - rho2, 0.0f));
        }
    }
    /* the lowest direction's elevation: the last row's, in the column of largest rho^2 */
    const float min_elevation = voxao_sqrt(voxao_maxf(
        (1.0f - max_in_row) * (1.0f / VOXAO_GRID_ROWS), 0.0f));
    uint mask[VOXAO_GRID_COLS];
    for (int c = 0; c < VOXAO_GRID_COLS; ++c) mask[c] = 0u;
    voxao_bvh_cells(nodes, tris, root, org, n, t, b, below, reach, min_elevation,
                    VOXAO_GRID_ROWS, dir_t, dir_b, dir_u, VOXAO_GRID_COLS, -VOXAO_PI, step,
                    0.0f, near_world, cull & VOXAO_CULL_NEAR, mask);
    /* then the directions still open, level by level against the clustered meshes
     * (VOXAO_MID_LEVELS), each below its own start node */
    for (int level = 0; level < VOXAO_MID_LEVELS; ++level) {
        const float4 shell = mid_levels[level]; /* start, end, root */
        const float3 pad = (float3)(1.001f * shell.y) + 1e-6f * fabs(org);
        const int root_l = voxao_bvh_start_node_from(mid_nodes, as_int(shell.z), org - pad,
                                                     org + pad);
        voxao_bvh_cells(mid_nodes, mid_tris, root_l, org, n, t, b, below,
                        max(max(pad.x, pad.y), pad.z), min_elevation, VOXAO_GRID_ROWS,
                        dir_t, dir_b, dir_u, VOXAO_GRID_COLS, -VOXAO_PI, step, shell.x,
                        shell.y, cull & VOXAO_CULL_SHELLS, mask);
    }
    const uint cell_bits = (1u << VOXAO_NEAR_GRID_ROWS) - 1u;
    for (int q = 0; q < VOXAO_BINS; ++q) {
        const int ring = q / VOXAO_BIN_SECTORS, sector = q % VOXAO_BIN_SECTORS;
        uint count = 0u;
        for (int c = sector * VOXAO_NEAR_GRID_COLS; c < (sector + 1) * VOXAO_NEAR_GRID_COLS;
             ++c)
            count += popcount((mask[c] >> (ring * VOXAO_NEAR_GRID_ROWS)) & cell_bits);
        hits[q] = (uchar)count;
    }
}
#endif

/* The squared distance from p to triangle (a, b, c): to the nearest point of its plane,
 * edges or corners, by the Voronoi region p projects into (Ericson 2005, 5.1.5). */
inline float voxao_point_triangle_dist2(float3 p, float3 a, float3 b, float3 c) {
    const float3 ab = b - a, ac = c - a, ap = p - a, bp = p - b, cp = p - c;
    const float d1 = voxao_dot(ab, ap), d2 = voxao_dot(ac, ap);
    const float d3 = voxao_dot(ab, bp), d4 = voxao_dot(ac, bp);
    const float d5 = voxao_dot(ab, cp), d6 = voxao_dot(ac, cp);
    const float va = d3 * d6 - d5 * d4, vb = d5 * d2 - d1 * d6, vc = d1 * d4 - d3 * d2;
    float3 q;
    if (d1 <= 0.0f && d2 <= 0.0f) q = a;
    else if (d3 >= 0.0f && d4 <= d3) q = b;
    else if (d6 >= 0.0f && d5 <= d6) q = c;
    else if (vc <= 0.0f && d1 >= 0.0f && d3 <= 0.0f) q = a + (d1 / (d1 - d3)) * ab;
    else if (vb <= 0.0f && d2 >= 0.0f && d6 <= 0.0f) q = a + (d2 / (d2 - d6)) * ac;
    else if (va <= 0.0f && d4 >= d3 && d5 >= d6)
        q = b + ((d4 - d3) / ((d4 - d3) + (d5 - d6))) * (c - b);
    else q = a + (vb / (va + vb + vc)) * ab + (vc / (va + vb + vc)) * ac;
    const float3 d = p - q;
    return voxao_dot(d, d);
}

/* Does the segment from p along seg (its whole length) cross triangle (a, b, c), or pass
 * within a 1e-4 share of its edges (conservative: a near miss counts)? */
inline int voxao_segment_meets_triangle(float3 p, float3 seg, float3 a, float3 b, float3 c) {
    const float3 e1 = b - a, e2 = c - a, h = cross(seg, e2);
    const float det = voxao_dot(e1, h);
    if (det == 0.0f) return 0; /* parallel: passes over its plane (a cap's edge is a face's) */
    const float inv = 1.0f / det;
    const float3 s = p - a, q = cross(s, e1);
    const float u = voxao_dot(s, h) * inv, v = voxao_dot(seg, q) * inv;
    const float t = voxao_dot(e2, q) * inv, tol = 1e-4f;
    return u >= -tol && v >= -tol && u + v <= 1.0f + tol && t >= -tol && t <= 1.0f + tol;
}

/* Which of the rays of the receiver whose rays start at org may pass over back faces
 * (voxao_cl/culling.py): 0 none, VOXAO_CULL_NEAR the near rays', and with VOXAO_CULL_SHELLS
 * the shells' too. n_caps < 0: none (the mesh not closed up to its holes, or the eye inside
 * a solid). Else org must lie outside every solid: nothing lies between it and a point
 * outside them all, by one ray against the triangles, and that segment crosses none of the
 * caps that close the mesh's holes. The point is the eye (eye_reach.xyz) in images; for
 * points (escape.w > 0: the radius of a ball about escape.xyz that holds the mesh), the one
 * along the receiver's normal n beyond that ball (in a crease that ray is often blocked, and
 * the receiver then tests every face). Then the rays' reach must keep clear of the caps: the
 * near rays' near_world, the shells' eye_reach.w (the AO radius, padded for the clustered
 * meshes' corners, whose holes move with them). caps[4 i .. 4 i + 2] are cap triangle i's
 * corners, caps[4 i + 3] a ball (centre, radius) that holds it. All in the BVH's local
 * frame. Why the ray, when the receiver is the eye's first hit: org stands eps_world off
 * the surface, and in a crease tighter than that (the cow's, where two parts of the mesh
 * cross) it stood inside the other part, and culled, one pixel came out 0.97 for the
 * reference's 0.23. */
inline int voxao_cull_receiver(__global const float4 *nodes, __global const float4 *tris,
                               float3 org, float3 n, float near_world, float4 eye_reach,
                               float4 escape, __global const float4 *caps, int n_caps) {
    if (n_caps < 0) return 0;
    /* points (escape.w > 0): along the normal until past the mesh's bounding ball */
    const float3 to = escape.w > 0.0f ?
                      org + (voxao_length(org - escape.xyz) + escape.w) * n : eye_reach.xyz;
    const float3 seg = to - org;
    const float seg2 = voxao_dot(seg, seg);
    const float near_reach = 1.001f * near_world;
    int cull = VOXAO_CULL_NEAR | VOXAO_CULL_SHELLS;
    for (int i = 0; i < n_caps; ++i) {
        const float4 ball = caps[4 * i + 3];
        const float3 to_org = org - ball.xyz;
        /* the segment's nearest point to the ball's centre */
        const float s = seg2 > 0.0f ? voxao_minf(voxao_maxf(-voxao_dot(to_org, seg) / seg2,
                                                            0.0f), 1.0f) : 0.0f;
        const float3 gap = to_org + s * seg;
        /* once the shells are out, only the near rays' reach is asked (at large radii
         * every cap's ball lay within the shells' reach: the bunny at 80 voxels 1.28x) */
        const float clear = ((cull & VOXAO_CULL_SHELLS) ? eye_reach.w : near_reach) + ball.w;
        const int close = voxao_dot(to_org, to_org) <= clear * clear;
        const int crossed = voxao_dot(gap, gap) <= ball.w * ball.w;
        if (!close && !crossed) continue; /* far from the cap: the common case */
        const float3 a = caps[4 * i].xyz, b = caps[4 * i + 1].xyz, c = caps[4 * i + 2].xyz;
        if (crossed && voxao_segment_meets_triangle(org, seg, a, b, c)) return 0;
        if (!close) continue;
        const float dist2 = voxao_point_triangle_dist2(org, a, b, c);
        if (!(dist2 > near_reach * near_reach)) return 0; /* NaN too (a degenerate cap) */
        if (!(dist2 > eye_reach.w * eye_reach.w)) cull = VOXAO_CULL_NEAR;
    }
    const float len = voxao_sqrt(seg2);
    return len > 0.0f && !voxao_bvh_any_from(nodes, tris, 0, org, seg / len, 0.0f, len) ?
           cull : 0;
}

/* All rays of a receiver in one traversal (the CPU launch, one item per receiver) when they
 * fit the 64 bits of voxao_bvh_any_rays; 0 keeps one traversal per ray (the host builds GPU
 * launches so, where the array of rays would only cost private memory, and measurements). */
#define VOXAO_NEAR_RAYS (VOXAO_BINS * VOXAO_NEAR_RAYS_PER_BIN)
#ifndef VOXAO_NEAR_PACKET
#define VOXAO_NEAR_PACKET 1
#endif
#if VOXAO_NEAR_RAYS > 64
#undef VOXAO_NEAR_PACKET
#define VOXAO_NEAR_PACKET 0
#endif

/* Near field, one work-item per receiver k (launched (n, 1): every bin, the default) or per
 * (receiver k, bin q) (launched (n, bins)): VOXAO_NEAR_RAYS_PER_BIN rays of length
 * near_world from the true surface point (BVH local frame: grid_local.xyz + grid_local.w *
 * pos_voxel, offset eps_world along n), stratified in the bin and rotated as
 * voxao_near_rotation of pixel_list[k] (pattern_width: the image's width, 0 for points);
 * writes the hits to near_hits[k * bins + q]; caps, n_caps, eye_reach and escape: may its
 * rays pass over back faces (voxao_cull_receiver)? A kernel of its own, apart from the
 * far-field sum: PoCL vectorises the short loop of rays well and the long pyramid walk
 * badly, and together they ran several times slower than apart. */
#ifndef VOXAO_NEAR_START_NODE
#define VOXAO_NEAR_START_NODE 1
#endif
__kernel void voxao_near_rays(__global const float4 *pos_voxel, __global const float4 *normal,
                              const int n_list, __global const float4 *nodes,
                              __global const float4 *tris, __global const int *pixel_list,
                              const float4 grid_local, const float near_world,
                              const float eps_world, const uint seed,
                              const int pattern_width, __global const uchar *traced,
                              __global const float4 *mid_nodes,
                              __global const float4 *mid_tris,
                              __global const float4 *mid_levels,
                              __global const float4 *caps, const int n_caps,
                              const float4 eye_reach, const float4 escape,
                              __global uchar *near_hits) {
    const int k = get_global_id(0);
    if (k >= n_list) return;
    /* launched (n, bins): this item's bin; launched (n, 1): every bin of receiver k, so its
     * rays share one descent of the BVH (voxao_bvh_start_node) */
    const int all_bins = get_global_size(1) == 1;
    const int q0 = all_bins ? 0 : (int)get_global_id(1), q1 = all_bins ? VOXAO_BINS : q0 + 1;
    const float3 p = pos_voxel[k].xyz, n = normal[k].xyz;
    /* traced: the checkerboard's plan in images (VOXAO_NEAR_CHECKER), else not read */
    if (!(all(isfinite(p)) && all(isfinite(n))) ||
        (pattern_width > 0 && voxao_hole(traced, k))) {
        for (int q = q0; q < q1; ++q) near_hits[(size_t)k * VOXAO_BINS + q] = 0;
        return;
    }
    float3 t, b;
    voxao_tangent_frame(n, &t, &b);
    const float3 org = grid_local.xyz + grid_local.w * p + eps_world * n;
    /* every ray's segment lies within near_world of org (unit directions), padded for the
     * rounding of the directions and the triangle test */
    const float3 reach = (float3)(1.001f * near_world) + 1e-6f * fabs(org);
    /* one item per bin: each ray would repeat the descent (measured slower on PoCL) */
    const int root = VOXAO_NEAR_START_NODE && all_bins ?
                     voxao_bvh_start_node(nodes, org - reach, org + reach) : 0;
    float ru, rv;
    voxao_near_rotation(pixel_list[k], pattern_width, seed, &ru, &rv);
#if VOXAO_NEAR_GRID > 0
    /* the grid of directions (launched (n, 1)): every bin's cells in one traversal */
    voxao_near_grid_hits(nodes, tris, root, org, n, t, b, 0.5f * eps_world,
                         max(max(reach.x, reach.y), reach.z), near_world, mid_nodes,
                         mid_tris, mid_levels, ru, rv,
                         voxao_hash(as_uint(ru) ^ voxao_hash(as_uint(rv))),
                         voxao_cull_receiver(nodes, tris, org, n, near_world, eye_reach,
                                             escape, caps, n_caps),
                         near_hits + (size_t)k * VOXAO_BINS);
    return;
#endif
#if VOXAO_NEAR_PACKET
    if (all_bins) { /* every ray of the receiver in one traversal (voxao_bvh_any_rays) */
        float dir_x[VOXAO_NEAR_RAYS], dir_y[VOXAO_NEAR_RAYS], dir_z[VOXAO_NEAR_RAYS];
        float elevation[VOXAO_NEAR_RAYS];
        for (int q = 0; q < VOXAO_BINS; ++q)
            for (int j = 0; j < VOXAO_NEAR_RAYS_PER_BIN; ++j) {
                const int i = q * VOXAO_NEAR_RAYS_PER_BIN + j;
                const float3 d = voxao_near_direction(q, j, ru, rv, n, t, b);
                dir_x[i] = d.x;
                dir_y[i] = d.y;
                dir_z[i] = d.z;
                elevation[i] = voxao_dot(d, n) / voxao_length(d);
            }
        /* the rays start eps_world above the surface point: half of that is far above the
         * rounding of the coordinates, and the receiver's own triangle lies below it */
        const ulong hit = voxao_bvh_any_rays(nodes, tris, root, org, n, 0.5f * eps_world,
                                             max(max(reach.x, reach.y), reach.z), dir_x,
                                             dir_y, dir_z, elevation, VOXAO_NEAR_RAYS,
                                             near_world);
        for (int q = 0; q < VOXAO_BINS; ++q) {
            const ulong bits = (hit >> (q * VOXAO_NEAR_RAYS_PER_BIN)) &
                               (VOXAO_NEAR_RAYS_PER_BIN >= 64 ? ~0ul :
                                (1ul << VOXAO_NEAR_RAYS_PER_BIN) - 1ul);
            near_hits[(size_t)k * VOXAO_BINS + q] = (uchar)popcount(bits);
        }
        return;
    }
#endif
    for (int q = q0; q < q1; ++q) {
        int hits = 0;
        for (int j = 0; j < VOXAO_NEAR_RAYS_PER_BIN; ++j)
            hits += voxao_bvh_any_from(nodes, tris, root, org,
                                       voxao_near_direction(q, j, ru, rv, n, t, b), 0.0f,
                                       near_world);
        near_hits[(size_t)k * VOXAO_BINS + q] = (uchar)hits;
    }
}

/* The bins combined: the far field fills only what the near field left open. With bins
 * finer than the voxel methods' (VOXAO_SPREAD > 1, cl/ao.h), each fine bin's far field
 * counts only where the fine bin is open (its far[k] (1 - near[k]): with one direction per
 * bin, an element is dropped behind a near hit in its direction), and the far field is
 * capped per coarse bin, at the open share of its fine bins. Why: a fine bin is narrower than
 * the elements' spacing seen from a few voxels (an element 5 voxels off weighs more than a
 * 1/128 share), so capped bin by bin a surface's elements overfilled some fine bins and left
 * their neighbours empty (the resting sphere's plane came out 0.05 too bright); the coarse
 * bins hold enough of them to stand for the surface. */
inline float voxao_resolve_hybrid(const float *near, const float *far) {
    const float share = 1.0f / (float)VOXAO_BINS;
    float total = 0.0f;
#if VOXAO_SPREAD > 1
    for (int cr = 0; cr < VOXAO_BIN_RINGS; cr += VOXAO_SPREAD_RINGS)
        for (int cs = 0; cs < VOXAO_BIN_SECTORS; cs += VOXAO_SPREAD_SECTORS) {
            float closed = 0.0f, far_open = 0.0f;
            for (int i = 0; i < VOXAO_SPREAD_RINGS; ++i)
                for (int j = 0; j < VOXAO_SPREAD_SECTORS; ++j) {
                    const int k = (cr + i) * VOXAO_BIN_SECTORS + cs + j;
                    closed += near[k];
                    far_open += far[k] * (1.0f - near[k]);
                }
            total += share * closed +
                     voxao_minf(far_open, share * ((float)VOXAO_SPREAD - closed));
        }
#else
    for (int k = 0; k < VOXAO_BINS; ++k)
        total += share * near[k] + voxao_minf(far[k], share * (1.0f - near[k]));
#endif
    return total;
}

/* The far field of the receiver at true surface point p (voxel coordinates) with normal nrm:
 * the compensated form-factor sums per bin into far, and the work counters (voxel lookups,
 * far-field aggregate terms, nodes skipped as empty, nodes visited). */
inline uint4 voxao_far_field(VOXAO_H4_VOLUME elements, int4 dims, float radius,
                             __global const int4 *levels, __global const float4 *oct_vec,
                             __global const float4 *oct_pos, __global const uint *count,
                             __global const uint *elem_first, __global const float4 *elem,
                             float4 p, float4 nrm, float *far) {
    float comp[VOXAO_BINS];
    for (int q = 0; q < VOXAO_BINS; ++q) far[q] = comp[q] = 0.0f;
    float3 x, n, t, b;
    int4 lo, hi;
    uint4 counters = (uint4)(0u);
    /* the near rays cover the whole radius (voxao_cl/hybrid.py puts the start beyond it) */
    if (VOXAO_FAR_START > radius) return counters;
    if (voxao_receiver(elements, p, nrm, radius, dims, &x, &n, &lo, &hi) == 1) {
        voxao_tangent_frame(n, &t, &b);
        counters = voxao_sum_tree(dims, levels, oct_vec, oct_pos, count, elem_first, elem, x,
                                  n, t, b, x - p.xyz, radius, lo, hi, 0, 1, far, comp);
    }
    for (int q = 0; q < VOXAO_BINS; ++q) far[q] -= comp[q];
    return counters;
}

/* Far field and the combination, one work-item per listed receiver: pos_voxel are true
 * surface points in voxel coordinates, near_hits what voxao_near_rays found. Work counters:
 * voxel lookups, far-field aggregate terms, nodes skipped as empty, nodes visited, as
 * ao.cl's voxao_ao. */
__kernel void voxao_ao_hybrid(__global const float4 *pos_voxel, __global const float4 *normal,
                              const int n_list, VOXAO_H4_VOLUME elements, const int4 dims,
                              const float radius, __global float *occlusion,
                              __global uint4 *work, __global const int4 *levels,
                              __global const float4 *oct_vec, __global const float4 *oct_pos,
                              __global const uint *count, __global const uint *elem_first,
                              __global const float4 *elem, __global const uchar *near_hits) {
    const int k = get_global_id(0);
    if (k >= n_list) return;
    float far[VOXAO_BINS], near[VOXAO_BINS];
    for (int q = 0; q < VOXAO_BINS; ++q)
        near[q] = (float)near_hits[(size_t)k * VOXAO_BINS + q] *
                  (1.0f / VOXAO_NEAR_RAYS_PER_BIN);
    work[k] = voxao_far_field(elements, dims, radius, levels, oct_vec, oct_pos, count,
                              elem_first, elem, pos_voxel[k], normal[k], far);
    occlusion[k] = voxao_resolve_hybrid(near, far);
}

/* Sparse far field (far_stride > 1; voxao_cl/hybrid.py far_sources is the same plan in
 * numpy). The far field varies slowly across the screen: it is summed for the anchors (the
 * receivers on every stride-th pixel of every stride-th row) and for the receivers that
 * cannot borrow theirs; every other receiver blends the far bins of the (up to) four anchors
 * around it, bilinearly, and combines them with its own near hits. Why bilinear: the far field
 * moves across a block by a first-order amount (its nearest elements are a few voxels away),
 * which one anchor per block left in the image; blended, what is left is second order.
 *
 * A receiver borrows from the anchors that lie on its surface: normals within
 * VOXAO_FAR_SHARE_COS (on the same side of the tangent frame's seam, n.z = 0, so their
 * direction bins match), within VOXAO_FAR_SHARE_PLANE_VOX voxels of the receiver's tangent
 * plane and VOXAO_FAR_SHARE_DIST_VOX of the receiver, and with no more than
 * VOXAO_FAR_OWN_HITS near hits (in a crease or contact the far field turns within a pixel);
 * and only when it has no more than that itself, and those anchors carry at least
 * VOXAO_FAR_BORROW_SHARE of its bilinear weight. Their weights are then scaled up to sum to 1.
 * Silhouettes, creases and contacts so keep their own far field, and a receiver beside one
 * blends the anchors on its own side. Why not all four or nothing: on the nine benchmark
 * scenes half the receivers that could not borrow had an anchor or two on their surface
 * (flat-shaded facets, silhouettes); borrowing from them took the far field to 0.76x and the
 * frame to 0.93x, for a mean RMSE 0.0091 -> 0.0092 (docs/accuracy.md). */

/* receiver_at[pixel_list[k]] = k: the receiver of each pixel (the rest of receiver_at is -1,
 * filled by the host). */
__kernel void voxao_receiver_map(const int n_list, __global const int *pixel_list,
                                 __global int *receiver_at) {
    const int k = get_global_id(0);
    if (k < n_list) receiver_at[pixel_list[k]] = k;
}

inline int voxao_near_total(__global const uchar *near_hits, int k) {
    int total = 0;
    for (int q = 0; q < VOXAO_BINS; ++q) total += near_hits[(size_t)k * VOXAO_BINS + q];
    return total;
}

/* May receiver k borrow the far bins of receiver a (a < 0: no receiver there; a hole of the
 * checkerboard sums none)? */
inline int voxao_far_shares(__global const float4 *pos_voxel, __global const float4 *normal,
                            __global const uchar *near_hits, __global const uchar *traced,
                            int k, int a) {
    if (a < 0 || voxao_hole(traced, a)) return 0;
    const float3 nk = normal[k].xyz, na = normal[a].xyz;
    const float3 d = pos_voxel[k].xyz - pos_voxel[a].xyz;
    return voxao_dot(nk, na) >= VOXAO_FAR_SHARE_COS && (nk.z >= 0.0f) == (na.z >= 0.0f) &&
           fabs(voxao_dot(d, na)) <= VOXAO_FAR_SHARE_PLANE_VOX &&
           voxao_dot(d, d) <= VOXAO_FAR_SHARE_DIST_VOX * VOXAO_FAR_SHARE_DIST_VOX &&
           voxao_near_total(near_hits, a) <= VOXAO_FAR_OWN_HITS;
}

/* The plan, one item per receiver k (after the near rays): its four sources far_src[k]
 * (receiver indices) and their weights far_weight[k] (summing to 1), and far_need[k]: is its
 * own far field summed (an anchor, or a receiver that cannot borrow)? *far_count counts
 * those. */
__kernel void voxao_far_plan(const int n_list, __global const int *pixel_list,
                             __global const float4 *pos_voxel, __global const float4 *normal,
                             __global const uchar *near_hits, __global const int *receiver_at,
                             const int width, const int height, const int stride,
                             __global const uchar *traced, __global int4 *far_src,
                             __global float4 *far_weight, __global uchar *far_need,
                             volatile __global int *far_count) {
    const int k = get_global_id(0);
    if (k >= n_list) return;
    if (voxao_hole(traced, k)) { /* not shaded */
        far_src[k] = (int4)(k);
        far_weight[k] = (float4)(1.0f, 0.0f, 0.0f, 0.0f);
        far_need[k] = 0;
        return;
    }
    const int px = pixel_list[k] % width, py = pixel_list[k] / width;
    const int x0 = px / stride * stride, y0 = py / stride * stride;
    const float fx = (float)(px - x0) / (float)stride, fy = (float)(py - y0) / (float)stride;
    const int anchor = px == x0 && py == y0;
    int borrow = !anchor && voxao_near_total(near_hits, k) <= VOXAO_FAR_OWN_HITS &&
                 all(isfinite(pos_voxel[k].xyz)) && all(isfinite(normal[k].xyz));
    /* corner c at (x0, y0) + stride (c & 1, c >> 1); corner 0 always has a weight (fx, fy <
     * 1). The first corner that shares stands in for the others, whose bins may never be
     * written (a corner of weight 0 may lie off the image or on the background) */
    int src[4] = {k, k, k, k};
    const float w[4] = {(1.0f - fx) * (1.0f - fy), fx * (1.0f - fy), (1.0f - fx) * fy, fx * fy};
    /* the corners that share, and their weight */
    float w_share[4] = {0.0f, 0.0f, 0.0f, 0.0f};
    float w_ok = 0.0f;
    int first = -1, all_share = 1;
    for (int c = 0; c < 4 && borrow; ++c) {
        if (!(w[c] > 0.0f)) continue;
        const int cx = x0 + (c & 1) * stride, cy = y0 + (c >> 1) * stride;
        const int a = cx < width && cy < height ? receiver_at[cy * width + cx] : -1;
        if (voxao_far_shares(pos_voxel, normal, near_hits, traced, k, a)) {
            src[c] = a;
            w_share[c] = w[c];
            w_ok += w[c];
            if (first < 0) first = a;
        } else {
            all_share = 0;
        }
    }
    borrow = borrow && first >= 0 && (all_share || w_ok >= VOXAO_FAR_BORROW_SHARE);
    if (borrow) {
        /* a corner that does not share, or of weight 0, repeats the first that shares */
        for (int c = 0; c < 4; ++c)
            if (!(w_share[c] > 0.0f)) src[c] = first;
        far_src[k] = (int4)(src[0], src[1], src[2], src[3]);
        far_weight[k] = all_share ? (float4)(w[0], w[1], w[2], w[3])
                                  : (float4)(w_share[0], w_share[1], w_share[2], w_share[3]) /
                                    w_ok;
    } else {
        far_src[k] = (int4)(k);
        far_weight[k] = (float4)(1.0f, 0.0f, 0.0f, 0.0f);
    }
    far_need[k] = !borrow;
    if (!borrow) atomic_inc(far_count); /* the stats' count (core 32-bit atomics, OpenCL 1.1) */
}

/* The far bins (VOXAO_BINS per receiver, already compensated) of the receivers [0, n_list)
 * that far_need marks; the others are left as they are. */
__kernel void voxao_far_bins(__global const float4 *pos_voxel, __global const float4 *normal,
                             __global const uchar *far_need, const int n_list,
                             VOXAO_H4_VOLUME elements, const int4 dims, const float radius,
                             __global float *far_bins, __global uint4 *work,
                             __global const int4 *levels, __global const float4 *oct_vec,
                             __global const float4 *oct_pos, __global const uint *count,
                             __global const uint *elem_first, __global const float4 *elem) {
    const int k = get_global_id(0);
    if (k >= n_list || !far_need[k]) return;
    float far[VOXAO_BINS];
    work[k] = voxao_far_field(elements, dims, radius, levels, oct_vec, oct_pos, count,
                              elem_first, elem, pos_voxel[k], normal[k], far);
    for (int q = 0; q < VOXAO_BINS; ++q) far_bins[(size_t)k * VOXAO_BINS + q] = far[q];
}

/* Every receiver's far bins blended from its sources, combined with its own near hits. */
__kernel void voxao_resolve_bins(const int n_list, __global const int4 *far_src,
                                 __global const float4 *far_weight,
                                 __global const float *far_bins,
                                 __global const uchar *near_hits,
                                 __global const uchar *traced, __global float *occlusion) {
    const int k = get_global_id(0);
    if (k >= n_list) return;
    if (voxao_hole(traced, k)) { /* the denoise fills it */
        occlusion[k] = NAN;
        return;
    }
    float far[VOXAO_BINS], near[VOXAO_BINS];
    const int4 src = far_src[k];
    const float4 w = far_weight[k];
    const size_t f0 = (size_t)src.x * VOXAO_BINS, f1 = (size_t)src.y * VOXAO_BINS,
                 f2 = (size_t)src.z * VOXAO_BINS, f3 = (size_t)src.w * VOXAO_BINS;
    for (int q = 0; q < VOXAO_BINS; ++q) {
        far[q] = w.x * far_bins[f0 + q] + w.y * far_bins[f1 + q] + w.z * far_bins[f2 + q] +
                 w.w * far_bins[f3 + q];
        near[q] = (float)near_hits[(size_t)k * VOXAO_BINS + q] *
                  (1.0f / VOXAO_NEAR_RAYS_PER_BIN);
    }
    occlusion[k] = voxao_resolve_hybrid(near, far);
}
