"""The project's exceptions. Each names the input that is wrong."""


class BimanualError(Exception):
    """Base class of the project's errors; the CLI turns it into exit code 2."""


class ScenarioError(BimanualError):
    """A scenario file is missing, malformed, or has a missing or misspelt field."""


class OutputError(BimanualError):
    """An output file cannot be written."""
