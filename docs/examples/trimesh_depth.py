"""A trimesh scene's camera and a ray-cast distance buffer, shaded by voxao.

trimesh casts one ray per pixel of its scene camera (``Scene.camera_rays``); the hit
distances are a ``distance`` depth buffer, and ``Camera.from_trimesh`` gives voxao the same
pixel rays (fx != fy when the two fields of view disagree with the aspect ratio). Run::

    python docs/examples/trimesh_depth.py [MESH] [--size 160x120] [--out ao_trimesh.png]

trimesh uses Embree (``embreex``) when installed, else its slower pure-Python ray tester.
"""
from __future__ import annotations

import argparse

import numpy as np


def trimesh_frame(tm_scene):
    """Distance along each pixel ray (H, W) float64 (+inf on background) and face index
    (H, W) int64 (-1) of ``tm_scene``'s camera, by trimesh's ray casting. Row 0 at the top."""
    import trimesh
    mesh = trimesh.util.concatenate(tm_scene.dump())
    origins, vectors, pixels = tm_scene.camera_rays()
    w, h = (int(v) for v in tm_scene.camera.resolution)
    tri, ray, loc = mesh.ray.intersects_id(origins, vectors, multiple_hits=False,
                                           return_locations=True)
    dist = np.full((h, w), np.inf)
    face = np.full((h, w), -1, np.int64)
    rows, cols = h - 1 - pixels[ray, 1], pixels[ray, 0]       # trimesh counts rows upwards
    dist[rows, cols] = np.linalg.norm(loc - origins[ray], axis=1)
    face[rows, cols] = tri
    return dist, face


def main(argv=None):
    import trimesh
    from voxao_cl import Camera, Scene, load_mesh, save_png
    from voxao_cl.shapes import demo_scene
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument('mesh', nargs='?', help='mesh file (default: the built-in demo scene)')
    p.add_argument('--size', default='160x120')
    p.add_argument('--resolution', type=int, default=96)
    p.add_argument('--out', default='ao_trimesh.png')
    args = p.parse_args(argv)
    mesh = demo_scene() if args.mesh is None else load_mesh(args.mesh)
    w, h = (int(v) for v in args.size.lower().split('x'))
    tm_scene = trimesh.Scene(mesh.to_trimesh())
    tm_scene.camera.resolution = (w, h)
    tm_scene.camera.fov = (60.0, 40.0)
    tm_scene.camera_transform = tm_scene.camera.look_at(
        tm_scene.bounds, rotation=trimesh.transformations.euler_matrix(-0.5, 0.4, 0.0))
    dist, face = trimesh_frame(tm_scene)
    camera = Camera.from_trimesh(tm_scene)
    scene = Scene(mesh, resolution=args.resolution)
    normals = np.full((h, w, 3), np.nan)
    normals[face >= 0] = mesh.face_normals()[face[face >= 0]]
    result = scene.shade_depth(camera, dist.astype(np.float32), 'distance', normals=normals)
    save_png(args.out, result.visibility)
    print(f'{args.out}: {int(result.mask.sum())} pixels shaded from trimesh\'s ray casts')
    return result, scene, camera


if __name__ == '__main__':
    main()
