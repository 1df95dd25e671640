"""What the `voxao` commands read from their arguments: the mesh, the camera (the usual flags
or another renderer's matrices) and the set of outputs, checked before any work.
"""
from __future__ import annotations

import os

import numpy as np

from .errors import VoxaoError
from .files import OutputSet


def _load_mesh_arg(path):
    from .mesh import load_mesh
    from .shapes import demo_scene
    return demo_scene() if path is None else load_mesh(path)


def _camera_from_args(args, bounds, size=None):
    from .camera import Camera
    width, height = args.size if size is None else size
    if getattr(args, 'view_matrix', None) is not None or getattr(args, 'proj_matrix', None) \
            is not None or getattr(args, 'intrinsics', None) is not None:
        return _renderer_camera(args, bounds, width, height)
    return Camera.default_for_bounds(bounds, width, height, args.fov, eye=args.eye,
                                     target=args.target, up=args.up)


def _check_outputs(*flag_paths) -> OutputSet:
    """Every (flag, path) output checked before any work (files.check_output), no two the same
    file."""
    outputs = OutputSet()
    for flag, path in flag_paths:
        outputs.add(path, flag)
    return outputs


def _matrix_arg(text, flag):
    if text.lower().endswith('.npy'):
        if not os.path.exists(text):
            raise VoxaoError(f'{flag} file not found: {text}')
        try:
            m = np.load(text, allow_pickle=False)
        except (ValueError, OSError) as exc:
            raise VoxaoError(f'{text}: not a readable .npy array ({exc})') from None
    else:
        try:
            m = np.array([float(v) for v in text.split(',')])
        except ValueError:
            raise VoxaoError(f'{flag} expects a .npy file or 16 comma-separated numbers, '
                             f'got {text!r}') from None
    if np.size(m) != 16:
        raise VoxaoError(f'{flag} needs a 4x4 matrix (16 numbers), got {np.size(m)}')
    return np.asarray(m, np.float64).reshape(4, 4)


def _renderer_camera(args, bounds, width, height):
    """The camera of --view-matrix/--proj-matrix/--intrinsics, the usual flags filling in."""
    import dataclasses
    from .camera import Camera
    view = None if args.view_matrix is None else _matrix_arg(args.view_matrix, '--view-matrix')
    proj = None if args.proj_matrix is None else _matrix_arg(args.proj_matrix, '--proj-matrix')
    if proj is not None and args.intrinsics is not None:
        raise VoxaoError('give either --proj-matrix or --intrinsics, not both')
    if view is None:
        base = Camera.default_for_bounds(bounds, width, height, args.fov, eye=args.eye,
                                         target=args.target, up=args.up)
        view = base.view_matrix()
    if proj is not None:
        return Camera.from_view_projection(view, proj, width, height)
    try:
        pose = np.linalg.inv(view)
    except np.linalg.LinAlgError:
        raise VoxaoError('--view-matrix is singular; give the world -> eye matrix') from None
    camera = Camera.from_pose(pose, args.fov, width, height)
    if args.intrinsics is not None:
        try:
            fx, fy, cx, cy = (float(v) for v in args.intrinsics.split(','))
        except ValueError:
            raise VoxaoError(f'--intrinsics expects FX,FY,CX,CY, got {args.intrinsics!r}') \
                from None
        camera = dataclasses.replace(camera, intrinsics=(fx, fy, cx + 0.5, cy + 0.5))
    return camera
