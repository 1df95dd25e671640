"""A bounding volume hierarchy over a triangle mesh, built on the host with numpy (LBVH).

Build (Karras 2012 style, vectorised level by level): triangles are sorted by the 30-bit Morton
code of their centroid (10 bits per axis over the centroid box); a node covering the sorted
range [lo, hi) splits where the highest differing Morton bit of its range changes (at the
middle when all codes are equal); ranges of at most ``leaf_size`` (default ``LEAF_SIZE``)
triangles become leaves.

Precision: vertices are stored relative to ``origin_world`` (float64 centre of the mesh box),
subtracted in float64 and only then rounded to float32; rays are converted the same way, so
scenes far from the world origin keep their precision. Bounds are exact float32 min/max of the
stored vertices.

Device layout (``cl/bvh.h`` reads it):

* ``nodes``: 4 float4 per inner node; node i holds its two children c = 0 (left), 1 (right):
  ``nodes[4i + 2c]   = (min.x, min.y, min.z, tag(ref))``
  ``nodes[4i + 2c+1] = (max.x, max.y, max.z, tag(count))``
  count > 0: a leaf of ``count`` triangles starting at stored triangle ``ref``;
  count == 0: an inner node with index ``ref``; count < 0: empty (only in one-triangle trees).
  Node 0 is the root.
* ``tris``: 3 float4 per stored triangle (corners v0, v1, v2 relative to the origin);
  ``v0.w = tag(original face index)``, ``v1.w`` = the radius of a sphere about the float32
  centroid ``(v0 + v1 + v2) / 3`` that holds the corners (:func:`bounding_radii`; the near
  rays' culling reads it), ``v2.w = 0``.
* ``tag(i)`` = the int32 bits ``i ^ INT_TAG`` read as float32 (``VOXAO_BVH_INT`` decodes):
  raw small integers would be denormal floats, and the w lanes take part in the kernels'
  float4 arithmetic, where each denormal operand costs a slow microcode assist on x86 CPUs.
"""
from __future__ import annotations

import functools
import time
import weakref

import numpy as np

from . import culling
from .errors import VoxaoError
from .constants import BVH_STACK_SIZE, INT_TAG
from .mesh import as_mesh

#: Triangles per leaf at most. 8: the hybrid's near rays test all of a receiver's rays in one
#: traversal (cl/bvh.h voxao_bvh_any_rays), for which a node costs more than a triangle seen
#: (near rays against 4: median 0.96x on the nine benchmark scenes, the bunny 0.91x, the demo
#: 1.04x; the same hits, the G-buffer the same). Full-length rays (the reference tracer) are
#: 1-3% faster at TRACE_LEAF_SIZE: voxao_cl.reference builds its own BVHs so, and
#: benchmarks/vs_embree.py gives one to its ray-traced baseline.
LEAF_SIZE = 8
TRACE_LEAF_SIZE = 4
#: Depth of the private traversal stack in cl/bvh.h; the builder guarantees every root-to-leaf
#: path has fewer inner nodes than this.
STACK_SIZE = BVH_STACK_SIZE


def _spread_bits(v: np.ndarray) -> np.ndarray:
    """Spread the low 10 bits of v so that two zero bits separate each (for Morton codes)."""
    v = v.astype(np.uint32) & np.uint32(0x3FF)
    v = (v | (v << np.uint32(16))) & np.uint32(0x030000FF)
    v = (v | (v << np.uint32(8))) & np.uint32(0x0300F00F)
    v = (v | (v << np.uint32(4))) & np.uint32(0x030C30C3)
    v = (v | (v << np.uint32(2))) & np.uint32(0x09249249)
    return v


def morton_codes(points: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """30-bit Morton codes (uint32) of (N, 3) points quantised to 1024 cells per axis of [lo, hi]."""
    extent = np.where(hi - lo > 0, hi - lo, 1.0)
    q = np.clip(((points - lo) / extent * 1024.0).astype(np.int64), 0, 1023)
    return (_spread_bits(q[:, 0]) << np.uint32(2)) | (_spread_bits(q[:, 1]) << np.uint32(1)) \
        | _spread_bits(q[:, 2])


def _range_reduce(values: np.ndarray, lo: np.ndarray, hi: np.ndarray, ufunc) -> np.ndarray:
    """ufunc-reduce of values[lo_k:hi_k] for sorted, disjoint, non-empty ranges."""
    padded = np.concatenate([values, values[:1]])
    idx = np.empty(2 * len(lo), np.int64)
    idx[0::2] = lo
    idx[1::2] = hi
    return ufunc.reduceat(padded, idx, axis=0)[0::2]


class BVH:
    """A binary BVH over a mesh, with leaves of at most ``leaf_size`` triangles.

    Host-side arrays (all in the local frame, i.e. world minus ``origin_world``):

    * ``origin_world`` (3,) float64: the local origin (centre of the mesh box).
    * ``tri_order`` (F,) int64: original face index of each stored triangle.
    * ``tri_vertices`` (F, 3, 3) float32: stored triangle corners, local frame.
    * ``child_bounds`` (M, 2, 2, 3) float32: [node, child, min/max, xyz].
    * ``child_ref`` / ``child_count`` (M, 2) int32: see the module docstring.
    * ``depth``: inner nodes on the longest root-to-leaf path.
    * ``build_ms``: host build time in milliseconds.
    """

    def __init__(self, mesh, name: str = 'mesh', leaf_size: int = LEAF_SIZE,
                 origin_world=None):
        t0 = time.perf_counter()
        self.leaf_size = int(leaf_size)
        if self.leaf_size < 1:
            raise VoxaoError(f'leaf_size must be at least 1, got {leaf_size}')
        mesh = as_mesh(mesh, name=name)
        self.mesh = mesh
        self.bounds_world = mesh.bounds
        self.diagonal = float(np.linalg.norm(self.bounds_world[1] - self.bounds_world[0]))
        self.origin_world = self.bounds_world.mean(axis=0) if origin_world is None else \
            np.asarray(origin_world, np.float64).reshape(3)
        tris64 = mesh.triangles - self.origin_world            # float64 subtraction first
        tris = tris64.astype(np.float32)
        n = len(tris)
        if n >= 2 ** 31 - 1:
            raise VoxaoError(f'{mesh.name}: {n} triangles is too many for the BVH (< 2^31)')
        # corner by corner: numpy's reductions over a middle axis of 3 took 5x as long
        tmin = np.minimum(np.minimum(tris[:, 0], tris[:, 1]), tris[:, 2])
        tmax = np.maximum(np.maximum(tris[:, 0], tris[:, 1]), tris[:, 2])
        centroid = (tris64[:, 0] + tris64[:, 1] + tris64[:, 2]) / 3.0
        codes = morton_codes(centroid, centroid.min(axis=0), centroid.max(axis=0))
        order = np.argsort(codes, kind='stable')
        codes = codes[order].astype(np.int64)
        tmin, tmax = tmin[order], tmax[order]
        self.tri_order = order.astype(np.int64)
        self.tri_vertices = np.ascontiguousarray(tris[order])
        self._build(codes, tmin, tmax)
        self.build_ms = (time.perf_counter() - t0) * 1e3
        self._device = weakref.WeakKeyDictionary()
        self._clustered = {}
        self._stacks = weakref.WeakKeyDictionary()

    # -- build ---------------------------------------------------------------------------
    def _build(self, codes, tmin, tmax):
        """Top-down, level by level: the splits and node ids; then the boxes bottom-up (the
        leaves' from their triangles in one pass, each inner child's from its node's two
        children): the same boxes as reducing every child's triangle range on every level,
        which read every triangle once per level (with the corner-by-corner reductions in
        __init__, the bunny's build went 56 -> 38 ms, the same tree)."""
        n = len(codes)
        refs, counts, ranges = [], [], []
        f_lo = np.array([0], np.int64)
        f_hi = np.array([n], np.int64)
        next_id = 1
        depth = 0
        while len(f_lo):
            depth += 1
            if depth >= STACK_SIZE:  # cannot happen for < 2^31 triangles; keep the promise
                raise VoxaoError('BVH build exceeded the traversal stack depth '
                                 f'({STACK_SIZE}); report this mesh as a bug')
            c_lo, c_hi = codes[f_lo], codes[f_hi - 1]
            diff = c_lo ^ c_hi
            _, exp = np.frexp(diff.astype(np.float64))
            bit = np.maximum(exp.astype(np.int64) - 1, 0)
            prefix = (c_hi >> bit) << bit
            split = np.searchsorted(codes, prefix, side='left')
            mid = (f_lo + f_hi) // 2
            split = np.where(diff == 0, mid, split)
            split = np.clip(split, f_lo + 1, np.maximum(f_hi - 1, f_lo + 1))
            m = len(f_lo)
            lo = np.stack([f_lo, split], axis=1)                  # (m, 2)
            hi = np.stack([split, f_hi], axis=1)
            empty = lo >= hi                                      # only for a 1-triangle root
            size = hi - lo
            inner = (size > self.leaf_size) & ~empty
            ref = np.where(inner, 0, lo)
            ids = next_id + np.cumsum(inner.ravel()) - 1
            ref = np.where(inner, ids.reshape(m, 2), ref)
            next_id += int(inner.sum())
            cnt = np.where(inner, 0, np.where(empty, -1, size))
            refs.append(ref.astype(np.int32))
            counts.append(cnt.astype(np.int32))
            ranges.append((lo.ravel(), hi.ravel()))
            sel = inner.ravel()
            f_lo, f_hi = lo.ravel()[sel], hi.ravel()[sel]
        self.child_ref = np.concatenate(refs)
        self.child_count = np.concatenate(counts)
        self.child_bounds = self._boxes(tmin, tmax, ranges)
        self.depth = depth
        node_count = len(self.child_ref)
        assert node_count == next_id

    def _boxes(self, tmin, tmax, ranges):
        """(M, 2, 2, 3) float32 child boxes: the leaves' from their triangles' boxes tmin,
        tmax (one reduce over every leaf's range), then, from the deepest level up, each
        inner child's from its node's two children; an empty child gets (inf, -inf).
        ``ranges``: per level, the (lo, hi) triangle ranges of its nodes' child slots."""
        flat_ref = self.child_ref.reshape(-1).astype(np.int64)
        flat_cnt = self.child_count.reshape(-1)
        boxes = np.empty((len(flat_ref), 2, 3), np.float32)
        boxes[:, 0], boxes[:, 1] = np.inf, -np.inf
        leaf = np.flatnonzero(flat_cnt > 0)
        if len(leaf):
            lo = np.concatenate([r[0] for r in ranges])[leaf]
            hi = np.concatenate([r[1] for r in ranges])[leaf]
            boxes[leaf, 0] = _range_reduce(tmin, lo, hi, np.minimum)
            boxes[leaf, 1] = _range_reduce(tmax, lo, hi, np.maximum)
        slot0 = np.cumsum([0] + [len(r[0]) for r in ranges])
        for first, last in zip(slot0[-2::-1], slot0[:0:-1]):  # the deepest level first
            slots = np.arange(first, last)
            inner = slots[flat_cnt[slots] == 0]
            child = 2 * flat_ref[inner]  # the child node's two slots: 2 id, 2 id + 1
            boxes[inner, 0] = np.minimum(boxes[child, 0], boxes[child + 1, 0])
            boxes[inner, 1] = np.maximum(boxes[child, 1], boxes[child + 1, 1])
        return boxes.reshape(-1, 2, 2, 3)

    # -- facts ---------------------------------------------------------------------------
    @property
    def triangle_count(self) -> int:
        return len(self.tri_order)

    @property
    def node_count(self) -> int:
        return len(self.child_ref)

    def leaves(self):
        """(first, count) int arrays of every leaf's stored-triangle range."""
        leaf = self.child_count > 0
        return self.child_ref[leaf].astype(np.int64), self.child_count[leaf].astype(np.int64)

    def device_arrays(self):
        """(nodes (4M, 4) float32, tris (3F, 4) float32) in the layout of cl/bvh.h."""
        m = self.node_count
        nodes = np.zeros((m, 2, 2, 4), np.float32)
        nodes[..., :3] = self.child_bounds
        iview = nodes.view(np.int32)
        iview[:, :, 0, 3] = self.child_ref ^ INT_TAG
        iview[:, :, 1, 3] = self.child_count ^ INT_TAG
        # empty children: a box no ray enters
        empty = self.child_count < 0
        nodes[empty, 0, :3] = 1e30
        nodes[empty, 1, :3] = -1e30
        tris = np.zeros((self.triangle_count, 3, 4), np.float32)
        tris[..., :3] = self.tri_vertices
        tris.view(np.int32)[:, 0, 3] = self.tri_order.astype(np.int32) ^ INT_TAG
        tris[:, 1, 3] = bounding_radii(self.tri_vertices)
        return nodes.reshape(-1, 4), tris.reshape(-1, 4)

    def to_device(self, runtime):
        """``(nodes, tris)`` pyopencl buffers on ``runtime``'s context, cached per runtime."""
        import pyopencl as cl
        bufs = self._device.get(runtime)
        if bufs is None:
            nodes, tris = self.device_arrays()
            mf = cl.mem_flags
            bufs = (cl.Buffer(runtime.context, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=nodes),
                    cl.Buffer(runtime.context, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=tris))
            self._device[runtime] = bufs
        return bufs

    def clustered(self, cell_world: float) -> 'BVH':
        """The BVH of this mesh clustered per cube of ``cell_world`` (:meth:`Mesh.clustered`),
        in this BVH's local frame (the same ``origin_world``, so one ray origin serves both);
        itself when clustering leaves no face. Built once per cube size."""
        key = float(cell_world)
        if key not in self._clustered:
            coarse = self.mesh.clustered(key)
            self._clustered[key] = self if coarse is None else BVH(
                coarse, leaf_size=self.leaf_size, origin_world=self.origin_world)
        return self._clustered[key]

    def clustered_stack(self, runtime, cells_world) -> tuple:
        """The BVHs of :meth:`clustered` at each of ``cells_world`` in one pair of device
        buffers, as cl/hybrid.cl's clustered levels read them: ``(nodes, tris, roots)``,
        roots the (L,) int node index of each level's root (its nodes and triangles follow
        the previous level's, their references moved along). Cached per runtime."""
        key = tuple(float(c) for c in cells_world)
        per_runtime = self._stacks.setdefault(runtime, {})
        if key not in per_runtime:
            parts = [self.clustered(c) for c in key]
            node_off = np.cumsum([0] + [b.node_count for b in parts])
            tri_off = np.cumsum([0] + [b.triangle_count for b in parts])
            nodes, tris = [], []
            for b, n0, t0 in zip(parts, node_off, tri_off):
                nd, tr = b.device_arrays()
                nd = nd.reshape(-1, 2, 2, 4)
                ref = b.child_ref + np.where(b.child_count == 0, n0,
                                             np.where(b.child_count > 0, t0, 0))
                nd.view(np.int32)[:, :, 0, 3] = ref.astype(np.int32) ^ INT_TAG
                nodes.append(nd.reshape(-1, 4))
                tris.append(tr)
            import pyopencl as cl
            mf = cl.mem_flags
            per_runtime[key] = tuple(
                cl.Buffer(runtime.context, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=a)
                for a in (np.concatenate(nodes), np.concatenate(tris))) + (
                node_off[:-1].astype(np.int64),)
        return per_runtime[key]

    def stacked_buffers(self, runtime) -> list:
        """The device buffers of every :meth:`clustered_stack` held on ``runtime``."""
        return [m for stack in self._stacks.get(runtime, {}).values() for m in stack[:2]]

    @functools.cached_property
    def closure(self) -> 'culling.Closure':
        """The mesh's :class:`voxao_cl.culling.Closure`: may the hybrid's shells pass over
        its back faces, and where are its holes (made on first use: about 150 ms for the
        bunny's 69,451 triangles)."""
        return culling.closure(self.mesh.vertices, self.mesh.faces)

    @functools.cached_property
    def surface_area(self) -> float:
        """Its mesh's total area, world units squared (once: estimators ask at each rebuild)."""
        return self.mesh.area()

    def grid_frame(self, grid) -> np.ndarray:
        """(4,) float32: a voxel grid's origin in the local frame, then its voxel size (what
        the kernels that turn voxel coordinates into BVH positions take)."""
        frame = np.zeros(4, np.float32)
        frame[:3] = grid.origin_world - self.origin_world
        frame[3] = grid.voxel_size
        return frame

    def to_local(self, points_world) -> np.ndarray:
        """World points (..., 3) to the float32 local frame (subtracting in float64)."""
        return (np.asarray(points_world, np.float64) - self.origin_world).astype(np.float32)

    def __repr__(self):
        return (f'BVH({self.mesh.name!r}: {self.triangle_count} triangles, {self.node_count} '
                f'inner nodes, depth {self.depth}, built in {self.build_ms:.0f} ms)')


def bounding_radii(tri_vertices) -> np.ndarray:
    """(F,) float32 radii about each triangle's centroid as a float32 kernel computes it,
    ``(v0 + v1 + v2) * (1 / 3)``, that hold its three corners: the float64 distance, padded
    for the rounding to float32 and of the kernel's distances (a few float32 ulps of the
    coordinates), and at least 1e-30 so no radius is a denormal float. tri_vertices: (F, 3, 3)
    float32."""
    v = np.asarray(tri_vertices, np.float32)
    centroid = ((v[:, 0] + v[:, 1] + v[:, 2]) * np.float32(1.0 / 3.0)).astype(np.float64)
    d = v - centroid[:, None]  # float64
    d2 = np.einsum('fij,fij->fi', d, d)
    # corner by corner, and the 9 coordinates as one axis: numpy's reductions over a short
    # middle axis are several times slower
    reach = np.sqrt(np.maximum(np.maximum(d2[:, 0], d2[:, 1]), d2[:, 2]))
    scale = np.abs(v).reshape(-1, 9).max(axis=1).astype(np.float64)
    padded = reach * (1.0 + 1e-6) + 8.0 * np.finfo(np.float32).eps * scale
    return np.maximum(padded, 1e-30).astype(np.float32)


def as_bvh(obj, name: str = 'mesh', leaf_size: int = LEAF_SIZE) -> BVH:
    """A BVH as is, else a BVH built from anything :func:`voxao_cl.mesh.as_mesh` accepts,
    with leaves of at most ``leaf_size`` triangles."""
    return obj if isinstance(obj, BVH) else BVH(obj, name=name, leaf_size=leaf_size)


TRACE_FILE = 'trace.cl'
TRACE_LOCAL = 64
TRACE_CHUNK = 1 << 20


def _per_ray(value, n, name) -> np.ndarray:
    a = np.asarray(value, np.float64)
    if a.ndim == 0:
        return np.full(n, float(a))
    a = a.reshape(-1)
    if len(a) != n:
        raise VoxaoError(f'{name} must be one number or one per ray ({n}), got {len(a)}')
    return a


class Tracer:
    """Trace numpy ray batches against a BVH on one OpenCL runtime.

    ``origins`` (N, 3) are WORLD positions (float64 welcome; converted to the BVH's local
    frame in float64 first), ``dirs`` (N, 3) need not be unit (t is in units of their
    length), ``tmin``/``tmax`` are one number or (N,). Batches are cut into chunks of
    ``chunk`` rays. ``last_ms`` holds the summed kernel time of the latest call.
    """

    def __init__(self, bvh, runtime=None, chunk: int = TRACE_CHUNK):
        from .runtime import get_runtime
        self.bvh = as_bvh(bvh)
        self.runtime = get_runtime(runtime)
        self.chunk = int(chunk)
        self.last_ms = 0.0

    def _rays(self, origins, dirs, tmin, tmax):
        o = np.asarray(origins, np.float64).reshape(-1, 3)
        d = np.asarray(dirs, np.float64).reshape(-1, 3)
        if len(o) != len(d):
            raise VoxaoError(f'{len(o)} ray origins but {len(d)} directions; give one each')
        n = len(o)
        ro = np.empty((n, 4), np.float32)
        rd = np.empty((n, 4), np.float32)
        ro[:, :3] = self.bvh.to_local(o)
        ro[:, 3] = _per_ray(tmin, n, 'tmin')
        rd[:, :3] = d
        rd[:, 3] = _per_ray(tmax, n, 'tmax')
        return ro, rd

    def _run(self, name, ro, rd, outputs):
        import pyopencl as cl
        rt = self.runtime
        nodes, tris = self.bvh.to_device(rt)
        kern = rt.kernel(TRACE_FILE, name)
        local = rt.local_size(TRACE_LOCAL, kern)
        mf = cl.mem_flags
        n = len(ro)
        self.last_ms = 0.0
        for start in range(0, n, self.chunk):
            stop = min(n, start + self.chunk)
            m = stop - start
            b_o = cl.Buffer(rt.context, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=ro[start:stop])
            b_d = cl.Buffer(rt.context, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=rd[start:stop])
            bufs = [cl.Buffer(rt.context, mf.WRITE_ONLY, max(4, out[start:stop].nbytes))
                    if out is not None else None for out in outputs]
            from .runtime import event_ms
            ev = rt.launch(kern, m, local, nodes, tris, b_o, b_d, np.int32(m), *bufs)
            self.last_ms += event_ms(ev)
            for out, buf in zip(outputs, bufs):
                if out is not None:
                    cl.enqueue_copy(rt.queue, out[start:stop], buf)
        rt.queue.finish()

    def closest(self, origins, dirs, tmax=np.inf, tmin=0.0, return_bary=False):
        """Nearest hit per ray: (t float32 (N,) [+inf on a miss], tri int32 (N,) [-1])
        and, with ``return_bary``, (N, 2) float32 weights of each face's corners 1 and 2."""
        ro, rd = self._rays(origins, dirs, tmin, tmax)
        n = len(ro)
        t = np.empty(n, np.float32)
        tri = np.empty(n, np.int32)
        bary = np.empty((n, 2), np.float32) if return_bary else None
        if n:
            self._run('voxao_trace_closest', ro, rd, [t, tri, bary])
        return (t, tri, bary) if return_bary else (t, tri)

    def any_hit(self, origins, dirs, tmax=np.inf, tmin=0.0) -> np.ndarray:
        """True per ray where anything is hit with tmin < t < tmax, bool (N,)."""
        ro, rd = self._rays(origins, dirs, tmin, tmax)
        hit = np.zeros(len(ro), np.uint8)
        if len(ro):
            self._run('voxao_trace_any', ro, rd, [hit])
        return hit.astype(bool)
