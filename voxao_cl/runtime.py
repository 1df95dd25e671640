"""OpenCL device choice, context/queue, program build and cache, launches, profiling helpers.

One :class:`Runtime` owns a context and a profiling queue on one device. Programs are built
once per (file, defines) and kernels cached, following pyopencl's own examples: an explicit
context and queue travel through every stage.
"""
from __future__ import annotations

import functools
import importlib.resources
import os
import pathlib
import re
import shutil
import warnings

import numpy as np

from .errors import VoxaoError
from .constants import kernel_defines


from .clsetup import INSTALL_HINT, KERNEL_CACHE_FALLBACK, _require_cl, cl  # noqa: F401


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


# Simulators and debugging devices that report themselves as GPUs (Oclgrind does): ~100x
# slower than a CPU driver, so they are used only when a spec names them.
SIMULATOR_NAMES = ('oclgrind',)


def is_simulator(device) -> bool:
    """Is ``device`` a simulator (Oclgrind), judged by its platform and device names?"""
    names = f'{device.name} {device.platform.name}'.lower()
    return any(s in names for s in SIMULATOR_NAMES)


def _device_rank(device) -> int:
    """Sort key of the automatic choice: real GPUs, then accelerators, then CPUs, then any
    other device; simulators never (they are filtered out before ranking)."""
    kind = device.type
    if kind & cl.device_type.GPU:
        return 0
    if kind & cl.device_type.ACCELERATOR:
        return 1
    if kind & cl.device_type.CPU:
        return 2
    return 3


def choose_device(spec: str | None = None):
    """Pick a device.

    ``spec`` may be ``"P:D"`` (platform and device index, as pyopencl's ``PYOPENCL_CTX``),
    ``"P"``, ``"cpu"``, ``"gpu"``, or a case-insensitive substring of the device or platform
    name. Without it, ``PYOPENCL_CTX`` is honoured, else real GPUs come first, then
    accelerators, then CPUs. Simulators (Oclgrind, which reports itself as a GPU) are skipped
    unless the spec names them (by name or "P:D"), and chosen last when nothing else exists.
    """
    pairs = all_devices()
    if not pairs:
        raise VoxaoError(f'no OpenCL platform or device found; {INSTALL_HINT}')
    spec = spec if spec not in (None, '') else os.environ.get('PYOPENCL_CTX') or None
    if spec is None:
        real = [d for _, d in pairs if not is_simulator(d)] or [d for _, d in pairs]
        return sorted(real, key=_device_rank)[0]  # stable: the first of each rank
    spec = str(spec).strip()
    if spec.lower() in ('cpu', 'gpu', 'accelerator'):
        wanted = getattr(cl.device_type, spec.upper())
        hits = [d for _, d in pairs if d.type & wanted and not is_simulator(d)]
        if not hits:
            skipped = [d.name.strip() for _, d in pairs if d.type & wanted and is_simulator(d)]
            extra = f' (simulator {skipped[0]} skipped: name it to use it)' if skipped else ''
            raise VoxaoError(f'no OpenCL {spec.upper()} device found{extra}; run `voxao '
                             'devices` to see what is available')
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


_INCLUDE = re.compile(r'^[ \t]*#[ \t]*include[ \t]*"([^"]+)"[ \t]*(?://.*|/\*.*\*/[ \t]*)?$')


def spliced_source(filename: str, folder=None, source=None) -> str:
    """Kernel source with its ``#include "..."`` headers spliced in on the host.

    Why: an ``-I<folder>`` build option breaks when the folder holds a space (PoCL rejects
    it, quoted or not; Oclgrind crashes), and include-path quoting differs between vendors.
    Splicing needs no ``-I`` at all, and pyopencl's binary cache keys on the text, so a
    changed header changes the key. Each header is spliced once (recursively, in order);
    ``#line`` directives keep compiler messages pointing at the right file and line.
    ``folder``: read the files from this folder instead of the installed package.
    ``source``: the text of ``filename`` itself (a kernel that lives outside the folder).
    """
    def read(name):
        if source is not None and name == filename:
            return source
        return kernel_source(name) if folder is None else \
            _read_kernel_file(pathlib.Path(folder), name)
    return _splice(filename, read, set())


def _read_kernel_file(folder, name):
    try:
        return (folder / name).read_text()
    except OSError as exc:
        raise VoxaoError(f'kernel file {name} cannot be read from {folder} ({exc})') from None


def _splice(filename, read, seen):
    seen.add(filename)
    out = [f'#line 1 "{filename}"']
    for number, line in enumerate(read(filename).split('\n'), 1):
        match = _INCLUDE.match(line)
        if match is None:
            out.append(line)
            continue
        header = match.group(1)
        if header in seen:  # once per header, like an include guard
            out.append(f'/* {header} already spliced */')
            continue
        out.append(_splice(header, read, seen))
        out.append(f'#line {number + 1} "{filename}"')
    return '\n'.join(out)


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
    spec for :func:`choose_device` or a ``pyopencl.Device``. ``max_work_group_size`` caps
    every local size below the device's limit (default: the ``VOXAO_MAX_WORK_GROUP_SIZE``
    environment variable, else no cap); tests use it to act as a device with a small limit.
    """

    def __init__(self, device=None, context=None, queue=None, max_work_group_size=None):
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
        cap = max_work_group_size if max_work_group_size is not None else \
            os.environ.get('VOXAO_MAX_WORK_GROUP_SIZE') or None
        try:
            cap = None if cap is None else int(cap)
        except ValueError:
            cap = 0
        if cap is not None and cap < 1:
            raise VoxaoError(f'work-group size cap must be a positive integer, got '
                             f'{max_work_group_size or os.environ.get("VOXAO_MAX_WORK_GROUP_SIZE")!r}')
        self.work_group_limit = int(self.device.max_work_group_size) if cap is None else \
            min(cap, int(self.device.max_work_group_size))
        self._programs = {}
        self._kernels = {}
        #: bytes copied host -> device and device -> host through :meth:`to_device` and
        #: :meth:`to_host` (a frame reports the difference, FrameStats.bytes_to_*)
        self.bytes_to_device = 0
        self.bytes_to_host = 0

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

    @property
    def is_simulator(self) -> bool:
        return is_simulator(self.device)

    def fill_zero(self, buffer, nbytes: int, pattern=np.uint8(0)):
        """Zero the first ``nbytes`` of ``buffer``: clEnqueueFillBuffer, except on a simulator,
        where a blocking copy of host zeros does it, because Oclgrind does not count a fill
        as initialising and would flag every later read of the buffer."""
        if self.is_simulator:
            return cl.enqueue_copy(self.queue, buffer, np.zeros(int(nbytes), np.uint8),
                                   is_blocking=True)
        return cl.enqueue_fill_buffer(self.queue, buffer, pattern, 0, int(nbytes))

    def supports_image_format(self, channel_order, channel_type, image_type) -> bool:
        if not self.image_support:
            return False
        formats = cl.get_supported_image_formats(self.context, cl.mem_flags.READ_ONLY,
                                                 image_type)
        return any(f.channel_order == channel_order and f.channel_data_type == channel_type
                   for f in formats)

    def kernel_work_group_size(self, kernel) -> int:
        """CL_KERNEL_WORK_GROUP_SIZE: the most work-items per group this built kernel runs
        with on this device (often below the device limit after register use)."""
        return int(kernel.get_work_group_info(cl.kernel_work_group_info.WORK_GROUP_SIZE,
                                              self.device))

    def local_size(self, wanted: int, kernel=None) -> int:
        """The largest power of two <= ``wanted`` within the device's work-group limit (and
        the cap), and within ``kernel``'s own limit when a built kernel is given."""
        limit = self.work_group_limit
        if kernel is not None:
            limit = min(limit, self.kernel_work_group_size(kernel))
        size = 1
        while size * 2 <= min(wanted, limit):
            size *= 2
        return size

    def local_shape(self, wanted, kernel=None) -> tuple:
        """A 1-3D local size: ``wanted`` (powers of two) halved along its largest axis until
        it fits the work-group limits (device, cap, ``kernel``) and the per-axis item limits."""
        limit = self.local_size(int(np.prod(wanted)), kernel)
        axis_max = list(self.device.max_work_item_sizes)
        shape = [min(int(w), int(m)) for w, m in zip(wanted, axis_max)]
        while int(np.prod(shape)) > limit:
            axis = max(range(len(shape)), key=lambda a: (shape[a], a))
            shape[axis] //= 2
        return tuple(max(1, s) for s in shape)

    def fitted_kernel(self, filename: str, name: str, wanted: int, defines_for):
        """A kernel whose local size is a compile-time define, and that size.

        ``defines_for(local)`` gives the ``-D`` defines for a local size. Starts at
        ``local_size(wanted)`` and halves (rebuilding) until the built kernel accepts that
        many items (CL_KERNEL_WORK_GROUP_SIZE) and its local memory fits the device."""
        local = self.local_size(wanted)
        while True:
            kern = self.kernel(filename, name, **defines_for(local))
            fits = self.local_size(local, kern)
            if fits == local or local == 1:
                return kern, local
            local = fits

    def check_local_memory(self, kernel, label: str):
        """Refuse a kernel whose __local arrays exceed CL_DEVICE_LOCAL_MEM_SIZE, by name,
        instead of a raw launch error."""
        used = int(kernel.get_work_group_info(cl.kernel_work_group_info.LOCAL_MEM_SIZE,
                                              self.device))
        have = int(self.properties['local_mem_bytes'])
        if used > have:
            raise VoxaoError(f'kernel {label} needs {used} bytes of local memory but '
                             f'{self.name} has {have}; use fewer bins or a smaller group size')

    # -- programs -----------------------------------------------------------------------
    def program(self, filename: str, **defines):
        """Build ``filename`` from the package's ``cl/`` folder once per set of ``-D`` defines."""
        key = (filename, tuple(sorted(defines.items())))
        prg = self._programs.get(key)
        if prg is None:
            prg = self.build(spliced_source(filename), filename, **defines)
            self._programs[key] = prg
        return prg

    def build(self, source: str, label: str, **defines):
        """Build OpenCL C 1.2 ``source`` (headers already spliced, see
        :func:`spliced_source`) with ``-D`` defines over the shared constants of
        :func:`voxao_cl.constants.kernel_defines`; a failure is one VoxaoError line
        carrying the build log. ``label`` names the source in that message."""
        # VOXAO_CPU: a CPU driver's build (cl/inline_math.h); not a simulator's, which
        # reports every device type and cannot run forced inlining at -O0
        cpu = int(self.is_cpu and not self.is_simulator)
        options = ['-cl-std=CL1.2'] + _define_flags(
            {**kernel_defines(), 'VOXAO_CPU': cpu, **defines})
        try:
            return cl.Program(self.context, source).build(options=options)
        except cl.RuntimeError as exc:
            log = str(exc).strip().replace('\n', ' | ')
            raise VoxaoError(f'OpenCL build of {label} failed on {self.name}: '
                             f'{log}') from None

    def kernel(self, filename: str, name: str, **defines):
        """A cached ``cl.Kernel`` (cheaper than ``prg.name`` on every call)."""
        key = (filename, name, tuple(sorted(defines.items())))
        kern = self._kernels.get(key)
        if kern is None:
            kern = cl.Kernel(self.program(filename, **defines), name)
            self.check_local_memory(kern, f'{name} ({filename})')
            self._kernels[key] = kern
        return kern

    # -- launches -----------------------------------------------------------------------
    def launch(self, kernel, global_size, local_size, *args, wait_for=None):
        """Set ``args`` (when given) and enqueue ``kernel`` over ``global_size`` rounded up to
        whole work-groups of ``local_size`` (1-3D tuples or ints; the kernels guard their own
        tail). Returns the event; nothing waits, so launches chain through ``wait_for``."""
        glob = np.atleast_1d(global_size).astype(int)
        local = np.atleast_1d(local_size).astype(int)
        if args:
            kernel.set_args(*args)
        return cl.enqueue_nd_range_kernel(
            self.queue, kernel, tuple(round_up(g, l) for g, l in zip(glob, local)),
            tuple(int(l) for l in local), wait_for=wait_for)

    # -- counted copies: every per-frame transfer goes through these two ------------------
    def to_device(self, host):
        """A pyopencl array holding a copy of ``host`` (counted in bytes_to_device)."""
        import pyopencl.array as cla
        host = np.ascontiguousarray(host)
        self.bytes_to_device += host.nbytes
        return cla.to_device(self.queue, host)

    def to_host(self, array, count=None, wait_for=None) -> np.ndarray:
        """The first ``count`` items (default all) of the pyopencl ``array`` as a numpy array
        (counted in bytes_to_host)."""
        if count is not None and count < array.size:
            array = array[:max(int(count), 0)]
        out = np.empty(array.shape, array.dtype)
        if out.size:
            cl.enqueue_copy(self.queue, out, array.base_data, src_offset=array.offset,
                            wait_for=wait_for)
        self.bytes_to_host += out.nbytes
        return out

    def transfers(self) -> tuple:
        """(bytes_to_device, bytes_to_host) so far; a frame subtracts two of these."""
        return self.bytes_to_device, self.bytes_to_host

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
