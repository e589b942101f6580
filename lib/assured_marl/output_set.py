"""Several outputs of one command, beside each other, replaced as one unit.

``learn`` writes a results CSV, its configuration, its evaluation and a folder of policies: four
paths that no single rename can swap. They are written whole into one hidden temporary folder
beside them; a journal written last (atomically) commits the set; then each is moved into place.
A run killed before the journal leaves the old set untouched (and its temporary folder is removed
by the next run); a run killed after it is finished by the next run that takes the output's lock (:func:`roll_forward`), so the
outputs are always, after at most one more command, the old set or the new one, whole. In the
instant between two moves a reader can see a mixture: the run record (``run.json``) holds every
file's hash, and ``certify`` refuses a mixture.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import tempfile
from contextlib import contextmanager
from pathlib import Path

from assured_marl.atomic import temporary_prefix, write_json

JOURNAL = ".commit.json"
"""In a set's temporary folder: the names it replaces; its presence means the set is complete."""


@contextmanager
def replaced_set(anchor: str | Path, names: list[str]):
    """Yield a temporary folder beside ``anchor``; the caller writes into it the outputs named
    ``names`` (each a file or a folder, named as it is to be beside ``anchor``). On success they
    replace the outputs of those names, as one unit; an output in ``names`` that the caller did
    not write is removed (it belongs to the old set). On any error nothing beside ``anchor`` changes.

    Call it under :func:`~assured_marl.atomic.output_lock` of ``anchor``.
    """
    anchor = Path(anchor)
    tmp = Path(tempfile.mkdtemp(dir=anchor.parent, prefix=temporary_prefix(anchor)))
    try:
        yield tmp
        _umask_modes(tmp)
        present = [n for n in names if (tmp / n).exists()]
        write_json(tmp / JOURNAL, {"present": present, "absent": [n for n in names if n not in present]})
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    # committed: the moves run to the end even if Ctrl-C or SIGTERM comes now (it is acted on after)
    blocked = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT, signal.SIGTERM})
    try:
        roll_forward(tmp)
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, blocked)


def roll_forward(tmp: Path) -> None:
    """Move each output of a committed set (one whose :data:`JOURNAL` is written) into place
    beside ``tmp``. Safe to run again after a kill at any point: what has been moved is no
    longer in ``tmp``, and an old output moved aside waits in ``tmp`` until the end."""
    into = tmp.parent
    journal = json.loads((tmp / JOURNAL).read_text(encoding="utf-8"))
    for name in journal["present"]:
        new, target, old = tmp / name, into / name, tmp / f".old.{name}"
        if not new.exists():
            continue  # moved by an earlier, killed, roll forward
        if target.is_dir() and not target.is_symlink():
            if old.exists():
                _remove(old)
            target.rename(old)  # a folder cannot be replaced by a rename over it
        os.replace(new, target)
    for name in journal["absent"]:  # the old set's output the new set does not have
        _remove(into / name)
    shutil.rmtree(tmp, ignore_errors=True)


def _remove(p: Path) -> None:
    if p.is_dir() and not p.is_symlink():
        shutil.rmtree(p)
    else:
        p.unlink(missing_ok=True)


def _umask_modes(folder: Path) -> None:
    """Give the folders made by ``mkdtemp`` (0700) and the files the modes the umask asks for."""
    mask = os.umask(0)
    os.umask(mask)
    for p in [folder, *folder.rglob("*")]:
        p.chmod((0o777 if p.is_dir() else 0o666) & ~mask)


def policies_folder(results: str | Path) -> Path:
    """Where ``learn`` writes the learned policies of a results CSV."""
    results = Path(results)
    return results.with_name(results.stem + ".policies")


def certificates_path(results: str | Path) -> Path:
    """Where ``certify`` writes the certificates of a results CSV."""
    results = Path(results)
    return results.with_name(results.stem + ".certificates.csv")
