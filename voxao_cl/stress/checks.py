"""Helpers the stress cases share: frame invariants, device and float64 occlusion sums, test
geometry (blobs, boxes, receivers). Public API of voxao_cl only."""
from __future__ import annotations

import numpy as np

from ..mesh import import_trimesh
from .core import Row, row


def runtime_for(runtime=None):
    from ..runtime import get_runtime
    return get_runtime(runtime)


def frame_violations(visibility, mask) -> int:
    """Pixels breaking the invariants: foreground not finite or outside [0, 1], background not
    NaN."""
    v = np.asarray(visibility)
    fg = np.asarray(mask, bool)
    with np.errstate(invalid='ignore'):
        bad_fg = fg & ~(np.isfinite(v) & (v >= 0.0) & (v <= 1.0))
    bad_bg = ~fg & ~np.isnan(v)
    return int(bad_fg.sum() + bad_bg.sum())


def render_checked(scene, camera, estimator=None):
    """(visibility, foreground mask, invariant violations) of one rendered frame."""
    from ..gbuffer import render_gbuffer
    result = scene.render(camera, estimator)
    mask = render_gbuffer(scene.bvh, camera, runtime=scene.runtime).mask
    return result.visibility, mask, frame_violations(result.visibility, mask), result


def invariant_row(name, scene, camera, estimator=None, note='') -> Row:
    v, mask, bad, _ = render_checked(scene, camera, estimator)
    return row(name, bad, 0, f'{int(mask.sum())} fg px{"; " + note if note else ""}')


def device_sums(runtime, volume, settings, pos_voxel, normals):
    """Occlusion sums (N,) float32 of the AO kernels at continuous voxel coordinates."""
    from ..ao import AOEstimator
    return AOEstimator(runtime, volume, settings).occlusion_voxel(pos_voxel, normals)


def lift_is_free(occ, pos_voxel, normals, lift=1.5):
    """(N,) bool: the receiver's full lift lands in an empty voxel (or outside the grid), so
    the kernels' contact rule does not shorten it (numpy_ref lifts by the full amount)."""
    p = np.floor(np.asarray(pos_voxel, np.float64) + lift * np.asarray(normals)).astype(int)
    nz, ny, nx = occ.shape
    inside = np.all((p >= 0) & (p < [nx, ny, nz]), axis=1)
    free = np.ones(len(p), bool)
    q = p[inside]
    free[inside] = occ[q[:, 2], q[:, 1], q[:, 0]] == 0
    return free


def numpy_sums(volume, settings, pos_voxel, normals):
    from .. import numpy_ref
    p = np.asarray(pos_voxel, np.float32).astype(np.float64)
    n = np.asarray(normals, np.float32).astype(np.float64)
    return numpy_ref.occlusion(p, n, volume.elements_host,
                               settings.radius_world / volume.grid.voxel_size,
                               method=settings.method, rings=settings.rings,
                               sectors=settings.sectors, lift=settings.lift_vox,
                               tangent_slab=settings.tangent_slab_vox,
                               face_offset=settings.face_offset_vox)


def transformed(mesh, scale, shift):
    from ..mesh import Mesh
    return Mesh(mesh.vertices * scale + shift, mesh.faces, name=f'{mesh.name}*{scale:g}')


def box_part(size=(1.0, 1.0, 1.0), at=(0.0, 0.0, 0.0)):
    tc = import_trimesh().creation
    b = tc.box(size)
    b.apply_translation(at)
    return np.asarray(b.vertices), np.asarray(b.faces)


def merge_parts(*parts, name='mesh'):
    from ..mesh import Mesh
    verts, faces, off = [], [], 0
    for v, f in parts:
        verts.append(v)
        faces.append(np.asarray(f) + off)
        off += len(v)
    return Mesh(np.concatenate(verts), np.concatenate(faces), name=name)


def blob_occupancy(shape, seed=0, holes=6):
    """A lumpy solid with tunnels: plenty of surface in every direction."""
    rng = np.random.default_rng(seed)
    z, y, x = np.indices(shape).astype(np.float64)
    c = (np.array(shape) - 1) / 2.0
    r = np.sqrt(((z - c[0]) / (0.38 * shape[0])) ** 2 + ((y - c[1]) / (0.38 * shape[1])) ** 2
                + ((x - c[2]) / (0.38 * shape[2])) ** 2)
    occ = r + 0.1 * rng.standard_normal(shape) < 1.0
    for _ in range(holes):  # tunnels and cavities
        p = rng.uniform(0.2, 0.8, 3) * np.array(shape)
        rad = rng.uniform(0.06, 0.12) * min(shape)
        occ &= ((z - p[0]) ** 2 + (y - p[1]) ** 2 + (x - p[2]) ** 2) > rad ** 2
    occ[[0, -1]] = 0
    occ[:, [0, -1]] = 0
    occ[:, :, [0, -1]] = 0
    return occ.astype(np.uint8)


def surface_receivers(occ, count, seed=0):
    """Receivers at empty voxels next to the solid, normals pointing away from it (voxel
    coordinates, jittered inside the voxel)."""
    from .. import numpy_ref
    rng = np.random.default_rng(seed)
    e = numpy_ref.gradient_volume(occ)[..., :3]
    area = np.linalg.norm(e, axis=-1)
    cand = np.argwhere((area > 0.5) & (occ == 0))
    pick = cand[rng.choice(len(cand), min(count, len(cand)), replace=False)]
    z, y, x = pick.T
    n = e[z, y, x] / area[z, y, x, None]
    pos = np.stack([x, y, z], 1) + rng.uniform(0.2, 0.8, (len(pick), 3))
    free = lift_is_free(occ, pos, n)
    return pos[free], n[free]
