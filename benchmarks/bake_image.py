"""The README's picture of a baked mesh: spot with its per-vertex AO and its AO texture.

    python benchmarks/bake_image.py [--mesh ../shared/meshes/spot.obj] [--size 320]
        [--texture 1024] [--out docs/images/bake_spot.png]

Both bakes use the defaults (binned, N = 128, R = 0.1 diagonal; texels with their face's
normal, hence the faint facets on the right); each panel is :func:`voxao_cl.bake.preview`
(primary rays, the baked values interpolated or sampled) times a diffuse term
(:func:`voxao_cl.images.composite`), not a new AO computation.
"""
import argparse
import os

import numpy as np

from voxao_cl import Camera, Scene
from voxao_cl.bake import bake_texture, bake_vertices, preview, textured_mesh
from voxao_cl.gbuffer import render_gbuffer
from voxao_cl.images import composite, save_png

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument('--mesh', default=os.path.join(os.path.dirname(ROOT), 'shared', 'meshes',
                                                  'spot.obj'))
    p.add_argument('--size', type=int, default=320)
    p.add_argument('--texture', type=int, default=1024)
    p.add_argument('--out', default=os.path.join(ROOT, 'docs', 'images', 'bake_spot.png'))
    args = p.parse_args(argv)
    mesh, uv = textured_mesh(args.mesh)
    scene = Scene(mesh)
    vis = bake_vertices(scene)
    tex = bake_texture(scene, size=args.texture, uv=uv)
    b = mesh.bounds
    centre = b.mean(axis=0)
    eye = centre + np.array([-0.9, 0.35, 1.0]) / np.linalg.norm([-0.9, 0.35, 1.0]) \
        * 1.3 * mesh.diagonal
    cam = Camera(eye=eye, target=centre, up=(0, 1, 0), fov_deg=35.0, width=args.size,
                 height=args.size)
    normals = render_gbuffer(mesh, cam).normal_world  # diffuse shading, so the shape reads
    left = composite(preview(mesh, visibility=vis, camera=cam), normals)
    right = composite(preview(mesh, uv=uv, texture=tex, camera=cam), normals)
    gap = np.full((args.size, 8), np.nan, np.float32)
    save_png(args.out, np.hstack([left, gap, right]))
    print(args.out)


if __name__ == '__main__':
    main()
