/* The bare kernel of benchmarks/skipping.py item 4 (benchmark only, not a library kernel).
 *
 * The AO kernel's receivers (voxao_receiver, adaptive lift included) and rows
 * (voxao_row_range: sphere and tangent half-space), one element read per voxel with
 * voxao_read_h4, e.x summed to keep the loads alive; no form factor, no bins. Built against
 * the packaged cl/ folder (ao.cl spliced in) with the AO kernel's defines, so its lookups are
 * the full-sum AO kernel's: the ratio of the two lookup rates is the cost of the arithmetic.
 */
#include "ao.cl"
__kernel void bare_rows(__global const float4 *pos_voxel, __global const float4 *normal,
                        const int n_list, VOXAO_H4_VOLUME elements, const int4 dims,
                        const float radius, __global float *out, __global uint *count) {
    const int k = get_global_id(0);
    if (k >= n_list) return;
    float3 x, n;
    int4 lo, hi;
    float acc = 0.0f;
    uint lookups = 0;
    if (voxao_receiver(elements, pos_voxel[k], normal[k], radius, dims, &x, &n, &lo, &hi) == 1) {
        const int rows_y = hi.y - lo.y + 1;
        const int rows = rows_y * (hi.z - lo.z + 1);
        for (int row = 0; row < rows; ++row) {
            const int y = lo.y + row % rows_y, z = lo.z + row / rows_y;
            int i0, i1;
            if (!voxao_row_range(x, n, radius, y, z, lo, hi, &i0, &i1)) continue;
            for (int i = i0; i <= i1; ++i)
                acc += voxao_read_h4(elements, (int4)(i, y, z, 0), dims).x;
            lookups += (uint)(i1 - i0 + 1);
        }
    }
    out[k] = acc;
    count[k] = lookups;
}
