"""``icrl-bench ARGS`` in the test's own process: typer's CliRunner isolation (its streams and environment)
around the console entry point, so the one-line error handling is what the user gets. Two to five seconds
faster per call than a subprocess, which is mostly imports."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path
from typing import Mapping

from typer.testing import CliRunner


def invoke(*args: object, env: Mapping[str, str | None] | None = None, cwd: Path | str | None = None
           ) -> subprocess.CompletedProcess:
    """Run the command in-process; the exit code, stdout and stderr as ``subprocess.run`` gives them.
    ``env``: variables to set (None: to unset) for the call."""
    from icrl_bench.cli import common
    from icrl_bench.cli.main import main

    argv = ["icrl-bench", *map(str, args)]
    old_argv, old_cwd = sys.argv, os.getcwd()
    consoles = (common.console, common.err)
    widths = [c._width for c in consoles]  # rich reads COLUMNS when a console is made, i.e. at import
    with CliRunner().isolation(env=env) as (out, err, _):
        sys.argv = argv
        columns = (env or {}).get("COLUMNS")
        for c in consoles:
            c._width = int(columns) if columns else None
        try:
            if cwd is not None:
                os.chdir(cwd)
            main()
            code = 0
        except SystemExit as e:
            code = e.code if isinstance(e.code, int) else (0 if e.code is None else 1)
        finally:
            sys.argv = old_argv
            os.chdir(old_cwd)
            for c, w in zip(consoles, widths):
                c._width = w
        sys.stdout.flush()
        sys.stderr.flush()
        stdout, stderr = out.getvalue().decode(), err.getvalue().decode()
    return subprocess.CompletedProcess(argv, code, stdout, stderr)
