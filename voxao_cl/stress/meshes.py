"""Meshes: degenerate triangles, duplicated faces, non-manifold edges, self-intersecting parts,
an open surface (the bunny, from a mesh folder), a single triangle, a million triangles."""
from __future__ import annotations

import pathlib
import time

import numpy as np

from .checks import box_part, invariant_row, merge_parts, render_checked, runtime_for
from ..mesh import import_trimesh
from .core import case, row, skipped_row

BUNNY = 'stanford-bunny.obj'


def edited_demo_rows(demo, res, cam, rt):
    """Degenerate triangles and duplicated faces added to the demo scene change nothing."""
    from ..mesh import Mesh
    from ..scene import Scene
    v0, mask0, bad0, _ = render_checked(Scene(demo, resolution=res, device=rt), cam)
    rows = [row('meshes/demo', bad0, 0)]
    # degenerate triangles: repeated vertices and collinear corners, on the floor's top face
    # (a zero-area triangle off the surface is voxelized as the segment it is, a documented
    # choice of the voxelizer, and would add an occluder)
    n = len(demo.vertices)
    extra_v = np.array([[0.1, 0.0, 0.3], [0.5, 0.0, 0.3], [0.9, 0.0, 0.3]])
    faces = np.concatenate([demo.faces, [[0, 0, 1], [5, 5, 5], [n, n + 1, n + 2]]])
    degen = Mesh(np.concatenate([demo.vertices, extra_v]), faces, name='degenerate')
    doubled = Mesh(demo.vertices, np.concatenate([demo.faces, demo.faces[::-1, ::-1]]),
                   name='duplicated')
    for label, mesh in (('degenerate triangles', degen), ('duplicated faces', doubled)):
        v, mask, bad, _ = render_checked(Scene(mesh, resolution=res, device=rt), cam)
        both = mask & mask0
        diff = float(np.nanmax(np.abs(v - v0)[both])) if both.any() else 0.0
        rows.append(row(f'meshes/{label} vs clean', diff, 1e-5,
                        f'{bad} invariant violations, {int((mask != mask0).sum())} px differ',
                        ok=diff <= 1e-5 and bad == 0))
    return rows


def odd_meshes():
    """(label, Mesh): non-manifold edges, self-intersecting parts, a single triangle."""
    tc = import_trimesh().creation
    from ..mesh import Mesh
    # non-manifold: a fin on a box edge (three faces on one edge), two boxes sharing an edge
    fin_v = np.array([[0.5, 0.5, -0.5], [0.5, 0.5, 0.5], [1.2, 1.2, 0.5], [1.2, 1.2, -0.5]])
    nonmanifold = merge_parts(box_part(), (fin_v, [[0, 1, 2], [0, 2, 3]]),
                              box_part(at=(1.0, 1.0, 0.0)), name='nonmanifold')
    # self-intersecting: two interpenetrating boxes and a box through a sphere
    ball = tc.icosphere(subdivisions=3, radius=0.6)
    selfx = merge_parts(box_part(), box_part((0.4, 2.0, 0.4), (0.3, 0.2, 0.1)),
                        (np.asarray(ball.vertices) + [0.5, 0.5, 0.5], np.asarray(ball.faces)),
                        name='self-intersecting')
    single = Mesh([[0, 0, 0], [1, 0, 0], [0, 1, 0.2]], [[0, 1, 2]], name='triangle')
    return [('non-manifold edges', nonmanifold), ('self-intersecting', selfx),
            ('single triangle', single)]


def odd_mesh_rows(res, px, rt):
    """Invariants and the mean error against a 64-ray reference of :func:`odd_meshes`."""
    from ..reference import reference_ao
    from ..scene import Scene
    rows = []
    for label, mesh in odd_meshes():
        scene = Scene(mesh, resolution=res, device=rt)
        c = scene.default_camera(px, px)
        v, mask, bad, _ = render_checked(scene, c)
        ref = reference_ao(scene.bvh, c, radius=scene.radius, samples=64, runtime=rt,
                           progress=False).visibility
        err = float(np.nanmean(np.abs(v - ref))) if mask.any() else 0.0
        rows.append(row(f'meshes/{label}', bad, 0,
                        f'mean |V - reference| {err:.3f}; odd columns '
                        f'{scene.grid.stats.get("odd_columns")}'))
        rows.append(row(f'meshes/{label} vs reference (mean)', err, 0.1,
                        '64 rays/px reference'))
    return rows


def bunny_row(mesh_dir, res, px, rt):
    """The open bunny from ``mesh_dir`` (the shared test meshes); skipped without it."""
    from ..mesh import load_mesh
    from ..scene import Scene
    name = 'meshes/bunny (open)'
    if mesh_dir is None:
        return skipped_row(name, 'no --mesh-dir (or VOXAO_MESH_DIR) given')
    path = pathlib.Path(mesh_dir) / BUNNY
    if not path.is_file():
        return skipped_row(name, f'{path} not found')
    scene = Scene(load_mesh(path), resolution=res, device=rt)
    return invariant_row(name, scene, scene.default_camera(px, px),
                         note=f'odd columns {scene.grid.stats.get("odd_columns")}')


def many_triangles_row(res, px, full, rt):
    """A field of icospheres on a floor: 20 k triangles, 1.3 M with ``full``."""
    tc = import_trimesh().creation
    from ..scene import Scene
    sub, copies = (6, 16) if full else (4, 8)
    sph = tc.icosphere(subdivisions=sub, radius=0.4)
    parts = [(np.asarray(sph.vertices) + [i % 4, 0.0, i // 4], np.asarray(sph.faces))
             for i in range(copies)]
    floor = (np.array([[-1, -0.45, -1], [4, -0.45, -1], [4, -0.45, 4], [-1, -0.45, 4]], float),
             [[0, 2, 1], [0, 3, 2]])
    many = merge_parts(*parts, floor, name='many')
    t0 = time.perf_counter()
    scene = Scene(many, resolution=res * 2, device=rt)
    return invariant_row(f'meshes/{len(many.faces)} triangles', scene,
                         scene.default_camera(px, px),
                         note=f'setup {time.perf_counter() - t0:.1f} s')


@case('meshes', heavy=True)
def case_meshes(runtime=None, full=False, mesh_dir=None):
    """Degenerate triangles, duplicated faces, non-manifold edges, self-intersecting parts, an
    open surface (the bunny, read from ``mesh_dir``), a single triangle, a million
    triangles."""
    from ..camera import Camera
    from ..shapes import demo_scene
    rt = runtime_for(runtime)
    res, px = (64, 48) if full else (40, 32)
    demo = demo_scene()
    cam = Camera.default_for_bounds(demo.bounds, px, px)
    return (edited_demo_rows(demo, res, cam, rt) + odd_mesh_rows(res, px, rt)
            + [bunny_row(mesh_dir, res, px, rt), many_triangles_row(res, px, full, rt)])
