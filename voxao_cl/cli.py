"""`voxao`: the command line, a thin layer over the Python API.

Every failure the user can fix prints one line ``voxao: error: ...`` and exits with status 2;
set VOXAO_DEBUG=1 to see a traceback instead.
"""
from __future__ import annotations

import argparse
import importlib
import json
import os
import re
import sys
import time

import numpy as np

from .errors import VoxaoError
from .files import atomic_path

VECTOR_FLAGS = ('--eye', '--target', '--up')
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


def _size(text):
    m = re.match(r'^(\d+)[xX](\d+)$', text.strip())
    if not m:
        raise argparse.ArgumentTypeError(f'expected WIDTHxHEIGHT such as 512x512, got {text!r}')
    return int(m.group(1)), int(m.group(2))


def _positive_int(text):
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f'expected a whole number, got {text!r}') from None
    if value <= 0:
        raise argparse.ArgumentTypeError(f'must be positive, got {value}')
    return value


def _positive_float(text):
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f'expected a number, got {text!r}') from None
    if not (np.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f'must be a positive number, got {text}')
    return value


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
    from .ao import METHODS, SCHEDULES
    parser = _Parser(prog='voxao', description='Voxel-based screen-space ambient occlusion '
                     '(OpenCL).')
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
    p.add_argument('--method', choices=METHODS, default='binned')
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
    p.add_argument('--fps', type=float, default=12.0, help='animation frame rate')
    p.add_argument('--out', default='ao.png', help='PNG output (default ao.png)')
    p.add_argument('--png-bits', type=int, choices=(8, 16), default=8)
    p.add_argument('--npy', help='also write the float32 (H, W) array, NaN background')
    p.add_argument('--composite', help='also write AO x diffuse shading as PNG')
    p.add_argument('--json', help='write the run statistics as JSON')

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

    p = sub.add_parser('compare', help='error metrics of an AO image against a reference')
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


def _camera_from_args(args, bounds):
    from .camera import Camera
    width, height = args.size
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


def cmd_voxelize(args):
    from .mesh import load_mesh
    from .runtime import get_runtime
    from .voxels import voxelize
    mesh = load_mesh(args.mesh)
    grid = voxelize(mesh, args.resolution, margin_world=args.margin, solid=args.solid,
                    runtime=get_runtime(args.device))
    grid.save_binvox(args.out)
    nx, ny, nz = grid.dims
    print(f'{args.out}: {nx}x{ny}x{nz} voxels of {grid.voxel_size:.6g}, '
          f'{int(grid.occupancy.sum())} set ({"solid" if args.solid else "surface"})')
    return 0


def cmd_render(args):
    from .images import composite, save_animation, save_npy, save_png
    from .scene import Scene
    mesh = _load_mesh_arg(args.mesh)
    camera = _camera_from_args(args, mesh.bounds)
    if args.orbit is not None and args.orbit < 1:
        raise VoxaoError(f'--orbit needs at least one view, got {args.orbit}')
    if args.orbit and not args.anim.lower().endswith('.gif'):
        raise VoxaoError(f'animations are written as GIF; name --anim *.gif, got {args.anim}')
    cameras = [camera] if not args.orbit else [camera.orbit(360.0 * k / args.orbit)
                                               for k in range(args.orbit)]
    t0 = time.perf_counter()
    scene = Scene(mesh, resolution=args.resolution, radius=args.radius, storage=args.storage,
                  device=args.device, method=args.method, schedule=args.schedule,
                  skip=not args.no_skip, far_field=0.0 if args.no_skip else args.far_field,
                  view=cameras if args.view_limited else None)
    results, frame_ms = [], []
    for cam in _progress(cameras, args.orbit):
        t1 = time.perf_counter()
        results.append(scene.render(cam))
        frame_ms.append(1e3 * (time.perf_counter() - (t0 if not frame_ms else t1)))
    result = results[0]
    s = dict(result.stats)
    if args.orbit:
        s['orbit'] = {'frames': len(results), 'first_frame_ms': frame_ms[0],
                      'next_frame_ms_median': float(np.median(frame_ms[1:])) if len(frame_ms) > 1
                      else None}
        save_animation(args.anim, [r.visibility for r in results], fps=args.fps)
    save_png(args.out, result.visibility, args.png_bits)
    if args.npy:
        save_npy(args.npy, result.visibility)
    if args.composite:
        save_png(args.composite, composite(result.visibility, result.normals))
    nx, ny, nz = s['grid_dims']
    print(f"{args.out}: {camera.width}x{camera.height}, {s['pixels_shaded']} pixels shaded, "
          f"grid {nx}x{ny}x{nz} ({s['storage']}), radius {s['radius_world']:.4g} "
          f"({s['radius_voxels']:.1f} voxels), method {s['method']}, schedule {s['schedule']}")
    print(f"  device {s['device']}; ms: voxelize {s['voxelize_wall_ms']:.0f}, normals "
          f"{s['normals_ms']:.1f}, gbuffer {s['gbuffer_ms']:.1f}, unproject "
          f"{s['compact_ms'] + s['unproject_ms']:.2f}, ao {s['ao_ms']:.1f}")
    print(f"  skipped: {s['pixels_skipped_background']} background pixels, "
          f"{s['nodes_skipped_empty']} brick visits (empty), "
          f"{s.get('voxelize_voxels_not_voxelized', 0)} voxels not voxelized; "
          f"{s['voxel_lookups'] / 1e6:.1f}M voxel lookups, {s['far_terms']} far-field terms")
    if args.orbit:
        o = s['orbit']
        print(f"  {args.anim}: {o['frames']} views, first frame {o['first_frame_ms']:.0f} ms "
              f"(with voxelization), next frames {o['next_frame_ms_median'] or 0:.0f} ms")
    if args.json:
        with atomic_path(args.json, '.json') as tmp:
            with open(tmp, 'w') as fh:
                json.dump(_jsonable(s), fh, indent=1)
    return 0


def _progress(items, enabled):
    if not enabled or not sys.stderr.isatty():
        return items
    from tqdm import tqdm
    return tqdm(items, desc='views', unit='view')


def _jsonable(value):
    if isinstance(value, dict):
        return {k: _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, np.generic):
        return value.item()
    return value


def cmd_reference(args):
    from .images import save_npy, save_png
    from .reference import reference_ao
    from .runtime import get_runtime
    mesh = _load_mesh_arg(args.mesh)
    camera = _camera_from_args(args, mesh.bounds)
    progress = False if args.no_progress else None
    # everything is computed first; outputs are written only once the run has completed
    # (an interrupt leaves no file behind, and existing files untouched)
    res = reference_ao(mesh, camera, radius=args.radius, samples=args.samples,
                       target_se=args.target_se, se_of='max' if args.max_se else 'mean',
                       seed=args.seed, runtime=get_runtime(args.device), progress=progress)
    save_npy(args.npy, res.visibility)
    if args.se_npy:
        save_npy(args.se_npy, res.std_error)
    if args.out:
        save_png(args.out, res.visibility, args.png_bits)
    s = res.stats
    print(f"{args.npy}: {camera.width}x{camera.height}, {s['foreground']} pixels, "
          f"{res.samples} samples/pixel ({s['passes']} passes, stopped by {s['stopped']}), "
          f"radius {s['radius']:.4g}; standard error mean {s['mean_se']:.4g} max "
          f"{s['max_se']:.4g}; {s['rays'] / 1e6:.1f} M rays at "
          f"{s['rays_per_s'] / 1e6:.2f} M rays/s on {s['device']}")
    if args.json:
        with atomic_path(args.json, '.json') as tmp:
            with open(tmp, 'w') as fh:
                json.dump(_jsonable(dict(s, samples=res.samples)), fh, indent=1)
    return 0


def _load_npy(path, what):
    if not os.path.exists(path):
        raise VoxaoError(f'{what} file not found: {path}')
    try:
        arr = np.load(path, allow_pickle=False)
    except (ValueError, OSError) as exc:
        raise VoxaoError(f'{path}: not a readable .npy array ({exc})') from None
    if not isinstance(arr, np.ndarray) or arr.ndim != 2 or not np.issubdtype(arr.dtype,
                                                                             np.number):
        raise VoxaoError(f'{path}: expected a numeric (H, W) array, got '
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
    with atomic_path(path, '.png') as tmp:
        fig.savefig(tmp, format='png', bbox_inches='tight')
    plt.close(fig)


def cmd_compare(args):
    from .metrics import compare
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
        _save_diff(args.diff, test, ref)
    print(json.dumps({k: (None if isinstance(v, float) and np.isnan(v) else
                          (str(v) if isinstance(v, float) and np.isinf(v) else v))
                      for k, v in metrics.items()}))
    return 0


COMMANDS = {'devices': cmd_devices, 'voxelize': cmd_voxelize, 'render': cmd_render,
            'reference': cmd_reference, 'compare': cmd_compare}
# Subcommands living in their own module, which exposes HELP, add_arguments(parser) and
# run(args) -> exit status.
MODULE_COMMANDS = {'bench': 'voxao_cl.bench', 'stress': 'voxao_cl.stress',
                   'bake': 'voxao_cl.bake', 'batch': 'voxao_cl.batch'}


def main(argv=None):
    argv = sys.argv[1:] if argv is None else list(argv)
    try:
        args = build_parser().parse_args(_join_vector_values(argv))
        if args.command in MODULE_COMMANDS:
            return importlib.import_module(MODULE_COMMANDS[args.command]).run(args)
        return COMMANDS[args.command](args)
    except VoxaoError as exc:
        print(f'voxao: error: {exc}', file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print('voxao: interrupted', file=sys.stderr)
        return 130
    except Exception as exc:  # an unexpected failure still gets one line
        if os.environ.get('VOXAO_DEBUG'):
            raise
        print(f'voxao: error: {_describe(exc)} (set VOXAO_DEBUG=1 for a traceback)',
              file=sys.stderr)
        return 1


def _describe(exc):
    text = str(exc).strip().splitlines()
    text = text[0] if text else ''
    name = type(exc).__name__
    if 'MEM_OBJECT_ALLOCATION_FAILURE' in text or 'OUT_OF_RESOURCES' in text \
            or isinstance(exc, MemoryError):
        return (f'out of device memory ({name}: {text}); lower --resolution or --size, '
                'or pick another --device')
    return f'{name}: {text}'


if __name__ == '__main__':
    sys.exit(main())
