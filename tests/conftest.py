import os
import pathlib

import pytest

SHARED_MESHES = pathlib.Path(__file__).resolve().parents[1].parent / 'shared' / 'meshes'


def shared_mesh(name):
    """Path of a mesh in ../shared/meshes, or skip the test when the folder is absent."""
    path = SHARED_MESHES / name
    if not path.exists():
        pytest.skip(f'{path} not available')
    return path


@pytest.fixture(scope='session')
def runtime():
    """The OpenCL runtime the tests use (PYOPENCL_CTX / --device rules); skip without one."""
    from voxao_cl import VoxaoError, get_runtime
    try:
        return get_runtime(os.environ.get('VOXAO_TEST_DEVICE'))
    except VoxaoError as exc:
        pytest.skip(f'no OpenCL device: {exc}')
