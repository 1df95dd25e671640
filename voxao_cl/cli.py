"""`voxao`: the command line, a thin layer over the Python API.

Every failure the user can fix prints one line ``voxao: error: ...`` and exits with status 2;
set VOXAO_DEBUG=1 to see a traceback instead.

This module holds the parser and the dispatch; the commands live in :mod:`voxao_cl.cli_render`,
:mod:`voxao_cl.cli_reference` (reference and compare) and the modules of ``MODULE_COMMANDS``;
:mod:`voxao_cl.cli_inputs` reads the mesh, camera and outputs they share.
"""
from __future__ import annotations

import argparse
import importlib
import json
import os
import re
import signal
import sys
import threading

import numpy as np

from .argtypes import positive_float as _positive_float, positive_int as _positive_int, \
    size as _size
from .cli_inputs import _check_outputs
from .cli_reference import cmd_compare, cmd_reference
from .cli_render import cmd_render
from .errors import VoxaoError
from .files import remove_temporaries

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

    _add_render_parser(sub)
    _add_reference_parser(sub)
    _add_compare_parser(sub)
    for name, module in MODULE_COMMANDS.items():
        mod = importlib.import_module(module)
        mod.add_arguments(sub.add_parser(name, help=mod.HELP, description=mod.__doc__))
    return parser


def _add_render_parser(sub):
    from .settings import SCHEDULES
    from .estimators import DEFAULT_METHOD, help_text, names
    from .scene import FILLS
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


def _add_reference_parser(sub):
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


def _add_compare_parser(sub):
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
        _quiet_teardown()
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


def _quiet_teardown():
    """After an interrupt, drop what objects cut short by the signal raise while they are
    freed: a pytools cache interrupted inside its constructor fails in ``__del__``, and Python
    would print that as a traceback under our one line (seen at 1 in ~50 random moments)."""
    sys.unraisablehook = lambda unraisable: None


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
