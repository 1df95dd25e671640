"""`voxao reference` (the ray-traced ground truth of a view) and `voxao compare` (error
metrics of an AO image against it).
"""
from __future__ import annotations

import json
import os

import numpy as np

from .cli_inputs import _camera_from_args, _check_outputs, _load_mesh_arg
from .errors import VoxaoError
from .files import atomic_path, write_json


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
