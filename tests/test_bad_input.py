"""A catalogue of bad inputs and faults, run as a new user would run the commands: each gets a
one-line error naming the file, field or flag, exit code 1 (2 for infeasible bounds, 130 for an
interrupt), no traceback, and whatever the user had before is byte-identical afterwards."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from assured_marl.domain_loader import load_domain
from assured_marl.paths import DATA, ROOT

from .conftest import run_cli as _cli

HALLWAYS = str(DATA / "examples" / "two_hallways.yaml")
PAPER = str(DATA / "nuclear_plant.yaml")


def _snapshot(folder: Path) -> dict:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def _one_line_error(r, *words, code=1):
    assert r.returncode == code, (r.returncode, r.stderr)
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), r.stderr
    assert "Traceback" not in r.stderr
    for w in words:
        assert w in lines[0], (w, lines[0])
    return lines[0]


@pytest.fixture(scope="module")
def good_result(tmp_path_factory):
    """A feasible synthesis of the hand-solved example, to be protected."""
    out = tmp_path_factory.mktemp("good") / "synthesis"
    r = _cli("synthesise", HALLWAYS, "-o", out)
    assert r.returncode == 0, r.stderr
    return out


# ------------------------------------------------------------------------- output folders


def test_synthesise_refuses_a_folder_with_the_users_files(tmp_path):
    out = tmp_path / "mine"
    out.mkdir()
    (out / "notes.txt").write_text("my notes")
    before = _snapshot(out)
    _one_line_error(_cli("synthesise", HALLWAYS, "-o", out), str(out), "output", "--force")
    assert _snapshot(out) == before


def test_synthesise_refuses_the_current_folder(tmp_path):
    (tmp_path / "data.csv").write_text("1,2\n")
    before = _snapshot(tmp_path)
    _one_line_error(_cli("synthesise", HALLWAYS, "-o", ".", cwd=tmp_path), "output")
    assert _snapshot(tmp_path) == before


def test_synthesise_replaces_its_own_result_and_force_replaces_any(tmp_path, good_result):
    out = tmp_path / "s"
    assert _cli("synthesise", HALLWAYS, "-o", out).returncode == 0
    assert _cli("synthesise", HALLWAYS, "-o", out).returncode == 0  # its own: replaced
    (out / "extra.txt").write_text("x")
    assert _cli("synthesise", HALLWAYS, "-o", out).returncode == 1
    assert _cli("synthesise", HALLWAYS, "-o", out, "--force").returncode == 0
    assert not (out / "extra.txt").exists() and (out / "policy.json").exists()
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no stranded temporary folders


def test_an_infeasible_run_keeps_the_earlier_result(good_result):
    before = _snapshot(good_result)
    r = _cli("synthesise", HALLWAYS, "-o", good_result, "--c3", "0.01")
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert _snapshot(good_result) == before
    report = good_result.with_name(good_result.name + ".infeasible.json")
    assert json.loads(report.read_text())["status"] == "infeasible"


def test_a_killed_synthesis_leaves_the_old_result_whole(tmp_path):
    out = tmp_path / "s"
    assert _cli("synthesise", PAPER, "-o", out).returncode == 0
    before = _snapshot(out)
    p = subprocess.Popen(
        [sys.executable, "-m", "assured_marl.cli", "synthesise", PAPER, "-o", str(out)],
        cwd=ROOT,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    time.sleep(4.0)  # mid-synthesis
    p.kill()
    p.wait()
    assert _snapshot(out) == before


def test_ctrl_c_is_one_line_and_exit_130(tmp_path):
    p = subprocess.Popen(
        [sys.executable, "-m", "assured_marl.cli", "synthesise", PAPER, "-o", str(tmp_path / "s")],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        # a shell's background job starts with SIGINT ignored, and a child would inherit that:
        # give the command the terminal's default, as a user's Ctrl-C finds it
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    time.sleep(4.0)
    p.send_signal(signal.SIGINT)
    _, err = p.communicate(timeout=60)
    assert p.returncode == 130 and err.strip().splitlines() == ["interrupted"]
    assert not (tmp_path / "s").exists()


def test_generate_never_overwrites_a_domain_file(tmp_path):
    f = tmp_path / "plant.yaml"
    assert _cli("generate", "--robots", 2, "--rooms", 4, "-o", f).returncode == 0
    before = f.read_bytes()
    _one_line_error(_cli("generate", "--robots", 2, "--rooms", 4, "--battery", -5, "-o", f), "--battery", "-5")
    _one_line_error(_cli("generate", "--robots", 2, "--rooms", 5, "-o", f), str(f), "exists")
    assert f.read_bytes() == before
    assert _cli("generate", "--robots", 2, "--rooms", 5, "-o", f, "--force").returncode == 0


def test_generate_writes_the_bounds_it_is_given_and_says_so_in_the_header(tmp_path):
    f = tmp_path / "plant.yaml"
    r = _cli("generate", "--robots", 2, "--rooms", 5, "--c1", 0.86, "--c3", 0.19, "-o", f)
    assert r.returncode == 0, r.stderr
    c = load_domain(f).constraints
    assert (c.c1_finished, c.c2_battery, c.c3_risk) == (0.86, 0.35, 0.19)  # C2 left at the paper's
    assert (
        f.read_text()
        .splitlines()[0]
        .startswith("# Generated by `assured-marl generate --robots 2 --rooms 5 --radioactive 1 --c1 0.86 --c3 0.19`")
    )


def test_generate_writes_an_airlock_it_is_given_exactly_and_its_header_says_so(tmp_path):
    f = tmp_path / "plant.yaml"
    r = _cli("generate", "--robots", 2, "--rooms", 5, "--airlock", "0.12345678901234567", "-o", f)
    assert r.returncode == 0, r.stderr
    assert dict(load_domain(f).simulator.hallway_delay) == {
        "R1": 0.12345678901234567
    }  # into room 2, the radioactive one
    header = f.read_text().splitlines()[0]
    assert "--airlock 0.12345678901234566`" in header  # repr: the same float, which 15 digits are not
    assert float("0.12345678901234566") == 0.12345678901234567 != float(f"{0.12345678901234567:.15g}")


# ------------------------------------------------------------------------- learn's arguments


@pytest.fixture(scope="module")
def results(tmp_path_factory):
    out = tmp_path_factory.mktemp("learn") / "results.csv"
    r = _cli(
        "learn",
        PAPER,
        "--episodes",
        2,
        "--seeds",
        1,
        "--evaluate",
        1,
        "--greedy-rollouts",
        1,
        "--conditions",
        "unconstrained",
        "--quiet",
        "-o",
        out,
    )
    assert r.returncode == 0, r.stderr
    return out


@pytest.mark.parametrize(
    "args,words",
    [
        (["--episodes", "0"], ["--episodes", "0"]),
        (["--seeds", "0"], ["--seeds", "0"]),
        (["--workers", "0"], ["--workers"]),
        (["--seed", "-1"], ["--seed", "-1"]),
        (["--conditions", ","], ["--conditions"]),
        (["--conditions", "safe"], ["conditions", "safe"]),
        (["--alpha", "0"], ["--alpha", "0"]),
        (["--alpha", "1.5"], ["--alpha"]),
        (["--alpha", "nan"], ["--alpha", "nan"]),
        (["--gamma", "-0.1"], ["--gamma"]),
        (["--epsilon", "2"], ["--epsilon"]),
        (["--discount-seconds", "-1"], ["--discount-seconds", "-1"]),
        (["--discount-seconds", "inf"], ["--discount-seconds", "inf"]),
        (["--discount-seconds", "1e-5"], ["--discount-seconds", "1e-05"]),
        (["--evaluate", "-3"], ["--evaluate"]),
        (["--greedy-rollouts", "-1"], ["--greedy-rollouts"]),
    ],
)
def test_learn_refuses_bad_arguments_and_keeps_the_results(results, args, words):
    before = results.read_bytes()
    _one_line_error(_cli("learn", PAPER, *args, "--quiet", "-o", results), *words)
    assert results.read_bytes() == before


def test_learn_refuses_a_csv_it_did_not_write(tmp_path):
    f = tmp_path / "mine.csv"
    f.write_text("a,b\n1,2\n")
    _one_line_error(
        _cli("learn", PAPER, "--episodes", 1, "--seeds", 1, "--conditions", "unconstrained", "--quiet", "-o", f),
        str(f),
        "--force",
    )
    assert f.read_text() == "a,b\n1,2\n"


def test_learn_refuses_a_policy_given_as_a_mask(good_result, tmp_path):
    _one_line_error(
        _cli(
            "learn",
            HALLWAYS,
            "--mask",
            good_result / "policy.json",
            "--episodes",
            1,
            "--seeds",
            1,
            "--quiet",
            "-o",
            tmp_path / "r.csv",
        ),
        "policy.json",
        "not a mask",
    )
    assert not (tmp_path / "r.csv").exists()


def test_learn_refuses_a_mask_whose_worst_case_breaks_the_bounds(good_result, tmp_path):
    data = json.loads((good_result / "mask.json").read_text())
    for row in data["states"]:  # allow everything: the learner could settle on A/A (risk 0.2 > 0.15)
        row["allowed"] = ["visit0_1A_1", "visit0_1B_1"] if row["state"]["r1"] == 0 else ["visit1_0A_1", "visit1_0B_1"]
    bad = tmp_path / "mask.json"
    bad.write_text(json.dumps(data))
    _one_line_error(
        _cli("learn", HALLWAYS, "--mask", bad, "--episodes", 1, "--seeds", 1, "--quiet", "-o", tmp_path / "r.csv"),
        "mask.json",
        "worst case breaks",
        "C3",
    )


def test_learn_refuses_a_mask_for_another_domain(good_result, tmp_path):
    _one_line_error(
        _cli(
            "learn",
            PAPER,
            "--mask",
            good_result / "mask.json",
            "--episodes",
            1,
            "--seeds",
            1,
            "--quiet",
            "-o",
            tmp_path / "r.csv",
        ),
        "domain",
    )


@pytest.mark.parametrize(
    "text,words",
    [
        ("{not json", ["cannot read mask"]),
        ("[1, 2]", ["not a mask file"]),
        ('{"states": [{"state": {}}]}', ["allowed"]),
    ],
)
def test_learn_refuses_files_that_are_not_masks(tmp_path, text, words):
    f = tmp_path / "m.json"
    f.write_text(text)
    _one_line_error(
        _cli("learn", HALLWAYS, "--mask", f, "--episodes", 1, "--seeds", 1, "--quiet", "-o", tmp_path / "r.csv"),
        str(f),
        *words,
    )


def test_synthesise_refuses_a_bad_risk_weight(tmp_path):
    _one_line_error(_cli("synthesise", HALLWAYS, "--risk-weight", "nan", "-o", tmp_path / "s"), "--risk-weight")


@pytest.mark.parametrize(
    "args, words",
    [
        (["1.5"], ["--freedom", "<= 0.99"]),
        (["0.1"], ["--freedom", "joint path", "--compositional"]),
        (["0.1", "--compositional", "--robust", "cal.json"], ["--freedom", "not with --robust"]),
    ],
)
def test_synthesise_refuses_a_freedom_it_cannot_use(tmp_path, args, words):
    _one_line_error(_cli("synthesise", HALLWAYS, "--freedom", *args, "-o", tmp_path / "s"), *words)
    assert not (tmp_path / "s").exists()
    assert not (tmp_path / "s").exists()


def test_outputs_follow_the_umask(tmp_path, good_result):
    mode = os.stat(good_result / "policy.json").st_mode & 0o777
    assert mode == 0o666 & ~_umask()


def _umask() -> int:
    m = os.umask(0)
    os.umask(m)
    return m


# ------------------------------------------------------------------------- domain files

_PAPER_TEXT = (DATA / "nuclear_plant.yaml").read_text()


@pytest.mark.parametrize(
    "text,words",
    [
        (
            _PAPER_TEXT.replace("mission:\n  visits: 3", "mission:\n  visits: 3\n  visits: 2"),
            ["duplicate key 'visits'", "line"],
        ),
        (
            _PAPER_TEXT.replace("navigation_per_metre: 0.00005", "navigation_per_metre: 1e-400"),
            ["rounds to 0", "1e-400"],
        ),
        (_PAPER_TEXT.replace("battery: 60.0", "battery: 1e999"), ["robots.battery", "finite"]),
        (_PAPER_TEXT.replace("radioactive: true", 'radioactive: "no"'), ["rooms[4].radioactive", "true or false"]),
        (_PAPER_TEXT.replace("simulator:", "simulatr:"), ["simulatr", "unknown key"]),
        ("x: &a [1]\n" + "".join(f"k{i}: *a\n" for i in range(101)), ["more than 100 aliases"]),
        (_PAPER_TEXT.replace("name: nuclear_plant", "name: " + "n-" * 2500), ["name", "identifier"]),
    ],
)
def test_bad_domain_files_are_one_line(tmp_path, text, words):
    f = tmp_path / "d.yaml"
    f.write_text(text)
    line = _one_line_error(_cli("check", f, 'Pmax=? [F "finished"]'), str(f), *words)
    assert len(line) < 400  # a long bad value is quoted short


def test_non_utf8_domain_file_is_one_line(tmp_path):
    f = tmp_path / "d.yaml"
    f.write_bytes(b"name: plant\xff\xfe\n")
    _one_line_error(_cli("check", f, 'Pmax=? [F "finished"]'), str(f), "not UTF-8")


def test_scientific_notation_is_a_number(tmp_path):
    from assured_marl.domain_loader import load_domain

    f = tmp_path / "d.yaml"
    f.write_text(_PAPER_TEXT.replace("navigation_per_metre: 0.00005", "navigation_per_metre: 5e-5"))
    assert load_domain(f).navigation_fault_per_metre == 5e-5


def test_sigterm_to_learn_stops_its_workers(tmp_path):
    import psutil

    p = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "assured_marl.cli",
            "learn",
            PAPER,
            "--conditions",
            "unconstrained",
            "--episodes",
            "200",
            "--seeds",
            "4",
            "--workers",
            "2",
            "--quiet",
            "-o",
            str(tmp_path / "r.csv"),
        ],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    proc = psutil.Process(p.pid)
    deadline = time.time() + 60
    while time.time() < deadline and len(proc.children(recursive=True)) < 2:
        time.sleep(0.2)
    workers = proc.children(recursive=True)
    assert workers, "no worker started"
    p.send_signal(signal.SIGTERM)
    _, err = p.communicate(timeout=60)
    assert p.returncode == 130 and err.strip().splitlines() == ["interrupted"]
    gone, alive = psutil.wait_procs(workers, timeout=10)
    assert not alive
    assert not (tmp_path / "r.csv").exists()


def test_verify_checks_a_policy_and_a_mask_given_together(good_result):
    r = _cli("verify", HALLWAYS, good_result / "policy.json", "--mask", good_result / "mask.json")
    assert r.returncode == 0, r.stderr
    assert (
        f"policy {good_result / 'policy.json'}" in r.stdout
        and f"worst case of mask {good_result / 'mask.json'}" in r.stdout
    )


# ------------------------------------------------------------------------- resource limits


def test_a_joint_model_too_large_is_refused_before_it_is_built():
    t0 = time.time()
    line = _one_line_error(
        _cli("check", DATA / "nuclear_plant_4robots.yaml", 'Pmax=? [F "finished"]'),
        "nuclear_plant_4robots.yaml",
        "16,777,217 states estimated",
        "--max-states 3,000,000",
        "compositional",
    )
    assert time.time() - t0 < 30, line  # refused from the domain alone, not after a build


@pytest.mark.parametrize(
    "args,words",
    [
        (["check", PAPER, 'Pmax=? [F "finished"]', "--max-states", "1000"], ["262,145 states", "--max-states 1,000"]),
        (["check", PAPER, 'Pmax=? [F "finished"]', "--max-states", "0"], ["--max-states", "(got 0)"]),
        (["verify", PAPER, "--mask", "x.json", "--max-states", "-5"], ["--max-states", "(got -5)"]),
    ],
)
def test_max_states_is_checked(args, words):
    _one_line_error(_cli(*args), *words)


def test_two_synthesise_runs_into_one_folder_one_wins_whole(tmp_path):
    out = tmp_path / "s"
    cmd = [sys.executable, "-m", "assured_marl.cli", "synthesise", PAPER, "-o", str(out)]
    first = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 60
    while not (tmp_path / ".s.lock").exists() and time.time() < deadline:
        time.sleep(0.02)
    second = _cli("synthesise", PAPER, "-o", out)
    _one_line_error(second, str(out), "another assured-marl command is writing it")
    _, err = first.communicate(timeout=600)
    assert first.returncode == 0, err
    report = json.loads((out / "report.json").read_text())
    assert report["status"] == "optimal"
    manifest = json.loads((out / ".assured-marl.json").read_text())
    assert sorted(manifest["files"]) == sorted(p.name for p in out.iterdir() if p.name != ".assured-marl.json")
    assert not [p.name for p in tmp_path.iterdir() if p.name.startswith(".")]  # no lock or temporary left


# ------------------------------------------------------------------------- sweeps and Dask


def _sweep_config(tmp_path, text):
    p = tmp_path / "sweep.yaml"
    p.write_text(text)
    return p


@pytest.mark.parametrize(
    "text,words",
    [
        ("domains: [nope.yaml]\n", ["domains", "no such file", "nope.yaml"]),
        ("episodes: 5\n", ["domains", "missing"]),
        ("[1, 2]\n", ["expected a mapping"]),
        (f"domains: [{PAPER}]\nbounds: [{{c4: 0.1}}]\n", ["bounds", "c4"]),
        (f"domains: [{PAPER}]\nepisodes: 0\n", ["episodes", "(got 0)"]),
        (f"domains: [{PAPER}]\ngreedy_rollouts: -1\n", ["greedy_rollouts", "(got -1)"]),
        (f"domains: [{PAPER}]\nseeds: [a]\n", ["seeds", "integers"]),
    ],
)
def test_bad_sweep_configs_are_one_line(tmp_path, text, words):
    _one_line_error(_cli("sweep", _sweep_config(tmp_path, text)), "sweep.yaml", *words)


@pytest.mark.parametrize("address", ["tcp://127.0.0.1:9", "no-such-scheme://x"])
def test_an_unreachable_or_malformed_dask_address_fails_in_one_line(tmp_path, address):
    cfg = _sweep_config(tmp_path, f"domains: [{HALLWAYS}]\nseeds: [0]\nepisodes: 1\nconditions: [unconstrained]\n")
    t0 = time.time()
    _one_line_error(_cli("sweep", cfg, "--dask", address, "--quiet"), "--dask", address)
    assert time.time() - t0 < 60


# ------------------------------------------------------------------------- policy and mask files


@pytest.mark.parametrize("value", ['"0"', "1.5", "null"])
def test_a_state_value_that_is_not_an_integer_names_the_file_and_the_state(good_result, tmp_path, value):
    for name, flag in (("mask.json", "--mask"), ("policy.json", None)):
        text = (good_result / name).read_text()
        bad = tmp_path / name
        bad.write_text(text.replace('"r1": 0', f'"r1": {value}', 1))
        args = ["verify", HALLWAYS, *([flag] if flag else []), bad]
        _one_line_error(_cli(*args), name, "r1", "expected an integer or true/false", value.strip('"'))


def test_verify_refuses_a_mask_for_another_domain(good_result):
    _one_line_error(_cli("verify", PAPER, "--mask", good_result / "mask.json"), "mask.json", "domain")


def test_verify_with_nothing_to_check_is_one_line():
    _one_line_error(_cli("verify", HALLWAYS), "give a policy.json or --mask")


# ------------------------------------------------------------------------- domain files, more


@pytest.mark.parametrize(
    "text,words",
    [
        ("", ["expected a mapping"]),
        ("- 1\n- 2\n", ["expected a mapping"]),
        (_PAPER_TEXT.replace("simulator:", "simulator: 5\nunused:"), ["simulator"]),
        (_PAPER_TEXT.replace("  count: 2", "  count: -1"), ["robots.count", "-1"]),
        (_PAPER_TEXT.replace("mission:\n  visits: 3", "mission:\n  visits: 0"), ["mission.visits", "0"]),
    ],
)
def test_more_bad_domain_files_are_one_line(tmp_path, text, words):
    p = tmp_path / "d.yaml"
    p.write_text(text)
    _one_line_error(_cli("check", p, 'Pmax=? [F "finished"]'), "d.yaml", *words)


@pytest.mark.parametrize(
    "args,words",
    [
        (["--robots", "0"], ["--robots"]),
        (["--rooms", "1"], ["--rooms"]),
        (["--c1", "1.5"], ["--c1", "1.5"]),
        (["--c3", "nan"], ["--c3", "nan"]),
        (["--airlock", "-1"], ["--airlock", "-1"]),
        (["--airlock", "inf"], ["--airlock", "inf"]),
        (["--radioactive", "0", "--airlock", "5"], ["--airlock", "no radioactive room"]),
    ],
)
def test_generate_refuses_bad_sizes(tmp_path, args, words):
    base = {"--robots": "2", "--rooms": "4"}
    for flag, value in zip(args[::2], args[1::2]):
        base[flag] = value
    flat = [x for kv in base.items() for x in kv]
    _one_line_error(_cli("generate", *flat, "-o", tmp_path / "g.yaml"), *words)
    assert not (tmp_path / "g.yaml").exists()


# ------------------------------------------------------------------------- masks checked whole

THREE_ROOMS = str(DATA / "examples" / "two_robots_three_rooms.yaml")


@pytest.fixture(scope="module")
def composition_result(tmp_path_factory):
    """A compositional synthesis of two robots and three rooms: robot 1 serves all, robot 2 idles."""
    out = tmp_path_factory.mktemp("comp") / "synthesis"
    r = _cli("synthesise", THREE_ROOMS, "--compositional", "-o", out)
    assert r.returncode == 0, r.stderr
    return out


def _edited(data: dict, edit) -> dict:
    import copy

    data = copy.deepcopy(data)
    edit(data)
    return data


def _robot(k: int, **changes):
    return lambda d: d["robots"][k].update(changes)


def _drop_room(d):
    d["robots"][0]["quota"].pop("2")
    d["robots"][0]["rooms"] = [0, 1]


def _row(k: int, **changes):
    return lambda d: d["robots"][0]["states"][k].update(changes)


COMPOSITION_ATTACKS = {
    "no robots": (lambda d: d.update(robots=[]), ["robots", "2 robots"]),
    "robot 2 left out": (lambda d: d["robots"].pop(), ["robots", "robot 2 is missing"]),
    "robot 1 twice": (lambda d: d["robots"].append(dict(d["robots"][0])), ["robots[2].robot", "twice"]),
    "room 2 unserved": (_drop_room, ["quota", "room 2 0 visit"]),
    "quota above the visits": (lambda d: d["robots"][0]["quota"].update({"2": 2}), ["robots[0].quota.2"]),
    "quota negative": (lambda d: d["robots"][0]["quota"].update({"2": -1}), ["robots[0].quota.2", "-1"]),
    "quota for no room": (lambda d: d["robots"][0]["quota"].update({"7": 1}), ["robots[0].quota", "7"]),
    "quota not a mapping": (_robot(0, quota=[0, 1, 2]), ["robots[0].quota"]),
    "working robot, empty mask": (_robot(0, states=[]), ["robots[0].states", "empty mask"]),
    "idle robot with a mask": (lambda d: d["robots"][1].update(states=d["robots"][0]["states"]), ["robots[1].states"]),
    "robot as a string": (_robot(0, robot="1"), ["robots[0].robot", '"1"']),
    "robot as true": (_robot(0, robot=True), ["robots[0].robot", "true"]),
    "robot 3 of 2": (_robot(1, robot=3), ["robots[1].robot", "3"]),
    "robot not an object": (lambda d: d["robots"].__setitem__(1, 2), ["robots[1]"]),
    "rooms unlike the quota": (_robot(0, rooms=[0]), ["robots[0].rooms"]),
    "pass_through not a bool": (_robot(0, pass_through="yes"), ["robots[0].pass_through"]),
    "unknown robot field": (_robot(0, extra=1), ["robots[0].extra", "unknown field"]),
    "a reachable state left out": (lambda d: d["robots"][0]["states"].pop(), ["robots[0].states", "not listed"]),
    "a state listed twice": (
        lambda d: d["robots"][0]["states"].append(d["robots"][0]["states"][0]),
        ["robots[0].states[3].state", "twice"],
    ),
    "allowed a string": (_row(0, allowed="visit0_1_1"), ["robots[0].states[0].allowed"]),
    "allowed a number": (_row(0, allowed=[1]), ["robots[0].states[0].allowed", "1"]),
    "allowed a list in a list": (_row(0, allowed=[["visit0_1_1"]]), ["robots[0].states[0].allowed"]),
    "allowed empty": (_row(0, allowed=[]), ["robots[0].states[0].allowed"]),
    "allowed twice": (_row(0, allowed=["visit0_1_1", "visit0_1_1"]), ["robots[0].states[0].allowed", "twice"]),
    "allowed another robot's label": (_row(0, allowed=["visit0_1_2"]), ["robots[0].states[0].allowed", "visit0_1_2"]),
    "state a list": (_row(0, state=[0, 0]), ["robots[0].states[0].state"]),
    "state with a variable too many": (
        lambda d: d["robots"][0]["states"][0]["state"].update(r2=0),
        ["robots[0].states[0].state", "r2"],
    ),
    "state value a float": (
        lambda d: d["robots"][0]["states"][0]["state"].update(r1=0.5),
        ["robots[0].states[0].state.r1", "0.5"],
    ),
    "state value huge": (
        lambda d: d["robots"][0]["states"][0]["state"].update(r1=10**400),
        ["robots[0].states[0].state.r1", "out of range"],
    ),
    "row not an object": (lambda d: d["robots"][0]["states"].__setitem__(0, "x"), ["robots[0].states[0]"]),
    "row with an unknown field": (_row(0, note="x"), ["robots[0].states[0].note"]),
    "top-level states": (lambda d: d.update(states=[]), ["states", "unknown field"]),
    "no domain": (lambda d: d.pop("domain"), ["domain", "missing"]),
    "another domain": (lambda d: d.update(domain="nuclear_plant"), ["domain", "nuclear_plant"]),
    "another version of the domain": (lambda d: d.update(domain_sha256="sha256:0"), ["domain_sha256"]),
    "mode not a string": (lambda d: d.update(mode=["composition"]), ["not a mask file"]),
}


@pytest.mark.parametrize("attack", sorted(COMPOSITION_ATTACKS))
def test_verify_refuses_a_compositional_mask_it_cannot_check_whole(composition_result, tmp_path, attack):
    edit, words = COMPOSITION_ATTACKS[attack]
    bad = tmp_path / "mask.json"
    bad.write_text(json.dumps(_edited(json.loads((composition_result / "mask.json").read_text()), edit)))
    before = _snapshot(tmp_path)
    _one_line_error(_cli("verify", THREE_ROOMS, "--mask", bad), "mask.json", *words)
    assert _snapshot(tmp_path) == before


def test_the_vacuous_mask_is_not_verified(tmp_path):
    # the first hostile round's reproduction: no robots at all came back as P(finished) 1, risk 0
    bad = tmp_path / "e.json"
    bad.write_text('{"domain": "nuclear_plant", "mode": "composition", "robots": []}')
    _one_line_error(_cli("verify", PAPER, "--mask", bad), "e.json", "robots")
    bad.write_text('{"mode": "composition", "robots": []}')
    _one_line_error(_cli("verify", PAPER, "--mask", bad), "e.json", "domain")


def test_learn_refuses_the_vacuous_mask_and_writes_nothing(tmp_path):
    bad = tmp_path / "e.json"
    bad.write_text('{"domain": "two_robots_three_rooms", "mode": "composition", "robots": []}')
    r = _cli(
        "learn", THREE_ROOMS, "--mask", bad, "--conditions", "constrained", "--episodes", 1, "--seeds", 1, "--quiet",
        "-o", tmp_path / "r.csv",
    )  # fmt: skip
    _one_line_error(r, "e.json", "robots")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["e.json"]


def test_learn_refuses_a_mask_that_leaves_a_room_unserved(composition_result, tmp_path):
    bad = tmp_path / "mask.json"
    bad.write_text(json.dumps(_edited(json.loads((composition_result / "mask.json").read_text()), _drop_room)))
    r = _cli("learn", THREE_ROOMS, "--mask", bad, "--conditions", "constrained", "--episodes", 1, "--seeds", 1,
             "--quiet", "-o", tmp_path / "r.csv")  # fmt: skip
    _one_line_error(r, "mask.json", "room 2")
    assert not (tmp_path / "r.csv").exists()


def test_a_whole_compositional_mask_still_verifies_and_names_its_domain(composition_result):
    data = json.loads((composition_result / "mask.json").read_text())
    assert data["domain"] == "two_robots_three_rooms" and data["domain_sha256"].startswith("sha256:")
    r = _cli("verify", THREE_ROOMS, "--mask", composition_result / "mask.json")
    assert r.returncode == 0 and "C1: pass" in r.stdout, r.stderr
    # a tighter bound given on the command line is checked against the same mask (the hash leaves bounds out)
    r = _cli("verify", THREE_ROOMS, "--c2", "0.9", "--mask", composition_result / "mask.json")
    assert r.returncode == 2 and "FAIL" in r.stdout, r.stderr


def _joint_row(k: int, **changes):
    return lambda d: d["states"][k].update(changes)


JOINT_ATTACKS = {
    "a state listed twice, the second looser": (
        lambda d: d["states"].append({"state": d["states"][1]["state"], "allowed": ["visit1_0A_1", "visit1_0B_1"]}),
        ["states[3].state", "twice"],
    ),
    "failed true where the file means the start": (
        lambda d: d["states"][0]["state"].update(failed=True),
        ["states[0].state"],
    ),
    "a variable the model lacks": (lambda d: d["states"][0]["state"].update(zz=1), ["states[0].state", "zz"]),
    "a variable missing": (lambda d: d["states"][0]["state"].pop("r1"), ["states[0].state", "r1"]),
    "stuck where moves exist": (_joint_row(0, allowed=["stuck"]), ["states[0].allowed", "stuck"]),
    "a label of no action": (_joint_row(0, allowed=["visit0_9_1"]), ["states[0].allowed", "visit0_9_1"]),
    "allowed a mapping": (_joint_row(0, allowed={"visit0_1A_1": 1}), ["states[0].allowed"]),
    "a per-robot list in a joint mask": (lambda d: d.update(robots=[]), ["robots"]),
    "another version of the domain": (lambda d: d.update(domain_sha256="sha256:0"), ["domain_sha256"]),
    "no domain": (lambda d: d.pop("domain"), ["domain", "missing"]),
    "states not a list": (lambda d: d.update(states={"0": 1}), ["states"]),
    "state value NaN": (lambda d: d["states"][0]["state"].update(r1=float("nan")), ["states[0].state.r1", "NaN"]),
}


@pytest.mark.parametrize("attack", sorted(JOINT_ATTACKS))
def test_verify_refuses_a_joint_mask_it_cannot_check_whole(good_result, tmp_path, attack):
    edit, words = JOINT_ATTACKS[attack]
    bad = tmp_path / "mask.json"
    bad.write_text(json.dumps(_edited(json.loads((good_result / "mask.json").read_text()), edit)))
    _one_line_error(_cli("verify", HALLWAYS, "--mask", bad), "mask.json", *words)


def test_a_mask_nested_too_deep_is_one_line(tmp_path):
    bad = tmp_path / "mask.json"
    bad.write_text("[" * 100_000 + "]" * 100_000)
    _one_line_error(_cli("verify", HALLWAYS, "--mask", bad), "mask.json", "nested too deep")


# ------------------------------------------------------------------------- learn, certify, abstract: outputs as a unit

LEARN_TINY = ("--episodes", 2, "--seeds", 1, "--evaluate", 2, "--quiet")


@pytest.fixture(scope="module")
def learned(tmp_path_factory):
    """A tiny learn run on the two-hallway example: CSV, config, evaluation and policies."""
    out = tmp_path_factory.mktemp("learned") / "r.csv"
    r = _cli("learn", HALLWAYS, *LEARN_TINY, "-o", out)
    assert r.returncode == 0, r.stderr
    return out


def _copy_run(learned: Path, into: Path) -> Path:
    import shutil

    for p in learned.parent.iterdir():
        (shutil.copytree if p.is_dir() else shutil.copy2)(p, into / p.name)
    return into / learned.name


@pytest.mark.parametrize(
    "name,content",
    [("r.config.json", "{}"), ("r_evaluation.csv", "mine\n"), ("r.policies/notes.txt", "mine")],
)
def test_learn_into_a_new_csv_keeps_the_users_files_beside_it(tmp_path, name, content):
    f = tmp_path / name
    f.parent.mkdir(exist_ok=True)
    f.write_text(content)
    before = _snapshot(tmp_path)
    _one_line_error(_cli("learn", HALLWAYS, *LEARN_TINY, "-o", tmp_path / "r.csv"), name.split("/")[0], "--force")
    assert _snapshot(tmp_path) == before


def test_learn_keeps_the_users_files_in_its_policies_folder(learned, tmp_path):
    out = _copy_run(learned, tmp_path)
    (tmp_path / "r.policies" / "notes.txt").write_text("mine")
    before = _snapshot(tmp_path)
    _one_line_error(_cli("learn", HALLWAYS, *LEARN_TINY, "-o", out), "r.policies", "notes.txt", "--force")
    assert _snapshot(tmp_path) == before


def test_learn_refuses_a_folder_as_its_results_file(tmp_path):
    _one_line_error(_cli("learn", HALLWAYS, *LEARN_TINY, "-o", ".", cwd=tmp_path), "-o", "folder")
    assert list(tmp_path.iterdir()) == []


def test_certify_checks_the_results_and_the_policies_of_one_run(learned, tmp_path):
    out = _copy_run(learned, tmp_path)
    r = _cli("certify", HALLWAYS, out)
    assert r.returncode == 0 and "certified" in r.stdout, r.stderr
    assert (tmp_path / "r.certificates.csv").read_text().startswith("condition,seed,states,")
    assert _cli("certify", HALLWAYS, out).returncode == 0  # its own certificates: replaced


def test_certify_refuses_a_csv_of_another_run(learned, tmp_path):
    out = _copy_run(learned, tmp_path)
    text = out.read_text()
    out.write_text(text + text.splitlines()[-1] + "\n")  # as a newer run's CSV beside the old policies
    before = _snapshot(tmp_path)
    _one_line_error(_cli("certify", HALLWAYS, out), "r.csv", "different runs")
    assert _snapshot(tmp_path) == before


@pytest.mark.parametrize("kind", ["missing", "garbage", "fifo", "folder"])
def test_certify_refuses_results_that_are_not_a_results_csv(learned, tmp_path, kind):
    out = _copy_run(learned, tmp_path)
    out.unlink()
    if kind == "garbage":
        out.write_text("garbage\n")
    elif kind == "fifo":
        os.mkfifo(out)
    elif kind == "folder":
        out.mkdir()
    before = _snapshot(tmp_path)
    _one_line_error(_cli("certify", HALLWAYS, out, timeout=120), "r.csv", "results")
    assert _snapshot(tmp_path) == before


def test_certify_keeps_a_certificates_file_it_did_not_write(learned, tmp_path):
    out = _copy_run(learned, tmp_path)
    (tmp_path / "r.certificates.csv").write_text("mine\n")
    _one_line_error(_cli("certify", HALLWAYS, out), "r.certificates.csv", "--force")
    assert (tmp_path / "r.certificates.csv").read_text() == "mine\n"
    assert _cli("certify", HALLWAYS, out, "--force").returncode == 0


@pytest.mark.parametrize("example", ["junction", "q_two_routes", "two_robots_three_rooms"])
def test_learn_and_certify_run_on_every_shipped_example(tmp_path, example):
    domain = str(DATA / "examples" / f"{example}.yaml")
    r = _cli("learn", domain, *LEARN_TINY, "-o", tmp_path / "r.csv")
    assert r.returncode == 0 and "Traceback" not in r.stderr, r.stderr
    r = _cli("certify", domain, tmp_path / "r.csv")
    assert r.returncode == 0 and "Traceback" not in r.stderr, r.stderr
    rows = (tmp_path / "r.certificates.csv").read_text().splitlines()
    assert len(rows) == 4 and {x.split(",")[0] for x in rows[1:]} == {"constrained", "unconstrained", "shielded"}


def test_abstract_never_overwrites_the_domain_file(tmp_path):
    domain = tmp_path / "my.yaml"
    domain.write_text(Path(HALLWAYS).read_text())
    before = _snapshot(tmp_path)
    for extra in ([], ["--force"]):
        _one_line_error(_cli("abstract", domain, "-o", domain, *extra), "my.yaml", "domain file")
    props = tmp_path / "my.props"  # a domain file named .props, beside the PRISM file asked for
    props.write_text(Path(HALLWAYS).read_text())
    before = _snapshot(tmp_path)
    _one_line_error(_cli("abstract", props, "-o", tmp_path / "my.prism", "--force"), "my.props", "domain file")
    assert _snapshot(tmp_path) == before


@pytest.mark.parametrize("name", ["m.prism", "m.props"])
def test_abstract_keeps_a_file_it_did_not_write(tmp_path, name):
    (tmp_path / name).write_text("mine\n")
    before = _snapshot(tmp_path)
    _one_line_error(_cli("abstract", HALLWAYS, "-o", tmp_path / "m.prism"), name, "--force")
    assert _snapshot(tmp_path) == before


def test_abstract_replaces_its_own_files(tmp_path):
    assert _cli("abstract", HALLWAYS, "-o", tmp_path / "m.prism").returncode == 0
    assert _cli("abstract", HALLWAYS, "-o", tmp_path / "m.prism").returncode == 0
    assert (tmp_path / "m.prism").read_text().splitlines()[0].endswith("generated by assured-marl.")


def test_synthesise_into_the_folder_it_runs_in_is_one_line_at_once(tmp_path):
    for extra in ([], ["--force"]):
        _one_line_error(_cli("synthesise", HALLWAYS, "-o", ".", *extra, cwd=tmp_path), "-o", "folder you are in")
    assert list(tmp_path.iterdir()) == []


# ------------------------------------------------------------------------- validation holes

_HALLWAYS_TEXT = Path(HALLWAYS).read_text()


@pytest.mark.parametrize(
    "text,words",
    [
        (_HALLWAYS_TEXT.replace("name: two_hallways", 'name: "two_hallways\\n"'), ["name", "identifier"]),
        (_HALLWAYS_TEXT.replace("name: two_hallways", "? [a, b]\n: 1\nname: two_hallways"), ["key", "list"]),
        ("a: " + "[" * 100_000 + "]" * 100_000 + "\n", ["nested too deep"]),
        ("a: " + "{b: " * 50_000 + "1" + "}" * 50_000 + "\n", ["nested too deep"]),
        (_HALLWAYS_TEXT.replace("count: 1,", "count: 1" + "0" * 400 + ","), ["robots.count", "401-digit"]),
        (_HALLWAYS_TEXT.replace("count: 1,", "count: 1000000000000000000000000000000,"), ["robots.count", "<="]),
        (_HALLWAYS_TEXT.replace("visits: 1}", "visits: 1000000000}"), ["mission.visits", "<="]),
    ],
)
def test_domain_validation_holes_are_one_line(tmp_path, text, words):
    f = tmp_path / "d.yaml"
    f.write_text(text)
    _one_line_error(_cli("abstract", f, "-o", tmp_path / "m.prism"), "d.yaml", *words)
    assert not (tmp_path / "m.prism").exists()


def test_a_fifo_as_the_domain_file_is_refused_at_once(tmp_path):
    os.mkfifo(tmp_path / "d.yaml")
    _one_line_error(_cli("check", tmp_path / "d.yaml", 'Pmax=? [F "finished"]', timeout=120), "d.yaml", "regular file")


# ------------------------------------------------------------------------- workers and the parent


def _learn_with_workers(tmp_path, workers: int) -> subprocess.Popen:
    cmd = [sys.executable, "-m", "assured_marl.cli", "learn", PAPER, "--conditions", "unconstrained",
           "--episodes", "100000", "--seeds", "4", "--workers", str(workers), "--quiet", "-o", str(tmp_path / "r.csv")]  # fmt: skip
    return subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def test_a_kill_9_of_learn_takes_its_workers_with_it(tmp_path):
    import psutil

    p = _learn_with_workers(tmp_path, 2)
    proc = psutil.Process(p.pid)
    deadline = time.time() + 120
    while time.time() < deadline and len(proc.children(recursive=True)) < 2:
        time.sleep(0.2)
    workers = proc.children(recursive=True)
    assert workers, "no worker started"
    time.sleep(2.0)  # the workers are at work
    p.kill()  # what the OOM killer does: no handler runs in the parent
    p.communicate(timeout=60)
    _, alive = psutil.wait_procs(workers, timeout=10)
    assert not alive, alive
    assert not (tmp_path / "r.csv").exists()


def test_more_workers_than_cpus_are_capped_with_a_warning(tmp_path):
    import psutil

    p = _learn_with_workers(tmp_path, 64)
    proc = psutil.Process(p.pid)
    deadline, most = time.time() + 90, 0
    while time.time() < deadline and most < (os.cpu_count() or 1):
        most = max(most, len(proc.children(recursive=True)))
        time.sleep(0.2)
    time.sleep(2.0)
    most = max(most, len(proc.children(recursive=True)))
    p.send_signal(signal.SIGTERM)
    _, err = p.communicate(timeout=60)
    assert most <= (os.cpu_count() or 1)
    assert f"--workers: 64 is more than the {os.cpu_count()} CPUs" in err


# ------------------------------------------------------------------------- policies and calibrations checked whole


def _edited_policy(good_result, tmp_path, edit):
    data = json.loads((good_result / "policy.json").read_text())
    rows = data["states"] if "states" in data else data["components"][0]["states"]
    edit(data, rows)
    out = tmp_path / "edited_policy.json"
    out.write_text(json.dumps(data))
    return out


def test_verify_refuses_a_policy_that_lists_a_state_twice(good_result, tmp_path):
    """Two rows for one state would add their probabilities: Storm then reported P(finished) 1.3."""
    path = _edited_policy(good_result, tmp_path, lambda data, rows: rows.append(json.loads(json.dumps(rows[-1]))))
    _one_line_error(_cli("verify", HALLWAYS, path), str(path), "listed twice")


def test_verify_refuses_a_policy_that_leaves_out_a_state_it_reaches(good_result, tmp_path):
    """Keeping only the initial state's row left the rest to Storm's first choice, and passed."""
    path = _edited_policy(good_result, tmp_path, lambda data, rows: rows.__delitem__(slice(1, None)))
    _one_line_error(_cli("verify", HALLWAYS, path), str(path), "reaches is not listed")


def test_verify_refuses_a_policy_with_both_states_and_components(good_result, tmp_path):
    def edit(data, rows):
        data["components"] = [{"weight": 1.0, "states": rows}]
        data["states"] = rows

    path = _edited_policy(good_result, tmp_path, edit)
    _one_line_error(_cli("verify", HALLWAYS, path), str(path), "not both")


@pytest.mark.parametrize("part", ["moves", "passes"])
def test_verify_robust_refuses_a_calibration_that_lists_an_entry_twice(tmp_path, part):
    """The last of two entries had silently won: a harmless copy after a wide interval passed."""
    example = DATA / "examples" / "interval_reactor.yaml"
    cal = json.loads((DATA / "examples" / "interval_reactor.cal.json").read_text())
    cal[part].append(json.loads(json.dumps(cal[part][0])))
    path = tmp_path / "twice.cal.json"
    path.write_text(json.dumps(cal))
    r = _cli("synthesise", example, "-o", tmp_path / "s")
    assert r.returncode == 0, r.stderr
    r = _cli("verify", example, "--mask", tmp_path / "s" / "mask.json", "--robust", path)
    assert r.returncode == 1 and "Traceback" not in r.stderr
    errors = [line for line in r.stderr.splitlines() if line.startswith("error: ")]
    assert len(errors) == 1 and str(path) in errors[0] and "listed twice" in errors[0], r.stderr


# ------------------------------------------------------------------------- learn's outputs as one set


def _run_record(results: Path) -> dict:
    return json.loads((results.with_name(results.stem + ".policies") / "run.json").read_text())


def _sha(p: Path) -> str:
    import hashlib

    return hashlib.sha256(p.read_bytes()).hexdigest()


def test_learn_records_the_hash_of_every_file_of_its_run(learned):
    record, folder = _run_record(learned), learned.with_name("r.policies")
    assert record["results_sha256"] == _sha(learned)
    assert record["config_sha256"] == _sha(learned.with_name("r.config.json"))
    assert record["evaluation_sha256"] == _sha(learned.with_name("r_evaluation.csv"))
    policies = sorted(p.name for p in folder.iterdir() if p.name not in ("run.json", ".assured-marl.json"))
    assert sorted(record["policies_sha256"]) == policies == ["constrained_seed0.json", "shielded_seed0.json", "unconstrained_seed0.json"]  # fmt: skip
    assert all(record["policies_sha256"][n] == _sha(folder / n) for n in policies)
    # the run's outputs and nothing else: no temporary set, no lock, no second config
    assert sorted(p.name for p in learned.parent.iterdir()) == ["r.config.json", "r.csv", "r.policies", "r_evaluation.csv"]  # fmt: skip


@pytest.mark.parametrize(
    "edit,words",
    [
        ("edited", ["unconstrained_seed0.json", "edited"]),
        ("added", ["constrained_seed7.json", "did not write"]),
        ("missing", ["shielded_seed0.json", "missing"]),
        ("evaluation edited", ["r_evaluation.csv", "edited"]),
        ("evaluation missing", ["r_evaluation.csv", "missing"]),
        ("record garbage", ["run.json", "no record"]),
    ],
)
def test_certify_refuses_a_policies_folder_that_is_not_the_runs(learned, tmp_path, edit, words):
    out = _copy_run(learned, tmp_path)
    folder = tmp_path / "r.policies"
    if edit == "edited":
        f = folder / "unconstrained_seed0.json"
        f.write_text(f.read_text().replace("  ]\n}", '  ],\n  "note": 1\n}'))
    elif edit == "added":
        (folder / "constrained_seed7.json").write_text((folder / "constrained_seed0.json").read_text())
    elif edit == "missing":
        (folder / "shielded_seed0.json").unlink()
    elif edit == "evaluation edited":
        ev = tmp_path / "r_evaluation.csv"
        ev.write_text(ev.read_text() + ev.read_text().splitlines()[-1] + "\n")
    elif edit == "evaluation missing":
        (tmp_path / "r_evaluation.csv").unlink()
    else:
        (folder / "run.json").write_text("[" * 10_000)
    before = _snapshot(tmp_path)
    _one_line_error(_cli("certify", HALLWAYS, out), *words)
    assert _snapshot(tmp_path) == before and not (tmp_path / "r.certificates.csv").exists()


def test_learn_force_never_deletes_a_users_file_in_its_policies_folder(learned, tmp_path):
    out = _copy_run(learned, tmp_path)
    (tmp_path / "r.policies" / "notes.txt").write_text("mine")
    before = _snapshot(tmp_path)
    _one_line_error(_cli("learn", HALLWAYS, *LEARN_TINY, "-o", out, "--force"), "r.policies/notes.txt", "did not write")
    assert _snapshot(tmp_path) == before


def test_learn_replaces_its_own_run_whole(learned, tmp_path):
    out = _copy_run(learned, tmp_path)
    r = _cli("learn", HALLWAYS, "--episodes", 3, "--seeds", 1, "--evaluate", 0, "--quiet", "-o", out)
    assert r.returncode == 0, r.stderr
    assert not (tmp_path / "r_evaluation.csv").exists()  # the old run's evaluation went with it
    assert _run_record(out)["evaluation_sha256"] is None and _run_record(out)["results_sha256"] == _sha(out)
    assert _cli("certify", HALLWAYS, out).returncode == 0
    assert not [p.name for p in tmp_path.iterdir() if p.name.startswith(".")]


def _dead_pid() -> int:
    p = subprocess.Popen(["true"])
    p.wait()
    return p.pid


def test_a_committed_set_cut_short_is_refused_then_finished_by_the_next_run(learned, tmp_path):
    """A kill between the moves of a committed set: certify refuses the mixture in one line,
    and the next command to take the output's lock finishes the set."""
    from assured_marl.atomic import output_lock

    (tmp_path / "old").mkdir()
    old = _copy_run(learned, tmp_path / "old")
    new_dir = tmp_path / "new"
    new_dir.mkdir()
    r = _cli("learn", HALLWAYS, "--episodes", 3, "--seeds", 1, "--evaluate", 2, "--seed", 5, "--quiet", "-o", new_dir / "r.csv")  # fmt: skip
    assert r.returncode == 0, r.stderr
    leftover = old.parent / f".r.csv.assured-marl-{_dead_pid()}-abcdefgh"
    leftover.mkdir()
    import shutil

    names = ["r.csv", "r.config.json", "r_evaluation.csv", "r.policies"]
    for n in names[1:]:  # the CSV was moved into place before the kill
        (shutil.copytree if n.endswith("policies") else shutil.copy2)(new_dir / n, leftover / n)
    shutil.copy2(new_dir / "r.csv", old)
    (leftover / ".commit.json").write_text(json.dumps({"present": names, "absent": []}))
    _one_line_error(_cli("certify", HALLWAYS, old), "r.csv", "different runs")
    with output_lock(old):
        pass
    assert _snapshot(old.parent) == _snapshot(new_dir)
    assert _cli("certify", HALLWAYS, old).returncode == 0


def test_a_killed_runs_temporary_folder_and_lock_are_cleaned_by_the_next_run(tmp_path):
    """Only what our naming marks as ours and whose process is dead; never the user's."""
    out = tmp_path / "s"
    dead = tmp_path / f".s.assured-marl-{_dead_pid()}-abcdefgh"
    (dead / "sub").mkdir(parents=True)
    (dead / "sub" / "policy.json").write_text("{}")
    dead_file = tmp_path / f".s.report.json.assured-marl-{_dead_pid()}-a1b2c3d4.tmp"
    dead_file.write_text("{")
    live = tmp_path / f".s.assured-marl-{os.getpid()}-abcdefgh"  # a live process's: kept
    live.mkdir()
    for name in (".s.mine", ".s.assured-marl-notes", "s.assured-marl-1-abcdefgh"):  # the user's: kept
        (tmp_path / name).write_text("mine")
    (tmp_path / ".s.lock").write_text("999999999\n")  # the lock of a killed run
    keep = {n: (tmp_path / n).read_bytes() for n in (".s.mine", ".s.assured-marl-notes", "s.assured-marl-1-abcdefgh")}
    assert _cli("synthesise", HALLWAYS, "-o", out).returncode == 0
    assert not dead.exists() and not dead_file.exists() and live.is_dir()
    assert not (tmp_path / ".s.lock").exists()
    assert {n: (tmp_path / n).read_bytes() for n in keep} == keep


def test_a_kill_9_of_learn_leaves_the_old_run_and_the_next_run_cleans_up(learned, tmp_path):
    out = _copy_run(learned, tmp_path)
    before = _snapshot(tmp_path)
    cmd = [sys.executable, "-m", "assured_marl.cli", "learn", HALLWAYS, "--episodes", "200000", "--seeds", "1",
           "--workers", "1", "--quiet", "-o", str(out)]  # fmt: skip
    p = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 60
    while not (tmp_path / ".r.csv.lock").exists() and time.time() < deadline:
        time.sleep(0.05)
    time.sleep(1.0)
    p.kill()
    p.wait()
    assert (tmp_path / ".r.csv.lock").exists()  # what a kill -9 leaves
    assert {k: v for k, v in _snapshot(tmp_path).items() if not k.startswith(".")} == before
    assert _cli("learn", HALLWAYS, *LEARN_TINY, "-o", out).returncode == 0
    assert not [p.name for p in tmp_path.iterdir() if p.name.startswith(".")]
    assert _cli("certify", HALLWAYS, out).returncode == 0


# ------------------------------------------------------------------------- size limits before work


@pytest.mark.parametrize(
    "args,words",
    [
        # 2 conditions x (20 seeds x (1e9 + 10 rollouts x 200,000,001 rolled-out episodes) + 2 x 1,000 evaluations)
        (["--episodes", 1_000_000_000], ["120,000,004,400 simulated episodes", "--max-episodes"]),
        # rolled out after every episode: 2 x (20 x 1e9 x 11 + 2,000)
        (["--episodes", 1_000_000_000, "--greedy-every", 1], ["440,000,004,000 simulated episodes", "--max-episodes"]),
        (["--seeds", 100_000], ["100,000 seeds", "--max-episodes"]),
        (["--episodes", 2_000_000, "--seeds", 1, "--greedy-rollouts", 0], ["GB of results", "--max-memory 4 GB"]),
        (["--episodes", 10, "--seeds", 1, "--max-episodes", 0], ["--max-episodes", "> 0"]),
        (["--episodes", 10, "--seeds", 1, "--max-memory", "nan"], ["--max-memory", "nan"]),
    ],
)
def test_learn_refuses_a_run_above_its_size_limits_before_any_work(tmp_path, args, words):
    _one_line_error(_cli("learn", PAPER, *args, "--quiet", "-o", tmp_path / "r.csv"), *words)
    assert list(tmp_path.iterdir()) == []


def test_learn_runs_above_a_default_limit_when_the_flag_raises_it(tmp_path):
    args = ("--episodes", 3, "--seeds", 1, "--evaluate", 0, "--greedy-rollouts", 0, "--quiet", "-o", tmp_path / "r.csv")
    _one_line_error(_cli("learn", HALLWAYS, *args, "--max-episodes", 5), "= 6 simulated episodes", "--max-episodes 5")
    # 3 episodes x 1 seed x 2 conditions, no greedy rollouts, no evaluation
    assert _cli("learn", HALLWAYS, *args, "--max-episodes", 6).returncode == 0


def _grid(tmp_path, n_seeds: int, extra: str = "") -> Path:
    seeds = ", ".join(str(k) for k in range(n_seeds))
    return _sweep_config(tmp_path, f"domains: [{HALLWAYS}]\nseeds: [{seeds}]\nalpha: [0.1, 0.2, 0.3, 0.4]\nepisodes: 1\n{extra}")  # fmt: skip


def test_a_sweep_above_max_cells_is_refused_before_the_grid_is_built(tmp_path):
    _one_line_error(_cli("sweep", _grid(tmp_path, 2_600)), "sweep.yaml", "10,400 cells", "--max-cells 10,000")
    _one_line_error(_cli("sweep", _grid(tmp_path, 3), "--max-cells", 11), "12 cells", "--max-cells 11")
    assert [p.name for p in tmp_path.iterdir()] == ["sweep.yaml"]  # no output folder, no sweep.json


def test_an_alias_bomb_in_a_sweep_config_is_a_short_line(tmp_path):
    lines = [f"domains: [{HALLWAYS}]", "a0: &a0 [0.1, 0.2]"] + [
        f"a{k}: &a{k} [*a{k - 1}, *a{k - 1}]" for k in range(1, 49)
    ]
    cfg = _sweep_config(tmp_path, "\n".join(lines + ["alpha: *a48"]) + "\n")  # 98 aliases, 2**49 values
    line = _one_line_error(_cli("sweep", cfg), "sweep.yaml", "more than 1,000,000 values", "aliases")
    assert len(line) < 300


@pytest.mark.parametrize(
    "text,words",
    [
        ("a: &a [*a, 1]\n", ["more than 1,000,000 values"]),  # an alias inside itself
        ("domains: " + "[" * 50_000 + "]" * 50_000 + "\n", ["nested too deep"]),
        (f"domains: [{HALLWAYS}]\nalpah: [0.1]\n", ["alpah", "unknown key"]),
        (f"domains: [{HALLWAYS}]\nbounds: {{c1: 0.9}}\n", ["bounds", "expected a list"]),
        (f"domains: [{HALLWAYS}]\nbounds: [{{c1: 2}}]\n", ["bounds", "c1", "[0, 1]"]),
        (f"domains: [{HALLWAYS}]\nbounds: [{{c1: [" + "1, " * 5000 + "]}]\n", ["bounds", "c1", "..."]),
        (f"domains: [{HALLWAYS}]\nconditions: [constrianed]\n", ["conditions", "constrianed"]),
        (f"domains: [{HALLWAYS}]\nconditions: [[1]]\n", ["conditions", "[1]"]),
        ("domains: [[1, 2]]\n", ["domains", "file names"]),
        (f"domains: [{HALLWAYS}]\noutput: [a]\n", ["output", "folder name"]),
        (f"domains: [{HALLWAYS}]\nseeds: [" + "1, " * 5000 + "a]\n", ["seeds", "integers", "'a'"]),
        ("domains: [x.yaml]\n\x00\n", ["sweep.yaml"]),
    ],
)
def test_malformed_sweep_configs_are_one_short_line(tmp_path, text, words):
    line = _one_line_error(_cli("sweep", _sweep_config(tmp_path, text)), "sweep.yaml", *words)
    assert len(line) < 400
    assert [p.name for p in tmp_path.iterdir()] == ["sweep.yaml"]


@pytest.mark.parametrize(
    "args,words",
    [
        (["--robots", 2, "--rooms", 1_000_000], ["--rooms", "1,000,000", "--max-rooms 200"]),
        (["--robots", 1_000_000_000, "--rooms", 5], ["--robots", "1,000,000,000", "--max-robots 100"]),
        (["--robots", 2, "--rooms", 8, "--max-rooms", 7], ["--rooms", "--max-rooms 7"]),
    ],
)
def test_generate_refuses_a_plant_above_its_size_limits(tmp_path, args, words):
    _one_line_error(_cli("generate", *args, "-o", tmp_path / "g.yaml"), *words)
    assert list(tmp_path.iterdir()) == []


# ------------------------------------------------------------------------- robust checks against the domain's own rates

REACTOR = DATA / "examples" / "interval_reactor.yaml"


@pytest.fixture(scope="module")
def reactor_mask(tmp_path_factory):
    out = tmp_path_factory.mktemp("reactor") / "s"
    r = _cli("synthesise", REACTOR, "-o", out)
    assert r.returncode == 0, r.stderr
    return out / "mask.json"


def _values(stdout: str) -> dict:
    pairs = (line.strip().split(": ", 1) for line in stdout.splitlines() if line.startswith("  ") and ": " in line)
    return {k: v for k, v in pairs if k in ("finished", "risk")}


def test_verify_robust_is_never_more_optimistic_than_the_nominal_check(reactor_mask, tmp_path):
    """Intervals far below the domain's own fault and damage rates had given P(finished)
    0.999997 against the nominal 0.8811: the hull with the domain's rates is checked instead."""
    cal = json.loads((DATA / "examples" / "interval_reactor.cal.json").read_text())
    for m in cal["moves"]:
        m["fault_interval"] = [0.0, 1e-6]
    for row in cal["passes"]:
        row["damage_interval"], row["risk_upper"] = [0.0, 1e-6], 0.001
    path = tmp_path / "low.cal.json"
    path.write_text(json.dumps(cal))
    nominal = _cli("verify", REACTOR, "--mask", reactor_mask)
    robust = _cli("verify", REACTOR, "--mask", reactor_mask, "--robust", path)
    assert nominal.returncode == 0 and robust.returncode == 0, robust.stderr
    n, r = _values(nominal.stdout), _values(robust.stdout)
    assert float(r["finished"]) <= float(n["finished"]) + 1e-9 and float(r["risk"]) >= float(n["risk"]) - 1e-9
    assert float(n["finished"]) == pytest.approx(0.8811, abs=1e-4)
    notes = [line for line in robust.stdout.splitlines() if line.startswith("note: ")]
    assert len(notes) == 1 and "low.cal.json" in notes[0] and "move 0_1: fault [0, 1e-06] to hold 0.01" in notes[0]


def test_verify_robust_prints_no_storm_warnings(reactor_mask):
    r = _cli("verify", REACTOR, "--mask", reactor_mask, "--robust", DATA / "examples" / "interval_reactor.cal.json")
    assert r.returncode == 0, r.stderr
    assert "WARN" not in r.stdout + r.stderr and r.stderr == ""
    assert not [
        line for line in r.stdout.splitlines() if line.startswith("note: ")
    ]  # the shipped intervals hold the rates
    assert _values(r.stdout) == {"finished": "0.8134", "risk": "0.11939999999999999"}


# ------------------------------------------------------------------------- hangs: huge horizons, servers that are not Dask


@pytest.mark.parametrize(
    "prop,words",
    [
        ('Pmax=? [F<=1000000000 "finished"]', ["bound 1,000,000,000", "--max-horizon 1,000"]),
        ('Pmax=? [F<=1000*1000000 "finished"]', ["bound 1,000,000,000", "--max-horizon"]),
        ('Pmax=? [F[2,100000000] "finished"]', ["bound 100,000,000", "--max-horizon"]),
        ('R{"energy"}max=? [C<=100000000]', ["bound 100,000,000", "--max-horizon"]),
        ('R{"energy"}max=? [I=100000000]', ["bound 100,000,000", "--max-horizon"]),
        ('Pmax=? [F{"energy"}<=1e9 "finished"]', ["bound 1,000,000,000", "--max-horizon"]),
        ('Pmax=? [G<=5 !"finished"]', ["Parsing error", "expecting"]),
    ],
)
def test_a_bounded_property_with_a_huge_horizon_is_refused_at_once(prop, words):
    t0 = time.time()
    _one_line_error(_cli("check", HALLWAYS, prop), *words)
    assert time.time() - t0 < 60


def test_a_bounded_property_within_the_horizon_gives_storms_value():
    """Two hallways: the mission is one visit of each of two rooms, two decisions: one step
    cannot finish it, two give the unbounded value."""
    r = _cli("check", HALLWAYS, 'Pmax=? [F<=1 "finished"]', 'Pmax=? [F<=2 "finished"]', 'Pmax=? [F "finished"]')
    assert r.returncode == 0, r.stderr
    one, two, unbounded = (float(line.rsplit(": ", 1)[1]) for line in r.stdout.splitlines())
    assert one == 0.0 and two == unbounded > 0.9
    r = _cli("check", HALLWAYS, 'Pmax=? [F<=5000 "finished"]', "--max-horizon", 5000)
    assert r.returncode == 0 and float(r.stdout.rsplit(": ", 1)[1]) == unbounded


@pytest.fixture
def fake_server():
    """A TCP server that is not a Dask scheduler: it accepts, then stays silent or sends an
    HTTP reply (whose first 8 bytes, read as a Dask frame length, are 2.8 EiB)."""
    import socket
    import threading

    servers = []

    def start(reply: bytes | None) -> str:
        s = socket.socket()
        s.bind(("127.0.0.1", 0))
        s.listen(8)
        servers.append(s)

        def serve():
            held = []
            while True:
                try:
                    c, _ = s.accept()
                except OSError:
                    return
                held.append(c)  # kept open, as a silent server does
                if reply:
                    c.sendall(reply)

        threading.Thread(target=serve, daemon=True).start()
        return f"tcp://127.0.0.1:{s.getsockname()[1]}"

    yield start
    for s in servers:
        s.close()


@pytest.mark.parametrize(
    "reply,words",
    [(None, ["said nothing"]), (b"HTTP/1.1 200 OK\r\n\r\n" + b"\xff" * 64, ["not a Dask scheduler", "HTTP/1.1"])],
)
def test_dask_at_a_server_that_is_not_a_scheduler_fails_within_the_connect_timeout(tmp_path, fake_server, reply, words):
    cfg = _sweep_config(tmp_path, f"domains: [{HALLWAYS}]\nseeds: [0]\nepisodes: 1\nconditions: [unconstrained]\n")
    address = fake_server(reply)
    t0 = time.time()
    r = _cli("sweep", cfg, "--dask", address, "--quiet", timeout=120)
    _one_line_error(r, "--dask", address, "within 10 s", *words)
    assert time.time() - t0 < 50  # start-up, then at most the 10 s connect timeout


# ------------------------------------------------------------------------- malformed evaluation files


@pytest.mark.parametrize(
    "content,words",
    [
        (b"\xff\xfe\x00garbage\n", ["not a CSV of learn"]),
        (b"", ["not a CSV of learn"]),
        (b"condition,seed\nconstrained,0\n", ["missing column 'c1_ok'"]),
        (b"condition,seed,c1_ok,joint_risk\nconstrained,zero,True,0.1\n", ["row 2, seed", "zero"]),
        (b"condition,seed,c1_ok,joint_risk\nconstrained,0,maybe,0.1\n", ["row 2, c1_ok", "maybe"]),
        (b"condition,seed,c1_ok,joint_risk\nconstrained,0,True,-1\n", ["row 2, joint_risk", "-1"]),
        (b'condition,seed,c1_ok,joint_risk\n"unclosed,0,True,0.1\n', ["not a CSV of learn"]),
    ],
)
def test_a_malformed_evaluation_file_is_one_line_even_with_its_hash_recorded(learned, tmp_path, content, words):
    """run.json's hashes tell runs apart; they are no proof of form: an evaluation file whose
    hash was written into run.json by hand is still read as an attacker's file."""
    out = _copy_run(learned, tmp_path)
    ev = tmp_path / "r_evaluation.csv"
    ev.write_bytes(content)
    run = tmp_path / "r.policies" / "run.json"
    record = json.loads(run.read_text())
    record["evaluation_sha256"] = _sha(ev)
    run.write_text(json.dumps(record))
    before = _snapshot(tmp_path)
    _one_line_error(_cli("certify", HALLWAYS, out), "r_evaluation.csv", "evaluation", *words)
    assert _snapshot(tmp_path) == before


# ------------------------------------------------------------------------- infeasibility reports that do not mislead


def test_an_infeasibility_report_says_what_cannot_be_met_and_rounds_honestly(tmp_path):
    """C3 <= 0.0001 on the paper: alone the least risk is 0 (fail at once), which the report had
    printed as 2.05531e-321 beside "C3 cannot be met alone"; what cannot be met is C3 while C1
    holds (0.072959). C2 alone is met by doing nothing; the report gives the least battery of a
    run that finishes: the team's 34.75 (worked out by Storm on the model whose every branch is
    a choice), so the busiest of the two robots uses at least 17.375 of its 39."""
    out = tmp_path / "s"
    r = _cli("synthesise", PAPER, "--c3", "0.0001", "-o", out)
    assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr
    lines = r.stdout.splitlines()
    assert lines[0] == "infeasible: no policy meets the bounds (C3 cannot be met while C1 holds)"
    c3 = next(line for line in lines if line.strip().startswith("C3:"))
    assert "best alone 0, 0.072959 while C1 holds" in c3 and "e-3" not in c3
    c2 = next(line for line in lines if line.strip().startswith("C2_1:"))
    assert "least on a run that finishes 0 (the team's least 34.75" in c2 and "at least 17.375" in c2
    report = json.loads((out / "report.json").read_text())
    best = report["infeasibility"]["best"]
    assert report["infeasibility"]["kind"] == "while C1 holds"
    assert best["C2_1"]["team_least_on_a_finishing_run"] == pytest.approx(34.75, abs=1e-9)


def test_a_bound_that_cannot_be_met_even_alone_is_said_so(tmp_path):
    """The paper's P(finished) is at most 0.969555 (Storm's Pmax): C1 >= 0.99 fails alone."""
    r = _cli("synthesise", PAPER, "--c1", "0.99", "-o", tmp_path / "s")
    assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr
    lines = r.stdout.splitlines()
    assert lines[0] == "infeasible: no policy meets the bounds (C1 cannot be met alone)"
    assert lines[1].startswith("  C1: bound 0.99, best alone 0.969555")


@pytest.mark.parametrize("command", [("synthesise",), ("abstract",), ("calibrate", "-o", "c.json")])
def test_a_path_the_system_refuses_is_one_line(tmp_path, command):
    too_long = "x" * 300  # longer than any file name the system takes
    line = _one_line_error(_cli(command[0], too_long, *command[1:]), "File name too long")
    assert len(line) < 300


@pytest.mark.parametrize("recorded", [True, False])
def test_a_policy_swapped_after_its_checks_is_never_certified(learned, tmp_path, monkeypatch, recorded):
    """A policy replaced by another valid one of the same plant after every check (here, while
    the joint model is built) is refused, not certified under the first one's name: certify
    certifies the bytes it checked (learn's recorded SHA-256, or those of its first read)."""
    import shutil

    import assured_marl.learning.certification as certification
    from assured_marl.errors import MaskError
    from assured_marl.output_set import policies_folder

    out = _copy_run(learned, tmp_path)
    folder = policies_folder(out)
    build = certification.build_amdp

    def build_then_swap(domain):
        amdp = build(domain)
        shutil.copy(folder / "unconstrained_seed0.json", folder / "constrained_seed0.json")
        return amdp

    monkeypatch.setattr(certification, "build_amdp", build_then_swap)
    expected = json.loads((folder / "run.json").read_text())["policies_sha256"] if recorded else None
    with pytest.raises(MaskError, match=r"constrained_seed0.json: policies: changed while certify was reading it"):
        certification.certify_results(load_domain(HALLWAYS), out, expected_sha256=expected)
