"""Shapes the project generates itself (trimesh.creation): the built-in demo scene and the
analytic test scenes with closed-form AO. All in arbitrary world units, y up."""
from __future__ import annotations

import numpy as np

from .mesh import Mesh, import_trimesh


def _concat(parts, name) -> Mesh:
    trimesh = import_trimesh()
    merged = trimesh.util.concatenate(parts)
    return Mesh(np.asarray(merged.vertices), np.asarray(merged.faces), name=name)


def _at(geometry, offset):
    geometry.apply_translation(offset)
    return geometry


def demo_scene() -> Mesh:
    """Objects resting on a floor in an inner corner: contact shadows, a concave corner,
    a torus hole and a box edge, the places where AO shows."""
    tc = import_trimesh().creation
    floor = _at(tc.box((2.4, 0.05, 2.4)), (0.0, -0.025, 0.0))
    wall_back = _at(tc.box((2.4, 1.0, 0.05)), (0.0, 0.5, -1.225))
    wall_left = _at(tc.box((0.05, 1.0, 2.4)), (-1.225, 0.5, 0.0))
    sphere = _at(tc.icosphere(subdivisions=4, radius=0.32), (-0.55, 0.32, -0.15))
    cube = _at(tc.box((0.45, 0.45, 0.45)), (0.45, 0.225, -0.45))
    torus = tc.torus(major_radius=0.3, minor_radius=0.1, major_sections=64, minor_sections=24)
    torus.apply_transform(_rot_x(np.pi / 2))
    torus = _at(torus, (0.35, 0.1, 0.55))
    column = tc.cylinder(radius=0.12, height=0.8, sections=48)
    column.apply_transform(_rot_x(np.pi / 2))
    column = _at(column, (-0.9, 0.4, -0.9))
    return _concat([floor, wall_back, wall_left, sphere, cube, torus, column], 'demo')


def _rot_x(angle):
    c, s = np.cos(angle), np.sin(angle)
    m = np.eye(4)
    m[1, 1], m[1, 2], m[2, 1], m[2, 2] = c, -s, s, c
    return m


def plane(half_size=1.0, thickness=0.0) -> Mesh:
    """A square in y = 0 (two triangles) or, with thickness, a slab whose top is y = 0."""
    tc = import_trimesh().creation
    if thickness > 0:
        return _concat([_at(tc.box((2 * half_size, thickness, 2 * half_size)),
                            (0.0, -thickness / 2, 0.0))], 'plane')
    s = half_size
    v = np.array([[-s, 0, -s], [s, 0, -s], [s, 0, s], [-s, 0, s]], np.float64)
    return Mesh(v, np.array([[0, 2, 1], [0, 3, 2]]), name='plane')


def sphere(radius=1.0, subdivisions=5, centre=(0.0, 0.0, 0.0)) -> Mesh:
    tc = import_trimesh().creation
    return _concat([_at(tc.icosphere(subdivisions=subdivisions, radius=radius), centre)],
                   'sphere')


def sphere_over_plane(a=0.3, h=0.6, half_size=3.0, thickness=0.05, subdivisions=5) -> Mesh:
    """Sphere of radius ``a``, centre at height ``h`` above a slab whose top is y = 0.

    A point on the plane at horizontal distance d from the foot of the centre has
    V = 1 - a^2 h / (h^2 + d^2)^(3/2) (see :func:`sphere_over_plane_visibility`).
    """
    tc = import_trimesh().creation
    slab = _at(tc.box((2 * half_size, thickness, 2 * half_size)), (0.0, -thickness / 2, 0.0))
    ball = _at(tc.icosphere(subdivisions=subdivisions, radius=a), (0.0, h, 0.0))
    return _concat([slab, ball], 'sphere_over_plane')


def sphere_over_plane_visibility(d, a=0.3, h=0.6):
    """Closed-form cosine-weighted visibility on the plane under a sphere (no radius cutoff)."""
    d = np.asarray(d, np.float64)
    return 1.0 - a * a * h / (h * h + d * d) ** 1.5


def field_scene(count=8, spacing=1.5, seed=0) -> Mesh:
    """A large floor holding count x count objects (spheres, boxes, tori) on a grid: a scene
    much larger than what a close camera sees (:func:`field_camera`)."""
    tc = import_trimesh().creation
    rng = np.random.default_rng(seed)
    half = count * spacing / 2.0
    parts = [_at(tc.box((2 * half + 1.0, 0.1, 2 * half + 1.0)), (0.0, -0.05, 0.0))]
    for i in range(count):
        for j in range(count):
            x = -half + (i + 0.5) * spacing
            z = -half + (j + 0.5) * spacing
            size = rng.uniform(0.25, 0.45)
            kind = (i + j) % 3
            if kind == 0:
                obj = _at(tc.icosphere(subdivisions=3, radius=size), (x, size, z))
            elif kind == 1:
                obj = _at(tc.box((2 * size, 2 * size, 2 * size)), (x, size, z))
            else:
                obj = tc.torus(major_radius=size, minor_radius=size / 3, major_sections=32,
                               minor_sections=12)
                obj.apply_transform(_rot_x(np.pi / 2))
                obj = _at(obj, (x, size / 3, z))
            parts.append(obj)
    return _concat(parts, 'field')


def field_camera(count=8, spacing=1.5, width=256, height=256):
    """A camera near one corner of :func:`field_scene`, looking at a few of its objects."""
    from .camera import Camera
    half = count * spacing / 2.0
    corner = np.array([-half + spacing, 0.0, -half + spacing])
    return Camera(corner + np.array([1.6, 1.4, 2.4]), corner + np.array([0.4, 0.2, 0.4]),
                  fov_deg=45.0, width=width, height=height)


BUILTIN = {'demo': demo_scene, 'plane': plane, 'sphere': sphere,
           'sphere_over_plane': sphere_over_plane, 'field': field_scene}


def write_demo(path) -> None:
    """Write the built-in demo scene as a mesh file (the copy shipped in data/)."""
    demo_scene().to_trimesh().export(path)


if __name__ == '__main__':  # python -m voxao_cl.shapes data/demo_scene.obj
    import sys
    write_demo(sys.argv[1] if len(sys.argv) > 1 else 'demo_scene.obj')


def room(size=(10.0, 3.0, 10.0), inward=True, ceiling=True, table=True) -> Mesh:
    """A closed box room (floor y = 0) with a table in the middle, to be seen from inside.

    inward: the walls' normals face into the room (False: out, as a box's would). ceiling:
    False leaves the top open. The table is a 2 x 0.1 x 1 top at height 0.75 on four legs."""
    tc = import_trimesh().creation
    sx, sy, sz = size
    shell = tc.box((sx, sy, sz))
    shell.apply_translation((0.0, sy / 2, 0.0))
    faces = np.asarray(shell.faces)
    if not ceiling:
        up = np.asarray(shell.face_normals)[:, 1] > 0.5
        faces = faces[~up]
    if inward:
        faces = faces[:, ::-1]
    parts = [Mesh(np.asarray(shell.vertices), faces, name='walls').to_trimesh()]
    if table:
        parts.append(_at(tc.box((2.0, 0.1, 1.0)), (0.0, 0.75, 0.0)))
        for x in (-0.9, 0.9):
            for z in (-0.4, 0.4):
                parts.append(_at(tc.box((0.08, 0.7, 0.08)), (x, 0.35, z)))
    return _concat(parts, 'room')


def room_camera(width=96, height=72):
    """A view from inside :func:`room`: the table, the floor and two walls."""
    from .camera import Camera
    return Camera((-3.0, 1.8, 3.5), (0.5, 0.5, -1.0), fov_deg=70, width=width, height=height)


def v_groove(opening_deg=90.0, length=2.0, depth=1.0) -> Mesh:
    """Two planes meeting along the x axis at ``opening_deg``, opening towards +y (a closed
    wedge-shaped solid). At the apex line the cosine-weighted visibility is sin(beta / 2)
    for walls of infinite extent (beta = the opening angle)."""
    half = np.radians(opening_deg) / 2
    dy, dz = depth * np.cos(half), depth * np.sin(half)
    x0, x1 = -length / 2, length / 2
    v = np.array([[x0, 0, 0], [x1, 0, 0],                 # apex
                  [x0, dy, -dz], [x1, dy, -dz],            # wall A rim
                  [x0, dy, dz], [x1, dy, dz],              # wall B rim
                  [x0, -0.3 * depth, -dz], [x1, -0.3 * depth, -dz],   # base
                  [x0, -0.3 * depth, dz], [x1, -0.3 * depth, dz]], np.float64)
    f = np.array([[0, 3, 1], [0, 2, 3],        # wall A (faces up into the groove)
                  [0, 1, 5], [0, 5, 4],        # wall B
                  [2, 6, 7], [2, 7, 3],        # outer side A
                  [4, 5, 9], [4, 9, 8],        # outer side B
                  [6, 8, 9], [6, 9, 7],        # base
                  [0, 4, 8], [0, 8, 6], [0, 6, 2],    # end cap x0
                  [1, 3, 7], [1, 7, 9], [1, 9, 5]])   # end cap x1
    return Mesh(v, f, name='v_groove')
