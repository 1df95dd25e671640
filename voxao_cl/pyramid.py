"""The element pyramid: per brick of the gradient volume, how many elements it holds and
their per-group aggregates, level by level (cl/pyramid.cl), so the AO sums skip empty space
and sum far nodes as aggregates."""
from __future__ import annotations

import time

import numpy as np

from . import constants
from .runtime import event_ms

try:
    import pyopencl as cl
    import pyopencl.array as cla
except Exception:  # pragma: no cover - reported by runtime.get_runtime
    cl = cla = None


class ElementPyramid:
    """Per-brick element counts and group aggregates, level by level (cl/pyramid.cl).

    Level 0 nodes are bricks of ``BRICK``^3 voxels, each further level 2x coarser, up to the
    level whose grid is at most 4 nodes along every axis. ``levels`` (L, 4) int32 rows are
    (nx, ny, nz, first node index); ``oct_vec``/``oct_pos`` hold GROUPS float4 per node, one
    per group of similarly facing elements (summed area-weighted normal and weight; centroid
    in voxel coordinates); ``count`` the elements. The elements and centroids sit
    ``face_offset_vox`` from their voxel centres and ``inset_vox`` back along their normals.
    With ``normals_bvh`` (the :class:`voxao_cl.bvh.BVH` of the voxelized mesh) the listed
    elements take the mesh's normals (:meth:`take_mesh_normals`); the aggregates keep the
    gradient's. ``fold_area``: elements smaller than this (|e|, voxel faces) are left out of
    their brick's list and the brick's others carry their area (cl/pyramid.cl,
    VOXAO_FOLD_AREA); the aggregates and ``count`` keep every element.
    """

    BRICK, GROUPING, GROUPS = constants.BRICK_VOX, constants.GROUPING, constants.GROUPS
    MAX_LEVELS = 9  # the traversal stack in ao.cl holds 7 entries per level
    LOCAL = (4, 4, 4)

    def __init__(self, runtime, volume, face_offset_vox=constants.FACE_OFFSET_VOX,
                 inset_vox=0.0, normals_bvh=None, fold_area=0.0):
        t0 = time.perf_counter()
        self.runtime = runtime
        # where the elements sit (cl/common.h, voxao_element_position): the brick sums and the
        # element lists place them so; every kernel here builds with it, so that one program
        # serves the whole pyramid (the coarser levels only add up the bricks)
        self.placement = dict(VOXAO_FACE_OFFSET=float(face_offset_vox),
                              VOXAO_ELEMENT_INSET=float(inset_vox),
                              VOXAO_FOLD_AREA=float(fold_area))
        queue = runtime.queue
        dims = np.array(volume.grid.dims)
        level_dims = [-(-dims // self.BRICK)]
        while level_dims[-1].max() > 4 and len(level_dims) < self.MAX_LEVELS:
            level_dims.append(-(-level_dims[-1] // 2))
        offsets = np.cumsum([0] + [int(np.prod(d)) for d in level_dims])
        self.levels = np.array([[*d, off] for d, off in zip(level_dims, offsets)], np.int32)
        n_nodes = int(offsets[-1])
        # every node is written by the kernels below; zeros only where a simulator would
        # flag the untouched padding of a float4 as uninitialised
        alloc = cla.zeros if runtime.is_simulator else cla.empty
        self.oct_vec = alloc(queue, n_nodes * self.GROUPS * 4, np.float32)
        self.oct_pos = alloc(queue, n_nodes * self.GROUPS * 4, np.float32)
        self.count = alloc(queue, n_nodes, np.uint32)
        self.levels_dev = cla.to_device(queue, self.levels)
        self.build_ms = sum(event_ms(e) for e in self._build(volume))
        self.bricks = int(np.prod(level_dims[0]))
        brick_counts = self.count[:self.bricks].get()
        self.empty_bricks = int((brick_counts == 0).sum())
        list_counts, ms = self._fold_counts(volume, brick_counts)
        self.build_ms += ms + self._build_lists(volume, list_counts)
        self.elements_folded = int(brick_counts.sum(dtype=np.int64)) - self.elements
        self.normals_from_mesh, self.mesh_normals_ms = None, 0.0
        if normals_bvh is not None:
            self.mesh_normals_ms = self.take_mesh_normals(normals_bvh, volume.grid)
            self.build_ms += self.mesh_normals_ms
        self.wall_ms = 1e3 * (time.perf_counter() - t0)

    def _fold_counts(self, volume, brick_counts):
        """(the device array of each brick's listed elements, its host copy) and the
        kernel's milliseconds: ``count``'s bricks when nothing is folded, else
        cl/pyramid.cl voxao_pyramid_fold_counts."""
        if not self.placement['VOXAO_FOLD_AREA'] > 0.0:
            return (self.count, brick_counts), 0.0
        rt, level0 = self.runtime, self.levels[0]
        listed = cla.empty(rt.queue, max(self.bricks, 1), np.uint32)
        kern = rt.kernel('pyramid.cl', 'voxao_pyramid_fold_counts', **self.placement)
        ms = event_ms(rt.launch(kern, level0[:3], rt.local_shape(self.LOCAL, kern),
                                volume.elements_buffer.data,
                                np.array([*volume.grid.dims, 0], np.int32), level0, listed.data))
        return (listed, listed.get()[:self.bricks]), ms

    def _build_lists(self, volume, list_counts):
        """The bricks' element lists (cl/pyramid.cl voxao_pyramid_lists): ``elem_first``
        (bricks + 1,) uint32 offsets, the exclusive prefix sum of the bricks' list counts (made
        on the device), and ``elem`` (2 float4 per element). ``list_counts``: (the device
        array of the bricks' counts, from index 0 as level 0's nodes are; their host copy,
        which sizes ``elem``). Returns the kernels' milliseconds."""
        rt, queue, level0 = self.runtime, self.runtime.queue, self.levels[0]
        counts_dev, counts_host = list_counts
        self.elements = int(np.asarray(counts_host, np.int64).sum())
        n_rows = int(level0[1] * level0[2])
        row_first = cla.empty(queue, n_rows + 1, np.uint32)
        self.elem_first = cla.empty(queue, self.bricks + 1, np.uint32)
        alloc = cla.zeros if rt.is_simulator else cla.empty
        self.elem = alloc(queue, max(self.elements, 1) * 8, np.float32)
        k_rows, k_scan, k_offsets, k_lists = (
            rt.kernel('pyramid.cl', name, **self.placement) for name in
            ('voxao_pyramid_row_totals', 'voxao_pyramid_scan_rows', 'voxao_pyramid_offsets',
             'voxao_pyramid_lists'))
        events = [rt.launch(k_rows, n_rows, rt.local_size(64, k_rows), counts_dev.data,
                            level0, row_first.data)]
        events.append(rt.launch(k_scan, 1, 1, row_first.data, np.int32(n_rows),
                                wait_for=events[-1:]))
        events.append(rt.launch(k_offsets, n_rows + 1, rt.local_size(64, k_offsets),
                                counts_dev.data, level0, row_first.data, self.elem_first.data,
                                wait_for=events[-1:]))
        events.append(rt.launch(k_lists, level0[:3], rt.local_shape(self.LOCAL, k_lists),
                                volume.elements_buffer.data,
                                np.array([*volume.grid.dims, 0], np.int32), level0,
                                self.elem_first.data, self.elem.data, wait_for=events[-1:]))
        return sum(event_ms(e) for e in events)

    def take_mesh_normals(self, bvh, grid) -> float:
        """Turn every listed element to the geometric normal of the mesh triangle nearest
        along its gradient normal, within :data:`voxao_cl.constants.ELEMENT_NORMAL_REACH_VOX`
        either way, on the gradient's side (cl/element_normals.cl; area and position kept, an
        element with no such triangle keeps its normal). ``bvh``: the BVH of the mesh
        ``grid`` voxelizes. Sets ``normals_from_mesh`` (the elements turned); returns the
        kernel's milliseconds."""
        rt = self.runtime
        taken = cla.zeros(rt.queue, 1, np.uint32)
        ms = 0.0
        if self.elements:
            kern = rt.kernel('element_normals.cl', 'voxao_element_normals',
                             VOXAO_NORMAL_REACH=float(constants.ELEMENT_NORMAL_REACH_VOX))
            nodes, tris = bvh.to_device(rt)
            ms = event_ms(rt.launch(kern, self.elements, rt.local_size(64, kern),
                                    self.elem.data, np.uint32(self.elements), nodes, tris,
                                    bvh.grid_frame(grid), taken.data))
        self.normals_from_mesh = int(taken.get()[0])
        return ms

    def kernel_args(self) -> list:
        """The buffers the AO kernels take after their own (``VOXAO_PYRAMID_PARAMS`` of
        cl/ao.cl): levels, group aggregates, counts, element lists."""
        return [self.levels_dev.data, self.oct_vec.data, self.oct_pos.data, self.count.data,
                self.elem_first.data, self.elem.data]

    def _build(self, volume):
        """Enqueue the brick sums and then each coarser level; returns the events."""
        rt = self.runtime
        bricks = rt.kernel('pyramid.cl', 'voxao_pyramid_bricks', **self.placement)
        parents = rt.kernel('pyramid.cl', 'voxao_pyramid_parents', **self.placement)
        self.local = (rt.local_shape(self.LOCAL, bricks), rt.local_shape(self.LOCAL, parents))
        bufs = (self.oct_vec.data, self.oct_pos.data, self.count.data)
        events = [rt.launch(bricks, self.levels[0][:3], self.local[0],
                            volume.elements_buffer.data, np.array([*volume.grid.dims, 0], np.int32),
                            self.levels[0], *bufs)]
        for child, parent in zip(self.levels[:-1], self.levels[1:]):
            events.append(rt.launch(parents, parent[:3], self.local[1], child, parent, *bufs,
                                    wait_for=events[-1:]))
        return events

    def start_level(self, radius_vox: float, items: int) -> int:
        """The level whose nodes spread one pixel's neighbourhood over ``items`` work-items:
        the coarsest level that still gives each item at least two start nodes (the top level
        for one item per pixel)."""
        if items <= 1:
            return len(self.levels) - 1
        for level in range(len(self.levels) - 1, -1, -1):
            size = self.BRICK << level
            if (2.0 * radius_vox / size + 1.0) ** 3 >= 2 * items:
                return level
        return 0

    @property
    def stats(self) -> dict:
        return {'pyramid_ms': self.build_ms, 'pyramid_wall_ms': self.wall_ms,
                'pyramid_levels': len(self.levels),
                'bricks': self.bricks, 'bricks_empty': self.empty_bricks,
                'pyramid_elements': self.elements, 'elements_folded': self.elements_folded,
                'elements_mesh_normals': self.normals_from_mesh,
                'element_normals_ms': self.mesh_normals_ms,
                'pyramid_bytes': int(self.oct_vec.nbytes * 2 + self.count.nbytes
                                     + self.elem_first.nbytes + self.elem.nbytes)}
