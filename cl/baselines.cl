/* Screen-space AO baselines over the G-buffer: Crytek-style SSAO and GTAO.
 *
 * Both estimate the project's AO definition (DEVELOPERS.md)
 *     V(x) = 1 - (1/pi) * integral_{hemisphere(n)} occluded(x, w, R) cos(theta) dw
 * from what the screen holds, so they see only the visible layer (off-screen and hidden
 * occluders are missed; the depth buffer is taken as a height field).
 *
 * View space (set up by voxao_cl/baselines.py): x = camera right, y = camera up,
 * z = camera forward (depth > 0), eye at the origin, world units. With proj = (fx, fy, cx, cy)
 * (Camera.pixel_mapping) a point projects to the continuous pixel coordinate
 *     pinhole:       u = cx + fx x / z,   v = cy - fy y / z
 *     orthographic:  u = cx + fx x,       v = cy - fy y        (ortho != 0)
 * and lands in pixel (floor(u), floor(v)), row 0 at the top (voxao_cl/camera.py).
 * Inputs per pixel: pos (x, y, z, w) with w = 1 on foreground, 0 on background; nrm (x, y, z, 0)
 * the unit geometric normal facing the camera. Output: visibility in [0, 1], NaN on background.
 *
 * Compile-time constants (-D from the host; defaults keep the file compilable alone):
 *   SSAO_SAMPLES     N, sample points per pixel (Crytek SSAO).
 *   GTAO_SLICES      S, slice directions per pixel, spread over [0, pi) (GTAO).
 *   GTAO_STEPS       K, horizon-search steps per side of a slice (GTAO).
 *   GTAO_FALLOFF     fraction of R over which a sample's horizon weight falls linearly from 1
 *                    to 0, ending at distance R (XeGTAO: 0.615). 0 = hard cutoff at R.
 *   GTAO_MIN_PIXELS  first step at least this many pixels out (XeGTAO "too close" 1.3 px).
 *   NOISE_TILE       side of the tiled per-pixel noise (rotation / jitter), 4 -> 4x4 pixels.
 */
#include "common.h"

#ifndef SSAO_SAMPLES
#define SSAO_SAMPLES 16
#endif
#ifndef GTAO_SLICES
#define GTAO_SLICES 4
#endif
#ifndef GTAO_STEPS
#define GTAO_STEPS 8
#endif
#ifndef GTAO_FALLOFF
#define GTAO_FALLOFF 0.615f
#endif
#ifndef GTAO_MIN_PIXELS
#define GTAO_MIN_PIXELS 1.3f
#endif

#define BASELINE_PI 3.14159265358979323846f
#define BASELINE_HALF_PI 1.57079632679489661923f

inline int noise_index(int i, int j) {
    return (j % NOISE_TILE) * NOISE_TILE + (i % NOISE_TILE);
}

/* Pixel holding the continuous pixel coordinate (u, v); -1 off the screen. */
inline int pixel_at(float u, float v, int width, int height) {
    if (!(u >= 0.0f && v >= 0.0f && u < (float)width && v < (float)height)) return -1;
    return (int)v * width + (int)u;
}

/* Pixel of a view-space point; -1 when behind the eye (pinhole) or off the screen. */
inline int project_pixel(float3 p, int width, int height, float4 proj, int ortho) {
    if (!ortho && !(p.z > 0.0f)) return -1;
    const float w = ortho ? 1.0f : p.z;
    return pixel_at(proj.z + proj.x * p.x / w, proj.w - proj.y * p.y / w, width, height);
}

/* The eye ray through continuous pixel (u, v): origin and direction (not unit), view space. */
inline float3 pixel_ray(float u, float v, float4 proj, int ortho, float3 *origin) {
    const float3 xy = (float3)((u - proj.z) / proj.x, (proj.w - v) / proj.y, 0.0f);
    *origin = ortho ? xy : (float3)(0.0f);
    return ortho ? (float3)(0.0f, 0.0f, 1.0f) : xy + (float3)(0.0f, 0.0f, 1.0f);
}

/* The eye ray through view-space point q: origin and direction (not unit). */
inline float3 point_ray(float3 q, int ortho, float3 *origin) {
    *origin = ortho ? (float3)(q.x, q.y, 0.0f) : (float3)(0.0f);
    return ortho ? (float3)(0.0f, 0.0f, 1.0f) : q;
}

/* Side of a pixel in world units at depth z. */
inline float pixel_footprint(float z, float4 proj, int ortho) {
    return (ortho ? 1.0f : z) / proj.y;
}

/* The visible surface along the eye ray org + t dir (dir any length) inside a pixel whose
 * centre sees point q with normal nq: the ray's intersection with that tangent plane (exact
 * for planar surfaces, so nothing self-occludes from sampling at pixel centres). Falls back
 * to q itself where the ray grazes the plane (|cos| < PLANE_MIN_COS) or the intersection lies
 * more than PLANE_MAX_PIXELS pixel footprints from q: at a silhouette the tangent plane of a
 * face seen edge-on would otherwise invent surface far from anything in the pixel. */
#define PLANE_MIN_COS 0.1f
#define PLANE_MAX_PIXELS 1.5f
inline float3 surface_on_ray(float3 org, float3 dir, float3 q, float3 nq, float4 proj,
                             int ortho) {
    const float den = dot(dir, nq);
    const float t = dot(q - org, nq) / den;
    if (!(fabs(den) >= PLANE_MIN_COS * length(dir)) || !(t > 0.0f)) return q;
    const float3 s = org + t * dir;
    return distance(s, q) <= PLANE_MAX_PIXELS * pixel_footprint(q.z, proj, ortho) ? s : q;
}

/* The receiver of pixel (i, j): its view-space point p and unit normal n. False outside the
 * image, and on background, where the output is NaN. */
inline bool baseline_receiver(__global const float4 *pos, __global const float4 *nrm,
                              int i, int j, int width, int height, __global float *out,
                              int *idx, float3 *p, float3 *n) {
    if (i >= width || j >= height) return false;
    *idx = j * width + i;
    const float4 p4 = pos[*idx];
    if (p4.w == 0.0f) { out[*idx] = NAN; return false; }
    *p = p4.xyz;
    *n = normalize(nrm[*idx].xyz);
    return true;
}

/* ---------------------------------------------------------------------------------------
 * Crytek-style SSAO (Mittring 2007), normal-oriented hemisphere variant.
 *
 * kern[k].xyz: the k-th sample offset in a tangent frame (z along the normal), in units of
 * R; its direction is drawn cosine-weighted over the hemisphere and its length in [0.1, 1]
 * (denser near the centre), so the fraction of occluded samples estimates the cosine-weighted
 * integral above (with "ray blocked within R" replaced by "sample point behind the depth
 * surface"). noise[t]: the rotation angle about the normal for tile position t.
 * A sample counts as occluded when the visible surface on its eye ray (the tangent plane of
 * the pixel it projects to) lies in front of it by more than `bias` in depth, and within R
 * in depth of the receiver (the range check).
 * ------------------------------------------------------------------------------------- */
__kernel void voxao_ssao(__global const float4 *pos, __global const float4 *nrm,
                         const int width, const int height, const float4 proj, const int ortho,
                         const float radius, const float bias,
                         __global const float4 *kern, __global const float *noise,
                         __global float *out) {
    const int i = get_global_id(0), j = get_global_id(1);
    int idx;
    float3 p, n;
    if (!baseline_receiver(pos, nrm, i, j, width, height, out, &idx, &p, &n)) return;
    /* orthonormal basis around n, rotated by the tile's angle */
    float3 t0, b0;
    voxao_tangent_frame(n, &t0, &b0);
    const float ang = noise[noise_index(i, j)];
    const float c = cos(ang), s = sin(ang);
    const float3 t = c * t0 + s * b0;
    const float3 bt = -s * t0 + c * b0;
    int occluded = 0;
    for (int k = 0; k < SSAO_SAMPLES; ++k) {
        const float3 o = kern[k].xyz;
        const float3 q = p + radius * (o.x * t + o.y * bt + o.z * n);
        const int pix = project_pixel(q, width, height, proj, ortho);
        if (pix < 0) continue;                    /* off screen: no information */
        const float4 d = pos[pix];
        if (d.w == 0.0f) continue;                /* background: nothing there */
        float3 org;
        const float3 dir = point_ray(q, ortho, &org);
        const float z = surface_on_ray(org, dir, d.xyz, nrm[pix].xyz, proj, ortho).z;
        if (z < q.z - bias && fabs(p.z - z) < radius) ++occluded;
    }
    out[idx] = 1.0f - (float)occluded / (float)SSAO_SAMPLES;
}

/* ---------------------------------------------------------------------------------------
 * GTAO (Jimenez et al. 2016), structured as Intel's XeGTAO.
 *
 * v = normalize(-p) points from the pixel's point p to the eye. Slice k holds v and the unit
 * direction t = cos(phi) e1 + sin(phi) e2 normal to v, phi = (k + rotation) pi / S: uniform
 * in angle about v, as the outer integral wants (XeGTAO spaces phi evenly on the screen
 * instead, which over-weights some directions off the image centre and leaves a flat surface
 * a few per cent dark). The slice is a plane through the eye, so its screen trace is a
 * line through the pixel, in direction omega = d(pixel)/d(p + e t) (pixels, y down).
 * With angles in the slice measured from v (positive towards t):
 *   n_p = n - a (n . a), a = cross(t, v): the normal projected into the slice plane,
 *   gamma = signed angle of n_p from v;
 *   h1 = max horizon on the +omega side, h0 on the -omega side, from the steps' maximum
 *        cosines of (sample - p) with v (samples at exact points of the screen line, each
 *        the surface_on_ray of the pixel it falls in), each cosine blended towards the empty
 *        horizon cos(gamma -+ pi/2) by its distance falloff, then clamped to gamma +- pi/2;
 *   visible arc, cosine weighted (the GTAO inner integral, exact):
 *        |n_p| * sum_{h in {h0, h1}} (cos gamma + 2 h sin gamma - cos(2 h - gamma)) / 4.
 * V = mean over slices (the outer integral). Per tile position t: rotation[t] in [0, 1) turns
 * the slices; step_frac[t K + k] = ((k + jitter_t) / K)^power (host table, XeGTAO: power 2,
 * denser near the pixel) places step k at that fraction of R's projection plus min_s.
 * ------------------------------------------------------------------------------------- */
inline float gtao_arc(float h, float gamma, float cos_gamma, float sin_gamma) {
    return 0.25f * (cos_gamma + 2.0f * h * sin_gamma - cos(2.0f * h - gamma));
}

__kernel void voxao_gtao(__global const float4 *pos, __global const float4 *nrm,
                         const int width, const int height, const float4 proj, const int ortho,
                         const float radius, __global const float *rotation,
                         __global const float *step_frac, __global float *out) {
    const int i = get_global_id(0), j = get_global_id(1);
    int idx;
    float3 p, n;
    if (!baseline_receiver(pos, nrm, i, j, width, height, out, &idx, &p, &n)) return;
    const float3 v = ortho ? (float3)(0.0f, 0.0f, -1.0f) : normalize(-p);
    const float radius_px = radius / pixel_footprint(p.z, proj, ortho); /* R projected at p */
    const float min_s = GTAO_MIN_PIXELS / radius_px;
    /* falloff weight w(dist) = clamp((R - dist) / (GTAO_FALLOFF R), 0, 1) as a multiply-add */
    const float falloff_mul = GTAO_FALLOFF > 0.0f ? -1.0f / (GTAO_FALLOFF * radius) : 0.0f;
    const float falloff_add = GTAO_FALLOFF > 0.0f ? 1.0f / GTAO_FALLOFF : 0.0f;
    const int tile = noise_index(i, j);
    const float rot = rotation[tile];
    /* slice directions uniform in angle about v (the outer integral's measure): e1, e2 span
     * the plane normal to v, e1 along the camera's right axis projected into it */
    const float3 e1 = normalize((float3)(1.0f, 0.0f, 0.0f) - v.x * v);
    const float3 e2 = cross(e1, v);
    float visibility = 0.0f;
    for (int sl = 0; sl < GTAO_SLICES; ++sl) {
        const float phi = ((float)sl + rot) * (BASELINE_PI / (float)GTAO_SLICES);
        const float3 tdir = cos(phi) * e1 + sin(phi) * e2;
        /* d(pixel)/d(p + e tdir): the slice's screen trace */
        const float2 omega = ortho
            ? normalize((float2)(proj.x * tdir.x, -proj.y * tdir.y))
            : normalize((float2)(proj.x * (tdir.x - tdir.z * p.x / p.z),
                                 -proj.y * (tdir.y - tdir.z * p.y / p.z)));
        const float3 axis = cross(tdir, v);                /* unit: tdir is normal to v */
        const float3 np = n - axis * dot(n, axis);
        const float np_len = length(np);
        const float gamma = clamp(atan2(dot(np, tdir), dot(np, v)),
                                  -BASELINE_HALF_PI, BASELINE_HALF_PI);
        const float cos_g = cos(gamma), sin_g = sin(gamma);
        const float low1 = cos(gamma + BASELINE_HALF_PI);  /* empty horizon, +omega side */
        const float low0 = cos(gamma - BASELINE_HALF_PI);  /* empty horizon, -omega side */
        float hc1 = low1, hc0 = low0;
        for (int st = 0; st < GTAO_STEPS; ++st) {
            const float2 off = (step_frac[tile * GTAO_STEPS + st] + min_s) * radius_px * omega;
            for (int side = 0; side < 2; ++side) {
                const float sg = side == 0 ? 1.0f : -1.0f;
                const float u = (float)i + 0.5f + sg * off.x, vv = (float)j + 0.5f + sg * off.y;
                const int pix = pixel_at(u, vv, width, height);
                if (pix < 0 || pix == idx) continue;
                const float4 q = pos[pix];
                if (q.w == 0.0f) continue;
                float3 org;
                const float3 ray = pixel_ray(u, vv, proj, ortho, &org);
                const float3 delta = surface_on_ray(org, ray, q.xyz, nrm[pix].xyz, proj,
                                                    ortho) - p;
                const float dist = length(delta);
                if (!(dist > 0.0f)) continue;
                const float w = GTAO_FALLOFF > 0.0f
                    ? clamp(dist * falloff_mul + falloff_add, 0.0f, 1.0f)
                    : (dist < radius ? 1.0f : 0.0f);
                const float c = dot(delta, v) / dist;
                if (side == 0) hc1 = fmax(hc1, mix(low1, c, w));
                else           hc0 = fmax(hc0, mix(low0, c, w));
            }
        }
        float h1 = acos(clamp(hc1, -1.0f, 1.0f));
        float h0 = -acos(clamp(hc0, -1.0f, 1.0f));
        h1 = gamma + clamp(h1 - gamma, -BASELINE_HALF_PI, BASELINE_HALF_PI);
        h0 = gamma + clamp(h0 - gamma, -BASELINE_HALF_PI, BASELINE_HALF_PI);
        visibility += np_len * (gtao_arc(h0, gamma, cos_g, sin_g) +
                                gtao_arc(h1, gamma, cos_g, sin_g));
    }
    out[idx] = clamp(visibility / (float)GTAO_SLICES, 0.0f, 1.0f);
}
