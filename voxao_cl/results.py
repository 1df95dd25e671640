"""What one frame returns: :class:`AOResult` (the image) and :class:`FrameStats` (its numbers).

``FrameStats`` is a dataclass with one documented, typed field per per-frame number; it is
also a mapping (``stats['ao_ms']``, ``stats.get(...)``, ``stats.update(...)``, ``dict(stats)``)
so code written against the former free-form dicts keeps working. Keys that are no field
(method settings such as ``samples``, the scene's setup numbers, what callers add) live in
``setup`` and ``extra``. :meth:`FrameStats.as_dict` is the flat dict the JSON outputs
(``voxao render --json``, batch results) are generated from: the fields that are set, in
the order below, then ``setup``, then ``extra``.
"""
from __future__ import annotations

import dataclasses
from collections.abc import MutableMapping
from dataclasses import dataclass, field

import numpy as np


@dataclass
class FrameStats(MutableMapping):
    """Per-frame statistics. Times in milliseconds (OpenCL profiling events unless the name
    says wall), lengths in world units unless the name says voxels. A field left None was not
    reported by the method (it is then absent from the mapping and the JSON).

    The frame:

    * ``method`` (str): the registry name of the estimator (:mod:`voxao_cl.estimators`).
    * ``radius_world`` (float): the AO radius R.
    * ``pixels_shaded`` (int): foreground pixels given a visibility.
    * ``pixels_skipped_background`` (int): pixels seeing no surface (NaN in the image).
    * ``gbuffer_ms`` (float): primary rays (0 for a user depth buffer).
    * ``compact_ms``, ``unproject_ms`` (float): foreground compaction and pixel -> voxel
      unprojection (voxel methods).
    * ``ao_ms`` (float): the estimator's kernels.
    * ``frame_wall_ms`` (float): host wall time of :meth:`voxao_cl.scene.Scene.render`.
    * ``bytes_to_device``, ``bytes_to_host`` (int): bytes the frame copied host -> device
      and device -> host (every copy counted by :meth:`voxao_cl.runtime.Runtime.to_device`
      and :meth:`~voxao_cl.runtime.Runtime.to_host`; the G-buffer stays on the device, so a
      default render brings back the (H, W) float32 image and a few counts).
    * ``air_carved_voxels`` (int): solid-fill voxels this view carved back to air.
    * ``warning`` (str): set when the view sees none of the mesh.

    The voxel estimators' work (:class:`voxao_cl.ao.AOEstimator`):

    * ``schedule`` (str): 'item' or 'group'; ``group_size`` (int) for 'group'.
    * ``radius_voxels`` (float): R in voxels (clamped to the grid's reach).
    * ``skip`` (bool), ``far_field`` (float): pyramid skipping and its opening parameter.
    * ``ao_launches`` (int): kernel launches (receiver chunks).
    * ``voxel_lookups``, ``far_terms``, ``nodes_skipped_empty``, ``nodes_visited`` (int):
      voxels read, far-field aggregates summed, empty and visited pyramid nodes.
    * ``lookups_per_s`` (float): voxel_lookups / ao_ms.

    The hybrid's near field (:class:`voxao_cl.hybrid.HybridEstimator`):

    * ``near_radius_world`` (float), ``near_rays`` (int): the rays' reach, and the
      directions tested (grid directions or random rays, every receiver's bins).
    * ``far_levels`` (list): the shells beyond the rays that ask the clustered meshes
      (``far_mesh_vox``), [cube, start, end] in voxels each; empty: none (the rays take the
      whole radius, or the voxel far field the rest).
    * ``near_checker`` (bool), ``near_traced`` (int): did the frame take the checkerboard
      (``near_checker``), and the receivers that traced near rays and were shaded (the
      denoise filled the others; all of them without the checkerboard).
    * ``cull_back_faces`` (bool): could the frame's rays pass over back faces
      (:mod:`voxao_cl.culling`: the setting on, the mesh closed but for its capped holes,
      the eye outside every solid); each pixel then culls only when nothing lies between it
      and the eye.
    * ``near_ms``, ``far_ms`` (float): its two kernels; ``denoise_ms`` (float): the
      denoise kernel (cl/denoise.cl).
    * ``far_receivers`` (int), ``far_stride`` (int), ``plan_ms``, ``resolve_ms`` (float):
      the sparse far field, when ``far_stride`` > 1 (the default) or on the checkerboard:
      the receivers that sum their own far field, and the kernels of the plans (the pixel
      map, the checkerboard's, the far field's) and of the blend.

    Device memory (bytes, the measured sizes of the buffers held):

    * ``device_bytes_scene`` (int): held by the scene across frames (BVH, gradient volume,
      storage, pyramid, the seen-air test's voxels).
    * ``device_bytes_unproject``, ``device_bytes_ao`` (int): allocated by this frame's
      unprojection and AO; ``device_bytes_frame`` (int): the frame's total (with the
      G-buffer when rendered).

    Not fields: ``setup`` (dict) holds the scene's :attr:`voxao_cl.scene.Scene.setup_stats`
    (device, grid, voxelization, gradient volume and pyramid numbers); ``extra`` (dict) any
    other key (method settings such as ``samples`` or ``slices``, ``local_size``,
    ``depth_source``, keys callers add).
    """

    method: str = None
    radius_world: float = None
    pixels_shaded: int = None
    pixels_skipped_background: int = None
    gbuffer_ms: float = None
    compact_ms: float = None
    unproject_ms: float = None
    ao_ms: float = None
    frame_wall_ms: float = None
    bytes_to_device: int = None
    bytes_to_host: int = None
    air_carved_voxels: int = None
    warning: str = None
    schedule: str = None
    group_size: int = None
    radius_voxels: float = None
    skip: bool = None
    far_field: float = None
    ao_launches: int = None
    voxel_lookups: int = None
    far_terms: int = None
    nodes_skipped_empty: int = None
    nodes_visited: int = None
    lookups_per_s: float = None
    near_radius_world: float = None
    far_levels: list = None
    near_rays: int = None
    near_checker: bool = None
    near_traced: int = None
    cull_back_faces: bool = None
    near_ms: float = None
    far_ms: float = None
    denoise_ms: float = None
    far_receivers: int = None
    far_stride: int = None
    plan_ms: float = None
    resolve_ms: float = None
    device_bytes_scene: int = None
    device_bytes_unproject: int = None
    device_bytes_ao: int = None
    device_bytes_frame: int = None
    setup: dict = field(default_factory=dict)
    extra: dict = field(default_factory=dict)

    @classmethod
    def field_names(cls) -> tuple:
        """The typed per-frame fields, in JSON order (``setup`` and ``extra`` excluded)."""
        return tuple(f.name for f in dataclasses.fields(cls) if f.name not in _BAGS)

    @classmethod
    def from_dict(cls, values, setup=None) -> 'FrameStats':
        """A FrameStats of a flat dict: field names to fields, the other keys to ``extra``
        (or to ``setup`` where ``setup`` names them)."""
        stats = cls(setup=dict(setup or {}))
        for key, value in dict(values).items():
            if key not in stats.setup:
                stats[key] = value
        return stats

    def as_dict(self) -> dict:
        """The flat dict of every key: set fields, then ``setup``, then ``extra``."""
        return dict(self.items())

    # -- the mapping: fields first, then setup, then extra ---------------------------------
    def _where(self, key):
        if key in _FIELDS:
            return None
        return self.extra if key in self.extra or key not in self.setup else self.setup

    def __getitem__(self, key):
        bag = self._where(key)
        if bag is None:
            value = getattr(self, key)
            if value is None:
                raise KeyError(key)
            return value
        return bag[key]

    def __setitem__(self, key, value):
        if key in _FIELDS:
            setattr(self, key, value)
        elif key in self.setup and key not in self.extra:
            self.setup[key] = value
        else:
            self.extra[key] = value

    def __delitem__(self, key):
        bag = self._where(key)
        if bag is None:
            if getattr(self, key) is None:
                raise KeyError(key)
            setattr(self, key, None)
        else:
            del bag[key]

    def __iter__(self):
        seen = set()
        for key in _FIELDS:
            if getattr(self, key) is not None:
                seen.add(key)
                yield key
        for bag in (self.setup, self.extra):
            for key in list(bag):
                if key not in seen:
                    seen.add(key)
                    yield key

    def __len__(self):
        return sum(1 for _ in self)

    def __contains__(self, key):
        try:
            self[key]
        except KeyError:
            return False
        return True

    __eq__ = MutableMapping.__eq__  # compared as mappings, like the dicts they replace


_BAGS = ('setup', 'extra')
_FIELDS = FrameStats.field_names()


@dataclass
class AOResult:
    """One frame. visibility: (H, W) float32 in [0, 1], NaN on background. stats: its
    :class:`FrameStats` (a mapping too; a dict given here is converted). normals (H, W, 3)
    float32: the normals the frame was shaded with. object_id (H, W) int32: the object seen
    (``Mesh.object_ids``), -1 on background; None for a depth buffer. For a rendered frame
    both are host copies made from the device G-buffer when first read."""

    visibility: np.ndarray
    camera: object
    stats: FrameStats = field(default_factory=FrameStats)
    normals: np.ndarray = None
    object_id: np.ndarray = None

    def __post_init__(self):
        if not isinstance(self.stats, FrameStats):
            self.stats = FrameStats.from_dict(self.stats or {})

    @property
    def mask(self) -> np.ndarray:
        return np.isfinite(self.visibility)

    def attach_gbuffer(self, gbuffer) -> None:
        """Make ``normals`` (those the frame was shaded with) and ``object_id`` lazy host
        copies of ``gbuffer``'s: they come from the device only when read (until then the
        result keeps the G-buffer's device normals and face ids, 20 bytes a pixel)."""
        self._lazy = {'normals': gbuffer.facing_normals, 'object_id': lambda: gbuffer.object_id}

    def __getstate__(self):  # a pickled result carries host arrays, not the G-buffer
        for name in list(self.__dict__.get('_lazy', {})):
            getattr(self, name)
        return {k: v for k, v in self.__dict__.items() if k != '_lazy'}


def _lazy_field(name):
    """A property for AOResult field ``name``: the value set, else made by the G-buffer the
    result was attached to (:meth:`AOResult.attach_gbuffer`), once."""
    def get(self):
        value = self.__dict__.get('_' + name)
        make = self.__dict__.get('_lazy', {}).pop(name, None)
        if value is None and make is not None:
            value = self.__dict__['_' + name] = make()
        return value

    def set(self, value):
        self.__dict__['_' + name] = value
        self.__dict__.get('_lazy', {}).pop(name, None)
    return property(get, set)


AOResult.normals = _lazy_field('normals')
AOResult.object_id = _lazy_field('object_id')
