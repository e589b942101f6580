"""The figures runner's kernels listen on sockets of their own (two notebooks run at once)."""

from __future__ import annotations

from assured_marl.run_notebook import _ipc_kernel_manager


def test_each_kernel_gets_unix_sockets_in_a_folder_of_its_own(tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    ka, kb = _ipc_kernel_manager(a)(kernel_name="python3"), _ipc_kernel_manager(b)(kernel_name="python3")
    assert ka.transport == kb.transport == "ipc"
    assert ka.ip == str(a / "kernel") and kb.ip == str(b / "kernel")  # never the shared default, ./kernel-ipc
