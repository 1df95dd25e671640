"""The one exception type users see: a single line saying what is wrong and what to do."""


class VoxaoError(Exception):
    """A user-facing error; the CLI prints ``str(err)`` on one line and exits non-zero."""
