"""Meshes for the back-face culling tests (tests/test_culling.py, tests/strict)."""
import numpy as np

from voxao_cl.mesh import Mesh
from voxao_cl.shapes import sphere


def box_mesh(size=1.0) -> Mesh:
    """A closed cube about the origin (12 faces, outward normals)."""
    import trimesh
    box = trimesh.creation.box((size, size, size))
    return Mesh(np.asarray(box.vertices), np.asarray(box.faces))


def cup_mesh() -> Mesh:
    """An open-topped unit box (the cube without its top's two faces: one hole, its square
    rim) beside a closed sphere."""
    box = box_mesh()
    up = box.face_normals()[:, 1] > 0.5
    ball = sphere(0.3, subdivisions=3, centre=(1.0, -0.2, 0.0))
    return Mesh(np.vstack([box.vertices, ball.vertices]),
                np.vstack([box.faces[~up], ball.faces + len(box.vertices)]))


def cup_camera(width=64, height=64):
    """A view into :func:`cup_mesh` from above: its inner walls and floor, its outside and
    the sphere."""
    from voxao_cl.camera import Camera
    return Camera((0.4, 2.2, 1.4), (0.3, -0.3, 0.0), fov_deg=45, width=width, height=height)
