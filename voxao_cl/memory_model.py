"""Estimates of the device memory one bench configuration holds, in bytes.

Counted from the buffers' sizes (the volume's elements and storage, the pyramid, the BVH
nodes and triangles, the per-frame G-buffer and receiver lists); an estimate for the
report's memory column, not a measurement of the driver's allocations.
"""
from __future__ import annotations


def bvh_bytes(bvh) -> int:
    """BVH nodes (64 bytes each) and triangles (48 bytes each)."""
    return int(bvh.node_count * 64 + bvh.triangle_count * 48)


def frame_bytes(pixels, shaded) -> int:
    """Per-frame buffers of a voxel method: ``pixels`` image pixels, ``shaded`` receivers."""
    # G-buffer (distance, tri id, normal4, position4) + unprojection (depth, normal4,
    # pixel list, position4, normal4 per shaded) + AO (occlusion, work counters)
    return int(pixels * (4 + 4 + 16 + 16) + pixels * (4 + 16 + 4) + shaded * (16 + 16 + 4 + 16))


def volume_bytes(scene, skip) -> int:
    """The scene's occupancy upload, elements and storage, and with ``skip`` its pyramid."""
    vol = scene.volume
    nx, ny, nz = scene.grid.dims
    total = nx * ny * nz  # occupancy upload while the elements are built
    total += int(vol.elements_buffer.nbytes) + int(vol.storage.nbytes)
    if skip:
        total += sum(int(p.stats['pyramid_bytes']) for p in vol.pyramids or [vol.pyramid])
    return int(total)
