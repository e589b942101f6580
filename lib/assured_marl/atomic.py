"""Atomic file writes: a failed run never leaves a half-written result behind."""

from __future__ import annotations

import fcntl
import json
import os
import re
import shutil
import tempfile
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from assured_marl.errors import OutputError


def write_text(path: str | Path, text: str) -> Path:
    """Write ``text`` to ``path`` through a temporary file in the same folder and a rename."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=temporary_prefix(path), suffix=".tmp")
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            fh.write(text)
        mask = os.umask(0)
        os.umask(mask)
        os.chmod(tmp, 0o666 & ~mask)  # mkstemp makes 0600; the result follows the umask
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


TEMPORARY_MARK = "assured-marl"
"""In the name of every temporary file or folder this project makes beside an output:
``.<output name>.assured-marl-<pid>-<random>``, so that a later run can tell its own leftovers
(of a killed run) from the user's files."""

_LEFTOVER = re.compile(rf"\.{TEMPORARY_MARK}-(\d+)-[A-Za-z0-9_]{{8}}(\.tmp)?$")


def temporary_prefix(path: Path) -> str:
    """The start of the name of a temporary file or folder made beside ``path`` by this process."""
    return f".{Path(path).name}.{TEMPORARY_MARK}-{os.getpid()}-"


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def clean_leftovers(path: str | Path) -> list[Path]:
    """Remove what a killed run left beside ``path``: temporary files and folders that this
    project's naming marks as its own (:func:`temporary_prefix`) and whose process is dead. A
    committed set of outputs (:mod:`assured_marl.output_set`) is finished instead of removed.
    Nothing else is touched. Called under :func:`output_lock`, so no live run is writing them."""
    from assured_marl.output_set import JOURNAL, roll_forward  # it writes with this module

    path = Path(path)
    removed = []
    try:
        entries = list(path.parent.iterdir())
    except OSError:
        return removed
    for p in entries:
        m = _LEFTOVER.search(p.name)
        if not (m and p.name.startswith(f".{path.name}.") and not _alive(int(m.group(1)))):
            continue
        if p.is_dir() and (p / JOURNAL).is_file():  # a committed set of outputs: finish it
            roll_forward(p)
        elif p.is_dir() and not p.is_symlink():
            shutil.rmtree(p, ignore_errors=True)
        else:
            p.unlink(missing_ok=True)
        removed.append(p)
    return removed


def write_json(path: str | Path, obj: Any) -> Path:
    """Write ``obj`` as JSON, atomically: indented, except that a long list of records under a
    top-level key (a policy's or mask's ``states``) gets one record per line, which reads as
    well and writes several times faster."""
    if isinstance(obj, dict) and any(isinstance(v, list) and len(v) > 50 for v in obj.values()):
        parts = []
        for k, v in obj.items():
            if isinstance(v, list) and len(v) > 50:
                body = "[\n" + ",\n".join("    " + json.dumps(x) for x in v) + "\n  ]"
            else:
                body = json.dumps(v)
            parts.append(f"  {json.dumps(k)}: {body}")
        return write_text(path, "{\n" + ",\n".join(parts) + "\n}\n")
    return write_text(path, json.dumps(obj, indent=2, sort_keys=False) + "\n")


MANIFEST = ".assured-marl.json"
"""The file that marks a folder as an output of this project, listing the files it wrote."""


def check_output_directory(path: str | Path, *, force: bool = False) -> None:
    """Refuse, in one line, to replace a folder that holds anything this project did not write.

    A folder is ours when its manifest lists every file in it. ``force`` replaces it anyway.
    """
    path = Path(path)
    if force or not path.exists():
        return
    if not path.is_dir():
        raise OutputError(f"{path}: output: exists and is not a folder (use another -o, or --force to replace it)")
    present = {p.name for p in path.iterdir()}
    if not present:
        return
    try:
        ours = set(json.loads((path / MANIFEST).read_text())["files"]) | {MANIFEST}
    except (OSError, ValueError, KeyError, TypeError):
        raise OutputError(
            f"{path}: output: folder holds files this command did not write (got {sorted(present)[:3]}...; use an empty or new folder, or --force)"
        ) from None
    foreign = sorted(present - ours)
    if foreign:
        raise OutputError(
            f"{path}: output: folder holds files this command did not write (got {foreign[:3]}; use an empty or new folder, or --force)"
        )


@contextmanager
def output_lock(path: str | Path):
    """Hold ``path``'s output for one command: a second command writing the same output at the
    same time fails at once, in one line, instead of racing the first to the rename.

    The lock is a file beside the output, ``.<name>.lock``, holding the pid of its command and
    removed when the command ends. The lock is the kernel's (``flock``), so a lock file left by
    a killed command blocks nobody; the next command takes it over, removes the killed run's
    temporary files and folders (:func:`clean_leftovers`), and removes the lock file at its end.
    """
    path = Path(path).resolve()  # `-o .` locks beside the folder, not inside it
    path.parent.mkdir(parents=True, exist_ok=True)
    lock = path.parent / f".{path.name}.lock"
    while True:
        fd = os.open(lock, os.O_CREAT | os.O_RDWR, 0o666)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.read(fd, 20).decode("ascii", "replace").strip()
            os.close(fd)
            raise OutputError(
                f"{path}: output: another assured-marl command is writing it now ({f'pid {holder}, ' if holder.isdigit() else ''}lock {lock.name}); wait for it, or use another -o"
            ) from None
        try:
            same = os.fstat(fd).st_ino == os.stat(lock).st_ino
        except FileNotFoundError:
            same = False
        if same:
            break
        os.close(fd)  # the holder removed the file between our open and our lock: take the new one
    try:
        os.ftruncate(fd, 0)
        os.write(fd, f"{os.getpid()}\n".encode())
        clean_leftovers(path)
        try:
            yield
        finally:
            lock.unlink(missing_ok=True)
    finally:
        os.close(fd)


def _exchange(a: Path, b: Path) -> bool:
    """Swap two paths in one atomic step (Linux ``renameat2`` with ``RENAME_EXCHANGE``)."""
    import ctypes

    try:
        libc = ctypes.CDLL(None, use_errno=True)
        renameat2 = libc.renameat2
    except (OSError, AttributeError):
        return False
    at_fdcwd, rename_exchange = -100, 2
    return renameat2(at_fdcwd, os.fsencode(a), at_fdcwd, os.fsencode(b), rename_exchange) == 0


@contextmanager
def replaced_directory(path: str | Path, *, command: str = "assured-marl", force: bool = False):
    """Yield a temporary folder beside ``path``; on success it replaces ``path`` whole, on any
    error it is removed and ``path`` is left as it was.

    The new folder is complete, with its manifest, before anything of the old one moves: the two
    are then swapped in one atomic step, so a kill at any moment leaves either the old result or
    the new one at ``path``, whole. A folder holding files this project did not write is refused
    (:func:`check_output_directory`) unless ``force``.
    """
    path = Path(path)
    check_output_directory(path, force=force)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(dir=path.parent, prefix=temporary_prefix(path)))
    try:
        yield tmp
        files = sorted(p.name for p in tmp.iterdir())
        write_json(tmp / MANIFEST, {"command": command, "files": files})
        _umask_modes(tmp)
        if path.exists() and _exchange(tmp, path):
            shutil.rmtree(tmp, ignore_errors=True)  # now the old result
            return
        if path.exists():  # no atomic exchange here: move the old one aside first
            old = Path(tempfile.mkdtemp(dir=path.parent, prefix=temporary_prefix(path)))
            old.rmdir()
            path.rename(old)
            tmp.rename(path)
            shutil.rmtree(old, ignore_errors=True)
        else:
            tmp.rename(path)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def _umask_modes(folder: Path) -> None:
    """Give a folder made by ``mkdtemp`` (0700) and its files the modes the umask asks for."""
    mask = os.umask(0)
    os.umask(mask)
    folder.chmod(0o777 & ~mask)
    for p in folder.iterdir():
        if p.is_file():
            p.chmod(0o666 & ~mask)
