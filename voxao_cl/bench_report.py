"""The outputs of ``voxao bench``: results.json, results.csv, results.md and the figures
bench_pareto.png (time against error, Pareto front marked) and bench_scaling.png (AO time
against voxel resolution and against radius), built on :mod:`voxao_cl.report`.

Rows are those of :func:`voxao_cl.sweep.run_sweep`; the summary that of
:func:`voxao_cl.analysis.summarize`. Times in milliseconds, memory in MiB.
"""
from __future__ import annotations

import os

import numpy as np

from .analysis import aggregate, pareto_front, summarize
from .report import fmt, figures_available, save_figure, subplots, table, write_csv, \
    write_json, write_text
from .sweep import SCREEN_METHODS, VOXEL_METHODS

CSV_FIRST = ['mesh', 'view', 'radius_frac', 'method', 'config', 'resolution', 'time_ms',
             'rmse', 'bias', 'ssim', 'mlookups_per_s', 'frame_ms', 'host_ms', 'mem_bytes_est']
FIGURES = ('bench_pareto.png', 'bench_scaling.png')
METHOD_STYLE = {'binned': ('C0', 'o'), 'formfactor': ('C1', 's'), 'binned-exact': ('C2', '^'),
                'binned-full': ('C3', 'v'), 'ssao': ('C4', 'D'), 'gtao': ('C5', 'P'),
                'raytrace': ('k', 'x')}


def speedup_text(best) -> str:
    """'12.3x faster than ray-traced AO at equal RMSE', or why there is no such ratio."""
    ratio = best.get('speedup_vs_raytrace')
    if ratio is None or not np.isfinite(ratio):
        return 'no speed-up against ray-traced AO (no ray-traced curve to compare with: add ' \
               'raytrace to --methods)'
    return (f"{ratio:.1f}x faster than ray-traced AO at equal RMSE"
            f"{' (extrapolated)' if best['raytrace_extrapolated'] else ''}")


# -- results.md --------------------------------------------------------------------------------
def _intro(rows):
    if not rows:
        return ['No rows.', '']
    views = sorted({r['view'] for r in rows if r['view'] is not None})
    return [f"Device: {rows[0]['device']} ({rows[0].get('platform', '')}). Image "
            f"{rows[0]['width']}x{rows[0]['height']}, {len(views)} view(s) per mesh; times are "
            'medians of repeats after a warm-up, averaged over views; errors against a '
            'converged ray-traced reference (mean standard error <= '
            f'{max(r.get("ref_mean_se", 0) or 0 for r in rows):.4f}).', '']


def _best(summary, error):
    best = summary.get('best')
    if best and not np.isfinite(best['speedup_vs_raytrace']):
        return [f"**Best default**: `{best['method']} {best['config']}`, "
                f"{best['time_ms']:.1f} ms, {error} {best['error']:.4f}; "
                f"{speedup_text(best)}.", '']
    if best:
        tag = ' (extrapolated beyond the ray-traced curve)' if best['raytrace_extrapolated'] \
            else ''
        return [f"**Best default** (voxel configuration on the Pareto front of all meshes at "
                f"R = {summary['radius_frac']:g} x diagonal with the largest speed-up over ray "
                f"tracing at equal {error}): `{best['method']} {best['config']}`, "
                f"{best['time_ms']:.1f} ms, {error} {best['error']:.4f}; ray-traced AO needs "
                f"{best['raytrace_equal_ms']:.0f} ms for the same {error}{tag}: "
                f"**{best['speedup_vs_raytrace']:.1f}x** faster.", '']
    return []


MESH_HEADER = ['method', 'config', 'time ms', 'RMSE', 'bias', 'SSIM', 'Mlookups/s', 'frame ms',
               'mem MiB (est.)', 'ray-traced ms at equal RMSE', 'speed-up']


def _mesh_tables(summary):
    lines = []
    tables = [('all meshes', summary)] + list(summary.get('meshes', {}).items())
    for label, info in (tables[1:] if len(tables) == 2 else tables):
        front = set(info.get('front', []))
        cells = [[a['method'] + (' *' if (a['method'], a['config']) in front else ''),
                  a['config'], fmt(a['time_ms'], '.1f'), fmt(a['rmse'], '.4f'),
                  fmt(a['bias'], '+.4f'), fmt(a['ssim'], '.3f'), fmt(a['mlookups_per_s'], '.0f'),
                  fmt(a['frame_ms'], '.0f'), fmt(a['mem_bytes_est'] / 2**20, '.1f'),
                  fmt(a['raytrace_equal_ms'], '.0f') + ('~' if a['raytrace_extrapolated'] else ''),
                  fmt(a['speedup_vs_raytrace'], '.2f')]
                 for a in info.get('aggregate', [])]
        lines += [f'### {label} (R = {summary["radius_frac"]:g} x diagonal)', '',
                  *table(MESH_HEADER, cells), '']
    return lines + [
        '`*` on the Pareto front; `~` extrapolated along the end of the ray-traced curve. '
        'time = the method\'s own device time on top of the shared G-buffer (voxel: '
        'unprojection + AO kernels; ray-traced: AO ray kernels); frame = wall time of the '
        'whole frame (G-buffer, host work, transfers).', '']


def _mean(rows, key, spec):
    return fmt(float(np.mean([x.get(key, np.nan) for x in rows])), spec)


def _stage_table(rows, summary):
    setups = {}
    for r in rows:
        if r.get('resolution') and 'voxelize_ms' in r:
            setups.setdefault((r['mesh'], r['resolution']), r)
    if not setups:
        return []
    cells = []
    for (mesh, res), r in setups.items():
        same = [x for x in rows if x['mesh'] == mesh and x.get('resolution') == res]
        b = [x for x in same if x['method'] == 'binned'
             and x['radius_frac'] == summary['radius_frac']] or [r]
        cells.append([mesh, res, r['grid_dims'], f"{r['voxelize_ms']:.0f}",
                      f"{r['voxelize_kernel_ms']:.0f}", f"{r['normals_ms']:.0f}",
                      fmt(max(x.get('pyramid_ms', 0) for x in same), '.1f'),
                      f"{r['bvh_ms']:.0f}", _mean(b, 'gbuffer_ms', '.1f'),
                      _mean(b, 'unproject_ms', '.2f'), _mean(b, 'ao_ms', '.0f'),
                      _mean(b, 'host_ms', '.0f')])
    header = ['mesh', 'N', 'grid', 'voxelize (wall)', 'voxelize kernels', 'normals', 'pyramid',
              'BVH (host)', 'G-buffer', 'unprojection', 'AO (binned)', 'host overhead']
    return ['### Per-stage times (ms)', '', *table(header, cells), '']


def _objectspace_table(rows):
    os_rows = [r for r in rows if r['method'] == 'objectspace']
    if not os_rows:
        return []
    header = ['mesh', 'R', 'N', 'surface voxels', 'AO ms', 'visible pixels (mean)',
              'visible AO ms (mean)', 'cost ratio', 'point ratio']
    cells = [[r['mesh'], f"{r['radius_frac']:g}", r['resolution'], r['points'],
              f"{r['ao_ms']:.0f}", f"{r['visible_pixels']:.0f}", f"{r['visible_ao_ms']:.0f}",
              f"{r['cost_ratio']:.1f}", f"{r['point_ratio']:.1f}"] for r in os_rows]
    return ['### Object space (every surface voxel) vs visible pixels only (binned)', '',
            *table(header, cells), '']


def _radius_swept(rows):
    """The meshes measured at more than one radius."""
    return [m for m in dict.fromkeys(r['mesh'] for r in rows)
            if len({r['radius_frac'] for r in rows if r['mesh'] == m}) > 1]


def _radius_table(rows, error):
    fracs = sorted({r['radius_frac'] for r in rows})
    if len(fracs) <= 1:
        return []
    cells = []
    for m in _radius_swept(rows):
        by_config = {}
        for a in aggregate([r for r in rows if r['mesh'] == m], error,
                           key=('method', 'config', 'radius_frac')):
            by_config.setdefault((a['method'], a['config']), {})[a['radius_frac']] = a
        for (meth, conf), byr in by_config.items():
            cells.append([m, meth, conf] + [
                f"{fmt(byr[f]['time_ms'], '.1f')} / {fmt(byr[f]['rmse'], '.4f')}"
                if f in byr else '-' for f in fracs])
    header = ['mesh', 'method', 'config'] + [f'R={f:g}: ms / RMSE' for f in fracs]
    return ['### Radius sweep', '', *table(header, cells), '']


def markdown(rows, summary, error='rmse') -> str:
    """The report: summary, one time/error table per mesh (means over views), setup stages,
    object space, radius sweep."""
    lines = _intro(rows) + _best(summary, error)
    lines += ['Pareto front (all meshes): ' + ', '.join(f'{m} {c}' for m, c in
                                                        summary.get('front', [])), '']
    lines += _mesh_tables(summary) + _stage_table(rows, summary) + _objectspace_table(rows)
    lines += _radius_table(rows, error)
    return '\n'.join(lines)


# -- figures -----------------------------------------------------------------------------------
def _pareto_panel(ax, label, info, error):
    agg = info.get('aggregate', [])
    for meth in dict.fromkeys(a['method'] for a in agg):
        pts = sorted((a for a in agg if a['method'] == meth), key=lambda a: a['time_ms'])
        color, marker = METHOD_STYLE.get(meth, ('0.5', '.'))
        ax.plot([a['time_ms'] for a in pts], [a['error'] for a in pts], marker=marker,
                color=color, ms=4, lw=1, label=meth)
    front = pareto_front(agg)
    ax.step([a['time_ms'] for a in front], [a['error'] for a in front], where='post',
            color='0.3', lw=2.5, alpha=0.35, label='Pareto front')
    ax.scatter([a['time_ms'] for a in front], [a['error'] for a in front], s=70,
               facecolors='none', edgecolors='r', zorder=5)
    best = info.get('best')
    if best:
        ax.annotate(f"{best['method']} {best['config']}", (best['time_ms'], best['error']),
                    textcoords='offset points', xytext=(6, 6), fontsize=7, color='r')
    ax.set_xscale('log')
    ax.set_yscale('log')
    ax.set_xlabel('time per view, ms (log)')
    ax.set_ylabel(f'{error} vs converged reference')
    ax.set_title(label, fontsize=9)
    ax.grid(True, which='both', alpha=0.25)


def plot_pareto(summary, path, error='rmse'):
    """Time against error per mesh (and over all meshes), the Pareto front marked."""
    panels = [('all meshes', summary)] + list(summary.get('meshes', {}).items())
    if len(panels) == 2:  # one mesh: its panel is the whole
        panels = panels[1:]
    cols = min(len(panels), 2)
    fig, axes = subplots(-(-len(panels) // cols), cols, panel=(5.2, 3.9), squeeze=False, dpi=80)
    for ax, (label, info) in zip(axes.ravel(), panels):
        _pareto_panel(ax, label, info, error)
    for ax in axes.ravel()[len(panels):]:
        ax.set_axis_off()
    axes.ravel()[0].legend(fontsize=7, loc='best')
    save_figure(fig, path)


def _resolution_panel(ax, rows):
    fracs = [r['radius_frac'] for r in rows]
    default = max(set(fracs), key=fracs.count) if fracs else None
    vox = [r for r in rows if r['method'] in VOXEL_METHODS or r['method'] == 'objectspace']
    for meth in dict.fromkeys(r['method'] for r in vox):
        color, marker = METHOD_STYLE.get(meth, ('0.5', '*'))
        rs = [r for r in vox if r['method'] == meth and r['radius_frac'] == default]
        res = sorted({r['resolution'] for r in rs})
        t = [np.mean([r['ao_ms'] for r in rs if r['resolution'] == n]) for n in res]
        ax.plot(res, t, marker=marker, color=color,
                label='objectspace (all surface voxels)' if meth == 'objectspace' else meth)
    ax.set_xscale('log', base=2)
    ax.set_yscale('log')
    ax.set_xlabel('voxel resolution N (longest axis)')
    ax.set_ylabel('AO kernel ms per view (mean)')
    ax.set_title(f'cost vs resolution (R = {default:g} x diag, all meshes)', fontsize=9)
    ax.grid(True, which='both', alpha=0.25)
    ax.legend(fontsize=7)


def _radius_panel(ax, rows):
    styles = ['-', '--', ':', '-.']
    for mesh in _radius_swept(rows)[:1]:
        for meth in dict.fromkeys(r['method'] for r in rows if r['mesh'] == mesh):
            if meth in ('raytrace',):
                continue
            color, marker = METHOD_STYLE.get(meth, ('0.5', '*'))
            rs = [r for r in rows if r['mesh'] == mesh and r['method'] == meth]
            confs = list(dict.fromkeys(r['config'] for r in rs))
            if meth in SCREEN_METHODS and len(confs) > 1:
                confs = [confs[len(confs) // 2]]  # the middle setting only
            for k, conf in enumerate(confs):
                cr = [r for r in rs if r['config'] == conf]
                fs = sorted({r['radius_frac'] for r in cr})
                if len(fs) < 2:
                    continue
                t = [np.mean([r['time_ms'] for r in cr if r['radius_frac'] == f]) for f in fs]
                ax.plot(fs, t, marker=marker, color=color, ls=styles[k % len(styles)],
                        label=f'{meth} {conf}', ms=4)
        ax.set_title(f'cost vs radius ({mesh})', fontsize=9)
    ax.set_xscale('log')
    ax.set_yscale('log')
    ax.set_xlabel('AO radius R / bounding-box diagonal')
    ax.set_ylabel('time per view, ms')
    ax.grid(True, which='both', alpha=0.25)
    if ax.lines:
        ax.legend(fontsize=6, ncol=2)
    else:
        ax.text(0.5, 0.5, 'one radius only', ha='center', transform=ax.transAxes)


def plot_scaling(rows, path):
    """AO time against voxel resolution, and time against radius (first radius-swept mesh)."""
    fig, (a1, a2) = subplots(1, 2, panel=(5.0, 3.8), dpi=80)
    _resolution_panel(a1, rows)
    _radius_panel(a2, rows)
    save_figure(fig, path)


# -- the files ---------------------------------------------------------------------------------
def write_outputs(rows, out_dir, error='rmse', figures=True, prefix='') -> dict:
    """results.json, results.csv, results.md and (with matplotlib) the two figures in
    ``out_dir``; returns {kind: path}."""
    os.makedirs(out_dir, exist_ok=True)
    summary = summarize(rows, error)
    paths = {k: os.path.join(out_dir, f'{prefix}results.{k}') for k in ('json', 'csv', 'md')}
    write_json(paths['json'], {'rows': rows, 'summary': summary})
    write_csv(paths['csv'], rows, CSV_FIRST)
    write_text(paths['md'], markdown(rows, summary, error))
    if figures and figures_available():
        paths['pareto'] = os.path.join(out_dir, f'{prefix}bench_pareto.png')
        paths['scaling'] = os.path.join(out_dir, f'{prefix}bench_scaling.png')
        plot_pareto(summary, paths['pareto'], error)
        plot_scaling(rows, paths['scaling'])
    return paths
