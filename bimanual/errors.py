"""The project's exceptions and the command's exit codes. Each exception names the input
that is wrong.

Exit codes of the ``bimanual`` command: :data:`EXIT_OK` (0), :data:`EXIT_PROBLEMS` (1:
the command ran and found problems, e.g. ``plan --check`` on a plan that fails its
check, or a comparison with runs left unfinished), :data:`EXIT_ERROR` (2: bad or
unreadable input, an output that cannot be written, an input over a limit; a
:class:`BimanualError`, with nothing written), :data:`EXIT_INTERRUPTED` (130: Ctrl-C,
nothing written).
"""

EXIT_OK = 0
EXIT_PROBLEMS = 1
EXIT_ERROR = 2
EXIT_INTERRUPTED = 130


class BimanualError(Exception):
    """Base class of the project's errors; the CLI turns it into exit code 2."""


class ScenarioError(BimanualError):
    """A scenario file is missing, malformed, or has a missing or misspelt field."""


class OutputError(BimanualError):
    """An output file cannot be written."""


class ParameterError(BimanualError, ValueError):
    """A function was called with a value outside its domain (a board of zero length, a
    negative gain); the message names the parameter."""
