"""The hybrid estimator: exact near field by short rays, voxel far field (cl/hybrid.cl).

The pure voxel estimators (:class:`voxao_cl.ao.AOEstimator`) cannot resolve creases and
contacts narrower than a voxel: the conservative voxels fill them. Here every receiver sits on
the true surface; rays of ``near_radius_vox`` voxels against the triangles (through the
scene's BVH) close the directions blocked nearby, per direction bin. Beyond them, the
directions still open are tested on to the AO radius against shells of the mesh clustered
per ever larger cube (``far_mesh_vox``, :meth:`HybridEstimator._far_levels`), or, with
``far_mesh_vox=0``, the voxel element pyramid adds the occluders from there out to the AO
radius, only into the part of each bin the near field left open.
"""
from __future__ import annotations

import functools

import numpy as np

from .constants import (BIN_RINGS, BIN_SECTORS, FAR_BORROW_SHARE, FAR_OWN_HITS, FAR_SHARE_COS,
                        FAR_SHARE_DIST_VOX, FAR_SHARE_PLANE_VOX, HYBRID_AGGREGATE_FILL,
                        HYBRID_NEAR_RADIUS_VOX, HYBRID_WHOLE_RADIUS_TRIS)
from . import culling
from .ao import AOEstimator, run_in_chunks, sub_region, work_totals
from .denoise import checker_plan_device, denoise_device
from .runtime import event_ms

try:
    import pyopencl.array as cla
except Exception:  # pragma: no cover - reported by runtime.get_runtime
    cla = None

HYBRID_LOCAL_SIZE = 64  # wanted; Runtime.local_size clips it
#: on CPU devices, one near-ray work-item per receiver tracing all its bins (they share one
#: BVH descent, cl/hybrid.cl: near rays 0.80x, measured), rather than one per receiver and
#: bin; GPUs keep the 32x wider launch (not measured there)
NEAR_BINS_PER_ITEM = True
#: the near rays' rotations of an image's pixels interleaved across the denoise's window
#: (cl/hybrid.cl voxao_near_rotation: 2 denoise_px + 1 pixels square): nine scenes at
#: 512x512, mean RMSE 0.0092 -> 0.0091, worst 0.0137 -> 0.0134 (suzanne), at no cost; False
#: keeps one independent rotation per pixel (measurements)
NEAR_INTERLEAVE = True
#: ray origin offset along the normal, times the scene diagonal (as the reference's default)
NEAR_OFFSET = 1e-5
#: plus this many float32 ulps of the eye distance, for positions unprojected in float32
NEAR_OFFSET_ULPS = 8.0 * 2.0 ** -24
#: shells of clustered meshes beyond the near rays at most, the last taking the rest of the
#: radius: from rays of 8 voxels, five double to 256 voxels. Not fewer with the voxel far field
#: beyond them: with two shells (to 32 voxels) the seam between them and the voxels put the
#: floating sphere's error at 0.035 (0.024 with the voxels from the rays on, 0.002 with
#: shells only), as the voxels behind a shell's hits still counted in its bin
MAX_FAR_LEVELS = 6


def far_sources(pixels, pos_voxel, normals, near_total, width, height, stride,
                share=FAR_BORROW_SHARE, traced=None, own_hits=FAR_OWN_HITS,
                share_cos=FAR_SHARE_COS):
    """The sparse far field's plan in numpy, as cl/hybrid.cl voxao_far_plan makes it on the
    device (its reference in the tests): (need (n,) bool: is receiver k's own far field
    summed?, src (n, 4) int64 receiver indices, weight (n, 4) float64), so that receiver k's
    far bins are sum_c weight[k, c] bins[src[k, c]].

    pixels (n,) pixel indices of a width x height image; pos_voxel, normals (n, 3);
    near_total (n,) near hits per receiver. The anchors (every stride-th pixel of every
    stride-th row) sum their own; a receiver between them blends the (up to) four around it
    bilinearly, from those that are like it (:func:`_shares`) when they carry at least
    ``share`` of the weight (scaled up to 1; ``share=1``: only when all are), else it sums
    its own. traced: the checkerboard's (n,) bool plan (None: every receiver traces); a
    receiver it leaves to the denoise sums nothing and lends nothing. own_hits: the most near
    hits a receiver that borrows or lends may have (:meth:`HybridEstimator.far_own_hits`);
    share_cos: the least cosine between their normals (:meth:`HybridEstimator.far_share_cos`).
    See cl/hybrid.cl for why."""
    n = len(pixels)
    pixels = np.asarray(pixels, np.int64)
    x, y = pixels % width, pixels // width
    receiver_at = np.full(width * height + 1, -1, np.int64)  # the last entry: off the image
    receiver_at[pixels] = np.arange(n)
    x0, y0 = x // stride * stride, y // stride * stride
    fx, fy = (x - x0) / stride, (y - y0) / stride
    k = np.arange(n)
    traced = np.ones(n, bool) if traced is None else np.asarray(traced, bool)
    quiet = (np.asarray(near_total) <= own_hits) & traced  # a hole lends nothing
    borrow = ~((x == x0) & (y == y0)) & quiet & np.isfinite(pos_voxel).all(1) & \
        np.isfinite(normals).all(1)
    weight = np.stack([(1 - fx) * (1 - fy), fx * (1 - fy), (1 - fx) * fy, fx * fy], 1)
    anchor, ok = np.zeros((n, 4), np.int64), np.zeros((n, 4), bool)
    for c in range(4):
        cx, cy = x0 + (c & 1) * stride, y0 + (c >> 1) * stride
        inside = (cx < width) & (cy < height)
        anchor[:, c] = receiver_at[np.where(inside, cy * width + cx, width * height)]
        ok[:, c] = (weight[:, c] > 0) & _shares(pos_voxel, normals, k, anchor[:, c],
                                                 share_cos) & \
            quiet[np.maximum(anchor[:, c], 0)]
    all_share = (ok | ~(weight > 0)).all(1)
    w_ok = np.where(ok, weight, 0.0).sum(1)
    borrow &= ok.any(1) & (all_share | (w_ok >= share))
    first = anchor[k, np.argmax(ok, axis=1)]  # corners not sharing repeat the first that does
    src = np.where(ok, anchor, first[:, None])
    weight = np.where(all_share[:, None], weight,
                      np.where(ok, weight, 0.0) / np.maximum(w_ok, 1e-30)[:, None])
    src[~borrow] = k[~borrow, None]
    weight[~borrow] = [1.0, 0.0, 0.0, 0.0]
    return ~borrow & traced, src, weight


def _shares(pos_voxel, normals, k, a, share_cos=FAR_SHARE_COS):
    """(len(k),) bool: do receivers k and a (a < 0: none) lie on one surface? Normals within
    share_cos (on the same side of the tangent frame's seam, n.z = 0), k within
    FAR_SHARE_PLANE_VOX of a's tangent plane and FAR_SHARE_DIST_VOX of a."""
    a_ok = np.maximum(a, 0)
    na, nk, d = normals[a_ok], normals[k], pos_voxel[k] - pos_voxel[a_ok]
    ok = (a >= 0) & ((nk * na).sum(1) >= share_cos) & ((nk[:, 2] >= 0) == (na[:, 2] >= 0))
    ok &= np.abs((d * na).sum(1)) <= FAR_SHARE_PLANE_VOX
    return ok & ((d * d).sum(1) <= FAR_SHARE_DIST_VOX ** 2)


class HybridEstimator(AOEstimator):
    """Near field from the triangles, far field from the voxels.

    runtime, volume: as :class:`AOEstimator`; bvh: the :class:`voxao_cl.bvh.BVH` of the same
    mesh; settings: :class:`voxao_cl.ao.AOSettings` with method 'hybrid'.
    """

    def __init__(self, runtime, volume, settings, bvh):
        super().__init__(runtime, volume, settings)
        self.bvh = bvh
        grid = volume.grid
        #: the rays' reach: near_radius_vox (None: auto_near_radius_vox), but never past the AO
        #: radius (a longer ray would count occluders the radius excludes)
        reach = settings.near_radius_vox
        if reach is None:
            reach = self.auto_near_radius_vox(bvh, float(grid.voxel_size))
        self.near_radius_vox = float(min(reach, self.radius_vox))
        self.near_world = self.near_radius_vox * float(grid.voxel_size)
        self.grid_local = bvh.grid_frame(grid)
        #: the clustered meshes' shells that the grid's directions ask beyond the rays'
        #: reach (settings.far_mesh_vox; :meth:`_far_levels`), or (): the voxel far field
        self.far_levels = self._far_levels() if (
            settings.far_mesh_vox and any(settings.near_grid_cells) and
            self.near_radius_vox < self.radius_vox) else ()

    def auto_near_radius_vox(self, bvh, voxel_size: float) -> float:
        """The default reach in voxels: the whole radius when a disc of it on the mesh's surface
        holds at most HYBRID_WHOLE_RADIUS_TRIS triangles, else HYBRID_NEAR_RADIUS_VOX."""
        area = bvh.surface_area
        if not area > 0.0:
            return HYBRID_NEAR_RADIUS_VOX
        in_disc = len(bvh.mesh.faces) / area * np.pi * (self.radius_vox * voxel_size) ** 2
        return self.radius_vox if in_disc <= HYBRID_WHOLE_RADIUS_TRIS else HYBRID_NEAR_RADIUS_VOX

    def _far_levels(self) -> tuple:
        """The shells beyond the near rays, ((cube_vox, start_vox, end_vox), ...): shell l
        ends at twice the previous one's end (the first's is the rays' reach) or at the AO
        radius, and asks the mesh clustered per cube of far_mesh_vox x 2^l voxels, so the
        cube keeps its angle from the shell's distance; it starts half a cube inside the
        previous end (the first: near_overlap_vox inside the rays' reach, as the voxel far
        field would), where a clustered corner may stand in front of the surface. At most
        MAX_FAR_LEVELS, the last taking the rest of the radius."""
        levels, inner, cube = [], self.near_radius_vox, float(self.settings.far_mesh_vox)
        while inner < self.radius_vox and len(levels) < MAX_FAR_LEVELS:
            last = len(levels) == MAX_FAR_LEVELS - 1
            outer = self.radius_vox if last else min(2.0 * inner, self.radius_vox)
            back = self.settings.near_overlap_vox if not levels else 0.5 * cube
            levels.append((cube, max(0.0, inner - back), outer))
            inner, cube = outer, 2.0 * cube
        return tuple(levels)

    @property
    def rays_reach_vox(self) -> float:
        """How far the rays reach, in voxels: the last shell's end, else the near rays'."""
        return self.far_levels[-1][2] if self.far_levels else self.near_radius_vox

    @property
    def covers_radius(self) -> bool:
        """Do the rays reach the whole AO radius (the near rays, or they and the clustered
        meshes' shells beyond them), so no voxel is asked?"""
        return self.rays_reach_vox >= self.radius_vox

    @functools.cached_property
    def far_mesh_buffers(self):
        """``(nodes, tris, levels)`` for cl/hybrid.cl's clustered levels: the stacked BVHs
        (:meth:`voxao_cl.bvh.BVH.clustered_stack`) and the (L, 4) float32 device array of
        each shell's (start, end) in world units and its root (int bits); the BVH's own
        buffers and one unread row without levels. Made once per estimator, not per frame."""
        rt, voxel = self.runtime, float(self.volume.grid.voxel_size)
        table = np.zeros((max(len(self.far_levels), 1), 4), np.float32)
        if not self.far_levels:
            return self.bvh.to_device(rt) + (cla.to_device(rt.queue, table),)
        nodes, tris, roots = self.bvh.clustered_stack(
            rt, [cube * voxel for cube, _, _ in self.far_levels])
        table[:, 0] = [start * voxel for _, start, _ in self.far_levels]
        table[:, 1] = [end * voxel for _, _, end in self.far_levels]
        table.view(np.int32)[:, 2] = roots
        return nodes, tris, cla.to_device(rt.queue, table)

    @functools.cached_property
    def cull_caps(self):
        """(max(C, 1) * 4, 4) float32 device array for cl/hybrid.cl voxao_cull_receiver: per
        cap triangle of the mesh's holes (:attr:`voxao_cl.bvh.BVH.closure`), its corners in
        the BVH's local frame, then a ball that holds it (centre, radius padded for
        rounding)."""
        table = np.zeros((1, 4, 4), np.float32)
        caps = self.bvh.closure.caps if self.bvh.closure.ok else ()
        if len(caps):
            centre = caps.mean(axis=1)
            table = np.zeros((len(caps), 4, 4), np.float32)
            table[:, :3, :3] = self.bvh.to_local(caps)
            table[:, 3, :3] = self.bvh.to_local(centre)
            table[:, 3, 3] = np.linalg.norm(caps - centre[:, None], axis=2).max(axis=1) + \
                1e-4 * self.bvh.diagonal
        return cla.to_device(self.runtime.queue, table.reshape(-1, 4))

    def cull_args(self, eye_world, points=False) -> tuple:
        """voxao_near_rays' ``(caps, n_caps, eye_reach, escape)``: may the rays pass over back
        faces (:mod:`voxao_cl.culling`)? With ``settings.cull_back_faces`` and a closure that
        is ok; in images (``eye_world``, (3,)) only with the eye outside every solid (tested
        once per eye), and each receiver asks whether the eye sees it; for ``points`` each
        asks along its normal, to beyond the mesh (escape: the mesh's bounding ball in the
        local frame). Else n_caps -1. eye_reach: the eye in the local frame, and the shells'
        reach, padded by their largest cube's diagonal (a clustered mesh's corners move that
        far, and its holes with them)."""
        caps, zero = self.cull_caps, np.zeros(4, np.float32)
        off = (caps, np.int32(-1), zero, zero)
        if (eye_world is None and not points) or not (self.settings.cull_back_faces and
                                                      self.bvh.closure.ok):
            return off
        escape = zero
        if points:
            escape = np.empty(4, np.float32)
            escape[:3] = self.bvh.to_local(self.bvh.bounds_world.mean(axis=0))
            escape[3] = 0.5 * 1.01 * self.bvh.diagonal
        else:
            eye = tuple(float(v) for v in np.asarray(eye_world, np.float64).reshape(3))
            if getattr(self, '_eye_tested', (None,))[0] != eye:
                self._eye_tested = (eye, culling.eye_outside(self.bvh.closure, eye))
            if not self._eye_tested[1]:
                return off
        voxel = float(self.volume.grid.voxel_size)
        cube = max([cube for cube, _, _ in self.far_levels] + [0.0])
        eye_reach = np.zeros(4, np.float32)
        if not points:
            eye_reach[:3] = self.bvh.to_local(np.asarray(eye))
        eye_reach[3] = (1.001 * self.rays_reach_vox + np.sqrt(3.0) * cube) * voxel
        return caps, np.int32(len(self.bvh.closure.caps)), eye_reach, escape

    @property
    def kappa(self) -> float:
        """The far-field opening parameter in use (0 = exact, with ``skip=False``)."""
        return float(self.settings.far_field) if self.settings.skip else 0.0

    def _defines(self, local_size, start_level=0, checker=False):
        d = super()._defines(local_size, start_level)
        d['VOXAO_FAR_KAPPA'] = self.kappa
        d['VOXAO_AGGREGATE_FILL'] = float(HYBRID_AGGREGATE_FILL)
        d.update(VOXAO_SPREAD_RINGS=self._spread(self.settings.rings, BIN_RINGS),
                 VOXAO_SPREAD_SECTORS=self._spread(self.settings.sectors, BIN_SECTORS))
        far_start = max(0.0, self.rays_reach_vox - self.settings.near_overlap_vox)
        if self.covers_radius:  # no voxel sum: every element is nearer than the start
            far_start = self.radius_vox + 1.0
        # the one-traversal near rays only where one item traces all its bins (their private
        # arrays of rays would otherwise weigh on every GPU work-item that never uses them)
        d.update(VOXAO_FAR_START=float(far_start), VOXAO_FAR_OWN_HITS=self.far_own_hits(),
                 VOXAO_FAR_SHARE_COS=self.far_share_cos(),
                 VOXAO_NEAR_RAYS_PER_BIN=self.rays_per_bin(),
                 VOXAO_NEAR_GRID=int(any(self.settings.near_grid_cells)),
                 VOXAO_NEAR_GRID_ROWS=self.settings.near_grid_cells[0],
                 VOXAO_NEAR_GRID_COLS=self.settings.near_grid_cells[1],
                 VOXAO_NEAR_CHECKER=int(checker),
                 VOXAO_MID_LEVELS=len(self.far_levels),
                 VOXAO_NEAR_INTERLEAVE=self.near_interleave(),
                 VOXAO_NEAR_PACKET=int(self._near_per_item()))
        return d

    @staticmethod
    def _spread(fine: int, base: int) -> int:
        """Fine bins per coarse bin along one axis for the far field's aggregates (cl/ao.h
        VOXAO_SPREAD_RINGS): as many as make up one of the voxel methods' ``base`` bins, 1
        when ``fine`` is no whole multiple of it."""
        return fine // base if fine > base and fine % base == 0 else 1

    def checker(self, image_size, gbuffer) -> bool:
        """Do the near rays of a frame of ``image_size`` with ``gbuffer`` take the
        checkerboard (cl/hybrid.cl VOXAO_NEAR_CHECKER)? In images whose denoise fills the
        holes (``denoise_px`` >= 1), when ``settings.near_checker``."""
        return bool(self.settings.near_checker and self.settings.denoise_px >= 1 and
                    image_size and gbuffer is not None)

    def near_interleave(self) -> int:
        """Width in pixels of the square over which the near rays' rotations of an image are
        interleaved (cl/hybrid.cl voxao_near_rotation): the denoise's window, 1 = none."""
        return 2 * int(self.settings.denoise_px) + 1 if NEAR_INTERLEAVE else 1

    def far_own_hits(self) -> int:
        """The most near hits of a receiver that borrows or lends far bins: FAR_OWN_HITS of
        the voxel methods' BIN_RINGS x BIN_SECTORS (32) directions, scaled to the directions
        traced, so the same share of its hemisphere closed nearby whatever the bins and
        rays."""
        dirs = self.settings.rings * self.settings.sectors * self.rays_per_bin()
        return int(FAR_OWN_HITS * dirs // (BIN_RINGS * BIN_SECTORS))

    def far_share_cos(self) -> float:
        """The least cosine between the normals of a receiver and an anchor it borrows far
        bins from: FAR_SHARE_COS's angle over the bins' fineness against the voxel methods'
        4 x 8 (8 x 16: half of it, cos 0.995). Why: a turn of the tangent frame moves the
        borrowed bins by that angle, a larger part of a finer bin (nine scenes, three repeats:
        mean RMSE 0.0078 -> 0.0077, the bunny 0.0089 -> 0.0086, homer 0.0091 -> 0.0087, frame
        1.01x)."""
        fine = max(self.settings.rings / BIN_RINGS, self.settings.sectors / BIN_SECTORS, 1.0)
        return float(np.cos(np.arccos(FAR_SHARE_COS) / fine))

    def rays_per_bin(self) -> int:
        """Near-field directions tested per bin: the grid's rows x columns, else
        ``near_rays``."""
        rows, cols = self.settings.near_grid_cells
        return rows * cols if rows else int(self.settings.near_rays)

    def _near_per_item(self) -> bool:
        """Does one near-ray work-item trace all the bins of its receiver (CPU devices, and
        the grid everywhere: its cells are rasterised per triangle)?"""
        return bool((NEAR_BINS_PER_ITEM and self.runtime.is_cpu) or
                    any(self.settings.near_grid_cells))

    def eps_world(self, eye_distance_world: float) -> float:
        """Ray origin offset for receivers up to ``eye_distance_world`` from the eye."""
        return NEAR_OFFSET * self.bvh.diagonal + NEAR_OFFSET_ULPS * eye_distance_world

    def run(self, pos_voxel, normal_list, n, pixel_list=None, eye_distance_world=0.0,
            image_size=None, gbuffer=None, eye_world=None):
        """Occlusion sums (n,) float32 (device array) and stats for n receivers on the true
        surface. pixel_list: (n,) int32 device array of pixel indices (the sample keys;
        default 0..n-1). image_size: (width, height) of the image in pixels, when the
        receivers are its pixels: then the far field is summed sparsely
        (``settings.far_stride``). gbuffer: the image's :class:`voxao_cl.gbuffer.GBuffer`
        (device buffers): with it, the near rays take the checkerboard (:meth:`checker`), and
        the receivers it leaves to the denoise get NaN. eye_world: (3,) the eye of an image
        (its rays may then pass over back faces, :meth:`cull_args`; points may without)."""
        rt, queue = self.runtime, self.runtime.queue
        self.check_storage()
        occlusion = cla.zeros(queue, max(n, 1), np.float32)
        work = cla.zeros(queue, max(n, 1) * 4, np.uint32)
        stats = {'schedule': 'item', 'radius_voxels': float(self.radius_vox), 'ao_ms': 0.0,
                 'skip': bool(self.settings.skip), 'far_field': self.kappa,
                 'near_radius_world': self.near_world,
                 'far_levels': [list(level) for level in self.far_levels]}
        if n == 0:
            return occlusion, stats
        own_pixel_list = pixel_list is None
        if own_pixel_list:
            pixel_list = cla.arange(queue, 0, max(n, 1), 1, dtype=np.int32)
        bins = self.settings.rings * self.settings.sectors
        near_hits = cla.empty(queue, max(n, 1) * bins, np.uint8)
        stats['device_bytes_ao'] = occlusion.nbytes + work.nbytes + near_hits.nbytes + (
            pixel_list.nbytes if own_pixel_list else 0)
        in_image = bool(image_size) and not own_pixel_list  # the pixel list indexes an image
        checker = in_image and self.checker(image_size, gbuffer)
        defines = self._defines(HYBRID_LOCAL_SIZE,
                                self.pyramid.start_level(self.radius_vox, 1), checker)
        size = tuple(int(v) for v in image_size) if in_image else None
        stride = int(self.settings.far_stride)
        sparse = in_image and (stride > 1 or checker)  # the plan's path (_run_sparse)
        receiver_at, traced, traced_count_dev = self._image_plans(
            pixel_list, n, size, defines, gbuffer if checker else None, stats) if sparse \
            else (None, None, None)
        # the kernels read the plan only on the checkerboard; without it, any buffer will do
        plan = traced if checker else near_hits
        cull = self.cull_args(eye_world if in_image else None, points=not in_image)
        stats['cull_back_faces'] = bool(cull[1] >= 0)
        launch_near, launch = self._launchers(
            (pos_voxel, normal_list, pixel_list, near_hits, occlusion, work), defines,
            eye_distance_world, stats, size[0] if in_image else 0, plan, cull)
        if sparse:
            self._run_sparse(pos_voxel, normal_list, n, pixel_list, size, stride, occlusion,
                             work, stats, launch_near, near_hits, defines, receiver_at, plan)
            stats['ao_launches'] += int(checker)  # and the checkerboard's plan
        else:
            run_in_chunks(rt, n, launch, stats)
        totals = work_totals(rt, work, n)
        traced_count = int(rt.to_host(traced_count_dev)[0]) if checker else n
        stats.update(voxel_lookups=int(totals[0]), far_terms=int(totals[1]),
                     nodes_skipped_empty=int(totals[2]), nodes_visited=int(totals[3]),
                     near_rays=traced_count * bins * self.rays_per_bin(),
                     near_traced=traced_count, near_checker=checker)
        stats['lookups_per_s'] = stats['voxel_lookups'] / max(stats['ao_ms'] * 1e-3, 1e-12)
        return occlusion, stats

    def _image_plans(self, pixel_list, n, image_size, defines, gbuffer, stats):
        """The plans of an image's receivers before their near rays: ``(receiver_at, traced,
        traced_count)``, :meth:`receiver_map`'s map and, with ``gbuffer`` (on the
        checkerboard), cl/denoise.cl voxao_checker_plan's (n,) uint8 plan and (1,) int32
        count of its traced receivers (else None, None). Adds their kernel milliseconds
        (``plan_ms``) and bytes to ``stats``."""
        receiver_at, stats['plan_ms'] = self.receiver_map(pixel_list, n, image_size, defines)
        stats['device_bytes_ao'] += receiver_at.nbytes
        if gbuffer is None:
            return receiver_at, None, None
        traced, count, event = checker_plan_device(self.runtime, gbuffer, pixel_list, n,
                                                   receiver_at, self.settings.denoise_px)
        stats['plan_ms'] += event_ms(event)
        stats['device_bytes_ao'] += traced.nbytes
        return receiver_at, traced, count

    def _launchers(self, buffers, defines, eye_distance_world, stats, pattern_width, traced,
                   cull):
        """``(launch_near, launch)`` over receivers [k0, k0 + m) of the device ``buffers``
        (positions, normals, pixel list, near hits, occlusion, work counters; pattern_width:
        the image's width when the pixel list indexes one, else 0; traced: the
        checkerboard's (n,) uint8 plan, any buffer without it, as the kernel then never
        reads it; cull: :meth:`cull_args`): the near rays
        alone, or the near rays then the far field and combination, chained. Each waits for
        its chunk, adds its kernel times to ``stats`` and returns milliseconds."""
        rt = self.runtime
        pos_voxel, normal_list, pixel_list, near_hits, occlusion, work = buffers
        storage, pyramid = self.volume.storage, self.pyramid
        nodes, tris = self.bvh.to_device(rt)
        mid_nodes, mid_tris, mid_levels = self.far_mesh_buffers
        bins = self.settings.rings * self.settings.sectors
        near = rt.kernel('hybrid.cl', 'voxao_near_rays', **defines)
        far = rt.kernel('hybrid.cl', 'voxao_ao_hybrid', **defines)
        near_local = rt.local_size(HYBRID_LOCAL_SIZE, near)  # clipped to the device and kernel
        far_local = rt.local_size(HYBRID_LOCAL_SIZE, far)
        eps = np.float32(self.eps_world(eye_distance_world))
        seed = np.uint32(int(self.settings.seed) & 0xFFFFFFFF)
        stats['near_ms'] = stats['far_ms'] = 0.0

        def enqueue_near(k0, m):  # near rays of receivers [k0, k0 + m); not waited for
            pos, nrm, pix, hits = (
                sub_region(buf, k0, m, width) for buf, width in
                ((pos_voxel.data, 16), (normal_list.data, 16), (pixel_list.data, 4),
                 (near_hits.data, bins)))
            plan = sub_region(traced.data, k0, m, 1)
            per_item = self._near_per_item()  # one item traces all its bins
            return rt.launch(near, (m, 1 if per_item else bins), (near_local, 1), pos, nrm,
                             np.int32(m), nodes, tris, pix, self.grid_local,
                             np.float32(self.near_world), eps, seed, np.int32(pattern_width),
                             plan, mid_nodes, mid_tris, mid_levels.data, cull[0].data,
                             *cull[1:], hits)

        def launch_near(k0, m):
            e = enqueue_near(k0, m)
            stats['near_ms'] += event_ms(e)
            return event_ms(e)

        def launch(k0, m):  # near rays, then far field and combination, chained
            e_near = enqueue_near(k0, m)
            pos, nrm, hits, occ, wrk = (
                sub_region(buf, k0, m, width) for buf, width in
                ((pos_voxel.data, 16), (normal_list.data, 16), (near_hits.data, bins),
                 (occlusion.data, 4), (work.data, 16)))
            e_far = rt.launch(far, m, far_local, pos, nrm, np.int32(m), storage.mem,
                              np.asarray(storage.dims4, np.int32), np.float32(self.radius_vox),
                              occ, wrk, *pyramid.kernel_args(), hits, wait_for=[e_near])
            ms_near, ms_far = event_ms(e_near), event_ms(e_far)  # the chunk's one wait
            stats['near_ms'] += ms_near
            stats['far_ms'] += ms_far
            return ms_near + ms_far
        return launch_near, launch

    def receiver_map(self, pixel_list, n, image_size, defines):
        """``(receiver_at, ms)``: the (width * height,) int32 device map of each pixel's
        receiver (-1: none) for the n receivers at the device ``pixel_list`` of an image of
        ``image_size`` (width, height) (cl/hybrid.cl voxao_receiver_map)."""
        rt = self.runtime
        width, height = image_size
        receiver_at = cla.empty(rt.queue, width * height, np.int32)
        map_k = rt.kernel('hybrid.cl', 'voxao_receiver_map', **defines)
        e_map = rt.launch(map_k, n, rt.local_size(HYBRID_LOCAL_SIZE, map_k), np.int32(n),
                          pixel_list.data, receiver_at.data,
                          wait_for=receiver_at.fill(np.int32(-1)).events[-1:])
        return receiver_at, event_ms(e_map)

    def far_plan(self, pos_voxel, normal_list, n, pixel_list, near_hits, image_size, stride,
                 defines, receiver_at, traced):
        """The sparse far field's plan for n receivers of an image (cl/hybrid.cl
        voxao_far_plan; :func:`far_sources` is the same in numpy): ``((far_src, far_weight,
        far_need, far_count), ms)``, device arrays (n * 4,) int32 receiver indices,
        (n * 4,) float32 weights, (n,) uint8 flags (does receiver k sum its own far field?)
        and (1,) int32 their count, and the kernel's milliseconds.

        near_hits: (n * bins,) uint8 device array of the near rays' hits; image_size:
        (width, height) in pixels; stride: the anchors' spacing in pixels; defines: the
        frame's kernel defines (:meth:`run`'s); receiver_at: :meth:`receiver_map`'s map;
        traced: the checkerboard's (n,) uint8 plan (read only with its defines)."""
        rt, queue = self.runtime, self.runtime.queue
        width, height = image_size
        plan = (cla.empty(queue, 4 * n, np.int32), cla.empty(queue, 4 * n, np.float32),
                cla.empty(queue, n, np.uint8), cla.zeros(queue, 1, np.int32))
        plan_k = rt.kernel('hybrid.cl', 'voxao_far_plan', **defines)
        e_plan = rt.launch(plan_k, n, rt.local_size(HYBRID_LOCAL_SIZE, plan_k), np.int32(n),
                           pixel_list.data, pos_voxel.data, normal_list.data, near_hits.data,
                           receiver_at.data, np.int32(width), np.int32(height),
                           np.int32(stride), traced.data, *(a.data for a in plan))
        return plan, event_ms(e_plan)

    def _run_sparse(self, pos_voxel, normal_list, n, pixel_list, image_size, stride,
                    occlusion, work, stats, launch_near, near_hits, defines, receiver_at,
                    traced):
        """Near rays for every receiver (``launch_near(k0, m)``, as :meth:`run` launches
        them; on the checkerboard, those ``traced`` marks), the plan (cl/hybrid.cl
        voxao_far_plan, over :meth:`receiver_map`'s ``receiver_at``), the far field of the
        receivers it marks, then the bins blended and combined per receiver (NaN for those
        the checkerboard leaves to the denoise). Every buffer stays on the device (only the
        count of far-field receivers comes back, for the stats)."""
        rt, queue = self.runtime, self.runtime.queue
        storage, pyramid = self.volume.storage, self.pyramid
        bins = self.settings.rings * self.settings.sectors
        far_bins = cla.empty(queue, n * bins, np.float32)
        run_in_chunks(rt, n, launch_near, stats)
        launches = stats['ao_launches']
        (far_src, far_weight, far_need, far_count), plan_ms = self.far_plan(
            pos_voxel, normal_list, n, pixel_list, near_hits, image_size, stride, defines,
            receiver_at, traced)
        stats['plan_ms'] += plan_ms
        stats['device_bytes_ao'] += far_bins.nbytes + far_src.nbytes + far_weight.nbytes + \
            far_need.nbytes
        far_kernel = rt.kernel('hybrid.cl', 'voxao_far_bins', **defines)
        far_local = rt.local_size(HYBRID_LOCAL_SIZE, far_kernel)

        def launch_far_chunk(k0, m):
            pos, nrm, need, fb, wrk = (
                sub_region(buf, k0, m, width_b) for buf, width_b in
                ((pos_voxel.data, 16), (normal_list.data, 16), (far_need.data, 1),
                 (far_bins.data, 4 * bins), (work.data, 16)))
            e = rt.launch(far_kernel, m, far_local, pos, nrm, need, np.int32(m), storage.mem,
                          np.asarray(storage.dims4, np.int32),
                          np.float32(self.radius_vox), fb, wrk, *pyramid.kernel_args())
            stats['far_ms'] += event_ms(e)
            return event_ms(e)
        run_in_chunks(rt, n, launch_far_chunk, stats)
        launches += stats['ao_launches']
        resolve = rt.kernel('hybrid.cl', 'voxao_resolve_bins', **defines)
        e = rt.launch(resolve, n, rt.local_size(HYBRID_LOCAL_SIZE, resolve), np.int32(n),
                      far_src.data, far_weight.data, far_bins.data, near_hits.data,
                      traced.data, occlusion.data)
        stats['resolve_ms'] = event_ms(e)
        stats['ao_ms'] += stats['plan_ms'] + stats['resolve_ms']
        stats['ao_launches'] = launches + 3  # and the map, the plan and the blend
        stats.update(far_receivers=int(rt.to_host(far_count)[0]), far_stride=stride)

    def occlusion_voxel(self, pos_voxel, normals):
        n = len(pos_voxel)
        grid = self.volume.grid
        # no eye here: the points' reach from the BVH origin sizes their float32 rounding
        reach = np.linalg.norm(np.asarray(pos_voxel, np.float64) * grid.voxel_size
                               + grid.origin_world - self.bvh.origin_world, axis=1)
        occ, stats = self.run(*self.receivers_on_device(pos_voxel, normals), n,
                              eye_distance_world=float(reach.max()) if n else 0.0)
        return self.runtime.to_host(occ, n), stats

    @classmethod
    def for_scene(cls, inputs, settings) -> 'HybridEstimator':
        return cls(inputs.runtime, inputs.volume, settings, inputs.bvh)

    def run_receivers(self, receivers, frame):
        return self.run(receivers.pos_voxel, receivers.normal_list, receivers.count,
                        receivers.pixel_list, frame.max_eye_distance_world,
                        image_size=(frame.camera.width, frame.camera.height),
                        gbuffer=frame.gbuffer, eye_world=frame.camera.eye)

    def shade(self, frame):
        """As :meth:`AOEstimator.shade`, then the edge-aware smoothing of the near-field
        noise over the frame's positions and normals (``settings.denoise_px``)."""
        self.check_storage()
        receivers = frame.receivers()
        occlusion, stats = self.run_receivers(receivers, frame)
        stats = {**receivers.stats, **stats}
        image, event = frame.scatter_device(occlusion, receivers,
                                            holes=bool(stats.get('near_checker')))
        stats['device_bytes_ao'] = stats.get('device_bytes_ao', 0) + image.nbytes
        if stats['pixels_shaded'] and self.settings.denoise_px:
            image, event = denoise_device(self.runtime, image, frame.gbuffer,
                                          self.settings.denoise_px, wait_for=[event])
            stats['device_bytes_ao'] += image.nbytes
            visibility = frame.to_host(image, [event])
            stats['denoise_ms'] = event_ms(event)
            return visibility, stats
        return frame.to_host(image, [event] if event else None), stats
