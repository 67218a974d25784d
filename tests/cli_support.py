"""What the command tests share: ``ieha ARGV`` run in-process."""

import contextlib
import io

from identification.cli import main


def run_cli(argv) -> tuple[int, str, str]:
    """Exit code, stdout, stderr of ``ieha ARGV`` in-process; an exception out of ``main``
    (what a user sees as a traceback) fails the test. argparse's refusals exit 2."""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            code = main([str(a) for a in argv])
        except SystemExit as exc:
            code = exc.code
    return code, out.getvalue(), err.getvalue()
