"""Files in and out: inputs read within limits, outputs checked first and written whole.

Outputs
-------
:func:`check_output` (and :func:`check_outputs` for several) refuses, before any work, an
output that names a folder or a file that is not a regular one, that is also an input,
or whose folder cannot be written (probed by creating and removing a file there).

:func:`atomic_write` writes a file whole or not at all: into an anonymous temporary file
in the target's folder (Linux ``O_TMPFILE``: it has no name, so a process killed while
writing, even by SIGKILL, leaves nothing behind), then linked under a temporary name and
renamed over the target. Where anonymous files are not supported the temporary file is
named ``.<name>.<pid>.<random>.tmp``; it is removed when the write fails or is
interrupted, and the next write of the same target removes those a killed process left.
:func:`write_files` writes several files that belong together: all are written first,
then all renamed, so a failure leaves none of them. An ``OSError`` while writing (a full
disk, a read-only folder) becomes :class:`~bimanual.errors.OutputError`.

Inputs
------
:func:`read_text` reads a UTF-8 text file of at most ``max_bytes`` (it reads no more
than that, so ``/dev/zero`` or a growing file cannot exhaust the memory).
:func:`load_yaml` parses YAML with libyaml's C parser where PyYAML has it (the pure
Python one otherwise) and first checks the parser's stream of events, before any node
or Python object is built: at most ``max_nodes`` values and ``max_chars`` characters of
scalars with every alias expanded (an alias counts as a copy of what it names, so a
"billion laughs" file of nested aliases is refused from its structure, whatever its
size, and what is read can be written back within the same limits), nesting at most
``max_depth`` deep, no alias inside the value it names (a recursive structure). The
check stops at the first limit passed, so refusing a file costs no more than its limit.
"""

from __future__ import annotations

import errno
import os
import re
import secrets
import stat
import tempfile
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path

import yaml

from .errors import BimanualError, OutputError

SafeLoader = getattr(yaml, "CSafeLoader", yaml.SafeLoader)
"""libyaml's C loader (the safe subset of YAML) if PyYAML was built with it, else the
pure-Python one: the same documents, about ten times faster."""

# Outputs --------------------------------------------------------------------------------


def _error_text(e: OSError) -> str:
    return e.strerror or str(e)


def _same_file(a: Path, b: Path) -> bool:
    try:
        return os.path.samefile(a, b)
    except OSError:
        return a.resolve() == b.resolve()


def _existing_ancestor(folder: Path) -> Path:
    folder = folder.absolute()
    while not folder.exists() and folder != folder.parent:
        folder = folder.parent
    return folder


def check_output(
    path: str | Path, *, inputs: Iterable[str | Path | None] = (), what: str = "output"
) -> Path:
    """Checks, before any work, that ``path`` can be written as an output file.

    Refused: a folder; an existing file that is not a regular file (a device, a pipe);
    one of ``inputs``; a path under a file; a folder where no file can be created (read
    only, not permitted). Nothing is left on disk by the check.

    Raises:
        OutputError: naming ``path`` (as ``what``) and the reason.
    """
    path = Path(path)
    if path.is_dir():
        raise OutputError(f"{path}: {what} is a folder; give a file name")
    if path.exists() and not path.is_file():
        raise OutputError(f"{path}: {what} exists and is not a regular file")
    for source in inputs:
        if source is not None and _same_file(path, Path(source)):
            raise OutputError(f"{path}: {what} is also an input; give another file name")
    _check_folder(path.parent, path, what)
    return path


def _check_folder(folder: Path, path: Path, what: str) -> None:
    base = _existing_ancestor(folder)
    if not base.is_dir():
        raise OutputError(f"{path}: cannot write the {what}: {base} is not a folder")
    try:
        fd, name = tempfile.mkstemp(prefix=".bimanual-probe.", dir=base)
        os.close(fd)
        os.unlink(name)
    except OSError as e:
        raise OutputError(f"{path}: cannot write the {what} in {base}: {_error_text(e)}") from None


def check_output_folder(path: str | Path, what: str = "output folder") -> Path:
    """Checks that ``path`` is a folder, or can be created as one, where files can be
    written (:func:`check_output` for a folder).

    Raises:
        OutputError: it is a file, or nothing can be written there.
    """
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise OutputError(f"{path}: {what} exists and is not a folder")
    _check_folder(path, path, what)
    return path


def check_outputs(
    outputs: dict[str, str | Path | None], inputs: Iterable[str | Path | None] = ()
) -> None:
    """:func:`check_output` for each named output (``{option: path or None}``), and no
    two of them the same file.

    Raises:
        OutputError: naming the option and the path.
    """
    inputs = [p for p in inputs if p is not None]
    seen: dict[Path, str] = {}
    for name, path in outputs.items():
        if path is None:
            continue
        check_output(path, inputs=inputs, what=name)
        key = Path(path).absolute().resolve()
        if key in seen:
            raise OutputError(f"{path}: given both as {seen[key]} and as {name}")
        seen[key] = name


_TMP_RE = r"\.{name}\.(?P<pid>\d+)\.[0-9a-f]+\.tmp"


def _temporary_name(path: Path) -> Path:
    return path.with_name(f".{path.name}.{os.getpid()}.{secrets.token_hex(4)}.tmp")


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except OSError:  # exists, owned by someone else
        return True
    return True


def _remove_stale_temporaries(path: Path) -> None:
    """Removes temporary files of ``path`` left by processes that no longer run."""
    pattern = re.compile(_TMP_RE.format(name=re.escape(path.name)))
    try:
        names = os.listdir(path.parent)
    except OSError:
        return
    for name in names:
        match = pattern.fullmatch(name)
        if match and int(match["pid"]) != os.getpid() and not _pid_alive(int(match["pid"])):
            try:
                os.unlink(path.parent / name)
            except OSError:
                pass


class _Staged:
    """One output being written: an anonymous (or named) temporary file beside it."""

    def __init__(self, path: Path):
        self.path = path
        self.fd: int | None = None
        self.tmp: Path | None = None  # the path the writer opens
        self.named: Path | None = None  # a named temporary file, to remove on failure
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
        except OSError as e:
            raise OutputError(f"{path}: cannot create folder: {_error_text(e)}") from None
        _remove_stale_temporaries(path)
        self.fd = _anonymous_file(path)
        if self.fd is not None:
            self.tmp = Path(f"/proc/self/fd/{self.fd}")
            return
        name = _temporary_name(path)
        try:  # mode 0666 less the umask: the rights of any new file
            os.close(os.open(name, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666))
        except OSError as e:
            raise OutputError(f"{path}: cannot write: {_error_text(e)}") from None
        self.named = self.tmp = name

    def commit(self) -> None:
        try:
            if self.fd is not None:
                self.named = _temporary_name(self.path)
                folder = os.open(self.path.parent, os.O_RDONLY | os.O_DIRECTORY)
                try:
                    os.link(self.tmp, self.named.name, dst_dir_fd=folder, follow_symlinks=True)
                finally:
                    os.close(folder)
            os.replace(self.named, self.path)
            self.named = None
        except OSError as e:
            raise OutputError(f"{self.path}: cannot write: {_error_text(e)}") from None
        finally:
            self.close()

    def close(self) -> None:
        if self.fd is not None:
            os.close(self.fd)
            self.fd = None

    def discard(self) -> None:
        self.close()
        if self.named is not None:
            self.named.unlink(missing_ok=True)
            self.named = None


def _anonymous_file(path: Path) -> int | None:
    """An unnamed file in the folder of ``path`` (``O_TMPFILE``), writable through
    /proc/self/fd, or None where the system or the file system has none."""
    flag = getattr(os, "O_TMPFILE", None)
    if flag is None or not os.path.isdir("/proc/self/fd"):
        return None
    try:
        return os.open(path.parent, flag | os.O_WRONLY, 0o666)
    except OSError as e:
        if e.errno in (errno.EOPNOTSUPP, errno.EISDIR, errno.EINVAL, errno.ENOENT):
            return None
        raise OutputError(f"{path}: cannot write: {_error_text(e)}") from None


def _stage(path: Path, write: Callable[[Path], None]) -> _Staged:
    staged = _Staged(path)
    try:
        write(staged.tmp)
    except OSError as e:
        staged.discard()
        raise OutputError(f"{path}: cannot write: {_error_text(e)}") from None
    except BaseException:
        staged.discard()
        raise
    return staged


def write_files(items: Sequence[tuple[str | Path, Callable[[Path], None]]]) -> list[Path]:
    """Writes several files as one: ``write(tmp)`` for each ``(path, write)`` into its
    temporary file, then every file renamed into place. If a write fails or is
    interrupted, no target is touched; if a rename fails, the files already renamed are
    removed again. Returns the paths.

    Raises:
        OutputError: a file cannot be written (``OSError``: full disk, read-only folder).
    """
    staged: list[_Staged] = []
    done: list[Path] = []
    try:
        for path, write in items:
            staged.append(_stage(Path(path), write))
        for s in staged:
            s.commit()
            done.append(s.path)
    except BaseException:
        for s in staged:
            s.discard()
        if len(done) < len(staged):
            for path in done:
                path.unlink(missing_ok=True)
        raise
    return done


def atomic_write(path: str | Path, write: Callable[[Path], None]) -> Path:
    """Calls ``write(tmp)`` on a temporary file beside ``path``, then renames it to ``path``.

    If ``write`` raises (or the process is interrupted), ``path`` is left as it was and
    the temporary file is removed (module docstring).

    Raises:
        OutputError: the file cannot be written (an ``OSError``).
    """
    return write_files([(path, write)])[0]


def atomic_write_text(path: str | Path, text: str) -> Path:
    """Writes ``text`` (UTF-8) to ``path`` atomically."""
    return atomic_write(path, lambda tmp: tmp.write_text(text, encoding="utf-8"))


def text_writer(text: str) -> Callable[[Path], None]:
    """A ``write(tmp)`` for :func:`write_files` that writes ``text`` (UTF-8)."""
    return lambda tmp: tmp.write_text(text, encoding="utf-8")


def npz_writer(arrays) -> Callable[[Path], None]:
    """A ``write(tmp)`` for :func:`write_files` that writes ``arrays`` (a mapping of
    names to arrays) as a compressed ``.npz``."""
    import numpy as np

    def write(tmp: Path) -> None:
        with open(tmp, "wb") as f:
            np.savez_compressed(f, **{k: np.asarray(v) for k, v in arrays.items()})

    return write


# Inputs ---------------------------------------------------------------------------------


def read_text(
    path: str | Path,
    max_bytes: int,
    error: type[BimanualError] = BimanualError,
    what: str = "file",
) -> str:
    """The UTF-8 text of the regular file ``path``, at most ``max_bytes`` long.

    Raises:
        error: naming ``path``: no such file, not a regular file, unreadable, larger
            than ``max_bytes`` (nothing beyond the limit is read), not UTF-8.
    """
    path = Path(path)
    try:
        with open(path, "rb") as f:
            st = os.fstat(f.fileno())
            if not stat.S_ISREG(st.st_mode):
                raise error(f"{path}: not a regular file")
            if st.st_size > max_bytes:
                raise error(_too_large(path, what, st.st_size, max_bytes))
            data = f.read(max_bytes + 1)
    except FileNotFoundError:
        raise error(f"{path}: no such {what}") from None
    except IsADirectoryError:
        raise error(f"{path}: is a folder, not a {what}") from None
    except OSError as e:
        raise error(f"{path}: cannot read: {_error_text(e)}") from None
    if len(data) > max_bytes:
        raise error(_too_large(path, what, None, max_bytes))
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as e:
        raise error(f"{path}: not UTF-8 text (byte {e.start})") from None


def _too_large(path: Path, what: str, size: int | None, limit: int) -> str:
    have = "more" if size is None else f"{size:,} bytes,"
    return f"{path}: {what} of {have} more than the limit of {limit:,} bytes"


def load_yaml(
    text: str,
    loader: type = SafeLoader,
    *,
    source: str,
    error: type[BimanualError],
    max_nodes: int,
    max_depth: int,
    max_chars: int,
):
    """Parses one YAML document with ``loader`` (a SafeLoader subclass), after checking
    its events, before any node or object is built (module docstring).

    Raises:
        error: ``"<source>: not valid YAML: ..."`` or a limit named.
    """
    try:
        _check_events(text, loader, source, error, max_nodes, max_depth, max_chars)
        parser = loader(text)
    except yaml.YAMLError as e:
        raise error(f"{source}: not valid YAML: {_one_line(e)}") from None
    try:
        try:
            node = parser.get_single_node()
        except yaml.YAMLError as e:
            raise error(f"{source}: not valid YAML: {_one_line(e)}") from None
        except RecursionError:
            raise error(f"{source}: not valid YAML: nested too deeply") from None
        if node is None:
            return None
        try:
            return parser.construct_document(node)
        except yaml.YAMLError as e:
            raise error(f"{source}: not valid YAML: {_one_line(e)}") from None
        except (ValueError, TypeError, AttributeError, OverflowError, RecursionError) as e:
            # a value its tag cannot hold (``!!float abc``, ``!!timestamp x``)
            raise error(f"{source}: not valid YAML: a value cannot be read ({e})") from None
    finally:
        parser.dispose()


def _one_line(e: Exception) -> str:
    return " ".join(str(e).split())


def _check_events(
    text: str, loader: type, source: str, error, max_nodes: int, max_depth: int, max_chars: int
) -> None:
    """Streams the parser's events (no nodes are built) and counts the values and the
    scalars' characters with every alias expanded (an alias adds the size of what its
    anchor names), the nesting depth, and aliases inside their own anchor; stops at the
    first limit passed, so a large or multiplying file costs no more than the limit."""
    sizes: dict[str, tuple[int, int]] = {}  # anchor -> (values, characters)
    stack: list[list] = []  # open collections: [values, characters, anchor]
    open_anchors: set[str] = set()
    total_nodes = total_chars = 0
    parser = loader(text)
    try:
        while parser.check_event():
            event = parser.get_event()
            if isinstance(event, yaml.CollectionStartEvent):
                if len(stack) >= max_depth:
                    raise error(f"{source}: YAML nested more than {max_depth} levels deep")
                stack.append([1, 0, event.anchor])
                if event.anchor is not None:
                    open_anchors.add(event.anchor)
                n, c = 1, 0
            elif isinstance(event, yaml.CollectionEndEvent):
                n, c, anchor = stack.pop()
                if anchor is not None:
                    sizes[anchor] = (n, c)
                    open_anchors.discard(anchor)
                if stack:
                    stack[-1][0] += n
                    stack[-1][1] += c
                continue  # counted in the totals as its parts arrived
            elif isinstance(event, yaml.ScalarEvent):
                n, c = 1, len(event.value)
                if event.anchor is not None:
                    sizes[event.anchor] = (n, c)
            elif isinstance(event, yaml.AliasEvent):
                if event.anchor in open_anchors:
                    raise error(f"{source}: a YAML alias refers to a value that contains it")
                n, c = sizes.get(event.anchor, (1, 0))  # an unknown one: the loader says so
            else:
                continue
            if stack and not isinstance(event, yaml.CollectionStartEvent):
                stack[-1][0] += n
                stack[-1][1] += c
            total_nodes += n
            total_chars += c
            if total_nodes > max_nodes or total_chars > max_chars:
                what = f"{max_nodes:,} YAML values"
                if total_nodes <= max_nodes:
                    what = f"{max_chars:,} characters of YAML values"
                raise error(f"{source}: more than {what} (an alias counts as what it names)")
    finally:
        parser.dispose()
