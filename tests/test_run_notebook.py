"""The figures runner's kernels listen on sockets of their own (two notebooks run at once)."""

from __future__ import annotations

from assured_marl.run_notebook import _ipc_kernel_manager


def test_each_kernel_gets_unix_sockets_in_a_folder_of_its_own(tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    ka, kb = _ipc_kernel_manager(a)(kernel_name="python3"), _ipc_kernel_manager(b)(kernel_name="python3")
    assert ka.transport == kb.transport == "ipc"
    assert ka.ip == str(a / "kernel") and kb.ip == str(b / "kernel")  # never the shared default, ./kernel-ipc


def _notebook(path, source: str):
    import nbformat

    nb = nbformat.v4.new_notebook()
    nb.cells = [
        nbformat.v4.new_code_cell("wait = 1", metadata={"tags": ["parameters"]}),
        nbformat.v4.new_code_cell(source),
    ]
    nb.metadata["kernelspec"] = {"name": "python3", "display_name": "Python 3", "language": "python"}
    nbformat.write(nb, path)
    return path


def _runner(notebook, out, *params):
    import subprocess
    import sys

    cmd = [sys.executable, "-m", "assured_marl.run_notebook", str(notebook), "--output-dir", str(out), *params]
    return subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)


def test_ctrl_c_is_never_reported_ok_and_keeps_no_executed_copy(tmp_path):
    import os
    import signal
    import time

    marker = tmp_path / "started"
    nb = _notebook(
        tmp_path / "slow.ipynb", f"import pathlib, time\npathlib.Path({str(marker)!r}).touch()\ntime.sleep(wait)"
    )
    proc = _runner(nb, tmp_path / "out", "-p", "wait", "60")
    deadline = time.time() + 300
    while not marker.exists() and time.time() < deadline and proc.poll() is None:
        time.sleep(0.2)
    assert marker.exists(), proc.communicate()
    os.killpg(proc.pid, signal.SIGINT)  # what a terminal's Ctrl-C sends: the runner and its kernel
    out, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, (out, err)
    assert "interrupted" in out and " ok " not in out
    assert not (tmp_path / "out" / "slow.ipynb").exists()


def test_a_notebook_that_runs_whole_is_ok_and_its_copy_is_written(tmp_path):
    nb = _notebook(tmp_path / "quick.ipynb", "result = wait * 2")
    proc = _runner(nb, tmp_path / "out", "-p", "wait", "3")
    out, err = proc.communicate(timeout=300)
    assert proc.returncode == 0, (out, err)
    assert out.split()[:2] == ["quick", "ok"]
    import nbformat

    executed = nbformat.read(tmp_path / "out" / "quick.ipynb", as_version=4)
    assert any("wait = 3" in c.source for c in executed.cells)  # papermill's injected parameters


def test_a_finished_kernel_is_shut_down_without_an_interrupt(tmp_path):
    # jupyter_client's default sends SIGINT before the shutdown request; a kernel busy with a
    # message then logs "KeyboardInterrupt caught in kernel" on the newcomer's terminal
    marker = tmp_path / "interrupted"
    nb = _notebook(
        tmp_path / "quiet.ipynb",
        "import pathlib, signal\n"
        "kernel = get_ipython().kernel\n"
        "kernel.pre_handler_hook = kernel.post_handler_hook = lambda: None  # keep this cell's handler\n"
        f"signal.signal(signal.SIGINT, lambda *_: pathlib.Path({str(marker)!r}).touch())",
    )
    proc = _runner(nb, tmp_path / "out")
    out, err = proc.communicate(timeout=300)
    assert proc.returncode == 0, (out, err)
    assert not marker.exists() and "KeyboardInterrupt" not in out + err
