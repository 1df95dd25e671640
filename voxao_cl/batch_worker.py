"""The Dask worker plugin of `voxao batch` (imports distributed, so it lives apart from
:mod:`voxao_cl.batch`, which the CLI imports for every command)."""
from __future__ import annotations

from distributed.diagnostics.plugin import WorkerPlugin

from .batch_run import _WORKER, SceneCache
from .errors import VoxaoError


class VoxaoWorker(WorkerPlugin):
    """Dask worker plugin: makes the worker's OpenCL context once, at worker start.

    ``devices`` is a list of device specs; worker i (a LocalCluster names its workers 0, 1,
    ...) takes ``devices[i % len(devices)]``; workers with other names take the first.
    """

    name = 'voxao'

    def __init__(self, devices=(None,)):
        self.devices = list(devices) or [None]

    def setup(self, worker=None):
        from .runtime import get_runtime
        try:
            index = int(getattr(worker, 'name', 0))
        except (TypeError, ValueError):
            index = 0
        _WORKER['device'] = self.devices[index % len(self.devices)]
        _WORKER['scenes'] = SceneCache()
        try:
            get_runtime(_WORKER['device'])  # the context lives for the worker's life
        except VoxaoError:
            pass  # every job will record the device error

    def teardown(self, worker=None):
        _WORKER['scenes'] = None
