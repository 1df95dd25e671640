"""Fixture writers for the bad-input tests: damaged, extreme and misused files, and the CLI
calls that must refuse them with one clear line."""
import os

import numpy as np
import trimesh


SMALL = ['--size', '16x16', '--resolution', '8']


def bad_input_cli_cases(folder):
    """(label, argv, expected message part) for bad input at the CLI, reading the files
    :func:`write_bad_input_files` writes into ``folder`` (nothing is written here)."""
    p = lambda name: os.path.join(folder, name)  # noqa: E731
    return _argument_cases(p) + _extreme_cases(p) + _compare_cases(p)


def _argument_cases(p):
    """Missing, unreadable and unsupported meshes; impossible cameras, sizes and radii."""
    out, small = ['--out', p('out.png')], SMALL
    return [
        ('missing mesh', ['render', p('missing.obj'), *out], 'not found'),
        ('unreadable mesh', ['render', p('garbage.ply'), *small, *out], 'cannot read'),
        ('folder as mesh', ['render', p('folder.obj'), *out], 'folder'),
        ('unsupported format', ['render', p('mesh.xyz'), *out], 'unsupported'),
        ('empty mesh', ['render', p('empty.obj'), *out], 'empty|no triangles|not a triangle'),
        ('NaN vertices', ['render', p('nan.obj'), *out], 'NaN or infinite'),
        ('inf vertices', ['render', p('inf.obj'), *out], 'NaN or infinite'),
        ('eye = target', ['render', p('tri.obj'), '--eye', '0,0,1', '--target', '0,0,1',
                          *out], 'coincide'),
        ('up parallel to view', ['render', p('tri.obj'), '--eye', '0,3,0', '--target',
                                 '0,0,0', *out], 'parallel'),
        ('size 0', ['render', p('tri.obj'), '--size', '0x16', *out], 'size'),
        ('absurd size', ['render', p('tri.obj'), '--size', '16000x16000', '--resolution',
                         '8', *out], 'memory|allocates|too large'),
        ('resolution 0', ['render', p('tri.obj'), '--resolution', '0', *out], 'positive'),
        ('absurd resolution', ['render', p('tri.obj'), '--resolution', '100000', *out],
         'out of range'),
        ('radius 0', ['render', p('tri.obj'), '--radius', '0', *out], 'positive'),
        ('radius NaN', ['render', p('tri.obj'), '--radius', 'nan', *out], 'positive'),
        ('negative radius', ['render', p('tri.obj'), '--radius=-2', *out], 'positive'),
        ('voxelize resolution 0', ['voxelize', p('tri.obj'), '--resolution', '0', '--out',
                                   p('v.binvox')], 'positive'),
        ('reference samples 0', ['reference', p('tri.obj'), '--samples', '0', '--npy',
                                 p('r.npy')], 'positive'),
        ('output folder missing', ['render', p('tri.obj'), *small, '--out',
                                   p('nowhere/x.png')], 'does not exist'),
    ]


def _extreme_cases(p):
    """Damaged files, extreme numbers and output formats."""
    out, small = ['--out', p('out.png')], SMALL
    return [
        # non-UTF-8 and damaged files
        ('truncated binary STL', ['render', p('cut.stl'), *small, *out], 'truncated binary STL'),
        # extreme numbers
        ('mesh scaled 1e15', ['render', p('huge.obj'), *small, *out], 'rescale'),
        ('mesh scaled 1e-15', ['render', p('tiny.obj'), *small, *out], 'rescale'),
        ('tiny mesh far from the origin', ['render', p('tiny_far.obj'), *small, *out],
         'default view cannot be placed'),
        ('eye 1e300', ['render', p('tri.obj'), *small, '--eye', '1e300,1e300,1e300', *out],
         'too far'),
        ('voxelize margin 1e300', ['voxelize', p('tri.obj'), '--resolution', '8', '--margin',
                                   '1e300', '--out', p('v.binvox')], 'smaller --margin'),
        ('far field 1e300', ['render', p('tri.obj'), *small, '--far-field', '1e300', *out],
         'at most'),
        ('voxelize to .xyz', ['voxelize', p('tri.obj'), '--resolution', '8', '--out',
                              p('v.xyz')], r'\.binvox'),
        # output formats
        ('unknown image extension', ['render', p('tri.obj'), *small, '--out', p('o.xyz')],
         'unknown image extension'),
        ('16-bit JPEG', ['render', p('tri.obj'), *small, '--png-bits', '16', '--out',
                         p('o.jpg')], '16-bit'),
    ]


def _compare_cases(p):
    """``voxao compare`` on images it must refuse."""
    return [
        ('compare no shared foreground', ['compare', p('left.npy'), p('right.npy')],
         'share no foreground'),
        ('compare 8-bit image', ['compare', p('u8.npy'), p('right.npy')], '8-bit'),
        ('compare background 0', ['compare', p('bg0.npy'), p('right.npy')],
         'no NaN background'),
        ('compare negative se', ['compare', p('right.npy'), p('right.npy'), '--ref-se',
                                 p('negse.npy')], 'negative'),
        ('compare complex image', ['compare', p('complex.npy'), p('right.npy')],
         'real-valued'),
        ('compare damaged .npy', ['compare', p('huge.npy'), p('right.npy')],
         'not a readable .npy'),
    ]


def write_bad_input_files(folder):
    """Write the damaged, extreme and misused files of :func:`bad_input_cli_cases` (and a
    clean triangle, tri.obj) into ``folder``."""
    p = lambda name: os.path.join(folder, name)  # noqa: E731
    with open(p('garbage.ply'), 'wb') as fh:
        fh.write(b'ply\nformat binary_little_endian 1.0\nelement vertex 99\n\x00\x01')
    with open(p('empty.obj'), 'w') as fh:
        fh.write('# no faces\nv 0 0 0\n')
    with open(p('nan.obj'), 'w') as fh:
        fh.write('v 0 0 0\nv 1 nan 0\nv 0 1 0\nf 1 2 3\n')
    with open(p('inf.obj'), 'w') as fh:
        fh.write('v 0 0 0\nv 1 inf 0\nv 0 1 0\nf 1 2 3\n')
    with open(p('mesh.xyz'), 'w') as fh:
        fh.write('1 2 3\n')
    with open(p('tri.obj'), 'w') as fh:
        fh.write('v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n')
    os.makedirs(p('folder.obj'), exist_ok=True)
    box = trimesh.creation.box()
    box.export(p('box.stl'))
    with open(p('box.stl'), 'rb') as fh:
        data = fh.read()
    with open(p('cut.stl'), 'wb') as fh:
        fh.write(data[:len(data) // 2])
    with open(p('latin1.obj'), 'wb') as fh:
        fh.write(b'# caf\xe9 cr\xe8me (Latin-1)\nv 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n')
    for name, scale in (('huge.obj', 1e15), ('tiny.obj', 1e-15)):
        with open(p(name), 'w') as fh:
            fh.write(f'v 0 0 0\nv {scale} 0 0\nv 0 {scale} 0\nf 1 2 3\n')
    with open(p('tiny_far.obj'), 'w') as fh:
        fh.write('v 1e5 0 0\nv 100000.00000001 0 0\nv 1e5 1e-8 0\nf 1 2 3\n')
    left = np.full((16, 16), np.nan, np.float32)
    left[:4] = 0.5
    right = np.full((16, 16), np.nan, np.float32)
    right[8:] = np.linspace(0.1, 0.9, 128).reshape(8, 16)
    for name, arr in (('left', left), ('right', right), ('u8', np.nan_to_num(right * 255)
                                                         .astype(np.uint8)),
                      ('bg0', np.nan_to_num(right)), ('negse', -0.01 * np.nan_to_num(right)),
                      ('complex', right.astype(np.complex64))):
        np.save(p(f'{name}.npy'), arr)
    with open(p('huge.npy'), 'wb') as fh:  # a header announcing 8 TB over 64 bytes of data
        np.lib.format.write_array_header_1_0(fh, {'descr': '<f8', 'fortran_order': False,
                                                  'shape': (10 ** 6, 10 ** 6)})
        fh.write(b'\0' * 64)
