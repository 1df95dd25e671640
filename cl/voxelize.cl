/* voxao_cl voxelization: conservative triangle/box surface voxelization, solid fill by
 * signed crossings (nonzero winding or parity),
 * and copy kernels that read a volume back through common.h's storage accessors.
 *
 * Every coordinate here is in grid-relative VOXEL units (the host subtracts the grid origin
 * in float64 and divides by the voxel size before converting to float32): voxel (i,j,k)
 * covers [i,i+1] x [j,j+1] x [k,k+1] and its centre is (i+0.5, j+0.5, k+0.5).
 *
 * Triangles arrive as float4 tris[3*t + corner] (xyz used, w ignored).
 *
 * The surface test must agree bit for bit with the numpy reference in voxao_cl/voxelizer.py
 * (voxelize_surface_numpy), so: no contraction into fma, no division, and every expression
 * is written in the same operation order as the reference. Do not "simplify" them.
 */
#pragma OPENCL FP_CONTRACT OFF
#include "common.h"

/* Half size of the tested box in voxels: 0.5 plus a dilation of 2^-10 voxel so that float32
 * rounding of the vertices never loses a voxel that the float64 mesh touches. Exact in
 * float32: VOXAO_BOX_HALF, from voxao_cl/constants.py (BOX_HALF_VOX). */

/* Row tolerance (voxels) of the crossings kernel's candidate search; candidates only, the
 * inside decision itself is the exact edge test below. */
#define VOXAO_ROW_TOL 0.001f

/* Slack (voxels) added to every candidate range of the surface kernel: far above float32
 * rounding of coordinates below 2^12 (< 1e-3 voxel), so the candidates always include every
 * voxel the exact-arithmetic SAT below accepts. */
#define VOXAO_SLOP 0.015625f

inline void voxao_load_tri(__global const float4 *tris, int t, float v[3][3]) {
    for (int c = 0; c < 3; ++c) {
        float4 p = tris[3 * t + c];
        v[c][0] = p.x; v[c][1] = p.y; v[c][2] = p.z;
    }
}

/* Edges e0 = v1 - v0, e1 = v2 - v1, e2 = v0 - v2 and n = e0 x e1 (component by component,
 * same order as the numpy reference). */
inline void voxao_edges(const float v[3][3], float e[3][3], float n[3]) {
    for (int q = 0; q < 3; ++q) {
        e[0][q] = v[1][q] - v[0][q];
        e[1][q] = v[2][q] - v[1][q];
        e[2][q] = v[0][q] - v[2][q];
    }
    n[0] = e[0][1] * e[1][2] - e[0][2] * e[1][1];
    n[1] = e[0][2] * e[1][0] - e[0][0] * e[1][2];
    n[2] = e[0][0] * e[1][1] - e[0][1] * e[1][0];
}

/* Separating axis unit_q x e for the box centred at the origin, triangle corners a, b, c
 * (already relative to the box centre). Returns 1 when the axis separates. */
inline int voxao_edge_axis_separates(const float e[3], int q, const float a[3],
                                     const float b[3], const float c[3], float hs) {
    int s1 = (q + 1) % 3, s2 = (q + 2) % 3;
    float p0 = e[s1] * a[s2] - e[s2] * a[s1];
    float p1 = e[s1] * b[s2] - e[s2] * b[s1];
    float p2 = e[s1] * c[s2] - e[s2] * c[s1];
    float r = hs * (fabs(e[s1]) + fabs(e[s2]));
    float mn = fmin(p0, fmin(p1, p2));
    float mx = fmax(p0, fmax(p1, p2));
    return (mn > r) || (mx < -r);
}

inline int voxao_box_axis_separates(int q, const float a[3], const float b[3],
                                    const float c[3], float hs) {
    float mn = fmin(a[q], fmin(b[q], c[q]));
    float mx = fmax(a[q], fmax(b[q], c[q]));
    return (mn > hs) || (mx < -hs);
}

/* Separating axis unit_q x e, written out per q (same arithmetic as the generic version
 * above): p = e[s1] * V[s2] - e[s2] * V[s1] with s1 = q+1, s2 = q+2 (mod 3). */
#define VOXAO_EDGE_SEP(E, S1, S2) \
    (sep_p0 = E.S1 * a.S2 - E.S2 * a.S1, sep_p1 = E.S1 * b.S2 - E.S2 * b.S1, \
     sep_p2 = E.S1 * c.S2 - E.S2 * c.S1, sep_r = hs * (fabs(E.S1) + fabs(E.S2)), \
     (fmin(sep_p0, fmin(sep_p1, sep_p2)) > sep_r) || (fmax(sep_p0, fmax(sep_p1, sep_p2)) < -sep_r))
#define VOXAO_BOX_SEP(Q) \
    ((fmin(a.Q, fmin(b.Q, c.Q)) > hs) || (fmax(a.Q, fmax(b.Q, c.Q)) < -hs))

/* Akenine-Moller triangle / closed box overlap with 13 separating axes: triangle corners
 * v0..v2, edges e0..e2, normal n (voxao_edges), box centre ctr, half size hs. */
inline int voxao_tri_box3(float3 v0, float3 v1, float3 v2, float3 e0, float3 e1, float3 e2,
                          float3 n, float3 ctr, float hs) {
    float3 a = v0 - ctr, b = v1 - ctr, c = v2 - ctr;
    float sep_p0, sep_p1, sep_p2, sep_r;
    if (VOXAO_BOX_SEP(x) || VOXAO_BOX_SEP(y) || VOXAO_BOX_SEP(z)) return 0;
    if (VOXAO_EDGE_SEP(e0, y, z) || VOXAO_EDGE_SEP(e0, z, x) || VOXAO_EDGE_SEP(e0, x, y))
        return 0;
    if (VOXAO_EDGE_SEP(e1, y, z) || VOXAO_EDGE_SEP(e1, z, x) || VOXAO_EDGE_SEP(e1, x, y))
        return 0;
    if (VOXAO_EDGE_SEP(e2, y, z) || VOXAO_EDGE_SEP(e2, z, x) || VOXAO_EDGE_SEP(e2, x, y))
        return 0;
    float s = (n.x * a.x + n.y * a.y) + n.z * a.z;
    float r = hs * ((fabs(n.x) + fabs(n.y)) + fabs(n.z));
    if (s > r || s < -r) return 0;
    return 1;
}

/* x-extent of the 2D triangle (px[i], py[i]) clipped to the strip y0 <= y <= y1.
 * Returns 0 when the triangle misses the strip. Used to choose candidates only. */
inline int voxao_strip_range(const float px[3], const float py[3], float y0, float y1,
                             float *xmin, float *xmax) {
    float lo = INFINITY, hi = -INFINITY;
    for (int i = 0; i < 3; ++i) {
        if (py[i] >= y0 && py[i] <= y1) { lo = fmin(lo, px[i]); hi = fmax(hi, px[i]); }
        int j = (i + 1) % 3;
        float dy = py[j] - py[i];
        if (dy != 0.0f) {
            float slope = (px[j] - px[i]) / dy;
            if ((py[i] < y0 && py[j] > y0) || (py[i] > y0 && py[j] < y0)) {
                float x = px[i] + (y0 - py[i]) * slope;
                lo = fmin(lo, x); hi = fmax(hi, x);
            }
            if ((py[i] < y1 && py[j] > y1) || (py[i] > y1 && py[j] < y1)) {
                float x = px[i] + (y1 - py[i]) * slope;
                lo = fmin(lo, x); hi = fmax(hi, x);
            }
        }
    }
    *xmin = lo; *xmax = hi;
    return lo <= hi;
}

inline int voxao_clampi(int x, int lo, int hi) { return x < lo ? lo : (x > hi ? hi : x); }

/* Conservative surface voxelization, one work-item per triangle. Iterates over the rows and
 * columns the triangle's projection along its dominant normal axis w can reach, and in each
 * column only over the voxels within one voxel of the triangle's plane. Benign races: every
 * writer stores 1. Degenerate triangles (n == 0) are tested as segments / points (the SAT is
 * exact for them) with w = the axis of smallest extent and the full bbox range along w. */
__kernel void voxao_surface(__global const float4 *tris, int ntri, int4 dims,
                            __global uchar *occ) {
    int t = get_global_id(0);
    if (t >= ntri) return;
    const float hs = VOXAO_BOX_HALF;
    float v[3][3], e[3][3], n[3];
    voxao_load_tri(tris, t, v);
    voxao_edges(v, e, n);
    int dim[3] = {dims.x, dims.y, dims.z};
    int lo[3], hi[3];
    float ext[3];
    for (int q = 0; q < 3; ++q) {
        float mn = fmin(v[0][q], fmin(v[1][q], v[2][q]));
        float mx = fmax(v[0][q], fmax(v[1][q], v[2][q]));
        ext[q] = mx - mn;
        lo[q] = voxao_clampi((int)floor(mn - 0.5f - hs - VOXAO_SLOP), 0, dim[q] - 1);
        hi[q] = voxao_clampi((int)floor(mx - 0.5f + hs + VOXAO_SLOP), 0, dim[q] - 1);
        if (mx < -1.0f || mn > (float)dim[q] + 1.0f) return;  /* outside the grid */
    }
    float an[3] = {fabs(n[0]), fabs(n[1]), fabs(n[2])};
    int degenerate = (an[0] == 0.0f && an[1] == 0.0f && an[2] == 0.0f);
    int w;
    if (degenerate)
        w = (ext[0] <= ext[1] && ext[0] <= ext[2]) ? 0 : (ext[1] <= ext[2] ? 1 : 2);
    else
        w = (an[0] >= an[1] && an[0] >= an[2]) ? 0 : (an[1] >= an[2] ? 1 : 2);
    int u = (w + 1) % 3, vv = (w + 2) % 3;
    float pu[3] = {v[0][u], v[1][u], v[2][u]};
    float pv[3] = {v[0][vv], v[1][vv], v[2][vv]};
    float ru = degenerate ? 0.0f : n[u] / n[w];
    float rv = degenerate ? 0.0f : n[vv] / n[w];
    float centre[3];
    float3 V0 = (float3)(v[0][0], v[0][1], v[0][2]), V1 = (float3)(v[1][0], v[1][1], v[1][2]);
    float3 V2 = (float3)(v[2][0], v[2][1], v[2][2]);
    float3 E0 = (float3)(e[0][0], e[0][1], e[0][2]), E1 = (float3)(e[1][0], e[1][1], e[1][2]);
    float3 E2 = (float3)(e[2][0], e[2][1], e[2][2]), N = (float3)(n[0], n[1], n[2]);
    for (int j = lo[vv]; j <= hi[vv]; ++j) {
        float cy = (float)j + 0.5f;
        float xmin, xmax;
        if (!voxao_strip_range(pu, pv, cy - hs, cy + hs, &xmin, &xmax)) continue;
        int i0 = max(lo[u], (int)floor(xmin - 0.5f - hs - VOXAO_SLOP));
        int i1 = min(hi[u], (int)floor(xmax - 0.5f + hs + VOXAO_SLOP));
        centre[vv] = cy;
        for (int i = i0; i <= i1; ++i) {
            float cx = (float)i + 0.5f;
            centre[u] = cx;
            /* column pre-test: the 2D part of the SAT (same arithmetic as voxao_tri_box3) */
            float a[3], b[3], c[3];
            a[u] = v[0][u] - cx; b[u] = v[1][u] - cx; c[u] = v[2][u] - cx;
            a[vv] = v[0][vv] - cy; b[vv] = v[1][vv] - cy; c[vv] = v[2][vv] - cy;
            if (voxao_box_axis_separates(u, a, b, c, hs) ||
                voxao_box_axis_separates(vv, a, b, c, hs) ||
                voxao_edge_axis_separates(e[0], w, a, b, c, hs) ||
                voxao_edge_axis_separates(e[1], w, a, b, c, hs) ||
                voxao_edge_axis_separates(e[2], w, a, b, c, hs))
                continue;
            int k0 = lo[w], k1 = hi[w];
            if (!degenerate) {
                /* plane height at the four corners of the (dilated) column */
                float du0 = cx - hs - v[0][u], du1 = cx + hs - v[0][u];
                float dv0 = cy - hs - v[0][vv], dv1 = cy + hs - v[0][vv];
                float h00 = v[0][w] - (ru * du0 + rv * dv0);
                float h01 = v[0][w] - (ru * du0 + rv * dv1);
                float h10 = v[0][w] - (ru * du1 + rv * dv0);
                float h11 = v[0][w] - (ru * du1 + rv * dv1);
                float wmin = fmin(fmin(h00, h01), fmin(h10, h11));
                float wmax = fmax(fmax(h00, h01), fmax(h10, h11));
                k0 = max(k0, (int)floor(wmin - 0.5f - hs - VOXAO_SLOP));
                k1 = min(k1, (int)floor(wmax - 0.5f + hs + VOXAO_SLOP));
            }
            for (int k = k0; k <= k1; ++k) {
                centre[w] = (float)k + 0.5f;
                if (voxao_tri_box3(V0, V1, V2, E0, E1, E2, N,
                                   (float3)(centre[0], centre[1], centre[2]), hs)) {
                    int idx[3];
                    idx[u] = i; idx[vv] = j; idx[w] = k;
                    occ[voxao_linear((int4)(idx[0], idx[1], idx[2], 0), dims)] = (uchar)1;
                }
            }
        }
    }
}

/* ------------------------------------------------------------------------------------------
 * Solid fill by signed crossings along axis a. A column is the line along a through voxel
 * centres (b + 0.5, c + 0.5) of the two other axes (b < c). Each crossing of a column adds the
 * triangle's orientation s = +-1 (the sign of its projected area on the (b, c) plane) to cell
 * m, the first voxel centre beyond it (m = n_a collects crossings beyond the grid). The prefix
 * sum of the cells is the winding number at each centre (up to a sign per axis).
 *
 * cells holds one signed 8-bit count per (column, m), four to a 32-bit word, word-major:
 * byte m & 3 of word (m >> 2) * ncols + col, col = jb + n_b * kc. Bytes are added with 32-bit
 * atomic_add of s * 256^byte (no byte atomics in OpenCL 1.2): the word is then the exact
 * mixed-radix sum of its four counts as long as each stays within [-128, 127], and the scan
 * decodes it back. colsum[col] is the exact signed total of the column, the check that no
 * count overflowed.
 */

/* 2D orientation of p against the edge (A, B), evaluated with the endpoints in lexicographic
 * order so two triangles sharing the edge get the same value up to an exact sign flip. */
inline float voxao_edge_fn(float ax, float ay, float bx, float by, float x, float y) {
    int swap = (bx < ax) || (bx == ax && by < ay);
    float px = swap ? bx : ax, py = swap ? by : ay;
    float qx = swap ? ax : bx, qy = swap ? ay : by;
    float f = (qx - px) * (y - py) - (qy - py) * (x - px);
    return swap ? -f : f;
}

/* Does the edge A->B of a triangle with orientation sign s claim p? Inside is E*s > 0; on
 * the edge (E == 0) a top-left rule on the edge direction normalised to counter-clockwise
 * order gives the point to exactly one of the two triangles sharing the edge, and a point at
 * a vertex to exactly one triangle of a fan. (At a silhouette edge, where the two triangles
 * face opposite ways along the column, both or neither claim it: +1 - 1 either way.) */
inline int voxao_edge_claims(float ax, float ay, float bx, float by, float s, float x, float y) {
    float f = voxao_edge_fn(ax, ay, bx, by, x, y);
    if (s < 0.0f) {
        f = -f;
        float tx = ax, ty = ay; ax = bx; ay = by; bx = tx; by = ty;
    }
    if (f > 0.0f) return 1;
    if (f < 0.0f) return 0;
    return (by < ay) || (by == ay && bx > ax);
}

__kernel void voxao_crossings(__global const float4 *tris, int ntri, int4 dims, int axis,
                              __global int *cells, __global int *colsum) {
    int t = get_global_id(0);
    if (t >= ntri) return;
    int a = axis, b = (axis == 0) ? 1 : 0, c = (axis == 2) ? 1 : 2;
    int dim[3] = {dims.x, dims.y, dims.z};
    int na = dim[a], nb = dim[b], nc = dim[c];
    int ncols = nb * nc;
    float v[3][3], e[3][3], n[3];
    voxao_load_tri(tris, t, v);
    voxao_edges(v, e, n);
    float px[3] = {v[0][b], v[1][b], v[2][b]};
    float py[3] = {v[0][c], v[1][c], v[2][c]};
    float det = (px[1] - px[0]) * (py[2] - py[0]) - (py[1] - py[0]) * (px[2] - px[0]);
    if (det == 0.0f) return;  /* edge-on to the rays: its neighbours decide */
    float s = det > 0.0f ? 1.0f : -1.0f;
    int sign = det > 0.0f ? 1 : -1;
    float amin = fmin(v[0][a], fmin(v[1][a], v[2][a]));
    float amax = fmax(v[0][a], fmax(v[1][a], v[2][a]));
    float ymin = fmin(py[0], fmin(py[1], py[2]));
    float ymax = fmax(py[0], fmax(py[1], py[2]));
    int k0 = max(0, (int)ceil(ymin - 0.5f) - 1);
    int k1 = min(nc - 1, (int)floor(ymax - 0.5f) + 1);
    for (int kc = k0; kc <= k1; ++kc) {
        float y = (float)kc + 0.5f;
        float xmin, xmax;
        if (!voxao_strip_range(px, py, y - VOXAO_ROW_TOL, y + VOXAO_ROW_TOL, &xmin, &xmax))
            continue;
        int j0 = max(0, (int)floor(xmin - 0.5f) - 1);
        int j1 = min(nb - 1, (int)floor(xmax - 0.5f) + 1);
        for (int jb = j0; jb <= j1; ++jb) {
            float x = (float)jb + 0.5f;
            if (!voxao_edge_claims(px[0], py[0], px[1], py[1], s, x, y)) continue;
            if (!voxao_edge_claims(px[1], py[1], px[2], py[2], s, x, y)) continue;
            if (!voxao_edge_claims(px[2], py[2], px[0], py[0], s, x, y)) continue;
            /* crossing position along a on the triangle's plane, clamped to its range */
            float tcross;
            if (n[a] != 0.0f)
                tcross = v[0][a] - (n[b] * (x - v[0][b]) + n[c] * (y - v[0][c])) / n[a];
            else
                tcross = 0.5f * (amin + amax);
            tcross = fmin(fmax(tcross, amin), amax);
            /* first voxel centre beyond the crossing: centres m + 0.5 > t */
            int m = voxao_clampi((int)floor(tcross + 0.5f), 0, na);
            int col = jb + nb * kc;
            atomic_add(&cells[(size_t)(m >> 2) * (size_t)ncols + (size_t)col],
                       sign * (1 << (8 * (m & 3))));
            atomic_add(&colsum[col], sign);
        }
    }
}

/* The four signed 8-bit counts of a cells word (see above), lowest byte first. */
inline void voxao_unpack4(uint word, int out[4]) {
    for (int k = 0; k < 4; ++k) {
        int c = (int)(char)(word & 0xffu);
        out[k] = c;
        word = (word - (uint)c) >> 8;
    }
}

/* One work-item per column along axis a. rule 1 (nonzero winding): the column is valid when
 * its signed crossings sum to zero, and a centre is inside when the winding number there is
 * nonzero, so overlapping closed parts fill as their union. rule 0 (parity): valid when the
 * number of crossings is even, inside when it is odd before the centre (even-odd; a count's
 * parity is its crossings' parity). An invalid column went through a hole (or the orientation
 * is inconsistent) and is left out of this axis's vote. Writes bits into occ: bit 1+2a =
 * valid, bit 2+2a = inside. bad[a] counts the invalid columns (0 for a closed, consistently
 * oriented mesh), bad[3+a] those of them whose counts overflowed a byte. */
__kernel void voxao_crossing_scan(__global const uint *cells, __global const int *colsum,
                                  int4 dims, int axis, int nwords, int rule,
                                  __global uchar *occ, __global uint *bad) {
    int a = axis, b = (axis == 0) ? 1 : 0, c = (axis == 2) ? 1 : 2;
    int dim[3] = {dims.x, dims.y, dims.z};
    int na = dim[a], nb = dim[b], nc = dim[c];
    int ncols = nb * nc;
    int col = get_global_id(0);
    if (col >= ncols) return;
    int jb = col % nb, kc = col / nb;
    int total = colsum[col];
    int valid = rule ? (total == 0) : ((total & 1) == 0);
    if (!valid) {  /* invalid: leave valid bit 0, count it */
        atomic_inc(&bad[axis]);
        return;
    }
    uchar valid_bit = (uchar)(1u << (1 + 2 * a));
    uchar inside_bit = (uchar)(1u << (2 + 2 * a));
    int idx[3];
    idx[b] = jb; idx[c] = kc;
    int winding = 0, cnt[4];
    for (int w = 0; w < nwords; ++w) {
        uint word = cells[(size_t)w * (size_t)ncols + (size_t)col];
        if (word == 0u) {  /* no crossing in these four cells: most words */
            cnt[0] = 0; cnt[1] = 0; cnt[2] = 0; cnt[3] = 0;
        } else {
            voxao_unpack4(word, cnt);
        }
        for (int k = 0; k < 4; ++k) {
            int ia = 4 * w + k;
            winding += cnt[k];
            if (ia >= na) continue;  /* the sentinel still counts towards the total */
            int inside = rule ? (winding != 0) : (winding & 1);
            idx[a] = ia;
            size_t lin = voxao_linear((int4)(idx[0], idx[1], idx[2], 0), dims);
            occ[lin] |= inside ? (uchar)(valid_bit | inside_bit) : valid_bit;
        }
    }
    if (winding != total) {  /* a byte overflowed: take the column back out (rare) */
        atomic_inc(&bad[axis]);
        atomic_inc(&bad[3 + axis]);
        uchar keep = (uchar)~(valid_bit | inside_bit);
        for (int ia = 0; ia < na; ++ia) {
            idx[a] = ia;
            occ[voxao_linear((int4)(idx[0], idx[1], idx[2], 0), dims)] &= keep;
        }
    }
}

/* Final vote, one work-item per (y, z) row: solid = surface OR (2 * inside > valid) over the
 * three axes (ties and voxels with no valid axis are outside). counts[0] += solid voxels,
 * counts[1] += voxels whose centre the vote puts inside. */
__kernel void voxao_fill_combine(int4 dims, __global uchar *occ, __global uint *counts) {
    int row = get_global_id(0);
    if (row >= dims.y * dims.z) return;
    size_t base = (size_t)row * (size_t)dims.x;
    uint set = 0u, inside = 0u;
    for (int x = 0; x < dims.x; ++x) {
        uint o = occ[base + x];
        uint valid = ((o >> 1) & 1u) + ((o >> 3) & 1u) + ((o >> 5) & 1u);
        uint ins = ((o >> 2) & 1u) + ((o >> 4) & 1u) + ((o >> 6) & 1u);
        uint in_vote = (2u * ins > valid) ? 1u : 0u;
        uint solid = (o & 1u) | in_vote;
        occ[base + x] = (uchar)solid;
        set += solid;
        inside += in_vote;
    }
    if (set) atomic_add(&counts[0], set);
    if (inside) atomic_add(&counts[1], inside);
}

/* ------------------------------------------------------------------------------------------
 * Read a whole volume back through common.h's accessors (built once per VOXAO_STORAGE): the
 * proof that image3d, image2d_array and buffer storage hold the same voxels. */
__kernel void voxao_copy_u8(VOXAO_U8_VOLUME vol, int4 dims, __global uchar *out) {
    int4 v = (int4)(get_global_id(0), get_global_id(1), get_global_id(2), 0);
    if (!voxao_inside(v, dims)) return;
    out[voxao_linear(v, dims)] = (uchar)voxao_read_u8(vol, v, dims);
}

__kernel void voxao_copy_h4(VOXAO_H4_VOLUME vol, int4 dims, __global float4 *out) {
    int4 v = (int4)(get_global_id(0), get_global_id(1), get_global_id(2), 0);
    if (!voxao_inside(v, dims)) return;
    out[voxao_linear(v, dims)] = voxao_read_h4(vol, v, dims);
}
