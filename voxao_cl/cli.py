"""`voxao`: the command line, a thin layer over the Python API.

Every failure the user can fix prints one line ``voxao: error: ...`` and exits with status 2;
set VOXAO_DEBUG=1 to see a traceback instead.
"""
from __future__ import annotations

import argparse
import json
import os
import re
import sys

import numpy as np

from .errors import VoxaoError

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
    p.add_argument('--out', default='ao.png', help='PNG output (default ao.png)')
    p.add_argument('--png-bits', type=int, choices=(8, 16), default=8)
    p.add_argument('--npy', help='also write the float32 (H, W) array, NaN background')
    p.add_argument('--composite', help='also write AO x diffuse shading as PNG')
    p.add_argument('--json', help='write the run statistics as JSON')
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
    from .images import composite, save_npy, save_png
    from .scene import Scene
    mesh = _load_mesh_arg(args.mesh)
    camera = _camera_from_args(args, mesh.bounds)
    scene = Scene(mesh, resolution=args.resolution, radius=args.radius, storage=args.storage,
                  device=args.device, method=args.method, schedule=args.schedule)
    result = scene.render(camera)
    save_png(args.out, result.visibility, args.png_bits)
    if args.npy:
        save_npy(args.npy, result.visibility)
    if args.composite:
        save_png(args.composite, composite(result.visibility, result.normals))
    s = result.stats
    nx, ny, nz = s['grid_dims']
    print(f"{args.out}: {camera.width}x{camera.height}, {s['pixels_shaded']} pixels shaded, "
          f"grid {nx}x{ny}x{nz} ({s['storage']}), radius {s['radius_world']:.4g} "
          f"({s['radius_voxels']:.1f} voxels), method {s['method']}, schedule {s['schedule']}")
    print(f"  device {s['device']}; ms: voxelize {s['voxelize_wall_ms']:.0f}, normals "
          f"{s['normals_ms']:.1f}, gbuffer {s['gbuffer_ms']:.1f}, unproject "
          f"{s['compact_ms'] + s['unproject_ms']:.2f}, ao {s['ao_ms']:.1f}")
    if args.json:
        from .images import atomic_path
        with atomic_path(args.json, '.json') as tmp:
            with open(tmp, 'w') as fh:
                json.dump(_jsonable(s), fh, indent=1)
    return 0


def _jsonable(value):
    if isinstance(value, dict):
        return {k: _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, np.generic):
        return value.item()
    return value


COMMANDS = {'devices': cmd_devices, 'voxelize': cmd_voxelize, 'render': cmd_render}


def main(argv=None):
    argv = sys.argv[1:] if argv is None else list(argv)
    try:
        args = build_parser().parse_args(_join_vector_values(argv))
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
