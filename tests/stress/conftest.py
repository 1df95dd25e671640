"""The stress suite: heavy cases are marked ``slow`` and run only with VOXAO_SLOW=1."""
import os

import pytest


def pytest_collection_modifyitems(config, items):
    if os.environ.get('VOXAO_SLOW') == '1':
        return
    skip = pytest.mark.skip(reason='heavy case: set VOXAO_SLOW=1 to run it')
    for item in items:
        if 'slow' in item.keywords:
            item.add_marker(skip)
