"""The hybrid estimator: exact near field by short rays, voxel far field (cl/hybrid.cl).

The pure voxel estimators (:class:`voxao_cl.ao.AOEstimator`) cannot resolve creases and
contacts narrower than a voxel: the conservative voxels fill them. Here every receiver sits on
the true surface; rays of ``near_radius_vox`` voxels against the triangles (through the
scene's BVH) close the directions blocked nearby, per direction bin, and the voxel element
pyramid adds the occluders from there out to the AO radius, only into the part of each bin
the near field left open.
"""
from __future__ import annotations

import numpy as np

from .constants import HYBRID_AGGREGATE_FILL
from .ao import AOEstimator, run_in_chunks, sub_region, work_totals
from .denoise import denoise_device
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
#: ray origin offset along the normal, times the scene diagonal (as the reference's default)
NEAR_OFFSET = 1e-5
#: plus this many float32 ulps of the eye distance, for positions unprojected in float32
NEAR_OFFSET_ULPS = 8.0 * 2.0 ** -24
#: sparse far field: a receiver takes its block anchor's far bins only when their normals
#: are within this cosine (and on the same side of the tangent frame's seam, n.z = 0)...
FAR_SHARE_COS = 0.95
#: ... and it lies within this many voxels of the anchor's tangent plane and of the anchor
FAR_SHARE_PLANE_VOX = 0.25
FAR_SHARE_DIST_VOX = 1.5


def far_sources(pixels, pos_voxel, normals, width, stride):
    """The sparse far field's plan for n receivers: (far_list (m,) int32 receiver indices to
    sum the far field for, far_src (n,) int32 index into far_list of each receiver's source).

    pixels (n,) pixel indices of an image ``width`` pixels wide; pos_voxel, normals (n, 3).
    One anchor per block of stride x stride pixels (its lowest pixel index); a receiver
    shares its anchor's far bins when it lies on the anchor's surface (same facing, near its
    tangent plane), else it is summed itself, so silhouettes and creases keep their own."""
    n = len(pixels)
    x, y = pixels % width, pixels // width
    block = (y // stride) * (-(-width // stride)) + x // stride
    order = np.lexsort((pixels, block))
    first = np.ones(n, bool)
    first[1:] = block[order][1:] != block[order][:-1]
    anchor_of_block = np.empty(n, np.int64)
    starts = np.flatnonzero(first)
    anchor_of_block[order] = order[starts[np.cumsum(first) - 1]]
    a = anchor_of_block
    na, pa = normals[a], pos_voxel[a]
    d = pos_voxel - pa
    share = ((normals * na).sum(1) >= FAR_SHARE_COS) & ((normals[:, 2] >= 0) == (na[:, 2] >= 0))
    share &= np.abs((d * na).sum(1)) <= FAR_SHARE_PLANE_VOX
    share &= (d * d).sum(1) <= FAR_SHARE_DIST_VOX ** 2
    share &= np.isfinite(d).all(1)
    src = np.where(share, a, np.arange(n))
    far_list = np.flatnonzero(src == np.arange(n)).astype(np.int32)
    index = np.full(n, -1, np.int64)
    index[far_list] = np.arange(len(far_list))
    return far_list, index[src].astype(np.int32)


class HybridEstimator(AOEstimator):
    """Near field from the triangles, far field from the voxels.

    runtime, volume: as :class:`AOEstimator`; bvh: the :class:`voxao_cl.bvh.BVH` of the same
    mesh; settings: :class:`voxao_cl.ao.AOSettings` with method 'hybrid'.
    """

    def __init__(self, runtime, volume, settings, bvh):
        super().__init__(runtime, volume, settings)
        self.bvh = bvh
        grid = volume.grid
        #: the rays' reach: near_radius_vox, but never past the AO radius (a longer ray would
        #: count occluders the radius excludes)
        self.near_radius_vox = float(min(settings.near_radius_vox, self.radius_vox))
        self.near_world = self.near_radius_vox * float(grid.voxel_size)
        self.grid_local = bvh.grid_frame(grid)

    @property
    def kappa(self) -> float:
        """The far-field opening parameter in use (0 = exact, with ``skip=False``)."""
        return float(self.settings.far_field) if self.settings.skip else 0.0

    def _defines(self, local_size, start_level=0):
        d = super()._defines(local_size, start_level)
        d['VOXAO_FAR_KAPPA'] = self.kappa
        d['VOXAO_AGGREGATE_FILL'] = float(HYBRID_AGGREGATE_FILL)
        far_start = max(0.0, self.near_radius_vox - self.settings.near_overlap_vox)
        if self.near_radius_vox >= self.radius_vox:  # the rays cover the whole radius: no
            far_start = self.radius_vox + 1.0        # voxel sum (every element is nearer)
        # the one-traversal near rays only where one item traces all its bins (their private
        # arrays of rays would otherwise weigh on every GPU work-item that never uses them)
        d.update(VOXAO_FAR_START=float(far_start),
                 VOXAO_NEAR_RAYS_PER_BIN=int(self.settings.near_rays),
                 VOXAO_NEAR_PACKET=int(self._near_per_item()))
        return d

    def _near_per_item(self) -> bool:
        """Does one near-ray work-item trace all the bins of its receiver (CPU devices)?"""
        return bool(NEAR_BINS_PER_ITEM and self.runtime.is_cpu)

    def eps_world(self, eye_distance_world: float) -> float:
        """Ray origin offset for receivers up to ``eye_distance_world`` from the eye."""
        return NEAR_OFFSET * self.bvh.diagonal + NEAR_OFFSET_ULPS * eye_distance_world

    def run(self, pos_voxel, normal_list, n, pixel_list=None, eye_distance_world=0.0,
            image_width=None):
        """Occlusion sums (n,) float32 (device array) and stats for n receivers on the true
        surface. pixel_list: (n,) int32 device array of pixel indices (the sample keys;
        default 0..n-1). image_width: the image's width in pixels, when the receivers are
        its pixels: then the far field is summed sparsely (``settings.far_stride``)."""
        rt, queue = self.runtime, self.runtime.queue
        self.check_storage()
        occlusion = cla.zeros(queue, max(n, 1), np.float32)
        work = cla.zeros(queue, max(n, 1) * 4, np.uint32)
        stats = {'schedule': 'item', 'radius_voxels': float(self.radius_vox), 'ao_ms': 0.0,
                 'skip': bool(self.settings.skip), 'far_field': self.kappa,
                 'near_radius_world': self.near_world}
        if n == 0:
            return occlusion, stats
        own_pixel_list = pixel_list is None
        if own_pixel_list:
            pixel_list = cla.arange(queue, 0, max(n, 1), 1, dtype=np.int32)
        bins = self.settings.rings * self.settings.sectors
        near_hits = cla.empty(queue, max(n, 1) * bins, np.uint8)
        stats['device_bytes_ao'] = occlusion.nbytes + work.nbytes + near_hits.nbytes + (
            pixel_list.nbytes if own_pixel_list else 0)
        defines = self._defines(HYBRID_LOCAL_SIZE,
                                self.pyramid.start_level(self.radius_vox, 1))
        launch_near, launch = self._launchers(
            (pos_voxel, normal_list, pixel_list, near_hits, occlusion, work), defines,
            eye_distance_world, stats)
        stride = int(self.settings.far_stride)
        if stride > 1 and image_width and not own_pixel_list:
            self._run_sparse(pos_voxel, normal_list, n, pixel_list, int(image_width), stride,
                             occlusion, work, stats, launch_near, near_hits, defines)
        else:
            run_in_chunks(rt, n, launch, stats)
        totals = work_totals(rt, work, n)
        stats.update(voxel_lookups=int(totals[0]), far_terms=int(totals[1]),
                     nodes_skipped_empty=int(totals[2]), nodes_visited=int(totals[3]),
                     near_rays=n * bins * int(self.settings.near_rays))
        stats['lookups_per_s'] = stats['voxel_lookups'] / max(stats['ao_ms'] * 1e-3, 1e-12)
        return occlusion, stats

    def _launchers(self, buffers, defines, eye_distance_world, stats):
        """``(launch_near, launch)`` over receivers [k0, k0 + m) of the device ``buffers``
        (positions, normals, pixel list, near hits, occlusion, work counters): the near rays
        alone, or the near rays then the far field and combination, chained. Each waits for
        its chunk, adds its kernel times to ``stats`` and returns milliseconds."""
        rt = self.runtime
        pos_voxel, normal_list, pixel_list, near_hits, occlusion, work = buffers
        storage, pyramid = self.volume.storage, self.pyramid
        nodes, tris = self.bvh.to_device(rt)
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
            per_item = self._near_per_item()  # one item traces all its bins
            return rt.launch(near, (m, 1 if per_item else bins), (near_local, 1), pos, nrm,
                             np.int32(m), nodes, tris, pix, self.grid_local,
                             np.float32(self.near_world), eps, seed, hits)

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

    def _run_sparse(self, pos_voxel, normal_list, n, pixel_list, width, stride, occlusion,
                    work, stats, launch_near, near_hits, defines):
        """Near rays for every receiver (``launch_near(k0, m)``, as :meth:`run` launches
        them), the far field for the sparse set, then the bins combined per receiver (see
        :func:`far_sources`)."""
        rt, queue = self.runtime, self.runtime.queue
        storage, pyramid = self.volume.storage, self.pyramid
        bins = self.settings.rings * self.settings.sectors
        # the plan is made on the host (lexsort per block): the receivers come down, the plan
        # goes back up (the default far_stride 1 never takes this path)
        pix = rt.to_host(pixel_list, n).astype(np.int64)
        pos = rt.to_host(pos_voxel, 4 * n).reshape(-1, 4)[:, :3]
        nrm = rt.to_host(normal_list, 4 * n).reshape(-1, 4)[:, :3]
        far_list, far_src = far_sources(pix, pos, nrm, width, stride)
        m_far = len(far_list)
        far_list_dev = rt.to_device(far_list)
        far_src_dev = rt.to_device(far_src)
        far_bins = cla.empty(queue, max(m_far, 1) * bins, np.float32)
        stats['device_bytes_ao'] += far_list_dev.nbytes + far_src_dev.nbytes + far_bins.nbytes
        stats.update(far_receivers=int(m_far), far_stride=stride)

        far = rt.kernel('hybrid.cl', 'voxao_far_bins', **defines)
        far_local = rt.local_size(HYBRID_LOCAL_SIZE, far)

        def launch_far_chunk(i0, m):
            lst, fb, wrk = (sub_region(buf, i0, m, width_b) for buf, width_b in
                            ((far_list_dev.data, 4), (far_bins.data, 4 * bins),
                             (work.data, 16)))
            e = rt.launch(far, m, far_local, pos_voxel.data, normal_list.data, lst,
                          np.int32(m), storage.mem, np.asarray(storage.dims4, np.int32),
                          np.float32(self.radius_vox), fb, wrk, *pyramid.kernel_args())
            stats['far_ms'] += event_ms(e)
            return event_ms(e)
        run_in_chunks(rt, n, launch_near, stats)
        launches = stats['ao_launches']
        run_in_chunks(rt, m_far, launch_far_chunk, stats)
        resolve = rt.kernel('hybrid.cl', 'voxao_resolve_bins', **defines)
        r_local = rt.local_size(HYBRID_LOCAL_SIZE, resolve)
        e = rt.launch(resolve, n, r_local, np.int32(n), far_src_dev.data, far_bins.data,
                      near_hits.data, occlusion.data)
        stats['resolve_ms'] = event_ms(e)
        stats['ao_ms'] += stats['resolve_ms']
        stats['ao_launches'] += launches + 1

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
                        image_width=frame.camera.width)

    def shade(self, frame):
        """As :meth:`AOEstimator.shade`, then the edge-aware smoothing of the near-field
        noise over the frame's positions and normals (``settings.denoise_px``)."""
        self.check_storage()
        receivers = frame.receivers()
        occlusion, stats = self.run_receivers(receivers, frame)
        stats = {**receivers.stats, **stats}
        image, event = frame.scatter_device(occlusion, receivers)
        stats['device_bytes_ao'] = stats.get('device_bytes_ao', 0) + image.nbytes
        if stats['pixels_shaded'] and self.settings.denoise_px:
            image, event = denoise_device(self.runtime, image, frame.gbuffer,
                                          self.settings.denoise_px, wait_for=[event])
            stats['device_bytes_ao'] += image.nbytes
            visibility = frame.to_host(image, [event])
            stats['denoise_ms'] = event_ms(event)
            return visibility, stats
        return frame.to_host(image, [event] if event else None), stats
