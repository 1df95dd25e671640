"""The strict subset: every kernel on tiny inputs, on a device named by VOXAO_STRICT_DEVICE.

Meant for Oclgrind (a strict OpenCL 1.2 simulator that reports out-of-bounds accesses, data
races, barrier divergence, uninitialised reads and API misuse); see docs/portability.md and
tests/strict/run_oclgrind.sh. Without VOXAO_STRICT_DEVICE every test here skips, so the
default suite pays nothing. With OCLGRIND_LOG set, anything Oclgrind writes to that log during
a test fails the test.
"""
import os

import pytest


@pytest.fixture(scope='session')
def strict():
    """The runtime under test, chosen explicitly (a simulator is never picked by default)."""
    spec = os.environ.get('VOXAO_STRICT_DEVICE')
    if not spec:
        pytest.skip('strict subset: set VOXAO_STRICT_DEVICE (e.g. oclgrind) to run it')
    from voxao_cl.runtime import get_runtime
    return get_runtime(spec)


@pytest.fixture(scope='session')
def reference(strict):
    """A second device to compare with where no numpy reference exists: the CPU driver
    (VOXAO_STRICT_REFERENCE, default "cpu"); None when there is none besides the one tested."""
    from voxao_cl import VoxaoError
    from voxao_cl.runtime import get_runtime
    try:
        rt = get_runtime(os.environ.get('VOXAO_STRICT_REFERENCE', 'cpu'))
    except VoxaoError:
        return None
    return None if rt.device == strict.device else rt


#: Oclgrind 21.10's uninitialised-memory check flags reads of a second and later image made
#: with CL_MEM_COPY_HOST_PTR (a five-line pyopencl reproducer with one R uint8 image3d, no
#: voxao_cl code, shows it; the first image in a process is clean). Tests that read image
#: storage carry the ``image_storage`` mark and ignore only those reports; races,
#: out-of-bounds accesses and API errors still fail them.
# Oclgrind flags images made with COPY_HOST_PTR as uninitialised (a plain pyopencl script
# reproduces it; the same kernels on buffers are clean), and the taint follows every value
# computed from them: into 'Controlflow depends on uninitialized value' and, once such a
# value indexes a private array (the pyramid's element groups), 'Uninitialized address'.
IMAGE_FALSE_POSITIVES = ('uninitialized value', 'uninitialized address')


def pytest_configure(config):
    config.addinivalue_line('markers', 'image_storage: reads image3d/image2d_array storage')


def _entries(text):
    """Oclgrind's log as a list of reports (blank-line separated; first line = the kind)."""
    entries, current = [], []
    for line in text.splitlines():
        if line.strip():
            current.append(line)
        elif current:
            entries.append('\n'.join(current))
            current = []
    if current:
        entries.append('\n'.join(current))
    return entries


@pytest.fixture(autouse=True)
def oclgrind_log_stays_empty(request):
    """Fail a test during which Oclgrind logged anything (an error or a warning)."""
    log = os.environ.get('OCLGRIND_LOG')
    start = os.path.getsize(log) if log and os.path.exists(log) else 0
    yield
    if not (log and os.path.exists(log)):
        return
    with open(log, errors='replace') as fh:
        fh.seek(start)
        reports = _entries(fh.read())
    if request.node.get_closest_marker('image_storage'):
        reports = [r for r in reports
                   if not any(f in r.lstrip().split('\n')[0].lower()
                              for f in IMAGE_FALSE_POSITIVES)
                   and 'errors generated - suppressing' not in r]  # the count of those
    if reports:
        pytest.fail(f'Oclgrind reported {len(reports)} problem(s):\n' + '\n\n'.join(reports)[:6000])
