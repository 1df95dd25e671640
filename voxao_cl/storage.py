"""Volumes on the device: a 3D image, a layered 2D image (one layer per z) or a buffer.

:class:`VolumeStorage` holds the occupancy (uint8) or the gradient volume's elements (float16x4)
where the kernels read them with cl/common.h's ``voxao_read_u8`` / ``voxao_read_h4``, choosing
the kind the device can hold and saying why when a requested image kind became a buffer.
"""
from __future__ import annotations

import numpy as np

from .constants import STORAGE_IDS
from .errors import VoxaoError
from .runtime import cl, get_runtime

STORAGE_DEFINES = STORAGE_IDS


def _image_format(channels):
    """The image format of a volume: one uint8 channel (occupancy) or four half floats."""
    if channels == 1:
        return cl.ImageFormat(cl.channel_order.R, cl.channel_type.UNSIGNED_INT8)
    return cl.ImageFormat(cl.channel_order.RGBA, cl.channel_type.HALF_FLOAT)


class VolumeStorage:
    """A volume on the device as a 3D image, a 2D image array (one layer per z) or a buffer.

    Attributes: ``kind`` ('image3d' | 'image2d_array' | 'buffer'), ``mem`` (the cl.Image or
    cl.Buffer), ``define`` (VOXAO_STORAGE value for common.h: 0, 1, 2), ``dims4`` int32 (4,)
    (nx, ny, nz, 0), ``nbytes``, ``channels`` (1 for uint8 occupancy, 4 for float16x4),
    ``fallback_reason`` (why a requested image kind became a buffer, else None).
    Kernels read it with common.h's ``voxao_read_u8`` / ``voxao_read_h4``.
    """

    KINDS = ('image3d', 'image2d_array', 'buffer')

    def __init__(self, kind, mem, dims4, nbytes, channels, fallback_reason=None):
        self.kind = kind
        self.mem = mem
        self.dims4 = np.asarray(dims4, np.int32)
        self.nbytes = int(nbytes)
        self.channels = int(channels)
        self.fallback_reason = fallback_reason

    @property
    def define(self) -> int:
        return STORAGE_DEFINES[self.kind]

    @property
    def dims(self):
        return tuple(int(d) for d in self.dims4[:3])

    @staticmethod
    def _image_problem(runtime, kind, dims, channels, nbytes):
        """None when ``kind`` can hold this volume on the device, else the reason why not."""
        props = runtime.properties
        nx, ny, nz = dims
        if not props['image_support']:
            return f'{runtime.name} has no image support'
        if nbytes > props['max_alloc_bytes']:
            return f'{nbytes} bytes exceed the device\'s max allocation'
        fmt = _image_format(channels)
        if kind == 'image3d':
            mw, mh, md = props['max_image3d']
            if nx > mw or ny > mh or nz > md:
                return f'{nx}x{ny}x{nz} exceeds the max 3D image size {mw}x{mh}x{md}'
            mtype = cl.mem_object_type.IMAGE3D
        else:
            dev = runtime.device
            mw, mh = dev.image2d_max_width, dev.image2d_max_height
            layers = props['max_image_array_layers'] or 0
            if nx > mw or ny > mh:
                return f'{nx}x{ny} slices exceed the max 2D image size {mw}x{mh}'
            if nz > layers:
                return f'{nz} slices exceed the max image array size ({layers} layers)'
            mtype = cl.mem_object_type.IMAGE2D_ARRAY
        try:
            ok = runtime.supports_image_format(fmt.channel_order, fmt.channel_data_type, mtype)
        except cl.Error as exc:
            return f'image formats cannot be queried ({exc})'
        if not ok:
            name = 'CL_R/CL_UNSIGNED_INT8' if channels == 1 else 'CL_RGBA/CL_HALF_FLOAT'
            return f'{name} is not a supported {kind} format'
        return None

    @classmethod
    def choose_kind(cls, runtime, kind, dims, channels, nbytes):
        """(kind, fallback reason or None) a volume of ``dims`` (nx, ny, nz) gets on this device:
        'auto' is a buffer on CPU devices and an image3d on GPUs; an image kind the device
        cannot hold becomes a buffer, with the reason."""
        if kind not in cls.KINDS + ('auto',):
            raise VoxaoError(f'unknown volume storage {kind!r}; use one of '
                             'image3d, image2d_array, buffer, auto')
        if kind == 'auto':
            kind = 'buffer' if runtime.is_cpu else 'image3d'
            if kind == 'image3d' and cls._image_problem(runtime, kind, dims, channels, nbytes):
                kind = 'buffer'
        reason = None
        if kind != 'buffer':
            reason = cls._image_problem(runtime, kind, dims, channels, nbytes)
            if reason is not None:
                kind = 'buffer'
        return kind, reason

    @classmethod
    def upload(cls, runtime, array, kind='auto') -> 'VolumeStorage':
        """Copy a host volume to the device.

        array: (nz, ny, nx) uint8 occupancy, or (nz, ny, nx, 4) float16 (four half channels
        per voxel). kind: 'image3d', 'image2d_array', 'buffer' or 'auto' (image3d on GPUs,
        buffer on CPU devices, where buffers are several times faster). A forced image kind
        the device cannot hold falls back to 'buffer', with ``fallback_reason`` set.
        """
        rt = get_runtime(runtime)
        arr = np.asarray(array)
        if arr.ndim == 3 and arr.dtype == np.uint8:
            channels = 1
        elif arr.ndim == 4 and arr.shape[3] == 4 and arr.dtype == np.float16:
            channels = 4
        else:
            raise VoxaoError(f'a volume must be (nz, ny, nx) uint8 or (nz, ny, nx, 4) float16, '
                             f'got {arr.dtype} {arr.shape}')
        if min(arr.shape[:3]) < 1:
            raise VoxaoError(f'the volume is empty (shape {arr.shape})')
        arr = np.ascontiguousarray(arr)
        nz, ny, nx = arr.shape[:3]
        dims4 = np.array([nx, ny, nz, 0], np.int32)
        kind, reason = cls.choose_kind(rt, kind, (nx, ny, nz), channels, arr.nbytes)
        if arr.nbytes > rt.properties['max_alloc_bytes']:
            raise VoxaoError(f'the volume needs {arr.nbytes} bytes, more than {rt.name} '
                             'allocates at once; use a lower resolution')
        mf = cl.mem_flags
        flags = mf.READ_ONLY | mf.COPY_HOST_PTR
        if kind == 'buffer':
            mem = cl.Buffer(rt.context, flags, hostbuf=arr)
        else:
            mem = cl.create_image(rt.context, flags, _image_format(channels), shape=(nx, ny, nz),
                                  hostbuf=arr, is_array=(kind == 'image2d_array'))
        return cls(kind, mem, dims4, arr.nbytes, channels, reason)

    @classmethod
    def from_buffer(cls, runtime, buffer, dims, kind, fallback_reason=None) -> 'VolumeStorage':
        """An image of ``kind`` ('image3d' | 'image2d_array', one the device can hold, see
        :meth:`choose_kind`) filled on the device from a float16x4 ``buffer`` laid out as
        (nz, ny, nx, 4): clEnqueueCopyBufferToImage, no host round trip."""
        rt = get_runtime(runtime)
        nx, ny, nz = (int(d) for d in dims)
        mem = cl.create_image(rt.context, cl.mem_flags.READ_ONLY, _image_format(4),
                              shape=(nx, ny, nz), is_array=(kind == 'image2d_array'))
        cl.enqueue_copy(rt.queue, mem, buffer, offset=0, origin=(0, 0, 0), region=(nx, ny, nz))
        return cls(kind, mem, np.array([nx, ny, nz, 0], np.int32), 8 * nx * ny * nz, 4,
                   fallback_reason)

    def read_back(self, runtime=None) -> np.ndarray:
        """Every voxel read on the device through voxao_read_u8 / voxao_read_h4: (nz, ny, nx)
        uint8, or (nz, ny, nx, 4) float32 (exact widening of the halves)."""
        rt = get_runtime(runtime)
        nx, ny, nz = self.dims
        name = 'voxao_copy_u8' if self.channels == 1 else 'voxao_copy_h4'
        kern = rt.kernel('voxelize.cl', name, VOXAO_STORAGE=self.define)
        out = np.empty((nz, ny, nx) if self.channels == 1 else (nz, ny, nx, 4),
                       np.uint8 if self.channels == 1 else np.float32)
        d_out = cl.Buffer(rt.context, cl.mem_flags.WRITE_ONLY, size=out.nbytes)
        rt.launch(kern, (nx, ny, nz), rt.local_shape((16, 4, 1), kern), self.mem, self.dims4,
                  d_out)
        cl.enqueue_copy(rt.queue, out, d_out)
        return out

    def release(self):
        if self.mem is not None:
            self.mem.release()
            self.mem = None

    def __repr__(self):
        nx, ny, nz = self.dims
        extra = f', fallback: {self.fallback_reason}' if self.fallback_reason else ''
        return f'VolumeStorage({self.kind}, {nx}x{ny}x{nz}x{self.channels}{extra})'
