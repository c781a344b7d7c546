"""Writing output files without destroying anything: results, plant status, sweep summaries.

Both processes write files a user names (the controller's ``--out``, the plant's
``--status-out``), so the rule lives here, in the one layer both already use.

The rule
--------
* A new path, or an existing **regular file**, is written atomically: a temporary
  file in the same folder, flushed and ``fsync``-ed, then renamed over the target.
  A reader never sees half a file; an existing file keeps its permissions.
* A **symlink** writes its target (by the same rule); the link stays a link.
* An existing path that is **not a regular file** (a character device such as
  ``/dev/null``, a FIFO, ``/dev/stdout``) is opened and written in place, never
  replaced: ``--out /dev/null`` discards, ``--out /dev/stdout`` prints. Anything
  under ``/dev/`` or ``/proc/`` is treated this way even when it resolves to a
  regular file (``/dev/stdout`` redirected to a file appends to it).
* A FIFO with no reader is waited for up to ``fifo_timeout`` seconds, then the
  write fails (:class:`OutputError`) rather than hanging for ever.

:func:`check_output_path` is the same rule asked before any work starts: it
creates (and removes) a probe file where the atomic write will put its temporary
file, so a read-only or immutable folder, a parent that is a file or a path that
is a folder is reported in a second, not after a ten-hour run. :func:`output_file`
and :func:`output_folder` are that check as option parsers: a command declares it
once, on its option's row, and a bad path is a usage error (exit 2) before anything runs.

If the write fails anyway (the disk filled during the run), :func:`write_or_keep`
puts the data in a new file in the temp folder (:func:`fallback_path`) and says
where, so the caller can report "not written; kept in X" and exit with its
"results not written" code instead of losing them.
"""

from __future__ import annotations

import errno
import os
import stat
import tempfile
import time
from pathlib import Path
from typing import Callable

# Paths that name streams and devices even when they resolve to a file.
_IN_PLACE_PREFIXES = ("/dev/", "/proc/")


class OutputError(OSError):
    """An output path that cannot be written; ``str()`` is one line naming it and why."""


def _reason(exc: BaseException) -> str:
    if isinstance(exc, OSError) and exc.strerror:
        return exc.strerror
    return str(exc) or type(exc).__name__


def _target(path: Path) -> Path:
    """The path a write lands on: a symlink's final target, else the path itself."""
    return Path(os.path.realpath(path)) if path.is_symlink() else path


def _in_place(path: Path, target: Path) -> bool:
    if str(path).startswith(_IN_PLACE_PREFIXES):
        return True
    try:
        st = target.stat()
    except OSError:  # absent, or a parent that is not a folder: nothing to write in place
        return False
    return not stat.S_ISREG(st.st_mode) and not stat.S_ISDIR(st.st_mode)


def _nearest_existing_parent(path: Path) -> Path:
    parent = path.parent
    while not parent.exists() and parent != parent.parent:
        parent = parent.parent
    return parent


def check_output_path(path: str | Path, what: str = "--out", *, directory: bool = False) -> Path:
    """Raise :class:`OutputError` (``"{what}: {path}: why"``) unless ``path`` can be written.

    ``directory``: the path is a folder the caller fills (``snpid sweep --out``).
    Creates missing parent folders only as far as it must to probe them, and removes
    everything it created.
    """
    p = Path(path)
    if str(p) == "":
        raise OutputError(f"{what}: empty path")
    target = _target(p)
    if directory:
        if target.exists() and not target.is_dir():
            raise OutputError(f"{what}: {p}: exists and is not a folder")
        probe_dir = target if target.is_dir() else _nearest_existing_parent(target)
        if not probe_dir.is_dir():
            raise OutputError(f"{what}: {p}: {probe_dir} is not a folder")
        _probe(probe_dir, p, what)
        return p
    if target.is_dir():
        raise OutputError(f"{what}: {p}: is a folder, not a file")
    if _in_place(p, target):
        try:
            st = target.stat()
        except OSError as exc:
            raise OutputError(f"{what}: {p}: {_reason(exc)}") from None
        if stat.S_ISSOCK(st.st_mode):
            raise OutputError(f"{what}: {p}: is a socket, not something a file can be written to")
        if not os.access(target, os.W_OK):
            raise OutputError(f"{what}: {p}: permission denied")
        return p
    parent = _nearest_existing_parent(target)
    if not parent.is_dir():
        raise OutputError(f"{what}: {p}: {parent} is not a folder")
    _probe(parent, p, what)
    return p


def _probe(folder: Path, shown: Path, what: str) -> None:
    """Create, write and remove a small file in ``folder``: the real test of writability."""
    try:
        fd, tmp = tempfile.mkstemp(prefix=".snpid-probe-", dir=folder)
    except OSError as exc:
        raise OutputError(f"{what}: {shown}: cannot create files in {folder}: {_reason(exc)}") from None
    try:
        with os.fdopen(fd, "wb") as handle:
            handle.write(b"snpid\n")
            handle.flush()
            os.fsync(handle.fileno())
    except OSError as exc:
        raise OutputError(f"{what}: {shown}: cannot write in {folder}: {_reason(exc)}") from None
    finally:
        try:
            os.unlink(tmp)
        except OSError:
            pass


def write_output(path: str | Path, data: bytes | str, *, what: str = "output", fifo_timeout: float = 10.0) -> Path:
    """Write ``data`` to ``path`` by the rule above; return the path written. Raises :class:`OutputError`."""
    p = Path(path)
    payload = data.encode() if isinstance(data, str) else bytes(data)
    target = _target(p)
    try:
        if _in_place(p, target):
            _write_in_place(p, payload, fifo_timeout)  # opening follows a symlink
        else:
            _write_atomic(target, payload)
    except OutputError:
        raise
    except OSError as exc:
        raise OutputError(f"{what}: {p}: {_reason(exc)}") from None
    return p


def _write_atomic(target: Path, payload: bytes) -> None:
    target.parent.mkdir(parents=True, exist_ok=True)
    try:
        mode = stat.S_IMODE(target.stat().st_mode)
    except FileNotFoundError:
        umask = os.umask(0)
        os.umask(umask)
        mode = 0o666 & ~umask
    fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent)
    try:
        with os.fdopen(fd, "wb") as handle:
            handle.write(payload)
            handle.flush()
            os.fsync(handle.fileno())
        os.chmod(tmp, mode)
        os.replace(tmp, target)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise


def _write_in_place(target: Path, payload: bytes, fifo_timeout: float) -> None:
    flags = os.O_WRONLY | os.O_APPEND | getattr(os, "O_CLOEXEC", 0)
    is_fifo = stat.S_ISFIFO(os.stat(target).st_mode)
    if is_fifo:
        # O_NONBLOCK: open fails with ENXIO while nobody reads; wait for a reader, then write blocking
        deadline = time.monotonic() + fifo_timeout
        while True:
            try:
                fd = os.open(target, flags | os.O_NONBLOCK)
                break
            except OSError as exc:
                if exc.errno != errno.ENXIO:
                    raise
                if time.monotonic() >= deadline:
                    raise OutputError(f"output: {target}: a FIFO with no reader for {fifo_timeout:g} s") from None
                time.sleep(0.05)
        os.set_blocking(fd, True)
    else:
        fd = os.open(target, flags)
    with os.fdopen(fd, "wb") as handle:
        handle.write(payload)
        handle.flush()


def fallback_path(name: str) -> Path:
    """Where results go when their destination failed: a new file in the temp folder, named."""
    fd, tmp = tempfile.mkstemp(prefix=f"snpid-unsaved-{Path(name).stem}-", suffix=Path(name).suffix or ".json")
    os.close(fd)
    return Path(tmp)


def output_file(what: str) -> Callable[[str], Path]:
    """An option parser: the text as a Path that :func:`check_output_path` accepts, else ValueError (one line)."""

    def parse(text: str) -> Path:
        try:
            return check_output_path(text, what)
        except OutputError as exc:
            raise ValueError(str(exc).removeprefix(f"{what}: ")) from None

    return parse


def output_folder(what: str) -> Callable[[str], Path]:
    """:func:`output_file` for a folder the command fills (``snpid sweep --out``)."""

    def parse(text: str) -> Path:
        try:
            return check_output_path(text, what, directory=True)
        except OutputError as exc:
            raise ValueError(str(exc).removeprefix(f"{what}: ")) from None

    return parse


def write_or_keep(path: str | Path, data: bytes | str, *, what: str = "results") -> tuple[Path, str | None]:
    """Write ``data`` to ``path``; if that fails, to a :func:`fallback_path` file instead.

    Returns ``(where the data is, None)`` or ``(the fallback file, one line: what failed and
    where the data is kept)``. Raises :class:`OutputError` only if the fallback fails too.
    """
    try:
        return write_output(path, data, what=what), None
    except OutputError as exc:
        first = str(exc)
    try:
        kept = fallback_path(Path(path).name or what)
        write_output(kept, data, what=what)
    except OSError as exc:
        raise OutputError(f"{first}; and no fallback file could be written either ({_reason(exc)})") from None
    return kept, f"{first}; kept in {kept}"
