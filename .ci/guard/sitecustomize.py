"""CI read guard (put this folder on PYTHONPATH): refuse and log any file access under the folders listed in
$PLANA3R_CI_FORBID (':'-separated), e.g. the full real-data sets beside the repository.

.ci/run uses it to prove that the test suite reads only the repository's own fixtures. Every Python process
that inherits PYTHONPATH (pytest, the workers and servers the tests start) installs the hook; a forbidden
access raises PermissionError and appends a line to $PLANA3R_CI_READ_LOG, which .ci/run checks afterwards.
"""

import os
import sys


def _install() -> None:
    roots = []
    for r in os.environ.get("PLANA3R_CI_FORBID", "").split(os.pathsep):
        if r:
            roots += {os.path.abspath(r), os.path.realpath(r)}
    if not roots:
        return
    prefixes = tuple(r.rstrip(os.sep) + os.sep for r in roots)
    exact = frozenset(r.rstrip(os.sep) for r in roots)
    log = os.environ.get("PLANA3R_CI_READ_LOG", "")
    watched = {"open", "os.listdir", "os.scandir", "os.chdir", "glob.glob"}

    def hook(event: str, args: tuple) -> None:
        if event not in watched or not args:
            return
        path = args[0]
        if isinstance(path, bytes):
            path = os.fsdecode(path)
        if not isinstance(path, str) and hasattr(path, "__fspath__"):
            path = os.fspath(path)
        if not isinstance(path, str):
            return
        p = os.path.abspath(path)
        if p in exact or p.startswith(prefixes):
            if log:
                with open(log, "a") as f:  # the log itself is not under a forbidden root
                    f.write(f"{os.getpid()} {event} {p} ({' '.join(sys.argv)[:200]})\n")
            raise PermissionError(f"CI read guard: {p} is outside the repository's test data")

    sys.addaudithook(hook)


_install()
