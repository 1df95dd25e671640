"""voxao_cl: voxel-based screen-space ambient occlusion in OpenCL."""
from .errors import VoxaoError
from .camera import Camera
from .mesh import Mesh, load_mesh
from .runtime import Runtime, get_runtime, list_devices

__version__ = '0.1.0'
__all__ = ['VoxaoError', 'Camera', 'Mesh', 'load_mesh', 'Runtime', 'get_runtime',
           'list_devices']
