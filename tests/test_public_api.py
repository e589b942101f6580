"""The public API is what the README documents: every name imports from the package."""

from __future__ import annotations

import assured_marl


def test_every_public_name_imports():
    for name in assured_marl.__all__:
        assert getattr(assured_marl, name) is not None, name
    from assured_marl import make_env, run_experiment, run_stage2  # noqa: F401  the README's names


def test_make_env_from_the_package_is_the_simulator(paper_domain):
    from assured_marl import make_env

    env = make_env(paper_domain)
    assert env.possible_agents == ["robot_1", "robot_2"]


def test_the_command_line_starts_without_the_simulator_or_pandas():
    # `assured-marl --help` and `abstract` build the whole parser, learn's flags included, from
    # the config dataclasses: none of that may pull in PettingZoo, Gymnasium or pandas
    import subprocess
    import sys

    code = (
        "import sys, contextlib, io\n"
        "from assured_marl.cli import main\n"
        "with contextlib.redirect_stdout(io.StringIO()), contextlib.suppress(SystemExit):\n"
        "    main(['--help'])\n"
        "print(sorted({m.split('.')[0] for m in sys.modules} & {'pettingzoo', 'gymnasium', 'pandas'}))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"
