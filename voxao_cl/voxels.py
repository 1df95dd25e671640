"""Voxel grids: the names of :mod:`voxao_cl.grid` (placement, memory checks, VoxelGrid and
binvox), :mod:`voxao_cl.voxelizer` (the OpenCL voxelizer) and :mod:`voxao_cl.storage`
(VolumeStorage), kept importable from here for code written before the split."""
from __future__ import annotations

from .grid import (ELEMENT_BYTES, FRAME_BYTES_PER_PIXEL, HOST_MEMORY_FRACTION,  # noqa: F401
                   MAX_RESOLUTION, ORBIT_FRAME_BYTES_PER_PIXEL, PYRAMID_BYTES_PER_VOXEL,
                   VoxelGrid, _physical_memory, check_memory, estimate_bytes, grid_for_bounds)
from .storage import STORAGE_DEFINES, VolumeStorage  # noqa: F401
from .voxelizer import (BOX_HALF, FILL_RULES, LOCAL_SIZE, crop_to_region,  # noqa: F401
                        face_order, orientation_defects, triangles_voxel, voxelize,
                        voxelize_surface_numpy)
