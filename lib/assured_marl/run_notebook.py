"""Run one notebook as ``make figures`` does, and print one line with its time.

``python -m assured_marl.run_notebook notebooks/03_assured_learning.ipynb -p episodes 50``
executes the notebook through papermill into ``build/notebooks/`` (atomically: a failed run
leaves the previous executed copy as it was) and prints ``03_assured_learning  ok  612.3 s``.

The kernel talks to papermill over IPC (a Unix socket) rather than TCP: nothing leaves the
machine either way, but over TCP ipykernel prints a warning about unencrypted transport on
every notebook, which tells a newcomer nothing about their figures.
"""

from __future__ import annotations

import argparse
import ast
import os
import signal
import sys
import tempfile
import time
from pathlib import Path

from .paths import BUILD, anchored


def _ipc_kernel_manager(sockets: Path):
    """A kernel manager whose kernel listens on Unix sockets in ``sockets``, a folder of its own.

    With IPC, jupyter_client names the sockets ``<ip>-<port>`` and picks the first free ports;
    the default ``ip`` is ``kernel-ipc`` in the current folder, so two notebooks started at once
    (``make figures`` runs two) can pick the same sockets, and then each kernel receives the
    other's messages, which it refuses as badly signed, and a client waits for a reply for ever.
    """
    from jupyter_client.manager import AsyncKernelManager

    class IPCKernelManager(AsyncKernelManager):
        def __init__(self, **kwargs):
            super().__init__(**kwargs)
            self.transport = "ipc"
            self.ip = str(sockets / "kernel")

        async def _async_interrupt_kernel(self) -> None:
            # jupyter_client sends SIGINT before every shutdown request; a kernel that is just
            # then handling a message (a widget's, in notebook 04) logs "KeyboardInterrupt caught
            # in kernel" on the terminal. The shutdown request is handled without it.
            if not self.shutting_down:
                await super()._async_interrupt_kernel()

    return IPCKernelManager


def _parameter(text: str):
    """A ``-p NAME VALUE`` value as papermill's CLI reads it: a Python literal, else a string."""
    try:
        return ast.literal_eval(text)
    except (ValueError, SyntaxError):
        return text


def failed_copy(notebook: Path, output_dir: Path) -> Path:
    """Where a failed run's executed copy is kept, for the user to open at the failing cell."""
    return output_dir / f"{notebook.stem}.failed.ipynb"


_INTERRUPTED: list[int] = []
"""Ctrl-C seen while a notebook ran (:func:`_on_interrupt`): the run is not "ok", whatever papermill says."""


def _on_interrupt(signum, frame):
    _INTERRUPTED.append(signum)
    raise KeyboardInterrupt


def run(notebook: Path, output_dir: Path, parameters: dict) -> Path:
    """Execute ``notebook`` into ``output_dir``.

    The executed copy replaces the previous one only when every cell succeeded; a failed run's
    copy goes to :func:`failed_copy` instead.
    """
    import papermill

    output_dir.mkdir(parents=True, exist_ok=True)
    partial = output_dir / f".{notebook.stem}.tmp.ipynb"
    # a Unix socket's path holds at most 107 bytes, so the folder is short, whatever TMPDIR is
    sockets = tempfile.TemporaryDirectory(prefix="am-kernel-", dir="/tmp" if os.path.isdir("/tmp") else None)
    try:
        papermill.execute_notebook(
            str(notebook),
            str(partial),
            parameters=parameters,
            cwd=str(notebook.parent),
            kernel_name="python3",
            progress_bar=False,
            start_timeout=300,  # a loaded 2-core machine can take minutes to start a kernel
            kernel_manager_class=_ipc_kernel_manager(Path(sockets.name)),
        )
        if _INTERRUPTED:  # papermill can swallow a Ctrl-C that lands between two cells
            raise KeyboardInterrupt
    except BaseException:
        if partial.exists():
            partial.replace(failed_copy(notebook, output_dir))
        raise
    finally:
        sockets.cleanup()
    failed_copy(notebook, output_dir).unlink(missing_ok=True)
    return partial.replace(output_dir / notebook.name)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m assured_marl.run_notebook", description=__doc__.splitlines()[0])
    parser.add_argument("notebook", help="the notebook to run (relative to the repository root or absolute)")
    parser.add_argument("-p", nargs=2, action="append", default=[], metavar=("NAME", "VALUE"), help="a parameter")
    parser.add_argument("--output-dir", default=str(BUILD / "notebooks"), help="where the executed copy goes")
    args = parser.parse_args(argv)
    notebook = anchored(args.notebook)
    if not notebook.is_file():
        print(f"error: {args.notebook}: notebook: no such file", file=sys.stderr)
        return 1
    import logging

    logging.getLogger("papermill").setLevel(logging.ERROR)
    # SIGTERM (make stopping, a CI timeout) unwinds like an error: the kernel's sockets are removed
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))
    signal.signal(signal.SIGINT, _on_interrupt)
    start = time.perf_counter()
    try:
        run(notebook, anchored(args.output_dir), {name: _parameter(value) for name, value in args.p})
    except KeyboardInterrupt:
        copy = failed_copy(notebook, anchored(args.output_dir))
        kept = f" (executed copy: {copy})" if copy.exists() else ""
        print(f"{notebook.stem:<22} interrupted {time.perf_counter() - start:4.1f} s{kept}")
        return 130
    except Exception as exc:  # a failing cell: papermill's message names the cell and its exception
        if _INTERRUPTED:  # the kernel's cell was interrupted too, and failed on it
            print(f"{notebook.stem:<22} interrupted {time.perf_counter() - start:4.1f} s")
            return 130
        lines = [line for line in str(exc).splitlines() if line.strip()]
        cause = lines[-1] if lines else repr(exc)
        copy = failed_copy(notebook, anchored(args.output_dir))
        print(f"{notebook.stem:<22} FAILED {time.perf_counter() - start:4.1f} s: {cause} (executed copy: {copy})")
        return 1
    print(f"{notebook.stem:<22} ok {time.perf_counter() - start:8.1f} s", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
