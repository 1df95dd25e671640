"""The generated parts of docs/skipping.md and its figures, from the results of
benchmarks/skipping.py, on the report toolkit (voxao_cl.report).

The doc holds the prose (what each item measures and how); this module writes only the
blocks between its ``<!-- generated: NAME -->`` markers: the run's parameters, the tables and
the verdicts on the targets.
"""
import os

import numpy as np

from voxao_cl.report import fill_sections, pyplot, save_figure, subplots, table, verdict, \
    write_text

COLORS = {'full sum': 'tab:red', 'skipping, exact': 'tab:blue', 'far field kappa 2': 'tab:green'}


def run_section(res, args):
    m = res['meta']
    return [f"    {m['command']}", '',
            f"* Device: **{m['device']}** ({m['device_type']}, {m['compute_units']} compute "
            f"units); load average {m['load_before']} at the start of this run.",
            f"* Run started {m['started']}, took {m['run_s'] / 60:.1f} min; source: "
            f"{m['source']}.",
            f'* Timing: a warm-up at a 32x32 image (kernel build) first, then the median of up '
            f'to {args.repeats} runs (one run only once a run took more than '
            f'{args.max_run_s:g} s; the `runs` column says how many).']


def _name(ref):
    return f'`{os.path.basename(ref)}`' if ref.endswith('.npz') else ref


def item1_section(res, args):
    m, rows = res['meta'], res['item1']
    full = rows[0]
    cells = []
    for r in rows:
        tgt = '-' if r is full else f"{verdict(r['target_met'])} ({r['speedup']:.1f}x, " \
              f"{r['rmse_excess']:+.4f})"
        cells.append([r['config'], r['runs'], f"{r['ao_ms']:.0f}", f"{r['speedup']:.1f}x",
                      f"{r['lookups'] / 1e6:.1f}", f"{r['far_terms'] / 1e6:.2f}",
                      f"{r['nodes_skipped_empty'] / 1e6:.2f}", f"{r['rmse']:.4f}",
                      f"{r['rmse_excess']:+.4f}", f"{r['ssim']:.3f}", tgt])
    header = ['configuration', 'runs', 'AO ms', 'speed-up vs full sum', 'voxel lookups (M)',
              'far-field terms (M)', 'nodes skipped empty (M)', 'RMSE', 'RMSE - full', 'SSIM',
              'target (>= 10x, RMSE <= full + 0.005)']
    return [f"{args.size}x{args.size} ({full['pixels']} foreground pixels), resolution "
            f"{args.resolution} (grid {m['grid']}), R = {full['radius_voxels']:.1f} voxels. "
            f"Reference: {_name(args.ref)} (mean SE {m['ref_mean_se']:.4f}).", '',
            *table(header, cells)]


def _doubling_target(rows, cfg, d, full_rmse):
    if cfg != 'far field kappa 2':
        return '-'
    worst = max(s for _, s in d['steps'])
    excess = max(r['rmse'] - full_rmse[r['r_vox']] for r in rows if r['config'] == cfg)
    return (f"every step: {verdict(worst <= 1.5)} (worst {worst:.2f}x); mean: "
            f"{verdict(d['geomean'] <= 1.5)} ({d['geomean']:.2f}x); RMSE within 0.005 of the "
            f"full sum at every radius: {verdict(excess <= 0.005)} (worst {excess:+.4f})")


def item2_section(res, args):
    rows = res['item2']
    full_rmse = {r['r_vox']: r['rmse'] for r in rows if r['config'] == 'full sum'}
    prev, cells = {}, []
    for r in rows:
        p = prev.get(r['config'])
        prev[r['config']] = r['ao_ms']
        cells.append([f"{r['r_vox']:g}", f"{r['ref_spp']} / {r['ref_mean_se']:.4f}",
                      r['config'], r['runs'], f"{r['ao_ms']:.1f}",
                      f"{r['ao_ms'] / p:.2f}x" if p else '-', f"{r['lookups'] / 1e6:.2f}",
                      f"{r['rmse']:.4f}", f"{r['rmse'] - full_rmse[r['r_vox']]:+.4f}"])
    header = ['r (voxels)', 'reference spp / mean SE', 'configuration', 'runs', 'AO ms',
              'x previous radius', 'lookups (M)', 'RMSE', 'RMSE - full sum']
    steps = [[cfg, ', '.join(f'{s:.2f}x' for _, s in d['steps']), f"{d['geomean']:.2f}x",
              _doubling_target(rows, cfg, d, full_rmse)]
             for cfg, d in res['item2_doubling'].items()]
    return [f"Resolution {args.resolution}, default camera at {args.radius_size}x"
            f"{args.radius_size} ({rows[0]['pixels']} foreground pixels); references "
            f"progressive until the mean SE <= {args.radius_se}.", '',
            '![cost against radius](images/skip_radius.png)', '', *table(header, cells), '',
            *table(['configuration', 'time per doubling, each step',
                    'geometric mean over the sweep',
                    'target (far field <= 1.5x per doubling)'], steps)]


def item3_section(res, args):
    cells = []
    for r in res['item3']:
        tgt = '-'
        if r['config'] == 'skipping, exact':
            ok = r['speedup'] >= 10 and r['max_diff'] <= 1e-6 and r['same_mask']
            tgt = f"{verdict(ok)} ({r['speedup']:.1f}x, {r['max_diff']:.1e})"
        tgt += '' if r['same_mask'] else ' (masks differ)'
        cells.append([f"{r['k']:g}", 'x'.join(map(str, r['grid'])),
                      f"{100 * r['occupancy']:.3f}%", f"{100 * r['surface_fraction']:.3f}%",
                      f"{100 * r['bricks_empty_fraction']:.1f}%", r['config'], r['runs'],
                      f"{r['ao_ms']:.1f}", f"{r['speedup']:.1f}x", f"{r['max_diff']:.1e}", tgt])
    header = ['k', 'grid', 'occupied', 'surface elements', 'empty 4^3 bricks', 'configuration',
              'runs', 'AO ms', 'speed-up', 'max abs diff vs full sum',
              'target (exact: >= 10x, diff <= 1e-6)']
    return [f"Resolution {args.occupancy_res} along the cube; camera "
            f"{args.occupancy_size}x{args.occupancy_size}.", '',
            '![cost against occupancy](images/skip_occupancy.png)', '', *table(header, cells)]


def item4_section(res, args):
    rows = res['item4']
    cells = [[r['kernel'], r['runs'], f"{r['ms']:.0f}", f"{r['lookups'] / 1e6:.1f}",
              f"{r['rate'] / 1e6:.0f}", f"{r['ratio_to_bare']:.2f}",
              verdict(r['ratio_to_bare'] >= 0.5) + f" ({r['ratio_to_bare']:.2f})"
              if r is rows[0] else '-'] for r in rows]
    return [f"Resolution {args.resolution}, every {args.lookup_stride}th foreground pixel "
            f"({rows[-1]['receivers']} receivers). Element storage: {res['meta']['storage']}.",
            '', *table(['kernel', 'runs', 'kernel ms', 'voxel lookups (M)', 'Mlookups/s',
                        'ratio to bare', 'target (>= 0.5)'], cells)]


def item5_section(res, args):
    r5 = res['item5']
    tracers = [['project (reference_ao)', r['spp'], f"{r['time_ms']:.0f}", f"{r['rmse']:.4f}",
                f"{r['ssim']:.3f}", f"{r['rays_per_s'] / 1e6:.2f}"] for r in r5['raytrace']]
    tracers += [[f"Embree, halved (1-core wall {r['wall_ms_1core']:.0f} ms)", r['spp'],
                 f"{r['time_ms']:.0f}", f"{r['rmse']:.4f}", f"{r['ssim']:.3f}",
                 f"{r['rays_per_s_1core'] / 1e6:.2f} (1 core)"] for r in r5['embree']]
    cells = []
    for c in r5['candidates']:
        best = c['config'] == r5['best']
        cells.append([c['config'] + (' (best)' if best else ''), f"{c['time_ms']:.0f}",
                      f"{c['rmse']:.4f}",
                      f"{c['rt_ms']:.0f}" + (' extrap.' if c['rt_extrapolated'] else ''),
                      f"{c['vs_rt']:.2f}x",
                      f"{c['embree_ms']:.0f}" + (' extrap.' if c['embree_extrapolated'] else ''),
                      f"{c['vs_embree']:.2f}x",
                      f"RT: {verdict(c['vs_rt'] >= 10)}, Embree: {verdict(c['vs_embree'] >= 3)}"
                      if best else '-'])
    return [*table(['ray tracer', 'spp', 'time ms', 'RMSE', 'SSIM', 'Mrays/s'], tracers), '',
            'Ray-traced time at the voxel RMSE: log-log interpolation along each curve '
            '(`voxao_cl.analysis.equal_error_time`; "extrap." = outside the measured spp '
            'range).', '',
            *table(['voxel configuration', 'time ms', 'RMSE', 'project RT ms at that RMSE',
                    'ratio', 'Embree ms (halved) at that RMSE', 'ratio',
                    'targets (>= 10x RT, >= 3x Embree)'], cells)]


def reuse_section(res, args):
    u = res['item6']['reuse']
    return [f"Resolution {args.resolution}, {args.size}x{args.size}, median of {u['frames']} "
            'orbit views.', '',
            *table(['first frame ms', 'of which set-up ms (BVH / voxelize / normals / pyramid)',
                    'first render ms', 'next frame ms (AO kernel ms)', 'first / next'],
                   [[f"{u['first_frame_ms']:.0f}",
                     f"{u['setup_ms']:.0f} ({u['bvh_ms']:.0f} / {u['voxelize_ms']:.0f} / "
                     f"{u['normals_ms']:.0f} / {u['pyramid_ms'] or 0:.0f})",
                     f"{u['first_render_ms']:.0f}",
                     f"{u['next_frame_ms']:.0f} ({u['next_ao_ms']:.0f})", f"{u['ratio']:.1f}x"]])]


def field_section(res, args):
    f = res['item6']['field']
    fg, vl = f['full grid'], f['view-limited']
    cells = []
    for label, r in f.items():
        d0 = f"{r['max_diff_ff0']:.1e}" + ('' if r['same_mask_ff0'] else ' (masks differ)') \
            if 'max_diff_ff0' in r else '-'
        d2 = f"{r['max_diff_ff2']:.1e}" if 'max_diff_ff2' in r else '-'
        cells.append([label, 'x'.join(map(str, r['grid'])), f"{r['voxels']:,}",
                      f"{r['occupied']:,}", f"{r['setup_ms']:.0f}", f"{r['voxelize_ms']:.0f}",
                      f"{r['ao_ms_ff0']:.0f} / {r['ao_ms_ff2']:.0f}", d0, d2])
    saved = 1 - vl['voxels'] / fg['voxels']
    return [f"`field_scene(count={args.field_count})` (a floor with {args.field_count ** 2} "
            f"objects) seen by `field_camera` at {args.field_size}x{args.field_size}, resolution "
            f"{args.field_res}, R = {args.field_radius}.", '',
            *table(['grid', 'dims', 'voxels', 'occupied', 'set-up ms', 'voxelize ms',
                    'AO ms exact / far 2', 'max abs diff vs full, exact',
                    'max abs diff vs full, far field 2'], cells), '',
            f"Saved: {fg['voxels'] - vl['voxels']:,} voxels ({100 * saved:.1f}% of the full "
            f"grid), {fg['setup_ms'] - vl['setup_ms']:.0f} ms of set-up "
            f"({100 * (1 - vl['setup_ms'] / fg['setup_ms']):.0f}%). Exact output: "
            f"{verdict(vl['max_diff_ff0'] <= 1e-6 and vl['same_mask_ff0'])} (max abs diff "
            f"{vl['max_diff_ff0']:.1e})."]


SECTIONS = {'run': run_section, 'item1': item1_section, 'item2': item2_section,
            'item3': item3_section, 'item4': item4_section, 'item5': item5_section,
            'reuse': reuse_section, 'field': field_section}


# -- figures -----------------------------------------------------------------------------------
def _log_ticks(ax, values, spec):
    ax.grid(True, which='both', alpha=0.3)
    ax.set_xticks(values)
    ax.set_xticks([], minor=True)
    ax.set_xticklabels([format(v, spec) for v in values])


def plot_radius(rows, path):
    fig, (a1, a2) = subplots(1, 2, panel=(5.0, 4.0))
    for label, c in COLORS.items():
        rs = sorted((r for r in rows if r['config'] == label), key=lambda r: r['r_vox'])
        x = [r['r_vox'] for r in rs]
        a1.loglog(x, [r['ao_ms'] for r in rs], 'o-', color=c, label=label)
        a2.semilogx(x, [r['rmse'] for r in rs], 'o-', color=c, label=label)
    x = np.array(sorted({r['r_vox'] for r in rows}), float)
    for config, per_doubling, style in (('far field kappa 2', 1.5, dict(ls=':')),
                                        ('full sum', 8.0, dict(ls='--', lw=0.8))):
        t0 = min(r['ao_ms'] for r in rows if r['config'] == config and r['r_vox'] == x[0])
        a1.loglog(x, t0 * per_doubling ** np.log2(x / x[0]), color='k',
                  label=f'{per_doubling:g}x per doubling', **style)
    a1.set(xlabel='AO radius (voxels)', ylabel='AO kernel time (ms)',
           title='cost against radius (bunny)')
    a1.legend(fontsize=8)
    a2.set(xlabel='AO radius (voxels)', ylabel='RMSE vs per-radius reference',
           title='error against radius')
    for a in (a1, a2):
        _log_ticks(a, x, 'g')
    save_figure(fig, path, dpi=110)


def plot_occupancy(rows, path):
    fig, (a1, a2) = subplots(1, 2, panel=(5.0, 4.0))
    for label, c in COLORS.items():
        rs = sorted((r for r in rows if r['config'] == label), key=lambda r: r['occupancy'])
        x = [100 * r['occupancy'] for r in rs]
        a1.loglog(x, [r['ao_ms'] for r in rs], 'o-', color=c, label=label)
        if label != 'full sum':
            a2.semilogx(x, [r['speedup'] for r in rs], 'o-', color=c, label=label)
    a2.axhline(10, color='k', ls=':', label='target 10x')
    a1.set(xlabel='occupied voxels (% of grid)', ylabel='AO kernel time (ms)',
           title='cost against occupancy (skipping on / off)')
    a2.set(xlabel='occupied voxels (% of grid)', ylabel='speed-up over the full sum')
    a2.set_yscale('log')
    for a in (a1, a2):
        a.legend(fontsize=8)
        _log_ticks(a, sorted({100 * r['occupancy'] for r in rows}), '.2g')
    save_figure(fig, path, dpi=110)


def write_report(res, args, template):
    """Figures into args.images, and the doc ``template`` (text with the generated blocks)
    with its blocks filled, to args.out."""
    pyplot()  # fails here, before anything is written, without matplotlib
    plot_radius(res['item2'], os.path.join(args.images, 'skip_radius.png'))
    plot_occupancy(res['item3'], os.path.join(args.images, 'skip_occupancy.png'))
    sections = {name: make(res, args) for name, make in SECTIONS.items()}
    return write_text(args.out, fill_sections(template, sections))
