"""The one registry of AO methods, and the interface a method shades a frame through.

Every AO method is one entry of :data:`REGISTRY`; ``Scene(method=...)``, ``voxao render
--method``, ``voxao bake --method`` (methods that shade points), ``voxao batch`` and ``voxao
bench`` read their names and classes from here. Adding a method is one module holding its
class plus one line below (see docs/architecture.md, "Where to add a method").

An estimator class provides:

* ``Class.for_scene(inputs, settings, **options)`` (classmethod): the estimator over a scene's
  device data, ``inputs`` an :class:`EstimatorInputs` (runtime, gradient volume, BVH) and
  ``settings`` an :class:`voxao_cl.ao.AOSettings`; ``options`` are the entry's own.
* ``estimator.settings`` (the AOSettings) and ``estimator.volume`` (the scene's gradient
  volume it was made for: a scene refuses another scene's estimator).
* ``estimator.shade(frame) -> (visibility, stats)``: ``frame`` a :class:`Frame`; visibility
  (H, W) float32 in [0, 1], NaN on background; stats a dict of the method's own counters
  (:class:`voxao_cl.results.FrameStats` names them), at least ``pixels_shaded`` and
  ``ao_ms``.

Two families share that interface. ``'voxel'`` methods shade receivers listed in the voxel
grid (:meth:`Frame.receivers`, compacted and unprojected on the device) and can also shade
arbitrary points (bakes, object-space AO); ``'screen'`` methods read the frame's G-buffer
only (:attr:`Frame.gbuffer`).

This module imports no stage: entries name their class as ``'module:Class'``, resolved on
first use, so any stage may read the names without an import cycle.
"""
from __future__ import annotations

import importlib
from dataclasses import dataclass, field
from typing import Callable

from .errors import VoxaoError

VOXEL, SCREEN = 'voxel', 'screen'


@dataclass(frozen=True)
class Method:
    """One registry entry.

    name: what ``--method`` and ``Scene(method=...)`` take. family: VOXEL or SCREEN (see the
    module docstring). cls: the estimator class (``for_scene`` and ``shade``) or, for the
    built-in methods, its ``'module:Class'`` (imported on first use). summary: one line for the command-line help. options: keyword arguments of
    ``for_scene`` (the method's defaults). sweep, sweep_params, sweep_label: the bench's
    parameter sweep for a screen method: each sweep value, split at 'x', gives the
    ``sweep_params`` (whole numbers), and ``sweep_label`` formats them as the config name.
    """

    name: str
    family: str
    cls: object
    summary: str
    options: dict = field(default_factory=dict)
    sweep: tuple = ()
    sweep_params: tuple = ()
    sweep_label: str = ''

    def resolve(self):
        """The estimator class (imported now)."""
        if not isinstance(self.cls, str):
            return self.cls
        module, _, attr = self.cls.partition(':')
        return getattr(importlib.import_module(module), attr)

    def sweep_options(self, value) -> dict:
        """The class options of one bench sweep value ('16' or '4x8')."""
        parts = str(value).lower().split('x')
        if len(parts) != len(self.sweep_params) or not all(p.isdigit() for p in parts):
            want = 'x'.join(p.upper() for p in self.sweep_params)
            raise VoxaoError(f'{self.name}={value}: expected {want} (whole numbers)')
        return dict(zip(self.sweep_params, map(int, parts)))


#: The methods, the default first. One line per method.
REGISTRY = {m.name: m for m in (
    Method('hybrid', VOXEL, 'voxao_cl.hybrid:HybridEstimator',
           'exact near field by short rays, voxel far field (default)'),
    Method('binned', VOXEL, 'voxao_cl.ao:AOEstimator',
           'occlusion-aware voxel sum per direction bin'),
    Method('formfactor', VOXEL, 'voxao_cl.ao:AOEstimator', 'the plain voxel form-factor sum'),
    Method('ssao', SCREEN, 'voxao_cl.baselines:SSAO',
           'Crytek-style screen-space AO over the G-buffer (16 samples)',
           sweep=('8', '16', '32'), sweep_params=('samples',), sweep_label='{samples} samples'),
    Method('gtao', SCREEN, 'voxao_cl.baselines:GTAO',
           'ground-truth AO (horizon search) over the G-buffer (4 slices x 8 steps)',
           sweep=('2x4', '4x8', '8x16'), sweep_params=('slices', 'steps'),
           sweep_label='{slices}x{steps}'),
)}
DEFAULT_METHOD = 'hybrid'
#: the built-in methods' names, in registry order (:func:`names` also sees added ones)
METHODS = tuple(REGISTRY)


def names(family=None) -> tuple:
    """The method names, in registry order; only those of ``family`` when given."""
    return tuple(n for n, m in REGISTRY.items() if family is None or m.family == family)


def get(name) -> Method:
    """The entry called ``name``; VoxaoError listing the methods for an unknown one."""
    try:
        return REGISTRY[name]
    except (KeyError, TypeError):
        raise VoxaoError(f'unknown method {name!r}; use one of {", ".join(REGISTRY)}') from None


def help_text() -> str:
    """The methods as one ``--method`` help sentence."""
    return '; '.join(f'{m.name}: {m.summary}' for m in REGISTRY.values())


@dataclass
class EstimatorInputs:
    """What a scene holds on the device for its estimators: ``runtime``
    (:class:`voxao_cl.runtime.Runtime`), ``volume`` (:class:`voxao_cl.ao.GradientVolume`,
    its grid and pyramid) and ``bvh`` (:class:`voxao_cl.bvh.BVH` of the same mesh)."""

    runtime: object
    volume: object
    bvh: object


def build(inputs: EstimatorInputs, settings):
    """The estimator ``settings.method`` names, over ``inputs``."""
    entry = get(settings.method)
    return entry.resolve().for_scene(inputs, settings, **entry.options)


@dataclass
class Receivers:
    """The foreground pixels of a frame, compacted and unprojected into the voxel grid (device
    arrays, see :class:`voxao_cl.ao.Unprojector`): ``pixel_list`` (n,) int32 pixel indices
    (row-major), ``pos_voxel`` and ``normal_list`` (n, 4) float32 voxel coordinates and unit
    normals, ``count`` n, ``stats`` compact/unproject milliseconds and pixel counts."""

    pixel_list: object
    pos_voxel: object
    normal_list: object
    count: int
    stats: dict


@dataclass
class Frame:
    """One view, as every estimator receives it.

    * ``camera``: the :class:`voxao_cl.camera.Camera` (H = height, W = width).
    * ``gbuffer_source``: the frame's :class:`voxao_cl.gbuffer.GBuffer`, whose device buffers
      the voxel methods read (:meth:`receivers`) and whose host arrays the screen methods read
      (:attr:`gbuffer`; each made on first request), or a function making it.
    * ``max_eye_distance_world``: the farthest the mesh reaches from the eye (ray offsets).
    * ``unproject``: a function returning :class:`Receivers` (called by :meth:`receivers`
      once, on the first request: screen methods never pay for it).
    * ``runtime``: the :class:`voxao_cl.runtime.Runtime` the device buffers live on.

    Host views of the G-buffer, made only when read: ``pos_world`` (H, W, 3) float64 world
    points, NaN on background; ``normals`` (H, W, 3) float32 unit normals facing the camera
    (a pixel without a usable one faces the eye); ``depth``, ``kind``, ``near``, ``far``: the
    depth the receivers are unprojected from.
    """

    camera: object
    gbuffer_source: object
    max_eye_distance_world: float
    unproject: Callable
    runtime: object = None
    _receivers: Receivers = field(default=None, repr=False)
    _normals: object = field(default=None, repr=False)

    def receivers(self) -> Receivers:
        """The frame's receivers in the voxel grid (made on the first call, then kept)."""
        if self._receivers is None:
            self._receivers = self.unproject()
        return self._receivers

    @property
    def gbuffer(self):
        """The frame's :class:`voxao_cl.gbuffer.GBuffer` (made on the first request)."""
        if callable(self.gbuffer_source):
            self.gbuffer_source = self.gbuffer_source()
        return self.gbuffer_source

    @property
    def pos_world(self):
        return self.gbuffer.pos_world

    @property
    def normals(self):
        if self._normals is None:
            self._normals = self.gbuffer.facing_normals()
        return self._normals

    @property
    def depth(self):
        gb = self.gbuffer
        return gb._depth_host if gb._depth_host is not None else gb.distance

    @property
    def kind(self):
        return self.gbuffer.depth_kind

    @property
    def near(self):
        return self.gbuffer.depth_near

    @property
    def far(self):
        return self.gbuffer.depth_far

    def scatter_device(self, occlusion, receivers: Receivers, wait_for=None, holes=False):
        """(H*W device array, event): visibility 1 - clip(occlusion, 0, 1) at the receivers'
        pixels, NaN elsewhere; ``occlusion`` the (n,) device array of a voxel estimator's
        sums (with ``holes``, NaN marks a receiver left to the denoise:
        :data:`voxao_cl.denoise.HOLE`). Enqueued behind ``wait_for``; nothing waits."""
        from .denoise import scatter_device
        cam = self.camera
        return scatter_device(self.runtime, receivers.pixel_list, occlusion, receivers.count,
                              cam.width * cam.height, wait_for, holes)

    def to_host(self, image, wait_for=None):
        """An H*W device image as the (H, W) float32 host array (the frame's one download)."""
        return self.runtime.to_host(image, wait_for=wait_for).reshape(
            self.camera.height, self.camera.width)

    def scatter(self, occlusion, receivers: Receivers):
        """(H, W) float32 host visibility of :meth:`scatter_device`."""
        image, event = self.scatter_device(occlusion, receivers)
        return self.to_host(image, wait_for=[event])
