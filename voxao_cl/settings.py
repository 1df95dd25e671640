"""What an AO run is asked to do: :class:`AOSettings`, validated once, read by every stage.

The values shared with the kernels (bins, lift, face offset) come from
:mod:`voxao_cl.constants`; each method's own defaults are resolved here.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from .constants import (BIN_RINGS, BIN_SECTORS, ELEMENT_NORMALS, FACE_OFFSET_VOX,
                        HYBRID_BIN_RINGS, HYBRID_BIN_SECTORS, HYBRID_ELEMENT_FOLD_AREA,
                        HYBRID_DENOISE_PX, HYBRID_ELEMENT_INSET_VOX, HYBRID_ELEMENT_NORMALS,
                        HYBRID_FAR_STRIDE, HYBRID_NEAR_CHECKER, HYBRID_CULL_BACK_FACES,
                        HYBRID_FAR_MESH_VOX, HYBRID_NEAR_GRID, LIFT_VOX)
from .errors import VoxaoError
from .estimators import REGISTRY, VOXEL, names

#: the near grid's rows (a column's 32 bits) and columns at most, over all bins (its private
#: arrays: 128 columns of 32 rows are 48 KiB of directions a work-item; near_grid=(4, 8) ran on
#: PoCL, 1.26-1.29x the frame of (4, 4))
NEAR_GRID_MAX_ROWS = 32
NEAR_GRID_MAX_COLS = 128

#: the voxel methods (they shade arbitrary points too: bakes, object-space AO); every method,
#: screen-space ones included, is in :data:`voxao_cl.estimators.REGISTRY`
METHODS = names(VOXEL)
SCHEDULES = ('auto', 'item', 'group')
STENCILS = ('central', 'sobel')
#: Largest magnitude of a float setting: it becomes a float32 literal of the kernel build,
#: and 1e6 voxels (or a kappa of 1e6) is already far beyond any grid.
MAX_SETTING = 1e6


@dataclass(frozen=True)
class AOSettings:
    """What the estimator computes. Lengths in world units unless the name says voxels.

    radius_world: AO radius R. method: a name of :data:`voxao_cl.estimators.REGISTRY`:
    'hybrid' (default: exact near field by short rays, voxel far field, see
    :mod:`voxao_cl.hybrid`), 'binned' (occlusion-aware voxel sum), 'formfactor' (the plain sum
    of the report), or the screen-space 'ssao' and 'gtao' (:mod:`voxao_cl.baselines`).
    rings x sectors: the direction bins of equal cosine-weighted measure (default 4 x 8 for
    the voxel methods, 8 x 16 for the hybrid: :data:`voxao_cl.constants.HYBRID_BIN_RINGS`).
    lift_vox: receiver offset along its normal, in voxels (adapted
    per receiver to the free space along the normal, see cl/ao.h); default 1.5 for the voxel
    methods and 0 for the hybrid, whose near field covers the receiver's own voxel band (a
    lifted receiver over-darkens creases, measured). tangent_slab_vox:
    elements closer than this to the lifted receiver's tangent plane are ignored.
    face_offset_vox: elements sit this far from their voxel centre, on the voxel face (0 to
    0.5).
    element_inset_vox: ... and then this far back along their normal, into the solid, towards
    the true surface (0 to 0.5; default 0.5 for the hybrid, 0 for the voxel methods; see
    :data:`voxao_cl.constants.HYBRID_ELEMENT_INSET_VOX`). The pyramid is built once per value.
    element_normals: the far-field elements' directions: 'gradient' (the gradient volume's) or
    'mesh' (the hybrid's default: each element takes the normal of the mesh triangle it
    stands for, found by a short ray through the BVH; see
    :data:`voxao_cl.constants.HYBRID_ELEMENT_NORMALS`). 'mesh' needs the hybrid.
    element_fold_area: far-field elements of a brick smaller than this (voxel faces, 0 to 1)
    are left out of its list, the brick's others carrying their area (default
    :data:`voxao_cl.constants.HYBRID_ELEMENT_FOLD_AREA` for the hybrid, 0 for the voxel
    methods).
    stencil: 'central' differences or 'sobel' (smoothed across) for the gradient volume;
    default 'central' for the voxel methods and 'sobel' for the hybrid: its receivers on the
    true surface see voxel staircases edge-on, where unsmoothed risers count and treads do not
    (a 60-degree V-groove apex: V 0.34 with central, 0.49 with sobel; exact 0.5).
    schedule: 'auto', 'item' (work-item per pixel) or 'group' (work-group per pixel).
    group_size: work-items per pixel in the group schedule (power of two).
    skip: traverse the element pyramid, skipping empty and unreachable bricks (exact).
    far_field: Barnes-Hut opening parameter kappa; a brick farther than kappa times its size is
    summed as its group aggregates (0 = off, exact). Needs ``skip``.
    near_radius_vox, near_grid, near_rays: the hybrid method's exact near field
    (cl/hybrid.cl): rays against the triangles out to this many voxels (default None: the
    whole AO radius when a disc of it on the mesh's surface holds at most
    constants.HYBRID_WHOLE_RADIUS_TRIS triangles, with no voxel far field, else 8 voxels,
    HYBRID_NEAR_RADIUS_VOX: on the grid's low noise, the nine benchmark scenes' mean RMSE
    0.0077 -> 0.0069 against 6 voxels, the teapot 0.0121 -> 0.0078, for 1.06x the frame), on
    a grid of directions per direction bin turned per pixel, ``near_grid`` = (rows,
    columns) in rho^2 and azimuth, or g for g x g (default
    constants.HYBRID_NEAR_GRID, (4, 4): 2048 directions in the 8 x 16 bins; each triangle
    rasterised into the directions it may cover, cl/bvh.h voxao_bvh_cells), or with
    ``near_grid=0`` ``near_rays`` random rays per bin; the voxel
    sum covers the rest of the radius from the true surface point (no lift), starting
    ``near_overlap_vox`` inside the rays' reach: conservative voxels stand up to a voxel in
    front of the true surface, so an occluder just beyond the rays has its elements just
    inside them (the per-bin cap keeps the overlap from counting twice).
    far_mesh_vox: where the near rays stop short of the AO radius, the hybrid tests the
    directions they left open on to the radius against the mesh clustered per cube of this
    many voxels, in shells each twice as far with cubes twice as large (default None:
    constants.HYBRID_FAR_MESH_VOX; :meth:`voxao_cl.mesh.Mesh.clustered`), with no voxel far
    field; 0 sums the voxel far field from the rays on instead. On the grid only
    (``near_grid`` not 0).
    denoise_px: the hybrid's edge-aware smoothing of its near-field noise, the half-width in
    pixels of the window (0 = off, the default :data:`voxao_cl.constants.HYBRID_DENOISE_PX`:
    with the default 2048 near directions a pixel's noise is below the smoothing's bias; it
    pays with fewer directions, ``near_grid=1``; see :mod:`voxao_cl.denoise`); images only,
    not points.
    near_checker: in images with the denoise on, only the receivers on the even squares of a
    checkerboard trace near rays and are shaded, and the denoise fills the others from them;
    a receiver on an odd square with no neighbour on its surface there traces its own
    (cl/hybrid.cl VOXAO_NEAR_CHECKER). Default False (every receiver traces; with 1024
    directions the checkerboard and the denoise together took the nine benchmark scenes' mean
    RMSE from 0.0012 to 0.0020 for 0.70x the frame,
    :data:`voxao_cl.constants.HYBRID_NEAR_CHECKER`).
    cull_back_faces: in images, the clustered meshes' shells pass over the faces turned away
    from a receiver, when no ray's first hit beyond the near rays can be one of them: a mesh
    closed up to a few holes, with outward normals, seen from outside, and the receiver clear
    of its holes (:mod:`voxao_cl.culling`; default
    :data:`voxao_cl.constants.HYBRID_CULL_BACK_FACES`, True). Never for points.
    far_stride: the hybrid's sparse far field in images: summed for the receivers on every
    far_stride-th pixel of every far_stride-th row (and for those that cannot borrow it), the
    others blend the bins of those of the four around them on their surface
    (:data:`voxao_cl.constants.FAR_BORROW_SHARE`; 1 = every pixel; the default
    :data:`voxao_cl.constants.HYBRID_FAR_STRIDE`, 2, halves the far-field time for a 2%
    higher mean RMSE on the nine benchmark scenes; see cl/hybrid.cl voxao_far_plan). Points
    (``occlusion_at``) always sum their own.
    seed: the hybrid's per-pixel sample rotation (interleaved across the denoise's window in
    images, see cl/hybrid.cl voxao_near_rotation). The hybrid always walks the pyramid (its
    empty-space skipping is exact); ``skip=False`` turns its far-field aggregates off.
    """

    radius_world: float
    method: str = 'hybrid'
    rings: int = None
    sectors: int = None
    lift_vox: float = None
    tangent_slab_vox: float = 0.0
    stencil: str = None
    schedule: str = 'auto'
    group_size: int = 64
    face_offset_vox: float = FACE_OFFSET_VOX
    element_inset_vox: float = None
    element_normals: str = None
    element_fold_area: float = None
    skip: bool = True
    far_field: float = 2.0
    near_radius_vox: float = None
    near_overlap_vox: float = 1.0
    near_rays: int = 1
    near_grid: object = None
    far_mesh_vox: float = None
    denoise_px: int = HYBRID_DENOISE_PX
    near_checker: bool = HYBRID_NEAR_CHECKER
    cull_back_faces: bool = HYBRID_CULL_BACK_FACES
    seed: int = 0
    far_stride: int = HYBRID_FAR_STRIDE

    def __post_init__(self):
        hybrid = self.method == 'hybrid'
        for name, own, other in (('rings', HYBRID_BIN_RINGS, BIN_RINGS),
                                 ('sectors', HYBRID_BIN_SECTORS, BIN_SECTORS),
                                 ('near_grid', HYBRID_NEAR_GRID, 0)):
            if getattr(self, name) is None:
                object.__setattr__(self, name, own if hybrid else other)
                if name == 'near_grid' and hybrid:  # the default, within the bins given
                    object.__setattr__(self, name, self._default_near_grid())
        if self.lift_vox is None:
            object.__setattr__(self, 'lift_vox', 0.0 if hybrid else LIFT_VOX)
        if self.element_inset_vox is None:
            object.__setattr__(self, 'element_inset_vox',
                               HYBRID_ELEMENT_INSET_VOX if hybrid else 0.0)
        if self.stencil is None:
            object.__setattr__(self, 'stencil', 'sobel' if hybrid else 'central')
        if self.element_fold_area is None:
            object.__setattr__(self, 'element_fold_area',
                               HYBRID_ELEMENT_FOLD_AREA if hybrid else 0.0)
        if self.element_normals is None:
            object.__setattr__(self, 'element_normals',
                               HYBRID_ELEMENT_NORMALS if hybrid else 'gradient')
        r = self.radius_world
        if not (isinstance(r, (int, float, np.floating, np.integer)) and not isinstance(r, bool)
                and np.isfinite(r) and r > 0):
            raise VoxaoError(f'AO radius must be a positive number, got {r!r}')
        for name, value, allowed in (('method', self.method, tuple(REGISTRY)),
                                     ('schedule', self.schedule, SCHEDULES),
                                     ('stencil', self.stencil, STENCILS),
                                     ('element_normals', self.element_normals,
                                      ELEMENT_NORMALS)):
            if value not in allowed:
                raise VoxaoError(f'unknown {name} {value!r}; use one of {", ".join(allowed)}')
        for name in ('rings', 'sectors', 'group_size'):  # they become -D integer defines
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
                raise VoxaoError(f'{name} must be a whole number, got {value!r}')
        for name in ('lift_vox', 'tangent_slab_vox', 'face_offset_vox', 'element_inset_vox',
                     'element_fold_area', 'far_field'):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float, np.integer,
                                                                 np.floating)):
                raise VoxaoError(f'{name} must be a number, got {value!r}')
            if not np.isfinite(value) or abs(value) > MAX_SETTING:  # a float32 -D literal
                raise VoxaoError(f'{name} must be finite and at most {MAX_SETTING:g}, got '
                                 f'{value!r}' + (' (0 gives the exact sum)'
                                                 if name == 'far_field' else ''))
        # elements stay within a voxel of their voxel centres, as the traversal's node
        # tests assume (cl/ao.h voxao_node_verdict): on the voxel face, then back by the inset
        for name in ('face_offset_vox', 'element_inset_vox'):
            if not 0.0 <= getattr(self, name) <= 0.5:
                raise VoxaoError(f'{name} must be from 0 to 0.5 voxels, got '
                                 f'{getattr(self, name)!r}')
        if not 0.0 <= self.element_fold_area <= 1.0:
            raise VoxaoError(f'element_fold_area must be from 0 to 1 voxel faces, got '
                             f'{self.element_fold_area!r}')
        if self.element_normals == 'mesh' and not hybrid:
            raise VoxaoError(f"element_normals='mesh' traces the mesh, which only the hybrid "
                             f"holds; use element_normals='gradient' with method "
                             f"{self.method!r}")
        if not isinstance(self.skip, (bool, np.bool_)):
            raise VoxaoError(f'skip must be True or False, got {self.skip!r}')
        if self.rings < 1 or self.sectors < 1 or self.rings * self.sectors > 256:
            raise VoxaoError('bins must be at least 1x1 and at most 256 in all')
        if self.group_size < 1 or self.group_size & (self.group_size - 1):
            raise VoxaoError(f'group size must be a power of two, got {self.group_size}')
        if not (np.isfinite(self.far_field) and self.far_field >= 0):
            raise VoxaoError(f'far-field kappa must be >= 0 (0 turns it off), got {self.far_field}')
        if self.far_field > 0 and not self.skip and self.method != 'hybrid':
            raise VoxaoError('the far field needs the pyramid: use skip=True or far_field=0')
        if self.method == 'hybrid':
            if self.near_radius_vox is not None and not (
                    isinstance(self.near_radius_vox, (int, float, np.integer, np.floating)) and
                    not isinstance(self.near_radius_vox, (bool, np.bool_)) and
                    np.isfinite(self.near_radius_vox) and self.near_radius_vox > 0):
                raise VoxaoError('near_radius_vox must be a positive number of voxels, or None '
                                 'for the default')
            if not (isinstance(self.denoise_px, (int, np.integer)) and 0 <= self.denoise_px <= 8):
                raise VoxaoError(f'denoise_px must be a whole number from 0 to 8, got '
                                 f'{self.denoise_px!r}')
            if not (isinstance(self.far_stride, (int, np.integer)) and 1 <= self.far_stride <= 8):
                raise VoxaoError(f'far_stride must be a whole number from 1 to 8, got '
                                 f'{self.far_stride!r}')
            for name in ('near_checker', 'cull_back_faces'):
                if not isinstance(getattr(self, name), (bool, np.bool_)):
                    raise VoxaoError(f'{name} must be True or False, got '
                                     f'{getattr(self, name)!r}')
            self._check_near_grid()
            if self.far_mesh_vox is None:
                object.__setattr__(self, 'far_mesh_vox', HYBRID_FAR_MESH_VOX)
            f = self.far_mesh_vox
            if isinstance(f, (bool, np.bool_)) or not isinstance(
                    f, (int, float, np.integer, np.floating)) or not (
                    f == 0 or (np.isfinite(f) and 0.25 <= f <= 64)):
                raise VoxaoError(f'far_mesh_vox must be 0 (the voxel far field) or a cube size '
                                 f'from 0.25 to 64 voxels, got {f!r}')
            g = self.near_grid
            if any(self.near_grid_cells) and self.near_rays != 1:
                raise VoxaoError(f'near_rays={self.near_rays!r} sets random rays per bin, which '
                                 f'only near_grid=0 traces; the grid tests its rows x columns '
                                 f'of directions per bin (near_grid={g!r})')
            if not (isinstance(self.near_rays, (int, np.integer)) and 1 <= self.near_rays <= 64):
                raise VoxaoError(f'near_rays must be a whole number from 1 to 64, got '
                                 f'{self.near_rays!r}')
        if not (self.lift_vox >= 0 and self.tangent_slab_vox >= 0):
            raise VoxaoError('lift and tangent slab must be non-negative (in voxels)')

    def _default_near_grid(self) -> tuple:
        """HYBRID_NEAR_GRID, clipped to what the bins leave room for (NEAR_GRID_MAX_ROWS rows
        and NEAR_GRID_MAX_COLS columns in all)."""
        rows, cols = HYBRID_NEAR_GRID
        bins = (self.rings, self.sectors)
        if not all(isinstance(b, (int, np.integer)) and not isinstance(b, bool) and b >= 1
                   for b in bins):
            return HYBRID_NEAR_GRID  # the bins' own check reports them
        return (max(1, min(rows, NEAR_GRID_MAX_ROWS // bins[0])),
                max(1, min(cols, NEAR_GRID_MAX_COLS // bins[1])))

    def _check_near_grid(self):
        """near_grid: 0, a whole number g (g x g) or a pair (rows, columns) of directions per
        bin, with rings x rows at most NEAR_GRID_MAX_ROWS (a column of the grid is one 32-bit
        word, cl/bvh.h voxao_bvh_cells) and sectors x columns at most NEAR_GRID_MAX_COLS. A
        pair is kept as a tuple."""
        g = self.near_grid
        if isinstance(g, (list, tuple)) and len(g) == 2:  # a list from JSON, say
            g = tuple(g)
            object.__setattr__(self, 'near_grid', g)
        cells = g if isinstance(g, tuple) else (g, g)
        whole = len(cells) == 2 and all(
            isinstance(c, (int, np.integer)) and not isinstance(c, (bool, np.bool_))
            for c in cells)
        # a bin's hits are counted in a uchar: at most 255 directions per bin
        if not (whole and (cells == (0, 0) or (min(cells) >= 1 and
                                                cells[0] * self.rings <= NEAR_GRID_MAX_ROWS and
                                                cells[1] * self.sectors <= NEAR_GRID_MAX_COLS and
                                                cells[0] * cells[1] <= 255))):
            raise VoxaoError(f'near_grid must be 0, a whole number g (g x g directions per '
                             f'bin) or a pair (rows, columns) of them, with rings x rows at '
                             f'most {NEAR_GRID_MAX_ROWS} and sectors x columns at most '
                             f'{NEAR_GRID_MAX_COLS} (here {self.rings} x {self.sectors} bins: '
                             f'rows up to {NEAR_GRID_MAX_ROWS // self.rings}, columns up to '
                             f'{NEAR_GRID_MAX_COLS // self.sectors}), got {g!r}')

    @property
    def near_grid_cells(self) -> tuple:
        """(rows, columns) of the near grid's directions per bin ((0, 0): near_rays random
        rays per bin instead)."""
        g = self.near_grid
        return tuple(int(c) for c in g) if isinstance(g, tuple) else (int(g), int(g))

    def pyramid_placement(self, bvh=None) -> tuple:
        """The arguments of :meth:`voxao_cl.gradient.GradientVolume.pyramid_for` for the
        element pyramid these settings read: face offset, inset, ``bvh`` (the mesh's BVH) when
        the elements take the mesh's normals, else None, and the fold area."""
        return (self.face_offset_vox, self.element_inset_vox,
                bvh if self.element_normals == 'mesh' else None, self.element_fold_area)

    def replace(self, **changes) -> 'AOSettings':
        """A copy with ``changes``; a new method brings its own default bins, near grid,
        lift, stencil, element inset, normals and fold area unless they are given too."""
        if changes.get('method', self.method) != self.method:
            for name in ('rings', 'sectors', 'near_grid', 'lift_vox', 'stencil',
                         'element_inset_vox', 'element_normals', 'element_fold_area'):
                changes.setdefault(name, None)
        return dataclasses.replace(self, **changes)
