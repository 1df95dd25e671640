"""Writing baked AO with its mesh: PLY, GLB (glTF 2.0 binary) and OBJ + MTL + PNG.

* PLY (binary little endian): vertex ``double x, y, z``, ``float ao`` (the visibility as
  computed), ``uchar red, green, blue, alpha`` (grey = round(255 V), alpha 255); faces as
  ``uchar`` counts and ``int`` indices. A texture, if any, goes to its own PNG only.
* GLB: positions, indices, ``COLOR_0`` (normalised unsigned byte RGBA, as in the PLY) and,
  with a texture, ``TEXCOORD_0`` and a material whose ``occlusionTexture`` is the AO map
  (an embedded 8-bit grey PNG; glTF reads occlusion from the red channel).
* OBJ: ``v x y z r g b`` vertex colours (the common extension) and, with a texture, ``vt``
  coordinates, an MTL file (``map_Ka`` and ``map_Kd`` name the AO PNG, so viewers without an
  ambient slot still show it) and the PNG.

Every file of one export is written beside its destination first and renamed over it only
when all of them have been written (:func:`voxao_cl.files.atomic_path`): a failure leaves
existing files untouched.
"""
from __future__ import annotations

import contextlib
import io
import json
import os
import struct

import numpy as np

from .errors import VoxaoError
from .files import atomic_path
from .images import to_gray
from .mesh import as_mesh

FORMATS = ('.ply', '.glb', '.obj')


def vertex_colors(visibility) -> np.ndarray:
    """(V, 4) uint8 RGBA: grey round(255 V), alpha 255 (NaN shows white)."""
    grey = to_gray(np.asarray(visibility, np.float64).reshape(1, -1))[0]
    return np.column_stack([grey, grey, grey, np.full_like(grey, 255)])


def png_bytes(texture) -> bytes:
    """An (H, W) visibility map as 8-bit grey PNG bytes (NaN texels white)."""
    import imageio.v3 as iio
    return iio.imwrite('<bytes>', to_gray(texture), extension='.png')


def default_texture_path(out_path) -> str:
    """``OUT_ao.png`` beside ``OUT.ext``."""
    return os.path.splitext(os.fspath(out_path))[0] + '_ao.png'


def export(path, mesh, visibility, uv=None, texture=None, texture_path=None) -> list:
    """Write ``mesh`` with its vertex visibility (V,) (and an AO ``texture`` (S, S) with the
    per-vertex ``uv`` (V, 2)) in the format the extension of ``path`` names. Returns the
    paths written. ``texture_path``: where the PNG goes (OBJ and PLY; default
    :func:`default_texture_path`; GLB embeds it and writes the PNG only when named)."""
    path = os.fspath(path)
    ext = os.path.splitext(path)[1].lower()
    mesh = as_mesh(mesh)
    vis = np.asarray(visibility, np.float32).reshape(-1)
    if ext not in FORMATS:
        raise VoxaoError(f'cannot write {ext or "files without an extension"}: name the '
                         f'output {", ".join("*" + e for e in FORMATS)}')
    if len(vis) != len(mesh.vertices):
        raise VoxaoError(f'{len(vis)} AO values for {len(mesh.vertices)} vertices; bake '
                         'the same mesh you export')
    if texture is not None:
        if uv is None or len(uv) != len(mesh.vertices):
            raise VoxaoError('a texture needs UV coordinates, one per vertex')
        texture = np.asarray(texture, np.float32)
        if texture.ndim != 2:
            raise VoxaoError(f'the AO texture must be (H, W), got {texture.shape}')
    if texture is not None and (texture_path is not None or ext != '.glb'):
        texture_path = os.fspath(texture_path or default_texture_path(path))
        if os.path.abspath(texture_path) == os.path.abspath(path):
            raise VoxaoError('the texture would overwrite the mesh; name another --texture-out')
    else:
        texture_path = None
    files = {path: None}
    if ext == '.ply':
        files[path] = ply_bytes(mesh, vis)
    elif ext == '.glb':
        files[path] = glb_bytes(mesh, vis, uv, texture)
    else:
        mtl_path = os.path.splitext(path)[0] + '.mtl' if texture is not None else None
        files[path] = obj_bytes(mesh, vis, uv if texture is not None else None,
                                mtl_path and os.path.basename(mtl_path))
        if mtl_path:
            files[mtl_path] = mtl_bytes(os.path.relpath(
                os.path.abspath(texture_path), os.path.dirname(os.path.abspath(mtl_path))))
    if texture_path is not None:
        files[texture_path] = png_bytes(texture)
    write_all(files)
    return list(files)


def write_all(files) -> None:
    """Write {path: bytes} so that either all destinations are replaced or none is."""
    with contextlib.ExitStack() as stack:
        temps = {p: stack.enter_context(atomic_path(p)) for p in files}
        for p, data in files.items():
            try:
                with open(temps[p], 'wb') as fh:
                    fh.write(data)
            except OSError as exc:
                raise VoxaoError(f'cannot write {p}: {exc.strerror or exc}') from None


# -- PLY ---------------------------------------------------------------------------------------
def ply_bytes(mesh, visibility) -> bytes:
    v = mesh.vertices
    rgba = vertex_colors(visibility)
    vert = np.empty(len(v), dtype=[('x', '<f8'), ('y', '<f8'), ('z', '<f8'), ('ao', '<f4'),
                                   ('red', 'u1'), ('green', 'u1'), ('blue', 'u1'),
                                   ('alpha', 'u1')])
    vert['x'], vert['y'], vert['z'] = v[:, 0], v[:, 1], v[:, 2]
    vert['ao'] = visibility
    for k, name in enumerate(('red', 'green', 'blue', 'alpha')):
        vert[name] = rgba[:, k]
    face = np.empty(len(mesh.faces), dtype=[('n', 'u1'), ('i', '<i4', (3,))])
    face['n'] = 3
    face['i'] = mesh.faces
    header = ('ply\nformat binary_little_endian 1.0\ncomment voxao_cl baked ambient occlusion: '
              'ao = visibility in [0, 1]\n'
              f'element vertex {len(v)}\nproperty double x\nproperty double y\n'
              'property double z\nproperty float ao\nproperty uchar red\n'
              'property uchar green\nproperty uchar blue\nproperty uchar alpha\n'
              f'element face {len(mesh.faces)}\nproperty list uchar int vertex_indices\n'
              'end_header\n')
    return header.encode('ascii') + vert.tobytes() + face.tobytes()


# -- GLB ---------------------------------------------------------------------------------------
_FLOAT, _UBYTE, _UINT = 5126, 5121, 5125
_ARRAY_BUFFER, _ELEMENT_ARRAY_BUFFER = 34962, 34963


def glb_bytes(mesh, visibility, uv=None, texture=None) -> bytes:
    """glTF 2.0 binary: one mesh, one primitive (positions float32 relative to nothing:
    glTF stores float32 only)."""
    blob = io.BytesIO()
    views, accessors = [], []

    def add(data, target=None, **accessor):
        data = np.ascontiguousarray(data)
        while blob.tell() % 4:
            blob.write(b'\0')
        view = dict(buffer=0, byteOffset=blob.tell(), byteLength=data.nbytes)
        if target:
            view['target'] = target
        blob.write(data.tobytes())
        views.append(view)
        if not accessor:
            return len(views) - 1
        accessors.append(dict(bufferView=len(views) - 1, **accessor))
        return len(accessors) - 1

    pos = mesh.vertices.astype(np.float32)
    attributes = {'POSITION': add(pos, _ARRAY_BUFFER, componentType=_FLOAT, count=len(pos),
                                  type='VEC3', min=pos.min(0).tolist(), max=pos.max(0).tolist()),
                  'COLOR_0': add(vertex_colors(visibility), _ARRAY_BUFFER,
                                 componentType=_UBYTE, normalized=True, count=len(pos),
                                 type='VEC4')}
    gltf = {'asset': {'version': '2.0', 'generator': 'voxao_cl bake'}, 'scene': 0,
            'scenes': [{'nodes': [0]}], 'nodes': [{'mesh': 0, 'name': mesh.name}]}
    primitive = {'attributes': attributes, 'mode': 4}
    if texture is not None:
        tc = np.asarray(uv, np.float32).copy()
        tc[:, 1] = 1.0 - tc[:, 1]  # glTF puts v = 0 at the top of the image
        attributes['TEXCOORD_0'] = add(tc, _ARRAY_BUFFER, componentType=_FLOAT,
                                       count=len(tc), type='VEC2')
        image_view = add(np.frombuffer(png_bytes(texture), np.uint8))
        gltf.update(images=[{'bufferView': image_view, 'mimeType': 'image/png'}],
                    samplers=[{'magFilter': 9729, 'minFilter': 9987}],
                    textures=[{'sampler': 0, 'source': 0}],
                    materials=[{'name': 'baked_ao', 'occlusionTexture': {'index': 0},
                                'pbrMetallicRoughness': {'baseColorFactor': [1, 1, 1, 1],
                                                         'metallicFactor': 0.0,
                                                         'roughnessFactor': 1.0}}])
        primitive['material'] = 0
    primitive['indices'] = add(mesh.faces.astype(np.uint32).ravel(), _ELEMENT_ARRAY_BUFFER,
                               componentType=_UINT, count=int(mesh.faces.size), type='SCALAR')
    while blob.tell() % 4:
        blob.write(b'\0')
    gltf.update(meshes=[{'primitives': [primitive], 'name': mesh.name}], bufferViews=views,
                accessors=accessors, buffers=[{'byteLength': blob.tell()}])
    js = json.dumps(gltf, separators=(',', ':')).encode('utf-8')
    js += b' ' * (-len(js) % 4)
    binary = blob.getvalue()
    total = 12 + 8 + len(js) + 8 + len(binary)
    return (struct.pack('<4sII', b'glTF', 2, total) + struct.pack('<I4s', len(js), b'JSON') + js
            + struct.pack('<I4s', len(binary), b'BIN\0') + binary)


# -- OBJ ---------------------------------------------------------------------------------------
def obj_bytes(mesh, visibility, uv=None, mtl_name=None) -> bytes:
    """OBJ text: ``v x y z r g b`` (colour = the 8-bit grey in [0, 1]), ``vt`` and a material
    when ``uv`` is given, 1-based faces."""
    grey = vertex_colors(visibility)[:, 0] / 255.0
    out = io.StringIO()
    out.write('# voxao_cl baked ambient occlusion (vertex colour = visibility)\n')
    if mtl_name:
        out.write(f'mtllib {mtl_name}\n')
    v = np.column_stack([mesh.vertices, grey, grey, grey])
    np.savetxt(out, v, fmt='v %.17g %.17g %.17g %.6g %.6g %.6g')
    f = mesh.faces + 1
    if uv is not None:
        np.savetxt(out, np.asarray(uv, np.float64), fmt='vt %.9g %.9g')
        out.write('usemtl baked_ao\n')
        np.savetxt(out, np.repeat(f, 2, axis=1), fmt='f %d/%d %d/%d %d/%d')
    else:
        np.savetxt(out, f, fmt='f %d %d %d')
    return out.getvalue().encode('ascii')


def mtl_bytes(texture_rel) -> bytes:
    name = texture_rel.replace(os.sep, '/')
    return ('# voxao_cl baked ambient occlusion\nnewmtl baked_ao\nKa 1 1 1\nKd 1 1 1\n'
            f'Ks 0 0 0\nillum 1\nmap_Ka {name}\nmap_Kd {name}\n').encode('ascii')
