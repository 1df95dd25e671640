"""A real renderer's depth buffer, shaded by voxao, against voxao's own G-buffer render.

PyVista (VTK, off-screen OpenGL; docs/examples/pyvista_depth.py) renders the default bunny
view (512x512, ../shared/meshes/stanford-bunny.obj); its depth goes through
``Scene.shade_depth`` and through ``voxao render --depth`` (with the camera's
--view-matrix/--proj-matrix), normals from PyVista's id buffer; both are compared with
``Scene.render`` (voxao's primary rays). Targets (issue 14): foreground masks agree on
>= 99.9% of pixels, AO RMSE <= 0.005. Also reported: the same with normals derived from the
depth buffer (no normal buffer), which has no target.

    python benchmarks/renderer_depth.py [--size 512] [--mesh PATH] [--json OUT]

Exit status 1 when a target is missed.
"""
from __future__ import annotations

import argparse
import json
import pathlib
import sys
import tempfile
import time

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / 'docs' / 'examples'))
BUNNY = ROOT.parent / 'shared' / 'meshes' / 'stanford-bunny.obj'
MASK_TARGET, RMSE_TARGET = 0.999, 0.005


def compare(got, ref):
    fg_got, fg_ref = np.isfinite(got), np.isfinite(ref)
    both = fg_got & fg_ref
    d = got[both].astype(np.float64) - ref[both]
    return {'mask_agreement': float((fg_got == fg_ref).mean()),
            'rmse': float(np.sqrt(np.mean(d * d))) if both.any() else float('nan'),
            'max_abs': float(np.abs(d).max()) if both.any() else float('nan'),
            'foreground': int(fg_ref.sum())}


def run(mesh_path=BUNNY, size=512, resolution=128):
    from pyvista_depth import face_normals_image, pyvista_frame
    from voxao_cl import Scene, load_mesh
    from voxao_cl.cli import main as voxao
    mesh = load_mesh(mesh_path)
    scene = Scene(mesh, resolution=resolution)
    camera = scene.default_camera(size, size)
    near, far = camera.near_far_for_bounds(mesh.bounds)
    t0 = time.perf_counter()
    depth, face = pyvista_frame(mesh, camera, near, far)
    pyvista_ms = 1e3 * (time.perf_counter() - t0)
    normals = face_normals_image(mesh, face)
    ref = scene.render(camera).visibility
    rows = {}
    api = scene.shade_depth(camera, depth.astype(np.float32), 'linear', normals=normals)
    rows['Scene.shade_depth, id-buffer normals'] = compare(api.visibility, ref)
    derived = scene.shade_depth(camera, depth.astype(np.float32), 'linear')
    rows['Scene.shade_depth, derived normals'] = compare(derived.visibility, ref)
    with tempfile.TemporaryDirectory() as tmp:
        tmp = pathlib.Path(tmp)
        np.save(tmp / 'depth.npy', np.where(np.isfinite(depth), depth, 0.0))
        np.save(tmp / 'normals.npy', np.nan_to_num(normals))
        np.save(tmp / 'view.npy', camera.view_matrix())
        np.save(tmp / 'proj.npy', camera.projection_matrix(near, far))
        status = voxao(['render', str(mesh_path), '--resolution', str(resolution),
                        '--depth', str(tmp / 'depth.npy'), '--depth-kind', 'linear',
                        '--normals', str(tmp / 'normals.npy'),
                        '--view-matrix', str(tmp / 'view.npy'),
                        '--proj-matrix', str(tmp / 'proj.npy'),
                        '--out', str(tmp / 'ao.png'), '--npy', str(tmp / 'ao.npy')])
        if status != 0:
            raise SystemExit(f'voxao render --depth failed with status {status}')
        rows['voxao render --depth, id-buffer normals'] = compare(np.load(tmp / 'ao.npy'), ref)
    fg = np.isfinite(ref)
    return {'mesh': str(mesh_path), 'size': size, 'resolution': resolution,
            'renderer': 'pyvista ' + __import__('pyvista').__version__ + ' (VTK '
                        + __import__('vtk').vtkVersion.GetVTKVersion() + ', off-screen)',
            'pyvista_ms': pyvista_ms,
            'depth_mask_agreement': float((np.isfinite(depth) == fg).mean()),
            'face_id_agreement': float((face[fg] == render_face(scene, camera)[fg]).mean()),
            'rows': rows}


def render_face(scene, camera):
    from voxao_cl.gbuffer import render_gbuffer
    return render_gbuffer(scene.bvh, camera, runtime=scene.runtime).tri_id


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument('--mesh', default=str(BUNNY))
    p.add_argument('--size', type=int, default=512)
    p.add_argument('--resolution', type=int, default=128)
    p.add_argument('--json', help='write the figures as JSON')
    args = p.parse_args(argv)
    res = run(args.mesh, args.size, args.resolution)
    print(f"{res['renderer']}: {res['size']}x{res['size']} depth in {res['pyvista_ms']:.0f} ms;"
          f" depth mask agreement {100 * res['depth_mask_agreement']:.4f}%, face ids "
          f"{100 * res['face_id_agreement']:.2f}%")
    missed = False
    for name, r in res['rows'].items():
        target = 'derived' not in name
        ok = r['mask_agreement'] >= MASK_TARGET and r['rmse'] <= RMSE_TARGET
        missed |= target and not ok
        print(f"  {name:42s} mask {100 * r['mask_agreement']:.4f}%  RMSE {r['rmse']:.2e}  max "
              f"{r['max_abs']:.3f}  {'(no target)' if not target else 'ok' if ok else 'MISSED'}")
    if args.json:
        pathlib.Path(args.json).write_text(json.dumps(res, indent=1))
    return 1 if missed else 0


if __name__ == '__main__':
    sys.exit(main())
