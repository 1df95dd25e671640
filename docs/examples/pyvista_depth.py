"""Shade a depth buffer rendered by another renderer: PyVista (VTK, off-screen OpenGL).

PyVista renders the mesh for a voxao camera; its depth buffer (``get_image_depth``: eye-space
z, negative in front of the camera) and an id buffer (each face drawn in a flat colour that
encodes its index, so the normals are the faces' own) go to ``Scene.shade_depth``. Run::

    python docs/examples/pyvista_depth.py [MESH] [--size 512] [--out ao_pyvista.png]

Needs ``pip install pyvista`` (headless: VTK's off-screen EGL/OSMesa context).
"""
from __future__ import annotations

import argparse

import numpy as np


def pyvista_frame(mesh, camera, near, far):
    """Render ``mesh`` (a voxao Mesh) with PyVista through ``camera`` (a pinhole
    voxao Camera with a centred principal point, as VTK's camera has).

    Returns ``(depth, face)``: (H, W) float64 eye-space z along the view axis (positive,
    +inf on background) and (H, W) int64 face index (-1 on background)."""
    import pyvista as pv
    pv.global_theme.anti_aliasing = None   # no MSAA: one sample at each pixel centre
    pv.global_theme.multi_samples = 1
    faces = np.hstack([np.full((len(mesh.faces), 1), 3), mesh.faces]).ravel()
    poly = pv.PolyData(np.asarray(mesh.vertices), faces)
    ids = np.arange(1, len(mesh.faces) + 1)               # 0 = background (black)
    poly.cell_data['id_rgb'] = np.stack([ids & 255, (ids >> 8) & 255, (ids >> 16) & 255],
                                        -1).astype(np.uint8)
    plotter = pv.Plotter(off_screen=True, window_size=(camera.width, camera.height))
    plotter.disable_anti_aliasing()
    plotter.set_background('black')
    plotter.add_mesh(poly, scalars='id_rgb', rgb=True, lighting=False, preference='cell',
                     show_scalar_bar=False)
    vtk_cam = plotter.camera
    vtk_cam.position, vtk_cam.focal_point = tuple(camera.eye), tuple(camera.target)
    vtk_cam.up = tuple(camera.up)
    vtk_cam.view_angle = camera.fov_deg                  # vertical, degrees: as voxao's
    vtk_cam.clipping_range = (near, far)
    plotter.show(auto_close=False)
    rgb = plotter.screenshot(return_img=True).astype(np.int64)
    z = plotter.get_image_depth(fill_value=np.nan, reset_camera_clipping_range=False)
    plotter.close()
    face = rgb[..., 0] + (rgb[..., 1] << 8) + (rgb[..., 2] << 16) - 1
    depth = np.where(np.isfinite(z), -np.asarray(z, np.float64), np.inf)  # VTK: z < 0
    return depth, face


def face_normals_image(mesh, face):
    """(H, W, 3) unit normals of the faces in an id buffer; NaN where face < 0."""
    normals = np.full(face.shape + (3,), np.nan)
    ok = (face >= 0) & (face < len(mesh.faces))
    normals[ok] = mesh.face_normals()[face[ok]]
    return normals


def main(argv=None):
    from voxao_cl import Scene, load_mesh, save_png
    from voxao_cl.shapes import demo_scene
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument('mesh', nargs='?', help='mesh file (default: the built-in demo scene)')
    p.add_argument('--size', type=int, default=512)
    p.add_argument('--resolution', type=int, default=128)
    p.add_argument('--out', default='ao_pyvista.png')
    args = p.parse_args(argv)
    mesh = demo_scene() if args.mesh is None else load_mesh(args.mesh)
    scene = Scene(mesh, resolution=args.resolution)
    camera = scene.default_camera(args.size, args.size)
    near, far = camera.near_far_for_bounds(mesh.bounds)
    depth, face = pyvista_frame(mesh, camera, near, far)
    result = scene.shade_depth(camera, depth.astype(np.float32), 'linear',
                               normals=face_normals_image(mesh, face))
    save_png(args.out, result.visibility)
    print(f'{args.out}: {int(result.mask.sum())} pixels shaded from PyVista\'s depth buffer')
    return result


if __name__ == '__main__':
    main()
