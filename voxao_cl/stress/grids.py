"""Extreme grids: 1, 2 and 3 voxels wide, non-cubic, non-power-of-two, the largest the device
allows and one larger."""
from __future__ import annotations

import numpy as np

from ..errors import VoxaoError
from .checks import (blob_occupancy, device_sums, invariant_row, numpy_sums, runtime_for,
                     surface_receivers)
from ..mesh import import_trimesh
from .core import case, expect_error, row


def largest_resolution(mesh, runtime, solid=True) -> int:
    """The largest resolution whose grid, with the AO stage's gradient volume, passes the
    memory checks (bisection over the checks only; nothing is allocated)."""
    from ..voxels import MAX_RESOLUTION, check_memory, grid_for_bounds

    def fits(res):
        dims = grid_for_bounds(mesh.bounds, res)[2]
        try:
            check_memory(dims, solid, len(mesh.faces), runtime, elements=True)
            return True
        except VoxaoError:
            return False
    if fits(MAX_RESOLUTION):
        return MAX_RESOLUTION
    lo, hi = 1, MAX_RESOLUTION
    while hi - lo > 1:
        mid = (lo + hi) // 2
        lo, hi = (mid, hi) if fits(mid) else (lo, mid)
    return lo


def small_grid_fills(n, rng):
    """Occupancies (n, n, n) uint8, drawn lazily from ``rng`` between the receivers' draws:
    all solid, one corner voxel, random."""
    yield np.ones((n, n, n), np.uint8)
    one = (rng.random((n, n, n)) < 0.5).astype(np.uint8)  # drawn and cleared: same sequence
    one[:] = 0
    one[0, 0, 0] = 1
    yield one
    yield (rng.random((n, n, n)) < 0.5).astype(np.uint8)


def small_grid_row(rt, n, rng):
    """An n x n x n grid: 3 fills x 3 storages x 3 radii x skip, against float64."""
    from ..gradient import GradientVolume
    from ..settings import AOSettings
    from ..voxels import VoxelGrid
    worst, bad = 0.0, 0
    for occ in small_grid_fills(n, rng):
        for storage in ('buffer', 'image3d', 'image2d_array'):
            volume = GradientVolume(rt, VoxelGrid(occ, np.zeros(3), 1.0), storage)
            pos = rng.uniform(-1.0, n + 1.0, (16, 3))
            nrm = rng.standard_normal((16, 3))
            nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
            for r in (0.5, 3.0, 40.0):
                ref = numpy_sums(volume, AOSettings(r, method='formfactor'), pos, nrm)
                for skip in (False, True):
                    s = AOSettings(r, method='formfactor', skip=skip, far_field=0.0)
                    got = device_sums(rt, volume, s, pos, nrm)[0]
                    bad += int((~np.isfinite(got)).sum())
                    worst = max(worst, float(np.abs(got - ref).max()))
    return row(f'grids/{n}x{n}x{n} vs float64', worst, 1e-5,
               f'3 fills x 3 storages x 3 radii; {bad} non-finite', ok=worst <= 1e-5 and bad == 0)


def odd_shape_row(rt, shape):
    """A non-cubic or non-power-of-two grid ``shape`` (nz, ny, nx) against float64."""
    from ..gradient import GradientVolume
    from ..settings import AOSettings
    from ..voxels import VoxelGrid
    z, y, x = np.indices(shape)
    occ = np.zeros(shape, np.uint8)
    if shape[1] == 8:  # a bumpy floor in a flat grid, y up
        occ[:, 1:3] = 1
        occ[:, 3:6] |= ((np.sin(x / 9.0) * np.cos(z / 13.0))[:, 3:6] > 0.3).astype(np.uint8)
    else:
        occ = blob_occupancy(shape, seed=5, holes=3)
    volume = GradientVolume(rt, VoxelGrid(occ, np.zeros(3), 1.0), 'auto')
    pos, nrm = surface_receivers(occ, 24, seed=6)
    ref = numpy_sums(volume, AOSettings(6.0, method='formfactor'), pos, nrm)
    worst = 0.0
    for sched in ('item', 'group'):
        for skip in (False, True):
            s = AOSettings(6.0, method='formfactor', schedule=sched, skip=skip, far_field=0.0)
            got = device_sums(rt, volume, s, pos, nrm)[0]
            worst = max(worst, float(np.abs(got - ref).max() / max(ref.max(), 1e-3)))
    return row(f'grids/{shape[2]}x{shape[1]}x{shape[0]} vs float64', worst, 1e-5,
               f'{len(volume.pyramid.levels)} pyramid levels, relative')


def largest_grid_rows(rt, full):
    """A flat quad reaches MAX_RESOLUTION and one more is refused; a cube one voxel beyond
    what fits in memory is refused."""
    tc = import_trimesh().creation
    from ..camera import Camera
    from ..mesh import Mesh
    from ..scene import Scene
    from ..voxels import MAX_RESOLUTION
    quad = Mesh([[0, 0, 0], [1, 0, 0], [1, 0, 1], [0, 0, 1]], [[0, 2, 1], [0, 3, 2]],
                name='quad')
    res = MAX_RESOLUTION if full else 512
    scene = Scene(quad, resolution=res, device=rt, radius=0.05)
    cam = Camera((0.5, 1.0, 1.2), (0.5, 0.0, 0.5), fov_deg=30, width=32, height=32)
    rows = [invariant_row(f'grids/flat quad at resolution {res}', scene, cam,
                          note='grid ' + 'x'.join(map(str, scene.grid.dims))
                          + f', {scene.volume.storage.kind}')]
    rows.append(expect_error(f'grids/resolution {MAX_RESOLUTION + 1} refused',
                             lambda: Scene(quad, resolution=MAX_RESOLUTION + 1, device=rt),
                             'out of range'))
    cube = tc.box((1.0, 1.0, 1.0))
    cube = Mesh(np.asarray(cube.vertices), np.asarray(cube.faces), name='cube')
    top = largest_resolution(cube, rt)
    if top < MAX_RESOLUTION:
        rows.append(expect_error(f'grids/cube resolution {top + 1} (largest {top}) refused',
                                 lambda: Scene(cube, resolution=top + 1, device=rt),
                                 'memory|allocates'))
    if full:
        r = min(top, 256)
        scene = Scene(cube, resolution=r, device=rt)
        rows.append(invariant_row(f'grids/cube at resolution {r}', scene,
                                  scene.default_camera(32, 32)))
    return rows


@case('grids', heavy=True)
def case_grids(runtime=None, full=False, mesh_dir=None):
    """Grids 1, 2 and 3 voxels wide, non-cubic (512x8x512), non-power-of-two, and the
    largest the device allows (one larger: a clear error)."""
    from ..scene import Scene
    from ..shapes import demo_scene
    rt = runtime_for(runtime)
    rng = np.random.default_rng(4)
    rows = [small_grid_row(rt, n, rng) for n in (1, 2, 3)]
    demo = demo_scene()
    for res in (1, 2, 3):
        scene = Scene(demo, resolution=res, device=rt)
        rows.append(invariant_row(f'grids/scene resolution {res}', scene,
                                  scene.default_camera(32, 32),
                                  note='grid ' + 'x'.join(map(str, scene.grid.dims))))
    for shape in ((512, 8, 512) if full else (256, 8, 256), (51, 23, 37)):  # (nz, ny, nx)
        rows.append(odd_shape_row(rt, shape))
    return rows + largest_grid_rows(rt, full)
