"""voxao_cl: voxel-based screen-space ambient occlusion in OpenCL.

The public API: load a mesh, build a :class:`Scene` (voxel grid, gradient volume and BVH on
the device), render cameras. numpy in, numpy out; lengths in the mesh's own units.
"""
from .errors import VoxaoError
from .camera import Camera
from .mesh import Mesh, load_mesh
from .runtime import Runtime, get_runtime, list_devices
from .voxels import VoxelGrid, voxelize
from .bvh import BVH, Tracer
from .gbuffer import GBuffer, gbuffer_from_depth, render_gbuffer
from .settings import AOSettings
from .results import AOResult, FrameStats
from .scene import Scene, render_ao
from .images import composite, save_npy, save_png
from .reference import reference_ao
from .metrics import compare
from .bake import bake_texture, bake_vertices
from .objectspace import ObjectSpaceAO, object_space_ao

__version__ = '0.1.0'
__all__ = ['VoxaoError', 'Camera', 'Mesh', 'load_mesh', 'Runtime', 'get_runtime',
           'list_devices', 'VoxelGrid', 'voxelize', 'BVH', 'Tracer', 'GBuffer',
           'gbuffer_from_depth', 'render_gbuffer', 'AOSettings', 'AOResult', 'FrameStats', 'Scene',
           'render_ao', 'composite', 'save_npy', 'save_png', 'reference_ao', 'compare',
           'bake_vertices', 'bake_texture', 'object_space_ao', 'ObjectSpaceAO']
