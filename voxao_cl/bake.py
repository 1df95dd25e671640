"""Baking AO onto meshes: visibility per vertex and AO texture maps (object space).

    vis = bake_vertices(mesh)                    # (V,) float32, hybrid method
    ref = bake_vertices(mesh, method='reference', samples=1024)   # the check
    mesh, uv = textured_mesh('spot.obj')         # UVs from the file (or unwrap=True)
    tex = bake_texture(mesh, uv=uv, size=1024)   # (size, size) float32, NaN off the charts

Both bakes evaluate the project's AO definition (cosine-weighted, radius R; see
:mod:`voxao_cl.reference`) at surface points with a normal, through one *estimator*: a
function ``occlusion(points_world (N, 3), normals_world (N, 3)) -> (N,) occlusion in [0, 1]``.
:func:`make_estimator` builds it for a method name ('hybrid', the default, 'binned',
'formfactor' or any other method the :class:`~voxao_cl.scene.Scene` knows; 'reference' for
ray tracing); pass your own as ``estimator=`` to bake with anything else.

Receivers:

* vertices: the vertex itself (it lies on the true surface) with the area-weighted normal of
  its faces, computed over vertices welded by position (so UV seams do not split a normal);
  the hybrid evaluates it on the true surface, 'binned' and 'formfactor' lift it off its
  voxel band (cl/ao.cl), the ray tracer offsets the origin by 1e-5 diagonals along the
  normal;
* texels: the point of the triangle the texel centre falls in (barycentric, from the UV
  charts), with that triangle's geometric normal: the texel lies on the face's plane, so no
  ray of its hemisphere starts below its own face;
* buried receivers (the hybrid; see :func:`buried_receivers`): those with solid voxels in
  front of them within the near field's reach are ray traced over the whole radius.

Robustness: a vertex whose face normals cancel (two-sided sheets, folds) takes the normal of
its largest face; one with only degenerate faces points away from the mesh centre; a vertex
no face uses gets visibility 1. Each case is counted in the stats, as are open (boundary) and
non-manifold edges and degenerate faces.

Modules: the receivers are made in :mod:`voxao_cl.bake_receivers`, the estimators in
:mod:`voxao_cl.bake_estimators`; their public names are importable from here too.
"""
from __future__ import annotations

import os
import sys
import time

import numpy as np

from .bake_estimators import (BURIED_REACH_VOX, BURIED_SAMPLES, BURIED_SEED_OFFSET,  # noqa: F401
                              BURIED_START_VOX, BURIED_TILT_DEG, BURIED_TILT_START_VOX,
                              BURIED_TILTS, DEFAULT_SAMPLES, REFERENCE, buried_receivers,
                              make_estimator)
from .bake_receivers import (CANCEL_FRACTION, default_margin, dilate, edge_stats,  # noqa: F401
                             rasterize_uv, surface_voxels, texel_receivers, textured_mesh,
                             vertex_normals, weld_vertices)
from .errors import VoxaoError
from .mesh import as_mesh

#: points per estimator call (the progress bar advances per chunk)
CHUNK_POINTS = 1 << 16
#: points above which the progress bar shows by default (on a terminal)
PROGRESS_MIN_POINTS = 1 << 17


def _evaluate(estimator, points, normals, progress, label):
    """Visibility (N,) float32 = 1 - clip(occlusion), chunk by chunk (progress bar), the
    points taken in Morton order."""
    from .bvh import morton_codes
    n = len(points)
    out = np.ones(n, np.float32)
    if n == 0:
        return out
    # neighbours in space, neighbours in the work list: 20% faster voxel AO on the bunny
    # than the file's vertex order (2x faster than a random one)
    order = np.argsort(morton_codes(points, points.min(axis=0), points.max(axis=0)),
                       kind='stable')
    points, normals = points[order], normals[order]
    chunks = range(0, n, CHUNK_POINTS)
    if progress is None:
        progress = sys.stderr.isatty() and n >= PROGRESS_MIN_POINTS
    bar = None
    if progress and n:
        from tqdm import tqdm
        bar = tqdm(total=n, unit='pt', unit_scale=True, desc=label, leave=False,
                   dynamic_ncols=True)
    try:
        for k0 in chunks:
            k1 = min(n, k0 + CHUNK_POINTS)
            occ = np.asarray(estimator(points[k0:k1], normals[k0:k1]), np.float64)
            if occ.shape != (k1 - k0,):
                raise VoxaoError(f'the estimator returned shape {occ.shape} for '
                                 f'{k1 - k0} points; it must return one occlusion per point')
            out[k0:k1] = 1.0 - np.clip(np.nan_to_num(occ, nan=0.0), 0.0, 1.0)
            if bar is not None:
                bar.update(k1 - k0)
    finally:
        if bar is not None:
            bar.close()
    result = np.empty(n, np.float32)
    result[order] = out
    return result


def _setup(mesh, method, radius, resolution, samples, seed, device, estimator, points,
           settings):
    from .scene import Scene
    scene = mesh if isinstance(mesh, Scene) else None
    base = scene.mesh if scene is not None else as_mesh(mesh)
    if estimator is not None:
        if not callable(estimator):
            raise VoxaoError('estimator must be a function (points, normals) -> occlusion')
        return base, estimator, dict(method=getattr(estimator, '__name__', 'custom'))
    est, info = make_estimator(scene if scene is not None else base, method, radius,
                               resolution, samples, seed, device, points, **settings)
    return base, est, info


# -- per vertex --------------------------------------------------------------------------------
def bake_vertices(mesh, radius=None, method='hybrid', resolution=None, samples=None, seed=0,
                  device=None, estimator=None, progress=None, return_stats=False,
                  **settings):
    """Visibility (V,) float32 in [0, 1] at every vertex of ``mesh``.

    mesh: a :class:`~voxao_cl.scene.Scene` (its grid and BVH are reused) or anything
    :func:`voxao_cl.mesh.as_mesh` accepts. radius: AO radius, world units (default 0.1 x
    the bounding-box diagonal, or the scene's). method / resolution / samples / seed /
    settings: see :func:`make_estimator`; ``estimator`` replaces them with your own function.
    progress: a tqdm bar (None: on a terminal for long bakes). return_stats: also return a
    dict (robustness counts, timings, the method's settings).
    """
    t0 = time.perf_counter()
    base = mesh.mesh if hasattr(mesh, 'estimator') else as_mesh(mesh)
    normals, stats, used = vertex_normals(base)
    base, est, info = _setup(mesh, method, radius, resolution, samples, seed, device,
                             estimator, int(used.sum()), settings)
    vis = np.ones(len(base.vertices), np.float32)
    vis[used] = _evaluate(est, base.vertices[used], normals[used], progress, 'bake vertices')
    stats.update(info, wall_ms=1e3 * (time.perf_counter() - t0))
    return (vis, stats) if return_stats else vis



# -- texture -----------------------------------------------------------------------------------
def bake_texture(mesh, size=1024, margin=None, unwrap=False, uv=None, radius=None,
                 method='hybrid', resolution=None, samples=None, seed=0, device=None,
                 estimator=None, progress=None, return_stats=False, smooth_normals=False,
                 **settings):
    """AO texture (size, size) float32: visibility per texel, NaN off the charts + margin.

    mesh: a mesh with UVs (a path or a trimesh object), or a ``Mesh`` / ``Scene`` with
    ``uv`` (V, 2); ``unwrap=True`` makes UVs with xatlas when there are none (then bake the
    returned mesh's vertices from :func:`textured_mesh` for exports). margin: texels of
    border dilation (default :func:`default_margin`). Row 0 is the top of the image (v = 1).
    smooth_normals: texel hemispheres around the interpolated vertex normal instead of the
    face's geometric normal (see :func:`texel_receivers`). Other arguments as for
    :func:`bake_vertices`.
    """
    t0 = time.perf_counter()
    size = _check_size(size)
    margin = default_margin(size) if margin is None else int(margin)
    if margin < 0:
        raise VoxaoError(f'margin must be >= 0 texels, got {margin}')
    target = mesh
    geometry, uv = textured_mesh(mesh, unwrap=unwrap, uv=uv)
    if hasattr(mesh, 'estimator') and len(geometry.vertices) != len(mesh.mesh.vertices):
        raise VoxaoError('the UVs do not match the scene mesh\'s vertices')
    if not hasattr(mesh, 'estimator'):
        target = geometry
    face, bary = rasterize_uv(geometry, uv, size)
    pts, nrm, degenerate = texel_receivers(geometry, face, bary, smooth_normals)
    _, est, info = _setup(target, method, radius, resolution, samples, seed, device,
                          estimator, len(pts), settings)
    covered = face >= 0
    tex = np.full((size, size), np.nan, np.float32)
    tex[covered] = _evaluate(est, pts, nrm, progress, f'bake {size}x{size}')
    tex, filled = dilate(tex, covered, margin)
    stats = dict(info, size=size, margin=margin, texels_covered=int(covered.sum()),
                 texels_dilated=filled, texels_degenerate_face=degenerate,
                 wall_ms=1e3 * (time.perf_counter() - t0))
    return (tex, stats) if return_stats else tex


def _check_size(size):
    try:
        value = int(size)
    except (TypeError, ValueError):
        raise VoxaoError(f'texture size must be a whole number, got {size!r}') from None
    if value != size or not 1 <= value <= 16384:
        raise VoxaoError(f'texture size must be between 1 and 16384 texels, got {size!r}')
    return value



# -- preview -----------------------------------------------------------------------------------
def preview(mesh, visibility=None, uv=None, texture=None, camera=None, runtime=None):
    """The baked AO seen by ``camera`` (default view, 512x512): (H, W) float32, NaN on
    background. Primary rays find each pixel's triangle; the AO is the vertex visibility
    (V,) interpolated barycentrically, or the ``texture`` sampled (nearest texel) at the
    interpolated ``uv`` (V, 2)."""
    from .camera import Camera
    from .gbuffer import render_gbuffer
    mesh = as_mesh(mesh)
    if (visibility is None) == (texture is None):
        raise VoxaoError('give the vertex visibility or a texture (with uv), not both')
    camera = camera or Camera.default_for_bounds(mesh.bounds, 512, 512)
    gbuf = render_gbuffer(mesh, camera, runtime=runtime)
    mask = gbuf.mask & (gbuf.tri_id >= 0)
    tri = mesh.vertices[mesh.faces[gbuf.tri_id[mask]]]             # (M, 3, 3)
    bary = _barycentric(tri, gbuf.pos_world[mask])
    out = np.full(gbuf.shape, np.nan, np.float32)
    corners = mesh.faces[gbuf.tri_id[mask]]
    if texture is None:
        out[mask] = (bary * np.asarray(visibility, np.float64)[corners]).sum(1)
    else:
        tex = np.asarray(texture, np.float32)
        t = np.einsum('mk,mkd->md', bary, np.asarray(uv, np.float64)[corners])
        size_y, size_x = tex.shape
        i = np.clip((t[:, 0] * size_x).astype(np.int64), 0, size_x - 1)
        j = np.clip(((1.0 - t[:, 1]) * size_y).astype(np.int64), 0, size_y - 1)
        out[mask] = tex[j, i]
    return out


def _barycentric(tri, p):
    """(M, 3) barycentric weights of points p (M, 3) in triangles (M, 3, 3), clipped to the
    triangle (points found by float32 rays lie within rounding of it)."""
    e0, e1, d = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0], p - tri[:, 0]
    d00, d01, d11 = (e0 * e0).sum(1), (e0 * e1).sum(1), (e1 * e1).sum(1)
    d20, d21 = (d * e0).sum(1), (d * e1).sum(1)
    den = d00 * d11 - d01 ** 2
    den = np.where(np.abs(den) > 0, den, 1.0)
    b1 = (d11 * d20 - d01 * d21) / den
    b2 = (d00 * d21 - d01 * d20) / den
    w = np.clip(np.column_stack([1.0 - b1 - b2, b1, b2]), 0.0, 1.0)
    return w / np.maximum(w.sum(1, keepdims=True), 1e-300)

# -- `voxao bake` ------------------------------------------------------------------------------
HELP = 'bake AO onto a mesh: per-vertex colours and an AO texture (PLY, GLB, OBJ)'


def add_arguments(p):
    from .settings import METHODS
    p.add_argument('mesh', help='OBJ/PLY/STL/OFF/GLB file')
    p.add_argument('--out', required=True, help='output mesh: .ply (float ao + RGBA colours), '
                   '.glb (COLOR_0, occlusionTexture) or .obj (vertex colours, MTL + texture)')
    p.add_argument('--texture', type=int, metavar='SIZE',
                   help='also bake a SIZExSIZE AO texture from the mesh\'s UVs')
    p.add_argument('--texture-out', help='texture PNG path (default OUT_ao.png; GLB embeds '
                   'it and writes a PNG only when this is given)')
    p.add_argument('--margin', type=int, help='texture border dilation in texels (default '
                   'SIZE/128, at least 2)')
    p.add_argument('--unwrap', action='store_true', help='make UVs with xatlas when the mesh '
                   "has none (pip install 'voxao_cl[unwrap]')")
    p.add_argument('--method', choices=tuple(METHODS) + (REFERENCE,), default='hybrid',
                   help="voxel method, or 'reference' (ray traced, --samples rays per point)")
    p.add_argument('--radius', type=float, help='AO radius in world units (default 0.1 x '
                   'bounding-box diagonal)')
    p.add_argument('--resolution', type=int, help='voxels along the longest axis (default 128)')
    p.add_argument('--samples', type=int, help=f'rays per point for --method reference '
                   f'(default {DEFAULT_SAMPLES})')
    p.add_argument('--device', help='OpenCL device (as for render)')
    p.add_argument('--json', help='write the bake statistics as JSON')
    p.add_argument('--no-progress', action='store_true', help='no progress bar')


def run(args) -> int:
    from .export import FORMATS, export
    from .files import write_json
    from .runtime import get_runtime
    from .scene import Scene
    ext = os.path.splitext(args.out)[1].lower()
    if ext not in FORMATS:
        raise VoxaoError(f'--out must end in {", ".join(FORMATS)}, got {args.out}')
    if args.radius is not None and not (np.isfinite(args.radius) and args.radius > 0):
        raise VoxaoError(f'--radius must be a positive number, got {args.radius}')
    for flag, value in (('--resolution', args.resolution), ('--samples', args.samples),
                        ('--texture', args.texture)):
        if value is not None and value <= 0:
            raise VoxaoError(f'{flag} must be positive, got {value}')
    if args.method == REFERENCE and args.resolution is not None:
        raise VoxaoError('--resolution is for the voxel methods; the reference takes --samples')
    if args.method != REFERENCE and args.samples is not None:
        raise VoxaoError('--samples is for --method reference')
    if args.texture_out and not args.texture:
        raise VoxaoError('--texture-out needs --texture SIZE')
    if args.texture_out and not args.texture_out.lower().endswith('.png'):
        raise VoxaoError(f'--texture-out must be a .png file, got {args.texture_out}')
    uv = None
    if args.texture:
        _check_size(args.texture)
        mesh, uv = textured_mesh(args.mesh, unwrap=args.unwrap)
    else:
        mesh = as_mesh(args.mesh)
    progress = False if args.no_progress else None
    common = dict(method=args.method, progress=progress, return_stats=True)
    if args.method == REFERENCE:
        target = mesh
        common.update(radius=args.radius, samples=args.samples, device=get_runtime(args.device))
    else:  # one grid for both bakes
        target = Scene(mesh, resolution=args.resolution or 128, radius=args.radius,
                       device=args.device, method=args.method)
    vis, stats = bake_vertices(target, **common)
    texture = None
    if args.texture:
        texture, tstats = bake_texture(target, size=args.texture, margin=args.margin, uv=uv,
                                       **common)
        stats['texture'] = tstats
    written = export(args.out, mesh, vis, uv, texture, args.texture_out)
    odd = {k: stats[k] for k in ('unreferenced', 'normal_cancelled', 'normal_missing',
                                 'degenerate_faces', 'boundary_edges', 'nonmanifold_edges')
           if stats[k]}
    print(f"{', '.join(written)}: {stats['vertices']} vertices, method {stats['method']}, "
          f"radius {stats['radius_world']:.4g}, mean AO {float(vis.mean()):.3f}, "
          f"{stats['wall_ms'] / 1e3:.2f} s" + (f"; texture {args.texture}^2, "
                                              f"{stats['texture']['texels_covered']} texels "
                                              f"covered, {stats['texture']['wall_ms'] / 1e3:.2f} s"
                                              if texture is not None else ''))
    if odd:
        print('  ' + ', '.join(f'{k.replace("_", " ")}: {v}' for k, v in odd.items()))
    if args.json:
        write_json(args.json, stats)
    return 0
