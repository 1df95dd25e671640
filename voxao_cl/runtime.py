"""OpenCL device choice, context/queue, program build and cache, profiling helpers.

One :class:`Runtime` owns a context and a profiling queue on one device. Programs are built
once per (file, defines) and kernels cached, following pyopencl's own examples: an explicit
context and queue travel through every stage.
"""
from __future__ import annotations

import functools
import importlib.resources
import os
import shutil
import warnings

import numpy as np

from .errors import VoxaoError

try:  # keep `import voxao_cl` working (and errors readable) when pyopencl is broken
    import pyopencl as cl
except Exception as exc:  # pragma: no cover - depends on the machine
    cl = None
    _IMPORT_ERROR = exc
else:
    _IMPORT_ERROR = None

INSTALL_HINT = ('install a CPU OpenCL driver with `pip install pocl-binary-distribution` '
                '(or your GPU vendor\'s OpenCL driver)')


def _require_cl():
    if cl is None:
        raise VoxaoError(f'pyopencl cannot be imported ({_IMPORT_ERROR}); '
                         'reinstall it with `pip install pyopencl`')


def round_up(n: int, multiple: int) -> int:
    """Smallest multiple of ``multiple`` that is >= n (and >= multiple)."""
    return max(multiple, -(-int(n) // multiple) * multiple)


def event_ms(event) -> float:
    """Duration of a profiled OpenCL event in milliseconds."""
    event.wait()
    return (event.profile.end - event.profile.start) * 1e-6


def _platforms():
    _require_cl()
    try:
        platforms = cl.get_platforms()
    except cl.Error:
        platforms = []
    return platforms


def all_devices():
    """Every (platform, device) pair visible to the ICD loader."""
    pairs = []
    for platform in _platforms():
        try:
            devices = platform.get_devices()
        except cl.Error:
            continue
        pairs.extend((platform, d) for d in devices)
    return pairs


def device_properties(device) -> dict:
    """The properties of one device that matter to voxao_cl, as plain Python values."""
    image = bool(device.image_support)
    return {
        'name': device.name.strip(),
        'platform': device.platform.name.strip(),
        'type': cl.device_type.to_string(device.type),
        'version': device.version.strip(),
        'image_support': image,
        'max_image3d': (device.image3d_max_width, device.image3d_max_height,
                        device.image3d_max_depth) if image else None,
        'max_image_array_layers': _safe(lambda: device.image_max_array_size) if image else None,
        'max_work_group_size': device.max_work_group_size,
        'local_mem_bytes': device.local_mem_size,
        'global_mem_bytes': device.global_mem_size,
        'max_alloc_bytes': device.max_mem_alloc_size,
        'compute_units': device.max_compute_units,
    }


def _safe(fn):
    try:
        return fn()
    except Exception:
        return None


def list_devices() -> list:
    """Properties of every device, each with the ``"P:D"`` spec that selects it."""
    out = []
    for p_index, platform in enumerate(_platforms()):
        try:
            devices = platform.get_devices()
        except cl.Error:
            continue
        for d_index, device in enumerate(devices):
            props = device_properties(device)
            props['spec'] = f'{p_index}:{d_index}'
            out.append(props)
    return out


def choose_device(spec: str | None = None):
    """Pick a device.

    ``spec`` may be ``"P:D"`` (platform and device index, as pyopencl's ``PYOPENCL_CTX``),
    ``"P"``, ``"cpu"``, ``"gpu"``, or a case-insensitive substring of the device name. Without
    it, ``PYOPENCL_CTX`` is honoured, else a GPU is preferred, else the first CPU device.
    """
    pairs = all_devices()
    if not pairs:
        raise VoxaoError(f'no OpenCL platform or device found; {INSTALL_HINT}')
    spec = spec if spec not in (None, '') else os.environ.get('PYOPENCL_CTX') or None
    if spec is None:
        gpus = [d for _, d in pairs if d.type & cl.device_type.GPU]
        return gpus[0] if gpus else pairs[0][1]
    spec = str(spec).strip()
    if spec.lower() in ('cpu', 'gpu', 'accelerator'):
        wanted = getattr(cl.device_type, spec.upper())
        hits = [d for _, d in pairs if d.type & wanted]
        if not hits:
            raise VoxaoError(f'no OpenCL {spec.upper()} device found; run `voxao devices` '
                             'to see what is available')
        return hits[0]
    parts = spec.split(':')
    if all(p.strip().isdigit() for p in parts if p.strip()) and parts[0].strip():
        platforms = _platforms()
        p_index = int(parts[0])
        d_index = int(parts[1]) if len(parts) > 1 and parts[1].strip() else 0
        if p_index >= len(platforms) or d_index >= len(platforms[p_index].get_devices()):
            raise VoxaoError(f'device "{spec}" does not exist; run `voxao devices` to list '
                             'the "P:D" specs')
        return platforms[p_index].get_devices()[d_index]
    hits = [d for _, d in pairs if spec.lower() in d.name.lower()
            or spec.lower() in d.platform.name.lower()]
    if not hits:
        raise VoxaoError(f'no OpenCL device matches "{spec}"; run `voxao devices` to list them')
    return hits[0]


def _check_pocl_linker(device):
    """PoCL links kernels with the system linker at launch and aborts the process without one."""
    if 'portable computing language' not in device.platform.name.lower():
        return
    if shutil.which('ld') is None:
        raise VoxaoError('PoCL needs the system linker `ld` (and gcc runtime files) to run '
                         'kernels; install binutils and gcc (e.g. `apt-get install gcc`) or '
                         'choose another device with --device')


def kernel_dir():
    """A context manager yielding the real folder holding the packaged ``.cl`` files."""
    return importlib.resources.as_file(importlib.resources.files('voxao_cl.cl'))


@functools.lru_cache(maxsize=None)
def kernel_source(filename: str) -> str:
    """Text of one packaged kernel file."""
    try:
        return importlib.resources.files('voxao_cl.cl').joinpath(filename).read_text()
    except (FileNotFoundError, ModuleNotFoundError) as exc:
        raise VoxaoError(f'kernel file {filename} is missing from the installed package '
                         f'({exc}); reinstall voxao_cl with pip') from None


def _define_flags(defines: dict) -> list:
    flags = []
    for key, value in sorted(defines.items()):
        if isinstance(value, bool):
            value = int(value)
        if isinstance(value, float):
            value = repr(float(value)) + 'f'
        flags.append(f'-D{key}={value}')
    return flags


class Runtime:
    """A context, a profiling queue and a program cache on one OpenCL device.

    Pass ``context`` (and optionally ``queue``) to share your own; otherwise ``device`` is a
    spec for :func:`choose_device` or a ``pyopencl.Device``.
    """

    def __init__(self, device=None, context=None, queue=None):
        _require_cl()
        if context is not None and not isinstance(context, cl.Context):
            raise VoxaoError(f'context must be a pyopencl.Context, got '
                             f'{type(context).__name__}')
        if device is not None and not isinstance(device, (str, cl.Device)):
            raise VoxaoError(f'device must be a spec string ("P:D" such as "0:0", "cpu", "gpu" '
                             f'or part of a name), a pyopencl.Device or Context, or a Runtime; '
                             f'got {type(device).__name__} {device!r}')
        if context is None:
            dev = device if (device is not None and not isinstance(device, str)) \
                else choose_device(device)
            context = cl.Context([dev])
        self.context = context
        self.device = context.devices[0] if queue is None else queue.device
        _check_pocl_linker(self.device)
        if queue is None:
            queue = cl.CommandQueue(context, self.device,
                                    properties=cl.command_queue_properties.PROFILING_ENABLE)
        self.queue = queue
        self.properties = device_properties(self.device)
        self._programs = {}
        self._kernels = {}

    # -- device facts -------------------------------------------------------------------
    @property
    def name(self) -> str:
        return self.properties['name']

    @property
    def is_cpu(self) -> bool:
        return bool(self.device.type & cl.device_type.CPU)

    @property
    def image_support(self) -> bool:
        return self.properties['image_support']

    def supports_image_format(self, channel_order, channel_type, image_type) -> bool:
        if not self.image_support:
            return False
        formats = cl.get_supported_image_formats(self.context, cl.mem_flags.READ_ONLY,
                                                 image_type)
        return any(f.channel_order == channel_order and f.channel_data_type == channel_type
                   for f in formats)

    def local_size(self, wanted: int) -> int:
        """``wanted`` clipped to the device's work-group limit (a power of two)."""
        limit = int(self.device.max_work_group_size)
        size = 1
        while size * 2 <= min(wanted, limit):
            size *= 2
        return size

    # -- programs -----------------------------------------------------------------------
    def program(self, filename: str, **defines):
        """Build ``filename`` from the package's ``cl/`` folder once per set of ``-D`` defines."""
        key = (filename, tuple(sorted(defines.items())))
        prg = self._programs.get(key)
        if prg is None:
            with kernel_dir() as folder:
                options = [f'-I{folder}', '-cl-std=CL1.2'] + _define_flags(defines)
                source = kernel_source(filename)
                try:
                    prg = cl.Program(self.context, source).build(options=options)
                except cl.RuntimeError as exc:
                    log = str(exc).strip().replace('\n', ' | ')
                    raise VoxaoError(f'OpenCL build of {filename} failed on {self.name}: '
                                     f'{log}') from None
            self._programs[key] = prg
        return prg

    def kernel(self, filename: str, name: str, **defines):
        """A cached ``cl.Kernel`` (cheaper than ``prg.name`` on every call)."""
        key = (filename, name, tuple(sorted(defines.items())))
        kern = self._kernels.get(key)
        if kern is None:
            kern = cl.Kernel(self.program(filename, **defines), name)
            self._kernels[key] = kern
        return kern

    def __repr__(self):
        return f'Runtime({self.name!r} on {self.properties["platform"]!r})'


_DEFAULT = {}


def get_runtime(device=None) -> Runtime:
    """A shared :class:`Runtime` per device spec; a ``Runtime`` passed in is returned as is."""
    if isinstance(device, Runtime):
        return device
    if cl is not None and isinstance(device, cl.Context):
        return Runtime(context=device)
    key = device if isinstance(device, (str, type(None))) else id(device)
    if key not in _DEFAULT:
        _DEFAULT[key] = Runtime(device)
    return _DEFAULT[key]


def to_float4(vec3, w: float = 0.0) -> np.ndarray:
    """A float32 (4,) array from a 3-vector, for ``float4`` kernel arguments."""
    v = np.zeros(4, np.float32)
    v[:3] = np.asarray(vec3, np.float64)
    v[3] = w
    return v


warnings.filterwarnings('ignore', message='.*Non-empty compiler output.*')
