/* voxao_cl BVH traversal: closest hit and any hit against the layout of voxao_cl/bvh.py.
 *
 * Portable OpenCL C 1.2, no extensions. Include after nothing in particular; kernels pass
 *   __global const float4 *nodes  : 4 float4 per inner node, (min, TAG(ref)) and
 *                                   (max, TAG(count)) of the left then the right child;
 *                                   count > 0 leaf [ref, ref+count) of triangles,
 *                                   count == 0 inner node ref, count < 0 empty.
 *   __global const float4 *tris   : 3 float4 per triangle (v0, v1, v2) in the BVH's local
 *                                   frame; v0.w = TAG(original face index), v1.w = the
 *                                   radius about the centroid (v0 + v1 + v2) / 3 that holds
 *                                   the corners (bvh.py bounding_radii).
 * TAG(i) = as_float(i ^ VOXAO_INT_TAG) (decode: VOXAO_BVH_INT). Small integers stored raw with
 * as_float are denormal floats; the w lanes ride along in the float4 arithmetic of the box
 * and triangle tests, and on x86 every denormal operand costs a microcode assist (~100+
 * cycles). Tagged, they are normal floats near 1.0: PoCL any-hit went from ~0.35 to ~1.2
 * Mrays/s on the bunny from this alone.
 * Ray origins must be in the same local frame (world minus the BVH origin, in float64 on the
 * host). Directions need not be unit: t is in units of the direction's length.
 *
 * Ray/triangle: the watertight test of Woop, Benthin & Wald (JCGT 2013): shear and scale so
 * the ray is the +z axis, then exact 2D edge functions; a shared edge gives the same edge
 * function with opposite sign in its two triangles, so no ray passes between them. Without
 * fp64 (an extension) there is no double-precision fallback for edge functions that are
 * exactly zero; such rays hit both triangles (no crack), which is all watertightness needs.
 * Contraction to FMA is switched off inside the test: it would break that antisymmetry.
 *
 * Boxes: slab test with the conservative far bound of Ize 2013 (tfar *= 1 + 2 gamma(3)) so
 * float rounding never culls a box the watertight triangle test would hit.
 */
#ifndef VOXAO_BVH_H
#define VOXAO_BVH_H

#include "inline_math.h"

/* Fixed private stack of VOXAO_BVH_STACK_SIZE (voxao_cl/constants.py); the builder guarantees
 * the tree fits. */

/* Integers in the w lanes are tagged (see above; VOXAO_INT_TAG is voxao_cl/constants.py's
 * INT_TAG, which voxao_cl/bvh.py applies). */
#define VOXAO_BVH_INT(f) (as_int(f) ^ VOXAO_INT_TAG)

#define VOXAO_BVH_BOX_SLACK 1.00000036f /* 1 + 2 gamma(3), gamma(n) = n eps / (1 - n eps) */

typedef struct {
    float3 org;
    float3 dir;
    float3 inv;     /* 1 / dir with zero components replaced by a tiny signed value */
    float sx, sy, sz;
    int kx, ky, kz;
} voxao_ray;

VOXAO_INLINE float voxao_comp(float3 v, int k) {
    return k == 0 ? v.x : (k == 1 ? v.y : v.z);
}

/* The shear of the watertight triangle test only (voxao_tri_hit), without the box test's
 * reciprocal direction (inv is left 0): the rays of voxao_bvh_any_rays meet no box. */
VOXAO_INLINE voxao_ray voxao_make_shear(float3 org, float3 dir) {
    voxao_ray r;
    r.org = org;
    r.dir = dir;
    r.inv = (float3)(0.0f);
    const float3 a = voxao_abs3(dir);
    const int kz = (a.x > a.y) ? ((a.x > a.z) ? 0 : 2) : ((a.y > a.z) ? 1 : 2);
    int kx = kz + 1; if (kx == 3) kx = 0;
    int ky = kx + 1; if (ky == 3) ky = 0;
    const float dz = voxao_comp(dir, kz);
    if (dz < 0.0f) { const int tmp = kx; kx = ky; ky = tmp; }
    r.kx = kx; r.ky = ky; r.kz = kz;
    r.sx = voxao_comp(dir, kx) / dz;
    r.sy = voxao_comp(dir, ky) / dz;
    r.sz = 1.0f / dz;
    return r;
}

VOXAO_INLINE voxao_ray voxao_make_ray(float3 org, float3 dir) {
    voxao_ray r = voxao_make_shear(org, dir);
    float3 d = dir;
    const float tiny = 1e-30f;
    d.x = voxao_absf(d.x) < tiny ? voxao_copysignf(tiny, d.x) : d.x;
    d.y = voxao_absf(d.y) < tiny ? voxao_copysignf(tiny, d.y) : d.y;
    d.z = voxao_absf(d.z) < tiny ? voxao_copysignf(tiny, d.z) : d.z;
    r.inv = (float3)(1.0f) / d;
    return r;
}

/* Does the ray meet box [bmin, bmax] within [tmin, tmax]? Writes the entry distance.
 * Plain comparisons instead of fmin/fmax: PoCL does not inline those (a call per box);
 * no NaN can arise here (inv is finite, empty boxes are skipped by count < 0). */
VOXAO_INLINE int voxao_box_hit(const voxao_ray *r, float3 bmin, float3 bmax, float tmin, float tmax,
                         float *t_enter) {
    float3 t0 = (bmin - r->org) * r->inv;
    float3 t1 = (bmax - r->org) * r->inv;
    float3 tn = t0 < t1 ? t0 : t1;
    float3 tf = t0 < t1 ? t1 : t0;
    float a = tn.x > tn.y ? tn.x : tn.y;
    float b = tn.z > tmin ? tn.z : tmin;
    float tnear = a > b ? a : b;
    float c = tf.x < tf.y ? tf.x : tf.y;
    float tfar = (c < tf.z ? c : tf.z) * VOXAO_BVH_BOX_SLACK;
    tfar = tfar < tmax ? tfar : tmax;
    *t_enter = tnear;
    return tnear <= tfar;
}

/* Watertight ray/triangle test. On a hit with tmin < t < *t_best, updates *t_best and the
 * barycentrics (u of v1, v of v2) and returns 1. */
VOXAO_INLINE int voxao_tri_hit(const voxao_ray *r, float4 v0, float4 v1, float4 v2,
                         float tmin, float *t_best, float *bu, float *bv) {
#pragma OPENCL FP_CONTRACT OFF
    float3 A = v0.xyz - r->org;
    float3 B = v1.xyz - r->org;
    float3 C = v2.xyz - r->org;
    float Akz = voxao_comp(A, r->kz), Bkz = voxao_comp(B, r->kz), Ckz = voxao_comp(C, r->kz);
    float Ax = voxao_comp(A, r->kx) - r->sx * Akz;
    float Ay = voxao_comp(A, r->ky) - r->sy * Akz;
    float Bx = voxao_comp(B, r->kx) - r->sx * Bkz;
    float By = voxao_comp(B, r->ky) - r->sy * Bkz;
    float Cx = voxao_comp(C, r->kx) - r->sx * Ckz;
    float Cy = voxao_comp(C, r->ky) - r->sy * Ckz;
    float U = Cx * By - Cy * Bx;
    float V = Ax * Cy - Ay * Cx;
    float W = Bx * Ay - By * Ax;
    if ((U < 0.0f || V < 0.0f || W < 0.0f) && (U > 0.0f || V > 0.0f || W > 0.0f)) return 0;
    float det = U + V + W;
    if (det == 0.0f) return 0;
    float Az = r->sz * Akz, Bz = r->sz * Bkz, Cz = r->sz * Ckz;
    float T = U * Az + V * Bz + W * Cz;
    /* tmin < T / det < t_best, without dividing (det may be negative) */
    if (det > 0.0f) {
        if (T <= tmin * det || T >= *t_best * det) return 0;
    } else {
        if (T >= tmin * det || T <= *t_best * det) return 0;
    }
    float inv_det = 1.0f / det;
    float t = T * inv_det;
    if (!(t > tmin && t < *t_best)) return 0;  /* rounding of the division */
    *t_best = t;
    *bu = V * inv_det;
    *bv = W * inv_det;
    return 1;
}

/* The two children of inner node `node`: for each, its first reference (child node or
 * triangle slot), its triangle count (0: an inner node, -1: no child) and whether the ray
 * meets its box within (tmin, tmax), at entry distance tl / tr. */
typedef struct {
    int lref, lcnt, rref, rcnt, hl, hr;
    float tl, tr;
} voxao_children;

VOXAO_INLINE voxao_children voxao_bvh_children(__global const float4 *nodes, int node,
                                         const voxao_ray *r, float tmin, float tmax) {
    voxao_children c;
    c.tl = c.tr = INFINITY;
    const float4 l0 = nodes[4 * node + 0], l1 = nodes[4 * node + 1];
    const float4 r0 = nodes[4 * node + 2], r1 = nodes[4 * node + 3];
    c.lref = VOXAO_BVH_INT(l0.w);
    c.lcnt = VOXAO_BVH_INT(l1.w);
    c.rref = VOXAO_BVH_INT(r0.w);
    c.rcnt = VOXAO_BVH_INT(r1.w);
    c.hl = c.lcnt >= 0 && voxao_box_hit(r, l0.xyz, l1.xyz, tmin, tmax, &c.tl);
    c.hr = c.rcnt >= 0 && voxao_box_hit(r, r0.xyz, r1.xyz, tmin, tmax, &c.tr);
    return c;
}

/* Closest hit among the leaf's triangle slots [first, first + count): lowers *t and the
 * barycentrics on each nearer hit; returns the last slot hit, else `hit`. */
VOXAO_INLINE int voxao_leaf_closest(__global const float4 *tris, const voxao_ray *r, int first,
                              int count, float tmin, float *t, float *bu, float *bv, int hit) {
    for (int k = first; k < first + count; ++k)
        if (voxao_tri_hit(r, tris[3 * k], tris[3 * k + 1], tris[3 * k + 2], tmin, t, bu, bv))
            hit = k;
    return hit;
}

/* Does the ray meet any of the leaf's triangles within (tmin, tmax)? */
VOXAO_INLINE int voxao_leaf_any(__global const float4 *tris, const voxao_ray *r, int first,
                          int count, float tmin, float tmax) {
    float bu, bv;
    for (int k = first; k < first + count; ++k) {
        float tt = tmax;
        if (voxao_tri_hit(r, tris[3 * k], tris[3 * k + 1], tris[3 * k + 2], tmin, &tt, &bu, &bv))
            return 1;
    }
    return 0;
}

/* Closest hit with tmin < t < *t_inout below inner node root (0: the whole tree; or
 * voxao_bvh_start_node of a box holding the ray's segment). Returns the STORED triangle slot
 * (or -1; see voxao_bvh_closest for the original face index) and on a hit lowers *t_inout to
 * the hit distance; bary (may be 0) receives (u, v), the weights of v1 and v2 (v0's is
 * 1 - u - v). */
inline int voxao_bvh_closest_from(__global const float4 *nodes, __global const float4 *tris,
                                  int root, float3 org, float3 dir, float tmin,
                                  float *t_inout, float2 *bary) {
    voxao_ray r = voxao_make_ray(org, dir);
    int stack[VOXAO_BVH_STACK_SIZE];
    float stack_t[VOXAO_BVH_STACK_SIZE];
    int sp = 0;
    int node = root;
    float t = *t_inout;
    int hit = -1;
    float bu = 0.0f, bv = 0.0f;
    for (;;) {
        voxao_children c = voxao_bvh_children(nodes, node, &r, tmin, t);
        if (c.hl && c.lcnt > 0) {
            hit = voxao_leaf_closest(tris, &r, c.lref, c.lcnt, tmin, &t, &bu, &bv, hit);
            c.hl = 0;
        }
        if (c.hr && c.rcnt > 0 && c.tr <= t) {
            hit = voxao_leaf_closest(tris, &r, c.rref, c.rcnt, tmin, &t, &bu, &bv, hit);
            c.hr = 0;
        }
        /* inner children still worth visiting (t may have shrunk on a leaf) */
        int gl = c.hl && c.lcnt == 0 && c.tl <= t;
        int gr = c.hr && c.rcnt == 0 && c.tr <= t;
        if (gl && gr) {
            int left_first = c.tl <= c.tr;
            stack[sp] = left_first ? c.rref : c.lref;
            stack_t[sp] = left_first ? c.tr : c.tl;
            ++sp;
            node = left_first ? c.lref : c.rref;
        } else if (gl) {
            node = c.lref;
        } else if (gr) {
            node = c.rref;
        } else {
            node = -1;
            while (sp > 0) {
                --sp;
                if (stack_t[sp] <= t) { node = stack[sp]; break; }
            }
            if (node < 0) break;
        }
    }
    if (hit >= 0) {
        *t_inout = t;
        if (bary) *bary = (float2)(bu, bv);
    }
    return hit;
}

/* As voxao_bvh_closest_from over the whole tree. */
inline int voxao_bvh_closest_slot(__global const float4 *nodes, __global const float4 *tris,
                                  float3 org, float3 dir, float tmin, float *t_inout,
                                  float2 *bary) {
    return voxao_bvh_closest_from(nodes, tris, 0, org, dir, tmin, t_inout, bary);
}

/* Original face index of a stored triangle slot. */
inline int voxao_bvh_face(__global const float4 *tris, int slot) {
    return VOXAO_BVH_INT(tris[3 * slot].w);
}

/* Unit geometric normal (v1 - v0) x (v2 - v0) of a stored triangle slot. */
inline float3 voxao_bvh_normal(__global const float4 *tris, int slot) {
    float3 v0 = tris[3 * slot].xyz;
    return normalize(cross(tris[3 * slot + 1].xyz - v0, tris[3 * slot + 2].xyz - v0));
}

/* As voxao_bvh_closest_slot, returning the original face index (or -1). */
inline int voxao_bvh_closest(__global const float4 *nodes, __global const float4 *tris,
                             float3 org, float3 dir, float tmin, float *t_inout,
                             float2 *bary) {
    int slot = voxao_bvh_closest_slot(nodes, tris, org, dir, tmin, t_inout, bary);
    return slot >= 0 ? voxao_bvh_face(tris, slot) : -1;
}

/* Do the closed boxes [alo, ahi] and [blo, bhi] overlap? */
VOXAO_INLINE int voxao_boxes_meet(float3 alo, float3 ahi, float3 blo, float3 bhi) {
    return alo.x <= bhi.x && alo.y <= bhi.y && alo.z <= bhi.z &&
           ahi.x >= blo.x && ahi.y >= blo.y && ahi.z >= blo.z;
}

/* The deepest inner node below which lies every triangle that a segment inside the box
 * [qlo, qhi] can meet: descend while the box overlaps the bounds of one child only (the
 * other child's triangles lie inside its own bounds, so outside the box). Many short rays
 * from one point then share one descent: the near rays of a receiver spent about 90% of
 * their time getting from the root to the receiver's own leaves (bunny: 613 ms for rays of
 * 4 voxels, 549 ms for rays of a quarter voxel). From inner node root down (the root of
 * one of several trees in one pair of buffers: cl/hybrid.cl's clustered levels). */
inline int voxao_bvh_start_node_from(__global const float4 *nodes, int root, float3 qlo,
                                     float3 qhi) {
    int node = root;
    for (int depth = 0; depth < VOXAO_BVH_STACK_SIZE; ++depth) { /* deeper than any path */
        const float4 l0 = nodes[4 * node + 0], l1 = nodes[4 * node + 1];
        const float4 r0 = nodes[4 * node + 2], r1 = nodes[4 * node + 3];
        const int lcnt = VOXAO_BVH_INT(l1.w), rcnt = VOXAO_BVH_INT(r1.w);
        const int hl = lcnt >= 0 && voxao_boxes_meet(qlo, qhi, l0.xyz, l1.xyz);
        const int hr = rcnt >= 0 && voxao_boxes_meet(qlo, qhi, r0.xyz, r1.xyz);
        if (hl && !hr && lcnt == 0) node = VOXAO_BVH_INT(l0.w);
        else if (hr && !hl && rcnt == 0) node = VOXAO_BVH_INT(r0.w);
        else break;
    }
    return node;
}

/* voxao_bvh_start_node_from the tree's root, node 0. */
inline int voxao_bvh_start_node(__global const float4 *nodes, float3 qlo, float3 qhi) {
    return voxao_bvh_start_node_from(nodes, 0, qlo, qhi);
}

/* Any hit with tmin < t < tmax below inner node root (0: the whole tree; or
 * voxao_bvh_start_node of a box holding the ray's segment): 1 or 0, leaving at the first
 * hit found. */
inline int voxao_bvh_any_from(__global const float4 *nodes, __global const float4 *tris,
                              int root, float3 org, float3 dir, float tmin, float tmax) {
    voxao_ray r = voxao_make_ray(org, dir);
    int stack[VOXAO_BVH_STACK_SIZE];
    int sp = 0;
    int node = root;
    for (;;) {
        voxao_children c = voxao_bvh_children(nodes, node, &r, tmin, tmax);
        if (c.hl && c.lcnt > 0) {
            if (voxao_leaf_any(tris, &r, c.lref, c.lcnt, tmin, tmax)) return 1;
            c.hl = 0;
        }
        if (c.hr && c.rcnt > 0) {
            if (voxao_leaf_any(tris, &r, c.rref, c.rcnt, tmin, tmax)) return 1;
            c.hr = 0;
        }
        if (c.hl && c.hr) {
            int left_first = c.tl <= c.tr;
            stack[sp++] = left_first ? c.rref : c.lref;
            node = left_first ? c.lref : c.rref;
        } else if (c.hl) {
            node = c.lref;
        } else if (c.hr) {
            node = c.rref;
        } else {
            if (sp == 0) break;
            node = stack[--sp];
        }
    }
    return 0;
}

/* Can a ray from org of elevation (dot(dir, up) / |dir|) at least min_elevation and length
 * below reach meet anything in a region whose highest point is `top` above org along up (at
 * least -below) and whose nearest point is sqrt(dist2) from org? The ray's points at distance
 * d from org lie min_elevation d or more above it. Margins of 0.1% cover the rounding. The
 * distance comes squared: the node test runs for every child the traversal meets, and needs
 * no square root then. */
VOXAO_INLINE int voxao_rays_reach(float top, float dist2, float below, float reach,
                            float min_elevation) {
    const float rise = 0.999f * min_elevation;
    return top >= -below && dist2 < reach * reach &&
           (top + below) * (top + below) >= rise * rise * dist2;
}

/* Can a ray of voxao_rays_reach's (from org, up, below, reach, min_elevation) meet anything
 * in the box [b0.xyz, b1.xyz]? Its corner highest along up, and its nearest point. */
VOXAO_INLINE int voxao_box_reachable(float4 b0, float4 b1, float3 org, float3 up,
                                     float below, float reach, float min_elevation,
                                     float inner2) {
    const float3 corner = (float3)(up.x >= 0.0f ? b1.x : b0.x, up.y >= 0.0f ? b1.y : b0.y,
                                   up.z >= 0.0f ? b1.z : b0.z);
    float3 gap = b0.xyz - org;
    const float3 over = org - b1.xyz;
    /* the box's farthest corner: wholly within sqrt(inner2) of org, no ray segment that
     * starts there meets it */
    const float3 far = fmax(fabs(gap), fabs(over));
    gap = over > gap ? over : gap;
    gap = gap > 0.0f ? gap : (float3)(0.0f);
    return voxao_rays_reach(voxao_dot(corner - org, up), voxao_dot(gap, gap), below, reach,
                            min_elevation) && voxao_dot(far, far) >= inner2;
}

/* The next leaf below the nodes on the stack (stack[0, *sp)) that a ray of voxao_rays_reach's
 * may meet: its first triangle slot and count, 1; 0 when none is left. Inner children that
 * may be met are pushed; of two leaf children the second waits on the stack (as
 * -1 - (2 node + side)), so leaves come in the order a loop over each node's children meets
 * them. The near rays' one traversal and the near grid's walk the tree through it. */
VOXAO_INLINE int voxao_next_leaf(__global const float4 *nodes, int *stack, int *sp, float3 org,
                                 float3 up, float below, float reach, float min_elevation,
                                 float inner2, int *first, int *count) {
    while (*sp > 0) {
        const int entry = stack[--*sp];
        if (entry < 0) { /* a leaf put off: its node's child */
            const int slot = -1 - entry;
            *first = VOXAO_BVH_INT(nodes[2 * slot].w);
            *count = VOXAO_BVH_INT(nodes[2 * slot + 1].w);
            return 1;
        }
        int found = 0;
        for (int side = 0; side < 2; ++side) {
            const float4 b0 = nodes[4 * entry + 2 * side], b1 = nodes[4 * entry + 2 * side + 1];
            const int cnt = VOXAO_BVH_INT(b1.w), ref = VOXAO_BVH_INT(b0.w);
            if (cnt < 0 || !voxao_box_reachable(b0, b1, org, up, below, reach, min_elevation,
                                                inner2))
                continue;
            if (cnt == 0) {
                stack[(*sp)++] = ref;
            } else if (!found) {
                *first = ref;
                *count = cnt;
                found = 1;
            } else {
                stack[(*sp)++] = -1 - (2 * entry + side);
            }
        }
        if (found) return 1;
    }
    return 0;
}

/* May a ray of voxao_rays_reach's meet triangle (v0, v1, v2), its bounding sphere centred at
 * its centroid with radius v1.w? Writes its highest corner's height above org along up,
 * its centroid less org and that one's length. */
VOXAO_INLINE int voxao_tri_reachable(float4 v0, float4 v1, float4 v2, float3 org, float3 up,
                                     float below, float reach, float min_elevation,
                                     float *h_max, float3 *oc, float *oc_len) {
    *h_max = voxao_maxf(voxao_maxf(voxao_dot(v0.xyz - org, up), voxao_dot(v1.xyz - org, up)),
                        voxao_dot(v2.xyz - org, up));
    *oc = (v0.xyz + v1.xyz + v2.xyz) * (1.0f / 3.0f) - org;
    *oc_len = voxao_length(*oc);
    const float dist = voxao_maxf(*oc_len - v1.w, 0.0f);
    return voxao_rays_reach(*h_max, dist * dist, below, reach, min_elevation);
}

/* May the ray of unit direction (dx, dy, dz) and elevation `elevation` meet a triangle whose
 * bounding sphere is centred oc from the origin (oc2 = |oc|^2; rad2_pad its squared radius,
 * padded), and which no ray steeper than `steepest` can reach? Its line must pass within the
 * sphere. */
VOXAO_INLINE int voxao_ray_may_meet(float3 oc, float oc2, float rad2_pad, float steepest,
                                    float dx, float dy, float dz, float elevation) {
    const float along = oc.x * dx + oc.y * dy + oc.z * dz;
    return !(elevation > steepest) && !(oc2 - along * along > rad2_pad);
}

/* Which of n_rays rays from one origin meet a triangle with 0 < t < tmax (bit j of the result
 * for ray j, n_rays <= 64): one traversal of the tree below root for all of them, where
 * voxao_bvh_any_from would descend once per ray. Ray j's direction is (dir_x[j], dir_y[j],
 * dir_z[j]), each in the closed half-space dot(dir, up) >= 0 (a hemisphere of rays around
 * `up`, unit); elevation[j] is dot(dir_j, up) / |dir_j|; reach bounds every ray's segment
 * (tmax |dir| plus rounding). Ray j's voxao_make_shear is made when it first meets a
 * triangle's tests, as most rays never do (near rays 0.94x on the nine benchmark scenes,
 * the fandisk 0.60x, the teapot 0.88x, against making all of them first; the same hits).
 *
 * Why: from a receiver on the surface most short rays meet nothing (67-99% of the hybrid's
 * receivers on the nine benchmark scenes have no near hit at all), and whether anything can
 * be hit is decided per node and per triangle rather than per ray: a node or triangle is
 * passed over, for every ray at once, when no ray can reach it (voxao_rays_reach): farther
 * than reach, wholly below the plane at height -below (every point of a ray has height >= 0,
 * so with `below` far above the rounding of the coordinates the watertight test rejects such
 * a triangle), or lower than the shallowest ray rises over its distance. A triangle left is
 * tested against each ray not yet hit that is shallow enough for it, in the same voxao_tri_hit
 * as voxao_bvh_any_from, so the hits are the same, ray for ray. */
inline ulong voxao_bvh_any_rays(__global const float4 *nodes, __global const float4 *tris,
                                int root, float3 org, float3 up, float below, float reach,
                                const float *dir_x, const float *dir_y, const float *dir_z,
                                const float *elevation, int n_rays, float tmax) {
    const ulong all_rays = n_rays >= 64 ? ~0ul : ((1ul << n_rays) - 1ul);
    float min_elevation = 1.0f;
    for (int j = 0; j < n_rays; ++j) min_elevation = voxao_minf(min_elevation, elevation[j]);
    min_elevation = voxao_maxf(min_elevation, 0.0f);
    ulong hit = 0ul, sheared = 0ul;
    /* the shears of the rays tested so far (bits of sheared): the three factors and the
     * axes kx | ky << 2 | kz << 4 (a byte, not a voxao_ray each: PoCL's launches with large
     * work-groups ran out of stack with an array of 64 rays written here) */
    float shear_x[64], shear_y[64], shear_z[64];
    uchar shear_k[64];
    int stack[VOXAO_BVH_STACK_SIZE];
    int sp = 0, first, count;
    stack[sp++] = root;
    while (hit != all_rays && voxao_next_leaf(nodes, stack, &sp, org, up, below, reach,
                                              min_elevation, 0.0f, &first, &count)) {
        for (int k = first; k < first + count && hit != all_rays; ++k) {
            const float4 v0 = tris[3 * k], v1 = tris[3 * k + 1], v2 = tris[3 * k + 2];
            /* the nearest point: no nearer than the centroid less the bounding radius
             * (stored in v1.w: the root of the farthest corner was a tenth of the rays'
             * time) */
            float h_max, oc_len;
            float3 oc;
            if (!voxao_tri_reachable(v0, v1, v2, org, up, below, reach, min_elevation,
                                     &h_max, &oc, &oc_len))
                continue;
            const float dist = voxao_maxf(oc_len - v1.w, 0.0f);
            /* the steepest ray that can meet it */
            const float steepest = dist > 0.0f ? (h_max + below) / (0.999f * dist)
                                               : INFINITY;
            const float rad2 = v1.w * v1.w;
            const float oc2 = voxao_dot(oc, oc), rad2_pad = 1.001f * rad2 + 1e-5f * oc2;
            /* the rays still open that are shallow enough for it and whose line passes
             * within its bounding sphere (slack for the cancellation in oc2 - along^2
             * and for |dir| = 1 only to rounding): a mask made in loops of plain
             * arithmetic over the rays' coordinates, which the compiler vectorises
             * (near rays 0.78-1.03x against testing ray by ray, same hits), in two
             * 32-bit halves (the second is empty for 32 rays): twice the lanes of a
             * 64-bit mask's shifts */
            uint open_lo = 0u, open_hi = 0u;
            for (int j = 0; j < min(n_rays, 32); ++j)
                open_lo |= (uint)voxao_ray_may_meet(oc, oc2, rad2_pad, steepest, dir_x[j],
                                                    dir_y[j], dir_z[j], elevation[j]) << j;
            for (int j = 32; j < n_rays; ++j)
                open_hi |= (uint)voxao_ray_may_meet(oc, oc2, rad2_pad, steepest, dir_x[j],
                                                    dir_y[j], dir_z[j], elevation[j])
                           << (j - 32);
            ulong open = ((ulong)open_hi << 32 | (ulong)open_lo) & ~hit;
            while (open) { /* the open rays, lowest first: no step over the closed ones */
                const ulong lowest = open & (~open + 1ul);
                const int j = (int)popcount(lowest - 1ul);
                open ^= lowest;
                voxao_ray ray;
                if (!(sheared & lowest)) { /* a ray's shear when it first meets a triangle */
                    ray = voxao_make_shear(org, (float3)(dir_x[j], dir_y[j], dir_z[j]));
                    shear_x[j] = ray.sx;
                    shear_y[j] = ray.sy;
                    shear_z[j] = ray.sz;
                    shear_k[j] = (uchar)(ray.kx | ray.ky << 2 | ray.kz << 4);
                    sheared |= lowest;
                } else {
                    ray.org = org;
                    ray.dir = (float3)(dir_x[j], dir_y[j], dir_z[j]);
                    ray.inv = (float3)(0.0f);
                    ray.sx = shear_x[j];
                    ray.sy = shear_y[j];
                    ray.sz = shear_z[j];
                    ray.kx = shear_k[j] & 3;
                    ray.ky = (shear_k[j] >> 2) & 3;
                    ray.kz = shear_k[j] >> 4;
                }
                float tt = tmax, bu, bv;
                if (voxao_tri_hit(&ray, v0, v1, v2, 0.0f, &tt, &bu, &bv))
                    hit |= 1ul << j;
            }
        }
    }
    return hit;
}

/* atan2(y, x) to within 0.0039 rad (the culling below pads for it): the octant, then
 * atan(q) ~ q (pi/4 + 0.273 (1 - q)) on [0, 1]. Why not atan2: the library's is a call per
 * triangle on PoCL, and a bound needs no correctly rounded angle. */
#define VOXAO_BVH_PI 3.14159265f
#define VOXAO_BVH_2PI 6.28318531f
VOXAO_INLINE float voxao_atan2_rough(float y, float x) {
    const float ax = voxao_absf(x), ay = voxao_absf(y);
    const float big = voxao_maxf(ax, ay), small = voxao_minf(ax, ay);
    const float q = big > 0.0f ? small / big : 0.0f;
    float a = q * (0.78539816f + 0.273f * (1.0f - q));
    a = ay > ax ? 1.57079633f - a : a;
    a = x < 0.0f ? VOXAO_BVH_PI - a : a;
    return y < 0.0f ? -a : a;
}

/* The rows [r_lo, r_hi] and columns [c_lo, c_hi] (may wrap: c_lo < 0 or c_hi >= cols) of
 * voxao_bvh_cells' grid that directions into triangle (A, B, C) can lie in; r_lo > r_hi for
 * none. at, ab, an: the corners' coordinates along tx, bx and up (one float3 per axis over
 * A, B, C); eu: the up components of A x B, B x C, C x A (the projected edges' 2D crosses).
 *
 * Rows from the elevation range over the triangle: the lowest at a corner (the directions
 * of elevation >= e > 0 are a convex cone, so a convex set's least elevation is at a
 * corner), the highest on an edge (a corner, or where f(t) = (a + t b) / |P + t v| peaks:
 * f'(t) = 0 is linear in t) unless the triangle projects over the pole (then row 0 and every
 * column). Columns from the corners' azimuths (a triangle that does not hold the pole spans
 * less than pi of azimuth, between two corners). Why exact bounds, not the bounding
 * sphere's cone: on the bunny the cone held 2.7x the directions (emulated over 150
 * receivers: 801 directions tested per receiver against 298, of which 4.5 hit). */
VOXAO_INLINE void voxao_tri_cells(float3 at, float3 ab, float3 an, float3 eu, int rows,
                                  int cols, float phi0, float inv_step, int *r_lo, int *r_hi,
                                  int *c_lo, int *c_hi) {
    *r_lo = 0;
    *r_hi = rows - 1;
    *c_lo = 0;
    *c_hi = cols - 1;
    const float3 len2 = at * at + ab * ab + an * an;
    if (any(len2 < 1e-30f)) return; /* org on a corner: anywhere */
    const float3 inv_len2 = 1.0f / len2;
    /* sin^2 of the corners' elevations (0 below the horizon) */
    const float3 sin2 = select((float3)(0.0f), an * an * inv_len2, an > 0.0f);
    if (all(an > 0.0f)) { /* rho^2 = 1 - sin^2: the lowest corner's */
        const float rho2_max = 1.0f - voxao_minf(voxao_minf(sin2.x, sin2.y), sin2.z);
        *r_hi = voxao_floori((rho2_max + 1e-4f) * (float)rows);
        *r_hi = *r_hi >= rows ? rows - 1 : *r_hi;
    }
    /* over the pole, or within rounding of it (an edge's cross near 0: the pole on the
     * edge's line, a corner right above org), where the corners' azimuths bound nothing:
     * compared with 0 alone, a vertex of a sphere right above a receiver on a sphere inside
     * it had its triangles' columns cut short, and 1/256 of the sky showed through them */
    const float pole_tol = 1e-4f * voxao_maxf(voxao_maxf(len2.x, len2.y), len2.z);
    if (all(eu >= -pole_tol) || all(eu <= pole_tol)) return;
    /* each edge P -> Q (v = Q - P): f(t)^2 peaks at t = (a d - b g) / (b d - a e), with
     * a = P.up, b = v.up, g = |P|^2, d = P.v, e = |v|^2 */
    const float3 pq = at * at.yzx + ab * ab.yzx + an * an.yzx;
    const float3 b = an.yzx - an, d = pq - len2, e = len2 + len2.yzx - 2.0f * pq;
    const float3 t = (an * d - b * len2) / (b * d - an * e);
    const float3 s = an + t * b, l2 = len2 + t * (2.0f * d + t * e);
    const float3 sin2_edge = select((float3)(0.0f), s * s / l2,
                                    t > 0.0f && t < 1.0f && s > 0.0f && l2 > 0.0f);
    const float3 top = fmax(sin2, sin2_edge);
    const float rho2_min = 1.0f - voxao_maxf(voxao_maxf(top.x, top.y), top.z);
    *r_lo = voxao_floori((rho2_min - 1e-4f) * (float)rows);
    *r_lo = *r_lo < 0 ? 0 : *r_lo;
    /* the azimuths, relative to A's wrapped into (-pi, pi], padded for voxao_atan2_rough */
    const float phi_a = voxao_atan2_rough(ab.x, at.x);
    float d_b = voxao_atan2_rough(ab.y, at.y) - phi_a;
    float d_c = voxao_atan2_rough(ab.z, at.z) - phi_a;
    d_b += d_b > VOXAO_BVH_PI ? -VOXAO_BVH_2PI : (d_b < -VOXAO_BVH_PI ? VOXAO_BVH_2PI : 0.0f);
    d_c += d_c > VOXAO_BVH_PI ? -VOXAO_BVH_2PI : (d_c < -VOXAO_BVH_PI ? VOXAO_BVH_2PI : 0.0f);
    const float lo = phi_a + voxao_minf(0.0f, voxao_minf(d_b, d_c)) - 0.006f;
    const float hi = phi_a + voxao_maxf(0.0f, voxao_maxf(d_b, d_c)) + 0.006f;
    *c_lo = voxao_floori((lo - phi0) * inv_step);
    *c_hi = voxao_floori((hi - phi0) * inv_step);
    if (*c_hi - *c_lo >= cols - 1) {
        *c_lo = 0;
        *c_hi = cols - 1;
    }
}

/* 1: a grid whose rows come in eights (the default's 32: 8 rings of 4 rows) tests a
 * column's rows eight at a time in the lanes of a float8 (voxao_rows8_hits), each eight
 * that the triangle's rows meet; 0 tests them one by one, over the triangle's rows alone.
 * Why: PoCL does not vectorise that loop across its work-items, and the lanes cost less
 * than the branches (the near rays 0.92x at 8 rows, 0.79x at 16, on the bunny, the teapot
 * and homer). Not float16: returning one changes the ABI without AVX-512, and PoCL warns. */
#ifndef VOXAO_CELLS_ROWS8
#define VOXAO_CELLS_ROWS8 1
#endif

/* A x B, B x C, C x A of the corners A, B, C given per frame axis (at, ab, an: one float3
 * each, over A, B, C; .yzx is the next corner), axis by axis, with no multiply-adds: two
 * triangles that share an edge then get exactly opposite crosses for it (a contracted
 * product rounds one of the two products and not the other), so a direction along the
 * edge lies in the cone of one of them at least. */
VOXAO_INLINE void voxao_corner_crosses(float3 at, float3 ab, float3 an, float3 *et,
                                       float3 *eb, float3 *eu) {
#pragma OPENCL FP_CONTRACT OFF
    *et = ab * an.yzx - an * ab.yzx;
    *eb = an * at.yzx - at * an.yzx;
    *eu = at * ab.yzx - ab * at.yzx;
}

/* Bit r set for each of the eight directions (dir_t[r], dir_b[r], dir_u[r]) in the cone over
 * a triangle between tmin and tmax: its crosses et, eb, eu per frame axis, near_det =
 * |det| / tmax and far_det = |det| / tmin, as voxao_bvh_cells' row loop. */
VOXAO_INLINE uint voxao_rows8_hits(const float *dir_t, const float *dir_b,
                                   const float *dir_u, float3 et, float3 eb, float3 eu,
                                   float near_det, float far_det) {
    const float8 dt = vload8(0, dir_t), db = vload8(0, dir_b), du = vload8(0, dir_u);
    const float8 sx = dt * et.x + db * eb.x + du * eu.x;
    const float8 sy = dt * et.y + db * eb.y + du * eu.y;
    const float8 sz = dt * et.z + db * eb.z + du * eu.z;
    const float8 sum = sx + sy + sz;
    const int8 hit = (sx >= 0.0f) & (sy >= 0.0f) & (sz >= 0.0f) & (sum > near_det) &
                     (sum < far_det);
    const int8 w = hit & (int8)(1, 2, 4, 8, 16, 32, 64, 128);
    const int4 w4 = w.lo | w.hi;
    const int2 w2 = w4.lo | w4.hi;
    return (uint)(w2.x | w2.y);
}

/* The near field on a grid of directions (VOXAO_NEAR_GRID, cl/hybrid.cl): which of the
 * rows x cols directions from org meet a triangle with tmin < t < tmax, set as bit r of
 * mask[c] for the direction of row r and column c (rows <= 32; the bits already set stay,
 * and their directions are not tested again). Direction (r, c) is
 * dir_t[d] tx + dir_b[d] bx + dir_u[d] up, d = c rows + r, unit, its rho^2 = 1 - dir_u^2
 * in [r, r + 1) / rows and its azimuth in phi0 + step [c, c + 1): rows stratify rho^2 and
 * columns the azimuth, the direction bins' cells subdivided. One traversal below root,
 * culled per node and triangle as voxao_bvh_any_rays (its lowest direction: rho^2 < 1,
 * elevation >= min_elevation); each triangle left is rasterised into the cells its
 * elevation and azimuth ranges can reach (voxao_tri_cells), and their directions are tested
 * exactly: direction d lies in the cone over triangle (A, B, C) (corners less org) when
 * d.(A x B), d.(B x C) and d.(C x A) all have the sign of det = A.(B x C), and meets it
 * nearer than tmax when |det| < tmax |d.N|, N = (B - A) x (C - A) = the sum of the three
 * crosses. The crosses are taken in the frame (tx, bx, up), so a direction costs nine
 * multiply-adds of its three components, where a ray costs a watertight test.
 * cull_back: pass over the triangles turned away from org (det > 0: (tx, bx, up) is
 * right-handed, so det = (v0 - org) . N, N the winding's normal), whose cells
 * then cost nothing; voxao_cl/culling.py says when no ray's first hit is among them. */
inline void voxao_bvh_cells(__global const float4 *nodes, __global const float4 *tris,
                            int root, float3 org, float3 up, float3 tx, float3 bx,
                            float below, float reach, float min_elevation, int rows,
                            const float *dir_t, const float *dir_b, const float *dir_u,
                            int cols, float phi0, float step, float tmin, float tmax,
                            int cull_back, uint *mask) {
    const uint full_col = rows >= 32 ? ~0u : (1u << rows) - 1u;
    const float inv_step = 1.0f / step;
    int open_cols = 0;
    for (int c = 0; c < cols; ++c) open_cols += mask[c] != full_col;
    int stack[VOXAO_BVH_STACK_SIZE];
    int sp = 0, first, count;
    stack[sp++] = root;
    /* segments start at tmin: boxes and triangles wholly nearer are passed over (margins of
     * 0.1% for the rounding) */
    const float inner = 0.999f * tmin;
    while (open_cols > 0 && voxao_next_leaf(nodes, stack, &sp, org, up, below, reach,
                                            min_elevation, inner * inner, &first, &count)) {
        for (int k = first; k < first + count; ++k) {
            const float4 v0 = tris[3 * k], v1 = tris[3 * k + 1], v2 = tris[3 * k + 2];
            /* a back face, (v0 - org) . N > 0, before anything else is asked of it (the
             * frame's det below settles the faces within rounding of edge-on; this first:
             * 0.97x the frame on the bunny, homer and the demo) */
            if (cull_back && voxao_dot(v0.xyz - org, cross(v1.xyz - v0.xyz, v2.xyz - v0.xyz)) >
                                 0.0f)
                continue;
            float h_max, oc_len;
            float3 oc;
            if (!voxao_tri_reachable(v0, v1, v2, org, up, below, reach, min_elevation,
                                     &h_max, &oc, &oc_len) || oc_len + v1.w < inner)
                continue;
            /* the corners A, B, C (less org) in the frame (tx, bx, up): one float3 per axis,
             * over (A, B, C) */
            const float3 A = v0.xyz - org, B = v1.xyz - org, C = v2.xyz - org;
            const float3 at = (float3)(voxao_dot(A, tx), voxao_dot(B, tx), voxao_dot(C, tx));
            const float3 ab = (float3)(voxao_dot(A, bx), voxao_dot(B, bx), voxao_dot(C, bx));
            const float3 an = (float3)(voxao_dot(A, up), voxao_dot(B, up), voxao_dot(C, up));
            float3 et0, eb0, eu0;
            voxao_corner_crosses(at, ab, an, &et0, &eb0, &eu0);
            const float det = at.x * et0.y + ab.x * eb0.y + an.x * eu0.y; /* A . (B x C) */
            /* det 0: org in the triangle's plane, where no ray meets it */
            if (det == 0.0f || (cull_back && det > 0.0f)) continue;
            int r_lo, r_hi, c_lo, c_hi;
            voxao_tri_cells(at, ab, an, eu0, rows, cols, phi0, inv_step, &r_lo, &r_hi, &c_lo,
                            &c_hi);
            if (r_lo > r_hi) continue;
            /* the three dot products, as multiply-adds of the direction's (tx, bx, up)
             * components */
            const float side_sign = det > 0.0f ? 1.0f : -1.0f;
            const float3 et = side_sign * et0, eb = side_sign * eb0, eu = side_sign * eu0;
            const float near_det = voxao_absf(det) / tmax;
            /* ... and farther than tmin when |det| > tmin |d.N| (none nearer for tmin 0) */
            const float far_det = tmin > 0.0f ? voxao_absf(det) / tmin : INFINITY;
            /* the rows it may cover, as bits of a column's word */
            const uint row_bits = (r_hi >= 31 ? ~0u : (2u << r_hi) - 1u) & ~((1u << r_lo) - 1u);
            for (int cc = c_lo; cc <= c_hi; ++cc) {
                const int c = cc < 0 ? cc + cols : (cc >= cols ? cc - cols : cc);
                if ((mask[c] & row_bits) == row_bits) continue;
                uint bits = 0u;
#if VOXAO_CELLS_ROWS8
                if ((rows & 7) == 0) { /* eight rows at a time, those the triangle reaches */
                    for (int r8 = r_lo & ~7; r8 <= r_hi; r8 += 8) {
                        const int d = c * rows + r8;
                        bits |= voxao_rows8_hits(dir_t + d, dir_b + d, dir_u + d, et, eb, eu,
                                                 near_det, far_det) << r8;
                    }
                    bits &= row_bits;
                } else
#endif
                for (int r = r_lo; r <= r_hi; ++r) { /* its rows, branch-free */
                    const int d = c * rows + r;
                    const float3 s = dir_t[d] * et + dir_b[d] * eb + dir_u[d] * eu;
                    const float sum = s.x + s.y + s.z;
                    bits |= (uint)(s.x >= 0.0f && s.y >= 0.0f && s.z >= 0.0f &&
                                   sum > near_det && sum < far_det) << r;
                }
                mask[c] |= bits;
                if (mask[c] == full_col) --open_cols;
            }
        }
    }
}

/* Any hit with tmin < t < tmax in the whole tree. */
inline int voxao_bvh_any(__global const float4 *nodes, __global const float4 *tris,
                         float3 org, float3 dir, float tmin, float tmax) {
    return voxao_bvh_any_from(nodes, tris, 0, org, dir, tmin, tmax);
}

#endif /* VOXAO_BVH_H */
