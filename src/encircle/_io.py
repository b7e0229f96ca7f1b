"""Files at the edge: capped readers, output checks, writers that never half-write.

Reading.  Every user file (missions, scenarios, CSV samples, polygons, key files) is read
by :func:`read_input_bytes` / :func:`read_input_text`, with a size cap
(:data:`encircle.limits.MAX_INPUT_BYTES` unless the caller gives another), so that
``/dev/zero`` or a huge file is refused with one line instead of filling the memory.

Checking.  A command calls :func:`check_outputs` with its outputs and inputs *before* it
does any work.  The policy (docs/runtime.md, "Files"):

* an empty path and ``-`` are refused (encircle never writes a result to stdout in place
  of a file: use ``--json`` for a document on stdout);
* missing parent directories of an output are created when the output is written, and
  the command says so on stderr after it succeeded (``encircle: created directory D``);
  the nearest existing ancestor must be a directory that accepts new entries;
* an output file must not be a directory, a block device or a socket; a character device
  or a FIFO (``/dev/null``, a named pipe) is written as a stream, never replaced;
* an output directory must not be an existing non-directory;
* the directory that receives an output must accept a new file (checked by creating and
  removing an empty temporary file in it: this catches read-only directories and
  file systems and ``/proc``, whatever the user's privileges);
* an output must not be one of the command's inputs, and two outputs must not be the
  same file (paths compared after resolving symlinks, and by device and inode).

Writing.  Every file encircle writes goes through :func:`atomic_write_bytes` /
:func:`atomic_write_text` (write to a temporary file in the same directory, then
``os.replace``), and commands that write several files use :func:`staged_output_dir`,
which builds them in a temporary sibling directory and moves them into place only when
the whole command succeeded.  None of them replaces something that is not a regular
file: a character device or FIFO is written as a stream, anything else is refused.
"""

from __future__ import annotations

import contextlib
import math
import os
import re
import shutil
import stat
import tempfile
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

from encircle.errors import EncircleError
from encircle.limits import MAX_INPUT_BYTES, MAX_NESTING

PathLike = str | os.PathLike[str]


class FileCheckError(EncircleError, ValueError):
    """An input cannot be read as given, or an output cannot be written where asked."""


def jsonable(obj: Any) -> Any:
    """``obj`` made acceptable to ``json.dumps(..., allow_nan=False)``.

    Mappings get string keys, tuples become lists, numpy arrays and scalars become lists
    and Python numbers, bytes become hex text, and non-finite floats become ``None``.
    This is the one JSON sanitiser of the package (CLI output, logs, status and summary
    files).
    """
    if isinstance(obj, dict):
        return {str(k): jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [jsonable(v) for v in obj]
    if isinstance(obj, (bytes, bytearray)):
        return bytes(obj).hex()
    if hasattr(obj, "tolist"):
        return jsonable(obj.tolist())
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


# --------------------------------------------------------------------------- reading


def read_input_bytes(
    path: PathLike,
    what: str,
    *,
    limit: int = MAX_INPUT_BYTES,
    error: type[Exception] = FileCheckError,
) -> bytes:
    """The bytes of the user file ``path``, at most ``limit`` of them.

    Parameters
    ----------
    path:
        The file (a regular file, or a pipe/device that ends within ``limit`` bytes).
    what:
        What the file is, for the message (e.g. ``"mission file"``).
    limit:
        Largest size accepted, bytes; a longer file or stream is refused without reading
        more than ``limit + 1`` bytes of it.
    error:
        Exception class raised (one line naming the file), e.g. ``MissionError``.
    """
    p = Path(path)
    try:
        with open(p, "rb") as fh:
            st = os.fstat(fh.fileno())
            if stat.S_ISDIR(st.st_mode):
                raise error(f"{p}: cannot read {what}: it is a directory")
            if stat.S_ISREG(st.st_mode) and st.st_size > limit:
                raise error(f"{p}: {what} is too large ({st.st_size} bytes; at most {limit})")
            data = fh.read(limit + 1)
    except IsADirectoryError:
        raise error(f"{p}: cannot read {what}: it is a directory") from None
    except OSError as exc:
        raise error(f"{p}: cannot read {what}: {exc.strerror or exc}") from None
    if len(data) > limit:
        raise error(f"{p}: {what} is too large (more than {limit} bytes)")
    return data


def read_input_text(
    path: PathLike,
    what: str,
    *,
    limit: int = MAX_INPUT_BYTES,
    error: type[Exception] = FileCheckError,
) -> str:
    """:func:`read_input_bytes` decoded as UTF-8 (a leading BOM is dropped)."""
    raw = read_input_bytes(path, what, limit=limit, error=error)
    try:
        return raw.decode("utf-8-sig")
    except UnicodeDecodeError:
        raise error(f"{path}: {what} is not UTF-8 text") from None


#: Every byte but the four brackets (bytes.translate deletes them: a fast filter)
_NOT_BRACKETS = bytes(b for b in range(256) if b not in b"[]{}")
#: What the brackets inside do not nest: JSON strings; TOML strings (the four kinds:
#: multi-line ones with their escapes and their closings of 3 to 5 quotes, 1 or 2 of
#: them content) and comments
_JSON_SKIPPED = re.compile(r'"(?:[^"\\]|\\.)*"')
_TOML_SKIPPED = re.compile(
    r'"""(?:[^"\\]|\\[\s\S]|""?(?!"))*"{3,5}'
    r"|'''(?:[^']|''?(?!'))*'{3,5}"
    r'|"(?:[^"\\\n]|\\.)*"|\'[^\'\n]*\'|#[^\n]*'
)


def _bracket_depth(text: str) -> int:
    """The deepest running count of opening minus closing brackets in ``text``."""
    import numpy as np

    brackets = text.encode("utf-8", "surrogatepass").translate(None, _NOT_BRACKETS)
    if not brackets:
        return 0
    step = np.zeros(256, dtype=np.int64)
    step[list(b"[{")], step[list(b"]}")] = 1, -1
    return max(0, int(np.cumsum(step[np.frombuffer(brackets, dtype=np.uint8)]).max()))


def nested_too_deeply(text: str, syntax: Literal["json", "toml"]) -> bool:
    """Whether arrays and tables nest more than :data:`~encircle.limits.MAX_NESTING`
    levels deep in JSON or TOML ``text``.

    The parsers recurse once per level: a file of 10⁵ ``[`` would take them to Python's
    recursion limit, where the interpreter's own clean-up can fail too and print
    "Exception ignored" lines beside the command's one-line error.  Callers refuse such
    a text before parsing it.  Brackets inside strings (and TOML comments) do not
    count; they are only looked for when the brackets alone nest too deeply.
    """
    if _bracket_depth(text) <= MAX_NESTING:
        return False  # the brackets in strings can only have added to it
    skipped = _JSON_SKIPPED if syntax == "json" else _TOML_SKIPPED
    return _bracket_depth(skipped.sub("", text)) > MAX_NESTING


#: The refusal of :func:`check_nesting`, after the input's name
NESTED_TOO_DEEPLY = f"nested too deeply (more than {MAX_NESTING} levels of brackets)"


def check_nesting(
    text: str, syntax: Literal["json", "toml"], where: str, error: type[Exception]
) -> None:
    """Raise ``error("<where>: nested too deeply ...")`` when :func:`nested_too_deeply`."""
    if nested_too_deeply(text, syntax):
        raise error(f"{where}: {NESTED_TOO_DEEPLY}")


# --------------------------------------------------------------------------- checking


@dataclass(frozen=True)
class Output:
    """One output of a command, for :func:`check_outputs`.

    option:
        The option that names it, for messages (``"-o/--output"``).
    path:
        The path given (``None``: the output is not requested, nothing is checked).
    kind:
        ``"file"`` (written atomically, or as a stream to a device/FIFO), ``"append"``
        (a log opened for appending: devices and FIFOs welcome) or ``"dir"`` (a directory
        that receives ``names``).
    names:
        For a directory: the file names the command writes into it.
    """

    option: str
    path: PathLike | None
    kind: Literal["file", "append", "dir"] = "file"
    names: tuple[str, ...] = ()


def _same_file(a: Path, b: Path) -> bool:
    if a == b:
        return True
    try:
        sa, sb = a.stat(), b.stat()
    except OSError:
        return False
    return (sa.st_dev, sa.st_ino) == (sb.st_dev, sb.st_ino)


def _probe_dir(directory: Path, option: str, path: PathLike) -> None:
    """Refuse ``path`` unless ``directory`` accepts a new file (created and removed)."""
    try:
        fd, tmp = tempfile.mkstemp(prefix=".encircle-probe.", dir=directory)
    except OSError as exc:
        raise FileCheckError(
            f"{option} {path}: cannot write in {directory}: {exc.strerror or exc}"
        ) from None
    os.close(fd)
    with contextlib.suppress(OSError):
        os.unlink(tmp)


def _check_text(option: str, path: PathLike) -> Path:
    text = os.fspath(path)
    if text == "":
        raise FileCheckError(f"{option}: the path is empty")
    if text == "-":
        raise FileCheckError(
            f"{option} -: writing to stdout is not supported; give a file name "
            "(--json prints a document on stdout)"
        )
    return Path(text)


#: Directories that the checked outputs will create (see :func:`created_directories`).
_TO_CREATE: list[Path] = []


def created_directories() -> list[Path]:
    """The directories that outputs checked since the last :func:`reset_created` will
    create and that exist now (the command line reports them after a success)."""
    return [d for d in dict.fromkeys(_TO_CREATE) if d.is_dir()]


def reset_created() -> None:
    """Forget the directories recorded by :func:`check_outputs`."""
    _TO_CREATE.clear()


def _existing_ancestor(option: str, path: PathLike, directory: Path) -> Path:
    """The nearest existing ancestor of ``directory`` (itself included); the missing
    ones are recorded to be reported as created."""
    missing: list[Path] = []
    current = directory
    while not current.exists():
        if current.is_symlink():
            raise FileCheckError(f"{option} {path}: {current} is a dangling symlink")
        missing.append(current)
        if current.parent == current:
            break
        current = current.parent
    if not current.is_dir():
        raise FileCheckError(f"{option} {path}: {current} is not a directory")
    _TO_CREATE.extend(reversed([m.absolute() for m in missing]))
    return current


def _check_parent(option: str, path: PathLike, target: Path) -> Path:
    parent = target.parent if str(target.parent) else Path(".")
    return _existing_ancestor(option, path, parent)


def _check_file(out: Output, target: Path) -> list[Path]:
    """Check one file output; return the resolved paths it writes."""
    try:
        st = target.stat()
    except FileNotFoundError:
        st = None
    except OSError as exc:
        raise FileCheckError(f"{out.option} {out.path}: {exc.strerror or exc}") from None
    if st is not None:
        mode = st.st_mode
        if stat.S_ISDIR(mode):
            raise FileCheckError(f"{out.option} {out.path}: is a directory, not a file")
        if stat.S_ISCHR(mode) or stat.S_ISFIFO(mode):
            if not os.access(target, os.W_OK):
                raise FileCheckError(f"{out.option} {out.path}: not writable")
            return [target.resolve()]
        if not stat.S_ISREG(mode):
            raise FileCheckError(
                f"{out.option} {out.path}: is not a regular file (a block device or socket)"
            )
        if out.kind == "append" and not os.access(target, os.W_OK):
            raise FileCheckError(f"{out.option} {out.path}: not writable")
    parent = _check_parent(out.option, out.path or "", target)
    if out.kind == "file" or st is None:
        _probe_dir(parent, out.option, out.path or "")
    return [target.resolve()]


def _check_dir(out: Output, target: Path) -> list[Path]:
    if target.exists():
        if not target.is_dir():
            raise FileCheckError(f"{out.option} {out.path}: exists and is not a directory")
        directory = target
    else:
        directory = _existing_ancestor(out.option, out.path or "", target)
    _probe_dir(directory, out.option, out.path or "")
    for name in out.names:
        inside = target / name
        if inside.is_symlink() or (inside.exists() and not inside.is_file()):
            raise FileCheckError(
                f"{out.option} {out.path}: {inside} exists and is not a regular file"
            )
    return [(target / name).resolve() for name in out.names] or [target.resolve()]


def check_outputs(
    outputs: Iterable[Output], inputs: Iterable[tuple[str, PathLike | None]] = ()
) -> None:
    """Refuse, with one line, outputs that cannot be written or would destroy an input.

    Call it before any work; see the module docstring for the policy.  ``inputs`` are
    ``(option, path)`` pairs of the files the command reads (``None`` entries skipped).

    Raises
    ------
    FileCheckError
        On the first problem found, naming the option and the path.
    """
    written: list[tuple[str, Path]] = []
    for out in outputs:
        if out.path is None:
            continue
        target = _check_text(out.option, out.path)
        paths = _check_dir(out, target) if out.kind == "dir" else _check_file(out, target)
        for p in paths:
            for other_opt, other in written:
                if _same_file(p, other) and not _is_stream(p):
                    raise FileCheckError(
                        f"{out.option} {out.path}: the same file as {other_opt} ({other})"
                    )
            written.append((out.option, p))
    for in_opt, in_path in inputs:
        if in_path is None or os.fspath(in_path) in ("", "-"):
            continue
        source = Path(in_path).resolve()
        for out_opt, p in written:
            if _same_file(p, source) and not _is_stream(p):
                raise FileCheckError(
                    f"{out_opt} would overwrite the input {in_path} ({in_opt}); "
                    "choose another output"
                )


def _is_stream(path: Path) -> bool:
    """Whether ``path`` is a character device or a FIFO (written as a stream)."""
    try:
        mode = path.stat().st_mode
    except OSError:
        return False
    return stat.S_ISCHR(mode) or stat.S_ISFIFO(mode)


# --------------------------------------------------------------------------- writing


def _default_mode() -> int:
    """The mode a plain ``open(path, "w")`` would give: 0o666 less the process umask."""
    umask = os.umask(0)
    os.umask(umask)
    return 0o666 & ~umask


def _existing_kind(target: Path) -> Literal["none", "regular", "stream"]:
    """What is at ``target``; raise FileCheckError for what must never be replaced."""
    try:
        mode = target.lstat().st_mode
    except FileNotFoundError:
        return "none"
    if stat.S_ISLNK(mode):
        try:
            mode = target.stat().st_mode
        except FileNotFoundError:
            return "none"  # a dangling symlink is replaced like a missing file
    if stat.S_ISREG(mode):
        return "regular"
    if stat.S_ISCHR(mode) or stat.S_ISFIFO(mode):
        return "stream"
    what = "a directory" if stat.S_ISDIR(mode) else "not a regular file"
    raise FileCheckError(f"{target}: is {what}; refusing to replace it")


def _write_stream(target: Path, data: bytes) -> None:
    """Write ``data`` to an existing character device or FIFO (no create, no replace)."""
    try:
        fd = os.open(target, os.O_WRONLY | os.O_NOCTTY)
        try:
            view = memoryview(data)
            while view:
                n = os.write(fd, view)
                view = view[n:]
        finally:
            os.close(fd)
    except OSError as exc:
        raise FileCheckError(f"{target}: cannot write: {exc.strerror or exc}") from None


def atomic_write_bytes(
    path: PathLike, data: bytes, mode: int | None = None, *, durable: bool = True
) -> None:
    """Write ``data`` to ``path`` atomically; ``mode`` sets permissions (e.g. ``0o600``).

    An existing character device or FIFO at ``path`` is written as a stream; a directory,
    block device or socket is refused (:class:`FileCheckError`).  ``durable=False`` skips
    the fsync before the rename: readers still see the old or the new content, never a
    part, but a power cut may lose the write (for a status snapshot rewritten every
    second).
    """
    target = Path(path)
    if _existing_kind(target) == "stream":
        _write_stream(target, data)
        return
    target.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent)
    try:
        os.fchmod(fd, _default_mode() if mode is None else mode)
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            if durable:
                os.fsync(fh.fileno())
        os.replace(tmp, target)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


def atomic_write_text(
    path: PathLike, text: str, mode: int | None = None, *, durable: bool = True
) -> None:
    """Write ``text`` (UTF-8) to ``path`` atomically (see :func:`atomic_write_bytes`)."""
    atomic_write_bytes(path, text.encode("utf-8"), mode=mode, durable=durable)


@contextlib.contextmanager
def atomic_output_path(path: PathLike) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; on success it is renamed to ``path``.

    For writers that want a file name (``matplotlib.savefig``, PIL, ``csv``): on any
    exception the temporary file is removed and ``path`` is left untouched.  If ``path``
    is a character device or FIFO the finished file is copied into it as a stream.
    """
    target = Path(path)
    stream = _existing_kind(target) == "stream"
    where = Path(tempfile.gettempdir()) if stream else target.parent
    where.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{target.stem}.", suffix=target.suffix, dir=where)
    os.fchmod(fd, _default_mode())  # mkstemp creates 0600; outputs get ordinary permissions
    os.close(fd)
    try:
        yield Path(tmp)
        if stream:
            _write_stream(target, Path(tmp).read_bytes())
            os.unlink(tmp)
        else:
            os.replace(tmp, target)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


def _check_moves(stage: Path, target: Path) -> list[tuple[Path, Path]]:
    """The (source, destination) file moves of a staged directory, all checked first."""
    if target.exists() and not target.is_dir():
        raise FileCheckError(f"{target}: exists and is not a directory")
    moves: list[tuple[Path, Path]] = []
    for src in sorted(stage.rglob("*")):
        dst = target / src.relative_to(stage)
        if src.is_dir():
            if dst.exists() and not dst.is_dir():
                raise FileCheckError(f"{dst}: exists and is not a directory")
            continue
        if _existing_kind(dst) == "stream":
            raise FileCheckError(f"{dst}: is a device or FIFO, not a regular file")
        moves.append((src, dst))
    return moves


@contextlib.contextmanager
def staged_output_dir(path: PathLike) -> Iterator[Path]:
    """Yield a fresh staging directory whose files are moved into ``path`` on success.

    Files already in ``path`` that the command does not produce are kept; files it does
    produce are replaced one by one with ``os.replace`` (after checking that none of them
    is a directory, device or FIFO).  On failure the staging directory is deleted and
    ``path`` is unchanged (it is not even created).
    """
    target = Path(path)
    if target.exists() and not target.is_dir():
        raise FileCheckError(f"{target}: exists and is not a directory")
    parent = target.parent if str(target.parent) else Path(".")
    parent.mkdir(parents=True, exist_ok=True)
    stage = Path(tempfile.mkdtemp(prefix=f".{target.name}.", suffix=".staging", dir=parent))
    try:
        yield stage
        moves = _check_moves(stage, target)
        target.mkdir(parents=True, exist_ok=True)
        for src, dst in moves:
            dst.parent.mkdir(parents=True, exist_ok=True)
            os.replace(src, dst)
    finally:
        shutil.rmtree(stage, ignore_errors=True)
