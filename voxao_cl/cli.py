"""`voxao`: the command line, a thin layer over the Python API.

Every failure the user can fix prints one line ``voxao: error: ...`` and exits with status 2;
set VOXAO_DEBUG=1 to see a traceback instead.
"""
from __future__ import annotations

import argparse
import contextlib
import importlib
import json
import os
import re
import signal
import sys
import threading
import time

import numpy as np

from .argtypes import positive_float as _positive_float, positive_int as _positive_int, \
    size as _size
from .errors import VoxaoError
from .files import OutputSet, atomic_path, remove_temporaries, write_json

VECTOR_FLAGS = ('--eye', '--target', '--up', '--view-matrix', '--proj-matrix', '--intrinsics')
_NUMBER_LIST = re.compile(r'^-?[\d.eE+-]+(,-?[\d.eE+-]+)*$')


def _join_vector_values(argv):
    """Let ``--eye -0.5,0.2,1`` work: argparse would read '-0.5,...' as an option."""
    out, i = [], 0
    while i < len(argv):
        arg = argv[i]
        if arg in VECTOR_FLAGS and i + 1 < len(argv) and _NUMBER_LIST.match(argv[i + 1]):
            out.append(f'{arg}={argv[i + 1]}')
            i += 2
            continue
        out.append(arg)
        i += 1
    return out


def _vector(text):
    try:
        values = [float(v) for v in text.split(',')]
    except ValueError:
        raise argparse.ArgumentTypeError(f'expected X,Y,Z numbers, got {text!r}') from None
    if len(values) != 3:
        raise argparse.ArgumentTypeError(f'expected three comma-separated numbers, got {text!r}')
    return np.array(values)


class _Parser(argparse.ArgumentParser):
    def error(self, message):
        self.print_usage(sys.stderr)
        raise VoxaoError(message)


def _add_camera_flags(p):
    g = p.add_argument_group('camera (world units of the mesh)')
    g.add_argument('--eye', type=_vector, help='eye position X,Y,Z (default: along '
                   '(0.3, 0.4, 1) at 1.5 bounding-box diagonals from the target)')
    g.add_argument('--target', type=_vector, help='look-at point (default: box centre)')
    g.add_argument('--up', type=_vector, default=np.array([0.0, 1.0, 0.0]),
                   help='up vector (default 0,1,0)')
    g.add_argument('--fov', type=float, default=40.0, help='vertical field of view, degrees')
    g.add_argument('--size', type=_size, default=(512, 512), help='WIDTHxHEIGHT (512x512)')


def _add_scene_flags(p):
    p.add_argument('mesh', nargs='?', help='OBJ/PLY/STL/OFF/GLB file (default: built-in demo)')
    _add_camera_flags(p)
    p.add_argument('--radius', type=_positive_float,
                   help='AO radius in world units (default 0.1 x bounding-box diagonal)')
    p.add_argument('--device', help='OpenCL device: "P:D", "cpu", "gpu" or a name part '
                   '(default: PYOPENCL_CTX, else a GPU, else the CPU)')


def build_parser():
    from .ao import SCHEDULES
    from .estimators import DEFAULT_METHOD, help_text, names
    from .scene import FILLS
    parser = _Parser(prog='voxao', description='Voxel-based screen-space ambient occlusion '
                     '(OpenCL).')
    from . import __version__
    parser.add_argument('--version', action='version', version=f'voxao {__version__}')
    sub = parser.add_subparsers(dest='command', required=True, parser_class=_Parser)

    p = sub.add_parser('devices', help='list OpenCL platforms and devices')
    p.add_argument('--json', action='store_true', help='print JSON')

    p = sub.add_parser('voxelize', help='voxelize a mesh into a .binvox file')
    p.add_argument('mesh')
    p.add_argument('--resolution', type=_positive_int, default=128,
                   help='voxels along the longest axis (default 128)')
    p.add_argument('--out', required=True, help='output .binvox path')
    p.add_argument('--solid', action='store_true', help='fill the interior (default: surface)')
    p.add_argument('--margin', type=float, default=0.0, help='empty margin in world units')
    p.add_argument('--device')

    p = sub.add_parser('render', help='render an AO image')
    _add_scene_flags(p)
    p.add_argument('--resolution', type=_positive_int, default=128,
                   help='voxels along the longest axis (default 128)')
    p.add_argument('--method', choices=names(), default=DEFAULT_METHOD,
                   help=f'the AO method: {help_text()}')
    p.add_argument('--fill', choices=FILLS, default='auto',
                   help='solid fill: auto (default; regions the camera sees into stay air), '
                   'solid (as the mesh gives it) or surface (the shell only)')
    p.add_argument('--schedule', choices=SCHEDULES, default='auto')
    p.add_argument('--storage', choices=('auto', 'image3d', 'image2d_array', 'buffer'),
                   default='auto')
    p.add_argument('--far-field', type=float, default=2.0, metavar='KAPPA',
                   help='far-field opening parameter: bricks farther than KAPPA times their '
                   'size are summed as aggregates (default 2; 0 = exact sum)')
    p.add_argument('--no-skip', action='store_true',
                   help='turn all skipping off (full neighbourhood sum), for measurement')
    p.add_argument('--view-limited', action='store_true',
                   help='voxelize only the region that can influence the visible pixels')
    p.add_argument('--orbit', type=int, metavar='K',
                   help='render K views around the target (the grid is kept on the device)')
    p.add_argument('--anim', default='orbit.gif', help='animation output for --orbit (GIF)')
    p.add_argument('--fps', type=_positive_float, default=12.0, help='animation frame rate')
    p.add_argument('--out', default='ao.png', help='PNG output (default ao.png; "-" writes '
                   'no PNG)')
    p.add_argument('--no-png', action='store_true',
                   help='write no PNG (for runs that only want --npy, --json, ...)')
    p.add_argument('--png-bits', type=int, choices=(8, 16), default=8)
    p.add_argument('--npy', help='also write the float32 (H, W) array, NaN background')
    p.add_argument('--composite', help='also write AO x diffuse shading as PNG')
    p.add_argument('--json', help='write the run statistics as JSON')
    _add_renderer_flags(p)

    p = sub.add_parser('reference', help='ray-traced reference AO (Monte Carlo on the mesh)')
    _add_scene_flags(p)
    p.add_argument('--samples', type=_positive_int, required=True,
                   help='rays per pixel (the budget when --target-se is given)')
    p.add_argument('--target-se', type=_positive_float,
                   help='stop once the mean standard error over the foreground is at most '
                   'this (progressive passes)')
    p.add_argument('--max-se', action='store_true',
                   help='apply --target-se to the maximum standard error instead of the mean')
    p.add_argument('--seed', type=int, default=0, help='sampling seed (default 0)')
    p.add_argument('--npy', required=True, help='output float32 (H, W) visibility, NaN '
                   'background')
    p.add_argument('--se-npy', help='also write the per-pixel standard error (.npy)')
    p.add_argument('--out', help='also write a PNG')
    p.add_argument('--png-bits', type=int, choices=(8, 16), default=8)
    p.add_argument('--json', help='write the run statistics as JSON')
    p.add_argument('--no-progress', action='store_true', help='no progress bar')

    p = sub.add_parser('compare', help='error metrics of an AO image against a reference',
                       description='Prints one JSON line: pixels, rmse, mae, bias, max_abs, '
                       'psnr (null when the images are identical), ssim (null below 7x7), '
                       'mask_mismatch, and with --ref-se noise_floor and rmse_corrected.')
    p.add_argument('test', help='.npy (H, W) float visibility, NaN background')
    p.add_argument('ref', help='reference .npy of the same shape')
    p.add_argument('--ref-se', help="the reference's standard error .npy (adds the noise "
                   'floor)')
    p.add_argument('--diff', help='write the signed error image (test - reference) as PNG '
                   '(needs matplotlib)')

    for name, module in MODULE_COMMANDS.items():
        mod = importlib.import_module(module)
        mod.add_arguments(sub.add_parser(name, help=mod.HELP, description=mod.__doc__))
    return parser


def _load_mesh_arg(path):
    from .mesh import load_mesh
    from .scenes import demo_scene
    return demo_scene() if path is None else load_mesh(path)


def _camera_from_args(args, bounds, size=None):
    from .camera import Camera
    width, height = args.size if size is None else size
    if getattr(args, 'view_matrix', None) is not None or getattr(args, 'proj_matrix', None) \
            is not None or getattr(args, 'intrinsics', None) is not None:
        return _renderer_camera(args, bounds, width, height)
    return Camera.default_for_bounds(bounds, width, height, args.fov, eye=args.eye,
                                     target=args.target, up=args.up)


def cmd_devices(args):
    from .runtime import list_devices
    devices = list_devices()
    if args.json:
        print(json.dumps(devices))
        return 0
    if not devices:
        raise VoxaoError('no OpenCL device found; install a CPU driver with '
                         '`pip install pocl-binary-distribution`')
    for d in devices:
        img = (f"image3d max {d['max_image3d'][0]}x{d['max_image3d'][1]}x{d['max_image3d'][2]}, "
               f"{d['max_image_array_layers']} array layers" if d['image_support']
               else 'no image support')
        print(f"[{d['spec']}] {d['name']} ({d['type']}, {d['platform']}, {d['version']})\n"
              f"      {d['compute_units']} compute units, max work-group "
              f"{d['max_work_group_size']}, local mem {d['local_mem_bytes'] // 1024} KiB, "
              f"global mem {d['global_mem_bytes'] / 2**30:.1f} GiB, max alloc "
              f"{d['max_alloc_bytes'] / 2**30:.1f} GiB, {img}")
    return 0


def _check_outputs(*flag_paths) -> OutputSet:
    """Every (flag, path) output checked before any work (files.check_output), no two the same
    file."""
    outputs = OutputSet()
    for flag, path in flag_paths:
        outputs.add(path, flag)
    return outputs


def cmd_voxelize(args):
    from .mesh import load_mesh
    from .runtime import get_runtime
    from .voxels import voxelize
    if not args.out.lower().endswith('.binvox'):
        raise VoxaoError(f'voxelize writes .binvox files; name the output *.binvox, got '
                         f'{args.out}')
    outputs = _check_outputs(('--out', args.out))
    mesh = load_mesh(args.mesh)
    grid = voxelize(mesh, args.resolution, margin_world=args.margin, solid=args.solid,
                    runtime=get_runtime(args.device))
    with outputs.writing():
        grid.save_binvox(args.out)
    nx, ny, nz = grid.dims
    print(f'{args.out}: {nx}x{ny}x{nz} voxels of {grid.voxel_size:.6g}, '
          f'{int(grid.occupancy.sum())} set ({"solid" if args.solid else "surface"})')
    return 0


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


# -- another renderer's frame: its camera matrices and depth buffer ---------------------------
def _add_renderer_flags(p):
    g = p.add_argument_group("another renderer's frame (see the README: use it with your "
                             'renderer)')
    g.add_argument('--depth', metavar='DEPTH', help='shade this depth buffer (.npy, .exr or '
                   '16-bit .png, (H, W), row 0 at the top) instead of rendering a G-buffer; '
                   'the image size is its size')
    g.add_argument('--depth-kind', choices=('window', 'reverse', 'linear', 'distance'),
                   default='window', help='window: OpenGL depth in [0, 1] (needs near/far); '
                   'reverse: reverse-Z; linear: eye-space z along the view axis (positive); '
                   'distance: along each pixel ray (default window)')
    g.add_argument('--near', type=_positive_float, help='near plane the depth was rendered '
                   'with (default: from --proj-matrix)')
    g.add_argument('--far', type=float, help='far plane (default: from --proj-matrix; inf '
                   'for an infinite reverse-Z)')
    g.add_argument('--normals', metavar='N.npy', help='world-space normals (H, W, 3) for '
                   '--depth (default: from depth derivatives)')
    g.add_argument('--depth-scale', type=_positive_float, default=1.0,
                   help='world units per count of a linear/distance PNG depth (e.g. 0.001 '
                   'for millimetres); 0 counts are background')
    g.add_argument('--view-matrix', metavar='M', help='OpenGL world -> eye matrix: .npy or '
                   '16 comma-separated numbers row by row (replaces --eye/--target/--up)')
    g.add_argument('--proj-matrix', metavar='M', help='OpenGL projection (perspective or '
                   'orthographic), .npy or 16 numbers row by row (replaces --fov)')
    g.add_argument('--intrinsics', metavar='FX,FY,CX,CY', help='pinhole intrinsics in pixels, '
                   'OpenCV convention (pixel centres at integers; replaces --fov)')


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


def _user_frame(args):
    """The --depth buffer and what goes with it, or None without --depth."""
    from .gbuffer import check_depth_foreground, load_depth_file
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
    from .gbuffer import check_depth_near_mesh, depth_foreground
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


def cmd_reference(args):
    from .images import image_format, save_npy, save_png
    from .reference import reference_ao
    from .runtime import get_runtime
    if args.out:
        image_format(args.out, args.png_bits)  # refused before the rays, not after
    outputs = _check_outputs(('--npy', args.npy), ('--se-npy', args.se_npy),
                             ('--out', args.out), ('--json', args.json))
    mesh = _load_mesh_arg(args.mesh)
    camera = _camera_from_args(args, mesh.bounds)
    progress = False if args.no_progress else None
    # everything is computed first; outputs are written only once the run has completed
    # (an interrupt leaves no file behind, and existing files untouched)
    res = reference_ao(mesh, camera, radius=args.radius, samples=args.samples,
                       target_se=args.target_se, se_of='max' if args.max_se else 'mean',
                       seed=args.seed, runtime=get_runtime(args.device), progress=progress)
    s = res.stats
    with outputs.writing():
        save_npy(args.npy, res.visibility)
        if args.se_npy:
            save_npy(args.se_npy, res.std_error)
        if args.out:
            save_png(args.out, res.visibility, args.png_bits)
        if args.json:
            write_json(args.json, dict(s, samples=res.samples))
    print(f"{args.npy}: {camera.width}x{camera.height}, {s['foreground']} pixels, "
          f"{res.samples} samples/pixel ({s['passes']} passes, stopped by {s['stopped']}), "
          f"radius {s['radius']:.4g}; standard error mean {s['mean_se']:.4g} max "
          f"{s['max_se']:.4g}; {s['rays'] / 1e6:.1f} M rays at "
          f"{s['rays_per_s'] / 1e6:.2f} M rays/s on {s['device']}")
    return 0


def _load_npy(path, what):
    if not os.path.exists(path):
        raise VoxaoError(f'{what} file not found: {path}')
    try:
        arr = np.load(path, allow_pickle=False)
    except Exception as exc:  # noqa: BLE001 - a damaged header can raise almost anything
        text = str(exc).strip().splitlines()
        raise VoxaoError(f'{path}: not a readable .npy array ({type(exc).__name__}'
                         f'{": " + text[0] if text else ""}); write it with numpy.save') \
            from None
    if not isinstance(arr, np.ndarray) or arr.ndim != 2 or not (
            np.issubdtype(arr.dtype, np.integer) or np.issubdtype(arr.dtype, np.floating)):
        raise VoxaoError(f'{path}: expected a real-valued (H, W) array, got '
                         f'{getattr(arr, "shape", "?")} {getattr(arr, "dtype", "")}')
    return arr


def _save_diff(path, test, ref):
    """Signed error image (test - reference) with a colour bar; background grey."""
    try:
        import matplotlib
        matplotlib.use('Agg')
        import matplotlib.pyplot as plt
    except ImportError:
        raise VoxaoError('--diff needs matplotlib; install it with `pip install matplotlib`') \
            from None
    d = test.astype(np.float64) - ref.astype(np.float64)
    fg = np.isfinite(d)
    lim = float(np.max(np.abs(d[fg]))) if fg.any() else 1.0
    lim = lim if lim > 0 else 1e-6
    h, w = d.shape
    fig = plt.figure(figsize=(max(3.0, w / 100 + 1.2), max(2.5, h / 100 + 0.4)), dpi=100)
    ax = fig.add_subplot(1, 1, 1)
    cmap = plt.get_cmap('RdBu_r').with_extremes(bad='0.85')
    im = ax.imshow(np.ma.masked_invalid(d), cmap=cmap, vmin=-lim, vmax=lim,
                   interpolation='nearest')
    ax.set_axis_off()
    ax.set_title('test - reference (red: too bright)', fontsize=8)
    fig.colorbar(im, ax=ax, fraction=0.046, pad=0.04)
    ext = DIFF_FORMATS[os.path.splitext(path)[1].lower()]
    with atomic_path(path, '.' + ext) as tmp:
        fig.savefig(tmp, format=ext, bbox_inches='tight')
    plt.close(fig)


#: --diff formats matplotlib writes, by extension.
DIFF_FORMATS = {'.png': 'png', '.jpg': 'jpg', '.jpeg': 'jpg', '.tif': 'tiff', '.tiff': 'tiff'}


def cmd_compare(args):
    from .images import image_format
    from .metrics import compare
    if args.diff:
        image_format(args.diff, formats={k: (8,) for k in DIFF_FORMATS})
    outputs = _check_outputs(('--diff', args.diff))
    test = _load_npy(args.test, 'test image')
    ref = _load_npy(args.ref, 'reference')
    if test.shape != ref.shape:
        raise VoxaoError(f'shape mismatch: {args.test} is {test.shape}, {args.ref} is '
                         f'{ref.shape}; render both at the same --size')
    se = None
    if args.ref_se:
        se = _load_npy(args.ref_se, 'reference standard error')
        if se.shape != ref.shape:
            raise VoxaoError(f'shape mismatch: {args.ref_se} is {se.shape}, {args.ref} is '
                             f'{ref.shape}')
    metrics = compare(test, ref, se)
    if args.diff:
        with outputs.writing():
            _save_diff(args.diff, test, ref)
    # valid JSON: no NaN or Infinity tokens; psnr is null for identical images (infinite)
    print(json.dumps({k: (None if isinstance(v, float) and not np.isfinite(v) else v)
                      for k, v in metrics.items()}, allow_nan=False))
    return 0


COMMANDS = {'devices': cmd_devices, 'voxelize': cmd_voxelize, 'render': cmd_render,
            'reference': cmd_reference, 'compare': cmd_compare}
# Subcommands living in their own module, which exposes HELP, add_arguments(parser) and
# run(args) -> exit status.
MODULE_COMMANDS = {'bench': 'voxao_cl.bench', 'stress': 'voxao_cl.stress',
                   'bake': 'voxao_cl.bake', 'batch': 'voxao_cl.batch'}


class Terminated(KeyboardInterrupt):
    """SIGTERM or SIGHUP, raised like Ctrl-C so every ``finally`` and temporary file cleanup
    runs (``timeout``, ``docker stop`` and CI cancels send SIGTERM)."""

    def __init__(self, signum):
        super().__init__(signum)
        self.signum = signum


def _raise_terminated(signum, frame):
    raise Terminated(signum)


def _install_signal_handlers():
    """SIGTERM/SIGHUP -> Terminated; returns the previous handlers (none off the main thread)."""
    if threading.current_thread() is not threading.main_thread():
        return {}
    previous = {signal.SIGINT: signal.getsignal(signal.SIGINT)}
    for name in ('SIGTERM', 'SIGHUP'):
        if hasattr(signal, name):
            previous[getattr(signal, name)] = signal.signal(getattr(signal, name),
                                                            _raise_terminated)
    return previous


def main(argv=None):
    argv = sys.argv[1:] if argv is None else list(argv)
    previous = _install_signal_handlers()
    try:
        args = build_parser().parse_args(_join_vector_values(argv))
        if args.command in MODULE_COMMANDS:
            return importlib.import_module(MODULE_COMMANDS[args.command]).run(args)
        return COMMANDS[args.command](args)
    except VoxaoError as exc:
        print(f'voxao: error: {exc}', file=sys.stderr)
        return 2
    except KeyboardInterrupt as exc:
        for sig in previous:  # a second signal must not cut the cleanup short
            signal.signal(sig, signal.SIG_IGN)
        remove_temporaries()
        if isinstance(exc, Terminated):
            print(f'voxao: terminated by {signal.Signals(exc.signum).name}', file=sys.stderr)
            return 128 + exc.signum
        print('voxao: interrupted', file=sys.stderr)
        return 130
    except Exception as exc:  # an unexpected failure still gets one line
        if os.environ.get('VOXAO_DEBUG'):
            raise
        message, status = _describe(exc)
        print(f'voxao: error: {message} (set VOXAO_DEBUG=1 for a traceback)', file=sys.stderr)
        return status
    finally:
        remove_temporaries()
        for sig, handler in previous.items():
            signal.signal(sig, handler)


def _describe(exc):
    """(one-line message, exit status) for an exception no check anticipated: running out
    of memory is the user's to fix (status 2, with the right advice); anything else is a bug
    (status 1)."""
    text = str(exc).strip().splitlines()
    text = text[0] if text else ''
    name = type(exc).__name__
    if 'MEM_OBJECT_ALLOCATION_FAILURE' in text or 'OUT_OF_RESOURCES' in text:
        return (f'out of device memory ({name}: {text}); lower --resolution or --size, '
                'or pick another --device'), 2
    if isinstance(exc, MemoryError):
        return (f'out of host memory ({name}: {text}); lower --resolution or --size, or '
                'check the input files'), 2
    return f'{name}: {text}', 1


def console_main():
    """The ``voxao`` console script: :func:`main`, and after an interrupt a prompt exit. The
    interpreter's and PoCL's teardown takes 1-3 s on a busy CPU (measured), longer than the
    interrupt itself; by then the temporaries are gone and nothing else needs cleaning up."""
    status = main()
    if status >= 128:
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(status)
    return status


if __name__ == '__main__':
    sys.exit(console_main())
