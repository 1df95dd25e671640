"""Issue 17, defects 1-3: empty views, what an output path holds, checks before any work.

Each test ran against the code before the fix and failed there (KeyError, a replaced device
node or symlink, a split hard link, 0644 instead of 0600, a clobbered read-only file, a run
that started work before refusing an output)."""
import json
import os
import stat

import numpy as np
import pytest

from voxao_cl.cli import main

SMALL = ['--size', '48x40', '--resolution', '24']
AWAY = ['--eye', '0,0,5', '--target', '0,0,10']  # the demo scene is behind the camera


def _err(capsys):
    return capsys.readouterr().err.strip().splitlines()


def _no_temporaries(*folders):
    for folder in folders:
        left = [n for n in os.listdir(folder) if n.startswith('.voxao-')]
        assert not left, left


# -- defect 1: a view that sees nothing ------------------------------------------------------
@pytest.mark.parametrize('extra', [[], ['--no-skip']])
def test_empty_view_is_all_background_with_a_warning(tmp_path, capsys, extra):
    out, npy, js = tmp_path / 'e.png', tmp_path / 'e.npy', tmp_path / 'e.json'
    assert main(['render', *SMALL, *AWAY, *extra, '--out', str(out), '--npy', str(npy),
                 '--json', str(js)]) == 0
    import imageio.v3 as iio
    assert np.isnan(np.load(npy)).all()
    assert (iio.imread(out) == 255).all()
    stats = json.loads(js.read_text())
    assert stats['pixels_shaded'] == 0 and stats['voxel_lookups'] == 0
    assert stats['pixels_skipped_background'] == 48 * 40
    err = _err(capsys)
    assert len(err) == 1 and err[0].startswith('voxao: warning:') and 'sees' in err[0]


def test_orbit_whose_first_view_is_empty(tmp_path, capsys):
    gif, js = tmp_path / 'o.gif', tmp_path / 'o.json'
    assert main(['render', *SMALL, *AWAY, '--orbit', '4', '--anim', str(gif), '--out',
                 str(tmp_path / 'o.png'), '--json', str(js)]) == 0
    import imageio.v3 as iio
    frames = iio.imread(gif, index=None)  # (Pillow merges identical consecutive frames)
    assert (frames[0] == 255).all() and (frames < 255).any()
    orbit = json.loads(js.read_text())['orbit']
    assert orbit['frames'] == 4 and 1 <= orbit['empty_views'] < 4
    assert any('warning' in line and 'views' in line for line in _err(capsys))


def test_empty_view_api_and_view_limited(runtime):
    import voxao_cl as vx
    from voxao_cl.camera import Camera
    from voxao_cl.shapes import demo_scene
    cam = Camera((0, 0, 5), (0, 0, 10), width=16, height=12)
    scene = vx.Scene(demo_scene(), resolution=16, device=runtime, view=cam)
    res = scene.render(cam)
    assert np.isnan(res.visibility).all() and res.stats['pixels_shaded'] == 0
    assert res.stats['nodes_skipped_empty'] == 0 and 'warning' in res.stats


# -- defect 2: what sits at the output path --------------------------------------------------
@pytest.mark.skipif(os.geteuid() != 0, reason='mknod needs root')
def test_device_node_is_written_through_not_replaced(tmp_path):
    node = tmp_path / 'null'
    os.mknod(node, stat.S_IFCHR | 0o666, os.makedev(1, 3))  # a clone of /dev/null
    assert main(['render', *SMALL, '--out', str(node)]) == 0
    assert stat.S_ISCHR(os.lstat(node).st_mode) and os.lstat(node).st_rdev == os.makedev(1, 3)
    _no_temporaries(tmp_path)


def test_symlink_target_is_replaced_and_the_link_stays(tmp_path):
    (tmp_path / 'real').mkdir()
    target = tmp_path / 'real' / 'ao.npy'
    target.write_bytes(b'old')
    link = tmp_path / 'link.npy'
    link.symlink_to(target)
    assert main(['render', *SMALL, '--no-png', '--npy', str(link)]) == 0
    assert link.is_symlink() and np.load(target).shape == (40, 48)
    _no_temporaries(tmp_path, tmp_path / 'real')


def test_hard_links_stay_linked_and_modes_are_kept(tmp_path):
    a, b, private = tmp_path / 'a.npy', tmp_path / 'b.npy', tmp_path / 'p.png'
    a.write_bytes(b'old')
    os.link(a, b)
    private.write_bytes(b'old')
    os.chmod(private, 0o600)
    assert main(['render', *SMALL, '--npy', str(a), '--out', str(private)]) == 0
    assert os.stat(a).st_ino == os.stat(b).st_ino and np.load(b).shape == (40, 48)
    assert stat.S_IMODE(os.stat(private).st_mode) == 0o600
    assert private.read_bytes()[:4] == b'\x89PNG'


def test_read_only_target_is_refused_before_any_work(tmp_path, capsys, monkeypatch):
    _forbid_work(monkeypatch)
    keep = tmp_path / 'keep.png'
    keep.write_bytes(b'precious')
    os.chmod(keep, 0o444)
    assert main(['render', *SMALL, '--out', str(keep)]) == 2
    assert keep.read_bytes() == b'precious'
    assert 'read-only' in _err(capsys)[-1]


@pytest.mark.parametrize('skip', [['--no-png'], ['--out', '-']])
def test_render_can_skip_the_png(tmp_path, monkeypatch, skip):
    monkeypatch.chdir(tmp_path)
    assert main(['render', *SMALL, *skip, '--npy', 'only.npy']) == 0
    assert sorted(os.listdir(tmp_path)) == ['only.npy']


# -- defect 3: every output and option checked before any work -------------------------------
def _forbid_work(monkeypatch):
    """Make loading a mesh or building a scene fail loudly: a refusal must come first."""
    def no_work(*args, **kwargs):
        raise AssertionError('work started before the outputs were checked')
    monkeypatch.setattr('voxao_cl.shapes.demo_scene', no_work)
    monkeypatch.setattr('voxao_cl.reference.reference_ao', no_work)
    monkeypatch.setattr('voxao_cl.mesh.load_mesh', no_work)


@pytest.mark.parametrize('args,message', [
    (['render', '--out', '{d}/missing/x.png'], 'does not exist'),
    (['render', '--json', '{d}/missing/x.json'], 'does not exist'),
    (['render', '--orbit', '2', '--anim', '{d}/missing/x.gif'], 'does not exist'),
    (['render', '--out', '{d}'], 'folder'),
    (['reference', '--samples', '4', '--npy', '{d}/missing/r.npy'], 'does not exist'),
    (['voxelize', 'x.obj', '--out', '{d}/missing/g.binvox'], 'does not exist'),
    (['render', '--orbit', '2', '--fps', '0'], 'positive'),
    (['render', '--orbit', '2', '--fps', '-3'], 'positive'),
    (['render', '--orbit', '2', '--fps', 'nan'], 'positive'),
    (['render', '--out', '{d}/x.png', '--npy', '{d}/x.png'], 'same file'),
    (['render', '--out', '{d}/x.png', '--json', '{d}/x.png'], 'same file'),
    (['render', '--out', '{d}/x.png', '--composite', '{d}/x.png'], 'same file'),
    (['render', '--out', '{d}/x.gif', '--orbit', '2', '--anim', '{d}/x.gif'], 'same file'),
    (['render', '--out', '{d}/x.png', '--npy', '{d}/sub/../x.png'], 'same file'),
    (['reference', '--samples', '4', '--npy', '{d}/r.npy', '--se-npy', '{d}/r.npy'],
     'same file'),
])
def test_outputs_and_options_are_checked_before_any_work(tmp_path, capsys, monkeypatch, args,
                                                         message):
    _forbid_work(monkeypatch)
    (tmp_path / 'sub').mkdir()
    argv = [a.replace('{d}', str(tmp_path)) for a in args]
    assert main(argv + ['--size', '8x8'] * (argv[0] != 'voxelize')) == 2
    err = _err(capsys)
    assert err[-1].startswith('voxao: error:') and message in err[-1], err
    assert sorted(os.listdir(tmp_path)) == ['sub']


def test_same_file_through_a_link_is_refused(tmp_path, capsys, monkeypatch):
    _forbid_work(monkeypatch)
    (tmp_path / 'a.png').write_bytes(b'old')
    os.link(tmp_path / 'a.png', tmp_path / 'b.npy')
    (tmp_path / 's.json').symlink_to(tmp_path / 'a.png')
    for extra in (['--npy', str(tmp_path / 'b.npy')], ['--json', str(tmp_path / 's.json')]):
        assert main(['render', *SMALL, '--out', str(tmp_path / 'a.png'), *extra]) == 2
        assert 'same file' in _err(capsys)[-1]
    assert (tmp_path / 'a.png').read_bytes() == b'old'


def test_a_late_failure_leaves_the_old_set(tmp_path, capsys, monkeypatch):
    """The JSON (written last) fails with ENOSPC: the PNG and NPY already written as
    temporaries must not replace the old ones."""
    names = ('o.png', 'o.npy', 'o.json', 'c.png')
    for name in names:
        (tmp_path / name).write_bytes(b'old ' + name.encode())

    def disk_full(value):
        raise OSError(28, 'No space left on device')
    monkeypatch.setattr('voxao_cl.files.jsonable', disk_full)  # the last output written
    assert main(['render', *SMALL, '--out', str(tmp_path / 'o.png'), '--npy',
                 str(tmp_path / 'o.npy'), '--json', str(tmp_path / 'o.json'), '--composite',
                 str(tmp_path / 'c.png')]) == 2
    assert 'No space left' in _err(capsys)[-1]
    for name in names:
        assert (tmp_path / name).read_bytes() == b'old ' + name.encode()
    _no_temporaries(tmp_path)


def test_atomic_path_api_keeps_an_existing_file_on_failure(tmp_path):
    from voxao_cl.files import atomic_path
    path = tmp_path / 'x.bin'
    path.write_bytes(b'old')
    with pytest.raises(RuntimeError):
        with atomic_path(path) as tmp:
            open(tmp, 'wb').write(b'half')
            raise RuntimeError('boom')
    assert path.read_bytes() == b'old'
    _no_temporaries(tmp_path)
    with atomic_path(path) as tmp:
        open(tmp, 'wb').write(b'new')
    assert path.read_bytes() == b'new'
