"""Every value the host and the kernels share, written once.

:meth:`voxao_cl.runtime.Runtime.build` passes :func:`kernel_defines` as ``-D`` options to
every program, so no ``.cl`` file writes these numbers itself: the kernels name them and this
module says what they are. A stage that builds a kernel with its own value of a knob (a lift,
a bin count) passes it as a define of that build, which takes precedence over the default here.

Units: ``_VOX`` values are in voxels (the grid's cell edge), areas in voxel faces (h^2).
"""
from __future__ import annotations

# -- surface elements (cl/normals.cl, cl/pyramid.cl, cl/ao.h) ------------------------------------
#: An element whose summed |gradient| is below this (in h^2) is empty space or interior: the
#: gradient of a uniform region. Anything on a boundary has at least 1/8 (one corner voxel).
MIN_ELEMENT_AREA = 1e-4
#: Elements sit on the voxel face they stand for: shifted half a voxel along their normal from
#: the voxel centre (cl/common.h, voxao_element_position).
FACE_OFFSET_VOX = 0.5
#: The hybrid's elements are moved this far back along their normal, into the solid
#: (``element_inset_vox``; VOXAO_ELEMENT_INSET). Why: a voxel is filled when the surface
#: touches it, so the voxel solid's boundary stands in front of the true surface, by half a
#: voxel on average for a plane at a random offset in its voxels (more for oblique planes), and
#: elements on that boundary look nearer and larger than the surface they stand for: the far
#: field over-darkened every mesh. With the gradient's normals the inset stopped at 0.2: beyond
#: it the closed-form scenes left their bounds (the 60-degree V-groove's apex 0.064 at 0.5,
#: bound 0.05), where the Sobel normals' jitter on the staircase of an oblique wall through the
#: receiver makes some elements face it once they sit on the true plane. With the mesh's
#: normals (HYBRID_ELEMENT_NORMALS) and the filled aggregates opened (HYBRID_AGGREGATE_FILL)
#: 0.5 holds every bound (apex 0.036) and gives the nine scenes (512x512, default views) mean
#: RMSE 0.0091, worst 0.0137 (suzanne), against 0.0101 and 0.0144 at 0.2 (docs/accuracy.md).
#: The pure voxel methods keep 0: their receiver lift was tuned with the elements on the
#: boundary.
HYBRID_ELEMENT_INSET_VOX = 0.5
#: The hybrid's far-field elements take the normals of the mesh's triangles
#: (``element_normals='mesh'``, cl/element_normals.cl) instead of the gradient's: the triangle
#: nearest along the gradient normal, within ELEMENT_NORMAL_REACH_VOX either way (an element
#: stands up to a voxel in front of the surface it stands for). The voxel methods keep
#: 'gradient' (they have no BVH, and their lift was tuned with it).
HYBRID_ELEMENT_NORMALS = 'mesh'
ELEMENT_NORMAL_REACH_VOX = 1.5
ELEMENT_NORMALS = ('gradient', 'mesh')
#: The hybrid opens a far-field node when one of its group aggregates alone would fill this
#: share of its direction bin (cl/ao.h, VOXAO_AGGREGATE_FILL): an aggregate lands in one bin,
#: capped at its share, however many bins the node spans. The floating sphere's shadow went
#: from 0.048 too bright to 0.020 (inset 0.2), for a far field about 1.05x (nine scenes).
#: 1.0 left the sphere at 0.039. The voxel methods keep 0 (every aggregate the opening
#: criterion accepts is summed).
HYBRID_AGGREGATE_FILL = 0.5
#: The hybrid lists a brick's far-field elements of at least this area (|e|, voxel faces) and
#: folds the smaller ones into them (``element_fold_area``; cl/pyramid.cl VOXAO_FOLD_AREA): the
#: gradient spreads a surface over two or three voxel layers, and the inner layers' elements
#: carry little area but cost a read and a term each. The voxel methods list every element.
HYBRID_ELEMENT_FOLD_AREA = 0.3

# -- the hybrid's sparse far field (cl/hybrid.cl voxao_far_plan; voxao_cl/hybrid.py) --------------
#: The hybrid's default far_stride: the far field is summed on every 2nd pixel of every 2nd row
#: (and where a receiver cannot borrow it) and blended bilinearly between. Nine scenes at
#: 512x512 side by side: far field 0.50x, mean RMSE 0.0091 -> 0.0093, the largest rise +3%
#: (docs/benchmarks.md). 3 and 4 gave more receivers that cannot borrow, and no gain.
HYBRID_FAR_STRIDE = 2
#: A receiver borrows its anchors' far bins only when every anchor's normal is within this
#: cosine of its own (18 degrees at 0.95 left bands on the demo's torus, where the anchors'
#: direction bins turned away from the receiver's)...
FAR_SHARE_COS = 0.98
#: ... every anchor lies within this many voxels of the receiver's tangent plane and of the
#: receiver...
FAR_SHARE_PLANE_VOX = 0.25
FAR_SHARE_DIST_VOX = 1.5
#: ... and neither has more than this many near hits (of its bins x near_rays rays): in a crease
#: or a contact the far field turns within a pixel (the demo's creases came out bright).
FAR_OWN_HITS = 3
#: A receiver borrows from the anchors that pass these tests when they carry at least this share
#: of its bilinear weight (their weights scaled up to sum to 1); else it sums its own. Nine
#: scenes at 512x512 side by side: far field 0.76x, frame 0.93x, mean RMSE 0.0091 -> 0.0092,
#: worst unchanged (suzanne 0.0134), the largest rise +2.1% (spot); 0.2 gave far field 0.73x
#: for +2.5%; 1.0 is all four or nothing (docs/accuracy.md).
FAR_BORROW_SHARE = 0.5

# -- the receiver lift of the voxel estimators (cl/ao.h voxao_receiver, numpy_ref) ---------------
#: Default lift along n, out of the receiver's own band of elements (binned and formfactor).
LIFT_VOX = 1.5
#: When the lifted point is inside the solid, the lift grows in steps of LIFT_STEP_VOX up to
#: LIFT_MAX_VOX, and the receiver counts as enclosed unless LIFT_ESCAPE free voxels follow.
LIFT_STEP_VOX = 0.25
LIFT_MAX_VOX = 3.0
LIFT_ESCAPE = 2

# -- direction bins of the binned and hybrid estimators (cl/ao.h) ---------------------------------
#: Rings (equal cosine-weighted measure) and azimuth sectors of the hemisphere's bins.
BIN_RINGS = 4
BIN_SECTORS = 8
#: ... and the hybrid's: four times as many, one near direction each (HYBRID_NEAR_GRID). Why:
#: the far field fills only the bins the near field left open, and a bin closed nearby hides
#: what lies beyond it in the bin, so the finer the bins the less the far field counts twice
#: (cl/hybrid.cl). Nine scenes at 512x512 against 4 x 8 bins of one random ray each, side by
#: side: mean RMSE 0.0102 -> 0.0078, worst 0.0148 -> 0.0122, frame 1.14x, with rays of 6 voxels
#: (docs/accuracy.md, "Eighth round").
HYBRID_BIN_RINGS = 8
HYBRID_BIN_SECTORS = 16
#: The hybrid's near directions: a grid of (rows, columns) per bin, rows in rho^2 and
#: columns in azimuth (cl/bvh.h voxao_bvh_cells), turned per pixel; 0 traces near_rays random
#: rays per bin instead. (4, 2) was 1024 directions, 32 rows x 32 columns (the twelfth session;
#: docs/accuracy.md "Tenth round"). Why so many: a receiver's traversal and its triangles'
#: set-up are shared by all its directions, and a column's rows are tested eight at a time in
#: float8 lanes, so rows cost little and columns more. Nine scenes at 512x512, three
#: alternating repeats in one process: 2 x 2 (512) against 1 x 1 (128) gave mean RMSE
#: 0.0045 -> 0.0033 (the bunny, the worst, 0.0066 -> 0.0057) for 1.22x the frame; then (4, 2)
#: against 2 x 2: 0.0028 -> 0.0026 (with the whole radius below) for 1.02x, and (4, 1) (512)
#: the same error as 2 x 2 at 0.91x. Then (4, 4), 2048 directions in 32 rows x 64 columns (the
#: thirteenth session), once the denoise was off and the references had 8192 spp: against
#: (4, 2) the bunny 0.0016 -> 0.0012, homer 0.0016 -> 0.0010, the spot and the teapot 0.0010
#: -> 0.0006, for 1.17x the frame (two alternating repeats in one process); (4, 1) and (2, 2)
#: against (4, 2) gave 0.0025 for 0.90-0.94x, and (4, 8), 4096, the bunny 0.0010 and homer
#: 0.0008 for 1.26-1.29x more, near the references' own error.
HYBRID_NEAR_GRID = (4, 4)
#: The hybrid's near rays' reach in voxels where the clustered shells (HYBRID_FAR_MESH_VOX)
#: take the rest of the radius (settings.near_radius_vox None, the default)...
HYBRID_NEAR_RADIUS_VOX = 8.0
#: ... unless a disc of the AO radius on the mesh's surface holds at most this many of its
#: triangles (its triangles per unit area x pi R^2): then the rays take the whole radius and
#: there is no voxel far field. Why: the near field's cost goes with the triangles within
#: reach, and where they are few the exact field over the whole radius costs little more than
#: rays of 8 voxels and the far field together, without the far field's error at the seam.
#: The nine scenes at 512x512 (triangles in the disc; RMSE, then RMSE^2 x frame against rays
#: of 8 voxels, in one process: benchmarks/results/levers_whole_radius.*): suzanne 35
#: (0.0090 -> 0.0062, 0.42x), the demo 130 (0.0089 -> 0.0036, 0.25x), the spot 216 (0.0041
#: -> 0.0037, 1.01x), the teapot 254 (0.0072 -> 0.0039, 0.32x), the cow 271 (0.0052 ->
#: 0.0046, 0.98x), the fandisk 389 (0.59x); the far field pays beyond: homer 571 (0.0061 ->
#: 0.0056, 1.47x), the rocker arm 661 (1.21x), the bunny 2392 (0.0066 -> 0.0057, 2.12x).
#: With the 1024 directions of (4, 2) and, beyond rays of 8 voxels, the shells of
#: clustered meshes (HYBRID_FAR_MESH_VOX) instead of the voxel far field, the rule still
#: falls between the fandisk and homer (the twelfth session, one process, three alternating
#: repeats; RMSE^2 x frame of the shells against the whole radius): suzanne 1.74x, the demo
#: 1.41x, the spot 1.30x, the teapot 1.32x, the cow 1.17x, the fandisk 1.11x; homer 0.84x,
#: the rocker arm 0.91x, the bunny 0.62x (at the same RMSE within 0.0005).
HYBRID_WHOLE_RADIUS_TRIS = 450.0
#: Beyond that, past the rays of HYBRID_NEAR_RADIUS_VOX, the same directions are tested to
#: the AO radius against the mesh clustered per cube of this many voxels, in shells each
#: twice as far with cubes twice as large (voxao_cl.hybrid.HybridEstimator._far_levels), not
#: against the voxel far field (voxao_cl.mesh.Mesh.clustered; the far_mesh_vox setting,
#: cl/hybrid.cl VOXAO_MID_LEVELS). 3 voxels on the bunny against 2 and 4: RMSE^2 x frame 0.55x against
#: 0.63x and 0.69x of the voxel far field (docs/accuracy.md, "Tenth round").
HYBRID_FAR_MESH_VOX = 3.0
#: The hybrid's default denoise_px and near_checker: no denoise, and every receiver traces its
#: own near rays. Why: with the 1024 directions of (4, 2) a pixel's own noise is
#: below the bias of filling the checkerboard's holes from their neighbours and of smoothing
#: across fine detail. Nine scenes at 512x512 in one process, three alternating repeats,
#: references of 8192 spp (the thirteenth session, benchmarks/results/levers_thirteenth.*),
#: against the checkerboard with the 3 x 3 denoise: mean RMSE 0.0020 -> 0.0012, the worst
#: 0.0042 (suzanne) -> 0.0016, the bunny 0.0033 -> 0.0016, for 1.42x the frame and 0.79x
#: RMSE^2 x frame (medians over the scenes; the demo and the fandisk 1.5x, the bunny 0.34x,
#: suzanne 0.19x). On the bunny, against the older references: the denoise without the
#: checkerboard 0.0030, the checkerboard's holes filled and the rest left unsmoothed 0.0031,
#: the default then 0.0034, neither 0.0019.
HYBRID_DENOISE_PX = 0
HYBRID_NEAR_CHECKER = False
#: The hybrid's rays pass over back faces wherever that cannot change a ray's first hit
#: (voxao_cl/culling.py; the cull_back_faces setting). Nine scenes at 512x512, three
#: alternating repeats in one process (the fourteenth session,
#: benchmarks/results/levers_fourteenth.*): the frame 0.82x (median; homer 0.69x, the demo
#: 0.70x, the bunny 0.82x; suzanne, never culled, and the teapot, whose holes' caps lie
#: within reach of most pixels, 1.06x), every RMSE the same to 0.0001; where the rays take
#: the whole radius the images are the same to the bit.
HYBRID_CULL_BACK_FACES = True

# -- the element pyramid (cl/pyramid.cl, cl/ao.h) -------------------------------------------------
#: Level-0 nodes are bricks of BRICK_VOX^3 voxels: 2-4x faster far field than 8^3 on the bunny
#: at equal error.
BRICK_VOX = 4
#: Elements are grouped per node by dominant axis and sign (GROUPING 1: 6 groups, so the faces
#: of boxes, floors and walls never mix), or by the octant of their normal (GROUPING 0: 8).
GROUPING = 1
GROUPS = 6

# -- enumerations the kernels switch on at compile time ------------------------------------------
#: Voxel storage (cl/common.h): 3D image, layered 2D image, plain buffer.
STORAGE_IDS = {'image3d': 0, 'image2d_array': 1, 'buffer': 2}
#: The voxel sums (cl/ao.h VOXAO_METHOD); the hybrid's far field uses the binned sums.
METHOD_IDS = {'formfactor': 0, 'binned': 1, 'hybrid': 1}
#: What a depth value means (cl/unproject.cl): distance along the unit ray, OpenGL window depth
#: in [0, 1], reverse-Z, eye-space z along the forward axis.
DEPTH_KIND_IDS = {'distance': 0, 'window': 1, 'reverse': 2, 'linear': 3}
DEPTH_KINDS = tuple(DEPTH_KIND_IDS)

# -- integers in float lanes (cl/bvh.h, the pyramid's element lists) -------------------------------
#: XOR tag of the integers stored in the w lanes of float4 data (BVH references and counts,
#: face ids, the element lists' voxel slots): the bits of 1.0f, so a small tagged integer is a
#: normal float near 1. Raw, it would be a denormal, and each denormal operand of the float4
#: arithmetic costs an x86 CPU a microcode assist (cl/bvh.h has the measured effect).
INT_TAG = 0x3F800000

# -- BVH (cl/bvh.h) -------------------------------------------------------------------------------
#: Depth of the private traversal stack; the builder keeps every root-to-leaf path shorter.
BVH_STACK_SIZE = 64

# -- voxelizer (cl/voxelize.cl) -------------------------------------------------------------------
#: Half edge of the triangle/box test's box: 0.5 voxel plus a 2^-10 dilation (exact in float32),
#: so float32 vertex rounding never drops a touched voxel.
BOX_HALF_VOX = 0.5 + 2.0 ** -10

# -- screen-space baselines (cl/baselines.cl) -----------------------------------------------------
#: Side of the tiled per-pixel rotation pattern (a 4x4 Bayer matrix).
NOISE_TILE = 4


def kernel_defines() -> dict:
    """The ``-D`` name -> value of every shared constant (ints stay ints, floats become float
    literals)."""
    defines = {
        'VOXAO_MIN_AREA': MIN_ELEMENT_AREA, 'VOXAO_FACE_OFFSET': FACE_OFFSET_VOX,
        'VOXAO_LIFT': LIFT_VOX, 'VOXAO_LIFT_STEP': LIFT_STEP_VOX,
        'VOXAO_LIFT_MAX': LIFT_MAX_VOX, 'VOXAO_ESCAPE': LIFT_ESCAPE,
        'VOXAO_BIN_RINGS': BIN_RINGS, 'VOXAO_BIN_SECTORS': BIN_SECTORS,
        'VOXAO_BRICK': BRICK_VOX, 'VOXAO_GROUPING': GROUPING, 'VOXAO_GROUPS': GROUPS,
        'VOXAO_BVH_STACK_SIZE': BVH_STACK_SIZE, 'VOXAO_BOX_HALF': BOX_HALF_VOX,
        'VOXAO_INT_TAG': INT_TAG,
        'VOXAO_FAR_SHARE_COS': FAR_SHARE_COS, 'VOXAO_FAR_SHARE_PLANE_VOX': FAR_SHARE_PLANE_VOX,
        'VOXAO_FAR_SHARE_DIST_VOX': FAR_SHARE_DIST_VOX, 'VOXAO_FAR_OWN_HITS': FAR_OWN_HITS,
        'VOXAO_FAR_BORROW_SHARE': FAR_BORROW_SHARE,
        'NOISE_TILE': NOISE_TILE,
    }
    for prefix, ids in (('VOXAO_STORAGE_', STORAGE_IDS), ('VOXAO_DEPTH_', DEPTH_KIND_IDS),
                        ('VOXAO_METHOD_', {k: v for k, v in METHOD_IDS.items()
                                           if k != 'hybrid'})):
        defines.update({prefix + name.upper(): value for name, value in ids.items()})
    return defines
