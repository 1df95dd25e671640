"""Analysis of bench rows: means over views and meshes, the Pareto front of time against
error, the ray-traced time at equal error, and the summary ``voxao bench`` reports.

Rows are the dicts of :func:`voxao_cl.sweep.run_sweep` (time_ms in milliseconds, errors
against the converged reference); every function here is pure numpy, no device.
"""
from __future__ import annotations

import math

import numpy as np

from .sweep import VOXEL_METHODS


def aggregate(rows, error='rmse', key=('method', 'config')) -> list:
    """Mean over the rows sharing ``key`` (e.g. over views and meshes) of time, error and
    the other numbers; one dict per key, in first-seen order."""
    groups = {}
    for r in rows:
        if r['method'] == 'objectspace' or error not in r:
            continue
        groups.setdefault(tuple(r.get(k) for k in key), []).append(r)
    out = []
    for k, rs in groups.items():
        a = dict(zip(key, k))
        a.setdefault('method', rs[0]['method'])
        a.setdefault('config', rs[0]['config'])
        a['resolution'] = rs[0].get('resolution')
        a['params'] = rs[0].get('params')
        a['n'] = len(rs)
        for f in ('time_ms', error, 'rmse', 'bias', 'ssim', 'mlookups_per_s', 'frame_ms',
                  'host_ms', 'mem_bytes_est', 'rmse_corrected', 'noise_floor', 'gbuffer_ms',
                  'unproject_ms', 'ao_ms'):
            vals = [r[f] for r in rs if isinstance(r.get(f), (int, float))
                    and np.isfinite(r[f])]
            a[f] = float(np.mean(vals)) if vals else float('nan')
        a['error'] = a[error]
        out.append(a)
    return out


def pareto_front(points) -> list:
    """The points (dicts with time_ms and error) no other point beats on both, by time."""
    pts = sorted((p for p in points if np.isfinite(p['time_ms']) and np.isfinite(p['error'])),
                 key=lambda p: (p['time_ms'], p['error']))
    front, best = [], float('inf')
    for p in pts:
        if p['error'] < best:
            front.append(p)
            best = p['error']
    return front


def _spp(p):
    try:
        return int(str(p.get('params') or p['config'].split()[0]))
    except (ValueError, KeyError):
        return 0


def equal_error_time(curve, error):
    """Time the ray-traced curve (dicts with time_ms, error) needs for ``error``: log-log
    interpolation between its neighbouring points; outside its range, extrapolated along the
    end segment. Returns (time_ms, extrapolated)."""
    pts = sorted((p for p in curve if p['time_ms'] > 0 and p['error'] > 0), key=_spp)
    if len(pts) < 2 or not (error > 0):
        return float('nan'), True
    le = np.log([p['error'] for p in pts])
    lt = np.log([p['time_ms'] for p in pts])
    target = math.log(error)
    for i in range(len(pts) - 1):
        lo, hi = sorted((le[i], le[i + 1]))
        if lo <= target <= hi and le[i] != le[i + 1]:
            w = (target - le[i]) / (le[i + 1] - le[i])
            return float(math.exp(lt[i] + w * (lt[i + 1] - lt[i]))), False
    i = 0 if target > le[0] else len(pts) - 2
    if le[i] == le[i + 1]:
        return float('nan'), True
    slope = (lt[i + 1] - lt[i]) / (le[i + 1] - le[i])
    j = i if target > le[0] else i + 1
    return float(math.exp(lt[j] + slope * (target - le[j]))), True


def summarize(rows, error='rmse', radius=None) -> dict:
    """Pareto front, best default and its ratio to ray tracing at equal error, per mesh and
    over all meshes (at ``radius``, default the most common radius fraction)."""
    if radius is None:
        fracs = [r['radius_frac'] for r in rows]
        radius = max(set(fracs), key=fracs.count) if fracs else None
    sel = [r for r in rows if r['radius_frac'] == radius]
    out = {'radius_frac': radius, 'error': error, 'meshes': {}}
    groups = {'all': sel}
    for m in dict.fromkeys(r['mesh'] for r in sel):
        groups[m] = [r for r in sel if r['mesh'] == m]
    for label, rs in groups.items():
        agg = aggregate(rs, error)
        front = pareto_front(agg)
        curve = [a for a in agg if a['method'] == 'raytrace']
        for a in agg:
            t, extra = equal_error_time(curve, a['error']) if curve else (float('nan'), True)
            a['raytrace_equal_ms'] = t
            a['raytrace_extrapolated'] = extra
            a['speedup_vs_raytrace'] = t / a['time_ms'] if a['time_ms'] > 0 else float('nan')
        candidates = [a for a in front if a['method'] in VOXEL_METHODS]
        best = max(candidates, key=lambda a: (a['speedup_vs_raytrace']
                                              if np.isfinite(a['speedup_vs_raytrace'])
                                              else -1)) if candidates else None
        os_rows = [r for r in rows if r['method'] == 'objectspace' and r['radius_frac'] == radius
                   and (label == 'all' or r['mesh'] == label)]
        info = {'aggregate': agg, 'front': [(a['method'], a['config']) for a in front],
                'best': best and {k: best[k] for k in ('method', 'config', 'time_ms', 'error',
                                                       'raytrace_equal_ms', 'raytrace_extrapolated',
                                                       'speedup_vs_raytrace')},
                'objectspace': [{k: r[k] for k in ('mesh', 'config', 'points', 'ao_ms',
                                                   'visible_ao_ms', 'visible_pixels',
                                                   'cost_ratio', 'point_ratio')}
                                for r in os_rows]}
        if label == 'all':
            out.update(info)
        else:
            out['meshes'][label] = info
    return out
