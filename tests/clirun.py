"""Running `voxao` in the test process and checking its one-line errors (shared by
tests/test_misuse.py and tests/stress/)."""
import contextlib
import io
import re


def run_cli(argv):
    """(exit status, stderr lines) of ``voxao argv`` run in this process."""
    from voxao_cl.cli import main
    err, out = io.StringIO(), io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(out):
        try:
            status = main(list(argv))
        except SystemExit as exc:  # argparse --help and friends
            status = exc.code
    return status, err.getvalue().strip().splitlines()


def cli_error_ok(status, lines, pattern):
    """A failed run whose last stderr line is ``voxao: error: ...`` matching ``pattern``
    (regular expression), with no traceback."""
    return (status not in (0, None) and len(lines) >= 1
            and lines[-1].startswith('voxao: error:') and re.search(pattern, lines[-1])
            is not None and not any('Traceback' in line for line in lines))
