"""`voxao render`: AO images of a mesh (one view, an orbit, or another renderer's depth
buffer), written only once the whole run has succeeded.
"""
from __future__ import annotations

import contextlib
import os
import sys
import time

import numpy as np

from .cli_inputs import _camera_from_args, _check_outputs, _load_mesh_arg, _matrix_arg
from .errors import VoxaoError
from .files import write_json


def _check_render_options(args):
    """Option checks that need no mesh, done before anything is loaded."""
    if args.orbit is not None and args.orbit < 1:
        raise VoxaoError(f'--orbit needs at least one view, got {args.orbit}')
    if args.orbit and not args.anim.lower().endswith('.gif'):
        raise VoxaoError(f'animations are written as GIF; name --anim *.gif, got {args.anim}')
    from .images import image_format
    png = None if args.no_png or args.out == '-' else args.out
    outputs = _check_outputs(('--out', png), ('--npy', args.npy),
                             ('--composite', args.composite), ('--json', args.json),
                             ('--anim', args.anim if args.orbit else None))
    if png:
        image_format(png, args.png_bits)  # an unknown image extension is refused up front
    if args.composite:
        image_format(args.composite)
    return png, outputs


def _check_render_memory(args, mesh, camera):
    """Refuse, before the BVH or the grid exist, a run whose grid, gradient volume, pyramid,
    frame buffers and kept orbit frames cannot fit (voxels.check_memory)."""
    from .runtime import get_runtime
    from .voxels import check_memory, grid_for_bounds
    dims = grid_for_bounds(mesh.bounds, args.resolution)[2]
    check_memory(dims, True, len(mesh.faces), get_runtime(args.device), elements=True,
                 pyramid=not args.no_skip, frame_pixels=camera.width * camera.height,
                 frames=args.orbit or 0)


def cmd_render(args):
    from .images import animation_writer, composite, save_npy, save_png
    from .scene import Scene
    png, outputs = _check_render_options(args)
    mesh = _load_mesh_arg(args.mesh)
    frame = _user_frame(args)  # --depth: shade the user's depth buffer instead of a G-buffer
    camera = _camera_from_args(args, mesh.bounds, None if frame is None else frame['size'])
    if frame is not None and args.orbit:
        raise VoxaoError('--orbit renders its own views; it cannot be combined with --depth')
    _check_render_memory(args, mesh, camera)
    cameras = [camera] if not args.orbit else [camera.orbit(360.0 * k / args.orbit)
                                               for k in range(args.orbit)]
    t0 = time.perf_counter()
    scene = Scene(mesh, resolution=args.resolution, radius=args.radius, storage=args.storage,
                  device=args.device, method=args.method, schedule=args.schedule, fill=args.fill,
                  skip=not args.no_skip, far_field=0.0 if args.no_skip else args.far_field,
                  view=cameras if args.view_limited else None)
    result, frame_ms, empty_views = None, [], 0
    with outputs.writing():  # all written as temporaries first, then renamed together
        # orbit frames are streamed to the GIF as they are rendered: one frame in memory
        with (animation_writer(args.anim, args.fps) if args.orbit else
              contextlib.nullcontext()) as anim:
            for cam in _progress(cameras, args.orbit):
                t1 = time.perf_counter()
                view = (scene.render(cam) if frame is None else
                        _shade_frame(scene, cam, frame, mesh.bounds))
                result = view if result is None else result
                empty_views += view.stats['pixels_shaded'] == 0
                if anim is not None:
                    anim.append(view.visibility)
                frame_ms.append(1e3 * (time.perf_counter() - (t0 if not frame_ms else t1)))
        s = result.stats.as_dict()  # the JSON is the FrameStats' flat dict
        if args.orbit:
            s['orbit'] = {'frames': len(frame_ms), 'first_frame_ms': frame_ms[0],
                          'next_frame_ms_median': float(np.median(frame_ms[1:]))
                          if len(frame_ms) > 1 else None, 'empty_views': empty_views}
        if png:
            save_png(png, result.visibility, args.png_bits)
        if args.npy:
            save_npy(args.npy, result.visibility)
        if args.composite:
            save_png(args.composite, composite(result.visibility, result.normals))
        if args.json:
            write_json(args.json, s)
    _print_render_summary(args, png, camera, s)
    return 0


def _print_render_summary(args, png, camera, s):
    from .estimators import SCREEN, get
    nx, ny, nz = s['grid_dims']
    head = (f"{png or '(no PNG)'}: {camera.width}x{camera.height}, {s['pixels_shaded']} "
            f"pixels shaded, grid {nx}x{ny}x{nz} ({s['storage']}), radius "
            f"{s['radius_world']:.4g}")
    if get(s['method']).family == SCREEN:  # no voxel work: the G-buffer only
        print(f"{head}, method {s['method']} (screen space)")
        print(f"  device {s['device']} ({s['device_platform']}); ms: gbuffer "
              f"{s['gbuffer_ms']:.1f}, ao {s['ao_ms']:.1f}")
    else:
        _print_voxel_summary(head, s)
    if args.orbit:
        o = s['orbit']
        print(f"  {args.anim}: {o['frames']} views, first frame {o['first_frame_ms']:.0f} ms "
              f"(with voxelization), next frames {o['next_frame_ms_median'] or 0:.0f} ms")
        if o['empty_views']:
            print(f"voxao: warning: {o['empty_views']} of {o['frames']} views see none of the "
                  'mesh; they are all background', file=sys.stderr)
    elif s.get('warning'):
        print(f"voxao: warning: {s['warning']}", file=sys.stderr)


def _print_voxel_summary(head, s):
    print(f"{head} ({s['radius_voxels']:.1f} voxels), method {s['method']}, schedule {s['schedule']}")
    print(f"  device {s['device']} ({s['device_platform']}); ms: voxelize {s['voxelize_wall_ms']:.0f}, normals "
          f"{s['normals_ms']:.1f}, gbuffer {s['gbuffer_ms']:.1f}, unproject "
          f"{s['compact_ms'] + s['unproject_ms']:.2f}, ao {s['ao_ms']:.1f}")
    print(f"  skipped: {s['pixels_skipped_background']} background pixels, "
          f"{s['nodes_skipped_empty']} brick visits (empty), "
          f"{s.get('voxelize_voxels_not_voxelized', 0)} voxels not voxelized; "
          f"{s['voxel_lookups'] / 1e6:.1f}M voxel lookups, {s['far_terms']} far-field terms")


# -- another renderer's frame: its depth buffer -----------------------------------------------
def _user_frame(args):
    """The --depth buffer and what goes with it, or None without --depth."""
    from .depthbuffer import check_depth_foreground, load_depth_file
    if getattr(args, 'depth', None) is None:
        for flag in ('normals', 'near', 'far'):
            if getattr(args, flag, None) is not None:
                raise VoxaoError(f'--{flag} belongs to --depth; give the depth buffer too')
        return None
    kind = args.depth_kind
    depth = load_depth_file(args.depth, kind, args.depth_scale)
    h, w = depth.shape
    if tuple(args.size) not in ((512, 512), (w, h)):
        raise VoxaoError(f'--size {args.size[0]}x{args.size[1]} does not match the depth '
                         f'buffer ({w}x{h}); leave --size out')
    near, far = args.near, args.far
    if args.proj_matrix is not None and (near is None or far is None):
        from .camera import near_far_from_projection
        n0, f0 = near_far_from_projection(_matrix_arg(args.proj_matrix, '--proj-matrix'))
        near = n0 if near is None else near
        far = f0 if far is None else far
    if kind in ('window', 'reverse') and (near is None or far is None):
        raise VoxaoError(f'--depth-kind {kind} needs the --near and --far planes it was '
                         'rendered with (or its --proj-matrix)')
    check_depth_foreground(depth, kind, near, far)
    normals = None
    if args.normals is not None:
        if not os.path.exists(args.normals):
            raise VoxaoError(f'normals file not found: {args.normals}')
        try:
            normals = np.load(args.normals, allow_pickle=False)
        except (ValueError, OSError) as exc:
            raise VoxaoError(f'{args.normals}: not a readable .npy array ({exc})') from None
        if normals.shape != (h, w, 3):
            raise VoxaoError(f'{args.normals}: normals must be (H, W, 3) = {(h, w, 3)}, got '
                             f'{normals.shape}')
    return {'depth': depth, 'kind': kind, 'near': near, 'far': far, 'normals': normals,
            'size': (w, h)}


def _shade_frame(scene, camera, frame, bounds):
    from .depthbuffer import check_depth_near_mesh, depth_foreground
    kind, near, far = frame['kind'], frame['near'], frame['far']
    with np.errstate(invalid='ignore', divide='ignore'):
        pos = camera.unproject(frame['depth'], kind, near, far)
    check_depth_near_mesh(pos, depth_foreground(frame['depth'], kind) &
                          np.isfinite(pos).all(-1), bounds)
    result = scene.shade_depth(camera, frame['depth'].astype(np.float32), kind, near, far,
                               normals=frame['normals'])
    result.stats.update(gbuffer_ms=0.0, depth_source=f'{kind}')
    return result


def _progress(items, enabled):
    if not enabled or not sys.stderr.isatty():
        return items
    from tqdm import tqdm
    return tqdm(items, desc='views', unit='view')
