"""The ``bimanual`` command.

Exit codes (:mod:`bimanual.errors`): 0 success; 1 the command ran and found problems
(``simulate`` whose run fails, its outputs still written; ``plan --check`` on a plan that
fails its check; ``compare`` with runs left unfinished);
2 bad input (a message naming the problem on stderr, one line, and nothing written): an
unreadable or malformed file, an input over a limit (:mod:`bimanual.limits`), an output
that is a folder, an input, or cannot be written, no plan for a task; 130 interrupted
(Ctrl-C). Output files are written whole or not at all, and are checked before the work
starts. The commands that plan report the planner's stages on stderr (unless
``--no-progress``; :func:`bimanual.commands.stage_reports`). Subcommands live in
:mod:`bimanual.commands`, one module each.
"""

from __future__ import annotations

import sys

# Everything else is imported inside main's try, so that a Ctrl-C while the command
# starts ends it as cleanly as one later.
from .errors import EXIT_ERROR, EXIT_INTERRUPTED, BimanualError

EPILOG = """exit codes:
  0    success
  1    the command ran and found problems (simulate: the run failed, its metrics are
       still written; plan --check: the plan fails its check; compare: runs left
       unfinished)
  2    bad input: an unreadable, malformed or too large file, an output that cannot be
       written, no plan for the task (one line on stderr, nothing written)
  130  interrupted (Ctrl-C; nothing written)
"""


def build_parser():
    """The ``bimanual`` argument parser, one subcommand per module of
    :mod:`bimanual.commands`."""
    import argparse
    import importlib
    import pkgutil

    from . import commands
    from .commands import HelpFormatter

    parser = argparse.ArgumentParser(
        prog="bimanual",
        description="Plan and simulate stable two-arm manipulation under changing forces.",
        epilog=EPILOG,
        formatter_class=HelpFormatter,
    )
    from . import __version__

    parser.add_argument("--version", action="version", version=f"bimanual {__version__}")
    sub = parser.add_subparsers(dest="command", required=True)
    for info in sorted(pkgutil.iter_modules(commands.__path__), key=lambda m: m.name):
        module = importlib.import_module(f"{commands.__name__}.{info.name}")
        module.add_parser(sub)
    return parser


def _format_warning(message, category, filename, lineno, line=None) -> str:
    """A warning (a map that cannot be cached, a damaged run left out) as one line."""
    return f"bimanual: warning: {message}\n"


def main(argv: list[str] | None = None) -> int:
    try:
        import warnings

        warnings.formatwarning = _format_warning
        parser = build_parser()
        args = parser.parse_args(argv)
        from .commands import stage_reports

        stages = getattr(args, "stages", False) and not getattr(args, "no_progress", False)
        with stage_reports(stages):
            return args.func(args)
    except BimanualError as e:
        print(f"bimanual: error: {_one_line(e)}", file=sys.stderr)
        return EXIT_ERROR
    except KeyboardInterrupt:
        print("bimanual: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED


def _one_line(e: Exception) -> str:
    """The message on one line (a plan checker's list of problems is several)."""
    lines = [line.strip() for line in str(e).splitlines() if line.strip()]
    return "; ".join(lines)


if __name__ == "__main__":
    sys.exit(main())
