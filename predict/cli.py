"""What the command-line entry points share below the process runtime (netem/link/runtime.py)."""
from __future__ import annotations

import os
import sys


def run(main) -> None:
    """``sys.exit(main())``; a reader that stopped reading (``| head``) ends it quietly, with status 1,
    as the Python docs advise (signal module, "Note on SIGPIPE"), instead of a traceback."""
    try:
        code = main()
        sys.stdout.flush()
    except BrokenPipeError:
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())   # the flush at exit fails too
        sys.exit(1)
    sys.exit(code)
