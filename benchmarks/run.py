"""Benchmarks (``make bench``): writes ``build/bench/*.csv`` and prints a table.

* stage 2 on the paper's model, end to end, against Storm's own build plus numerical
  ``multi(...)`` query of the same PRISM file, in the same run;
* scaling: states, choices, build, synthesis, re-verification and mask-check times and peak
  memory per team size (each case in a fresh process, so peak memory is its own);
* stage 3: joint environment steps per second on one core, learning against bare random
  allowed actions.

Speed is measured here, never asserted in tests.
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import resource
import sys
import time

import numpy as np
import pandas as pd
from assured_marl.paths import BUILD, DATA, PAPER_DOMAIN


def _peak_gb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e6


def _in_fresh_process(fn, *args):
    """Run ``fn`` in a new process; it may start workers itself.

    Linux keeps a process's peak RSS across fork and exec, so a child forked from this process
    would report this process's peak as its own floor. The children come from a fork server
    started before anything is loaded (see ``main``), so each case's peak memory is its own.
    """
    from concurrent.futures import ProcessPoolExecutor

    with ProcessPoolExecutor(max_workers=1, mp_context=mp.get_context("forkserver")) as ex:
        return ex.submit(fn, *args).result()


def bench_stage2(repeats: int = 3) -> list[dict]:
    """Ours (build + stage 2) against Storm (parse + build + multi) on data/nuclear_plant.prism."""
    import stormpy
    from assured_marl.abstraction.model import build_amdp, storm_environment
    from assured_marl.domain_loader import load_domain
    from assured_marl.synthesis.pipeline import run_stage2
    from assured_marl.vocabulary import multi_objective_query

    d = load_domain(PAPER_DOMAIN)
    rows = []
    for r in range(repeats):
        t = time.perf_counter()
        prog = stormpy.parse_prism_program(str(DATA / "nuclear_plant.prism"))
        opts = stormpy.BuilderOptions(build_full=True)
        model = stormpy.build_model(prog, options=opts)
        t_build = time.perf_counter() - t
        prop = stormpy.parse_properties(multi_objective_query(d), prog)[0]
        t = time.perf_counter()
        res = stormpy.model_checking(model, prop, environment=storm_environment())
        t_multi = time.perf_counter() - t
        value = res.get_value(model.initial_states[0]) if res.is_quantitative else None
        t = time.perf_counter()
        amdp = build_amdp(d)
        t_ours_build = time.perf_counter() - t
        t = time.perf_counter()
        st = run_stage2(amdp, compare_with_storm=False)
        t_stage2 = time.perf_counter() - t
        s = st.synthesis
        rows.append(
            {
                "repeat": r,
                "storm_build_s": t_build,
                "storm_multi_s": t_multi,
                "storm_total_s": t_build + t_multi,
                "storm_value": float(value),
                "ours_build_s": t_ours_build,
                "synthesis_s": s.timings["synthesis"],
                "mask_s": sum(v for k, v in st.mask.timings.items()),
                "stage2_s": t_stage2,
                "ours_total_s": t_ours_build + t_stage2,
                "ratio": (t_ours_build + t_stage2) / (t_build + t_multi),
                "relaxation": s.relaxation,
                "delivered_energy": s.verified.energy,
                "iterations": s.iterations,
            }
        )
    return rows


STORM_ONLY = """
import sys, stormpy
from assured_marl.vocabulary import multi_objective_query
from assured_marl.domain_loader import load_domain
from assured_marl.abstraction.model import storm_environment
prog = stormpy.parse_prism_program(sys.argv[1])
model = stormpy.build_model(prog, options=stormpy.BuilderOptions(build_full=True))
prop = stormpy.parse_properties(multi_objective_query(load_domain(sys.argv[2])), prog)[0]
print(stormpy.model_checking(model, prop, environment=storm_environment()).get_value(model.initial_states[0]))
"""


def bench_stage2_processes(repeats: int = 3) -> list[dict]:
    """Whole processes: ``assured-marl synthesise`` (build, stage 2, mask, files) against a
    script that only builds the same PRISM file and runs Storm's numerical ``multi(...)``."""
    import subprocess

    rows = []
    out = BUILD / "bench" / "synthesis"
    for r in range(repeats):
        t = time.perf_counter()
        subprocess.run(
            [sys.executable, "-c", STORM_ONLY, str(DATA / "nuclear_plant.prism"), str(PAPER_DOMAIN)],
            check=True,
            capture_output=True,
        )
        storm = time.perf_counter() - t
        t = time.perf_counter()
        subprocess.run(
            [sys.executable, "-m", "assured_marl.cli", "synthesise", str(PAPER_DOMAIN), "-o", str(out), "--force"],
            check=True,
            capture_output=True,
        )
        ours = time.perf_counter() - t
        rows.append({"repeat": r, "storm_process_s": storm, "synthesise_process_s": ours, "ratio": ours / storm})
    return rows


def _case(kind: str, name: str, robots: int | None = None) -> dict:
    from assured_marl import scaling
    from assured_marl.domain_loader import load_domain

    d = load_domain(DATA / name)
    if kind == "monolithic":
        return scaling.measure_team(d, robots or d.robots)
    if kind == "symbolic":
        return scaling.measure_symbolic(d)
    row = scaling.measure_composition(d)
    rep = row.pop("report")
    row.pop("result")  # Storm's models do not cross processes
    per_run = [r["energy_per_run"] for r in rep["robots"]]
    return {
        **row,
        "energy_per_run_max": max(per_run, default=None),
        "visits_per_robot": [sum(r["quota"].values()) for r in rep["robots"]],
    }


def bench_scaling(teams: list[int], symbolic: bool = True) -> list[dict]:
    """Monolithic rows for small teams, symbolic builds for all, compositional rows for all."""
    cases = [("monolithic", "nuclear_plant.yaml", n) for n in teams]
    big = ["nuclear_plant.yaml", "nuclear_plant_3robots.yaml", "nuclear_plant_4robots.yaml", "plant_10rooms.yaml"]
    teams_at_work = ["plant_12rooms_4robots.yaml", "plant_24rooms_8robots.yaml", "plant_48rooms_16robots.yaml"]
    if symbolic:
        cases += [("symbolic", name, None) for name in big]
    cases += [("compositional", name, None) for name in big + teams_at_work]
    rows = []
    for kind, name, n in cases:
        rows.append({"domain": name, **_in_fresh_process(_case, kind, name, n)})
        r = rows[-1]
        print(
            f"  {kind:13s} {name}: {r.get('states', 0):,} states, stage 2 {r.get('stage2_s', float('nan')):.2f} s, peak {r['peak_gb']:.2f} GB",
            file=sys.stderr,
        )
    return rows


def bench_stage3(episodes: int = 3000) -> list[dict]:
    """Joint steps per second, one core, with random allowed actions through PettingZoo's
    ``step()`` (what a user's own loop gets) and through ``advance()`` (the simulator alone, on
    the path the learners take), and with learners (``run_episode``)."""
    import json

    from assured_marl.learning.env import make_env
    from assured_marl.learning.q_learning import QConfig, QLearner, run_episode

    mask_path = BUILD / "bench" / "mask.json"
    rows = []
    for label, mask in (("unconstrained", None), ("constrained", json.loads(mask_path.read_text()))):
        env = make_env(PAPER_DOMAIN, mask=mask)
        rng = np.random.default_rng(0)
        steps = 0
        t = time.perf_counter()
        for ep in range(episodes):
            obs, infos = env.reset(seed=ep)
            while env.agents:
                acts = {}
                for a in env.possible_agents:
                    if infos[a]["deciding"]:
                        allowed = np.flatnonzero(obs[a]["action_mask"])
                        acts[a] = int(allowed[rng.integers(len(allowed))])
                    else:
                        acts[a] = 0
                obs, _, _, _, infos = env.step(acts)
                steps += 1
        api = steps / (time.perf_counter() - t)
        steps = 0
        t = time.perf_counter()
        for ep in range(episodes):
            env.reset(seed=ep)
            while env.agents:
                i = env.deciding_robot()
                action = 0
                if i is not None:
                    allowed = env.allowed_actions(i)
                    action = int(allowed[rng.integers(len(allowed))])
                env.advance(action)
                steps += 1
        bare = steps / (time.perf_counter() - t)
        learners = [QLearner(env.n_actions, QConfig(), np.random.default_rng(i)) for i in range(2)]
        steps = 0
        t = time.perf_counter()
        for ep in range(episodes):
            steps += run_episode(env, learners, seed=ep)["steps"]
        learn = steps / (time.perf_counter() - t)
        rows.append(
            {
                "condition": label,
                "api_steps_per_s": api,
                "bare_steps_per_s": bare,
                "learning_steps_per_s": learn,
                "learning_cost_ratio": bare / learn,
            }
        )
    return rows


def _team_learning_rates(name: str, episodes: int) -> list[dict]:
    """Joint steps per second of one team plant's learners, with and without their per-robot
    masks (compositional stage 2 run once here, its time not counted)."""
    from assured_marl.domain_loader import load_domain
    from assured_marl.learning.env import make_env
    from assured_marl.learning.q_learning import QConfig, QLearner, run_episode
    from assured_marl.synthesis.pipeline import mask_for_learning

    path = DATA / name
    d = load_domain(path)
    mask = mask_for_learning(d)
    if mask is None:
        raise RuntimeError(f"{name}: stage 2 found no mask to learn in")
    rows = []
    for label, m in (("unconstrained", None), ("constrained", mask)):
        env = make_env(path, mask=m)
        learners = [QLearner(env.n_actions, QConfig(), np.random.default_rng(i)) for i in range(d.robots)]
        steps = 0
        t = time.perf_counter()
        for ep in range(episodes):
            steps += run_episode(env, learners, seed=ep)["steps"]
        rate = steps / (time.perf_counter() - t)
        rows.append({"domain": name, "condition": label, "agents": d.robots, "learning_steps_per_s": rate})
    return rows


def bench_team_learning(episodes: int = 200, quick: bool = False) -> list[dict]:
    """Joint steps per second of 4 learners on the 12-room plant and, unless ``quick``, 16 on the
    48-room plant (a quarter of the episodes: each is several times as long), each plant in a
    fresh process."""
    plants = [("plant_12rooms_4robots.yaml", episodes)]
    if not quick:
        plants.append(("plant_48rooms_16robots.yaml", episodes // 4))
    rows = []
    for name, n in plants:
        rows += _in_fresh_process(_team_learning_rates, name, n)
    return rows


def _team_freedom(name: str, freedom: float) -> dict:
    """One team plant at one ``--freedom``: stage 2, then each working robot's share of its own
    decisions with a choice, as the simulator meets the masks (200 episodes of random allowed
    actions, :func:`~assured_marl.learning.analysis.mask_freedom_in_simulator`)."""
    from assured_marl.domain_loader import load_domain
    from assured_marl.learning.analysis import mask_freedom_in_simulator
    from assured_marl.synthesis.pipeline import stage2_for

    d = load_domain(DATA / name)
    t = time.perf_counter()
    result = stage2_for(d, freedom=freedom, cache=False)  # stage2_s times the search
    seconds = time.perf_counter() - t
    row = {"domain": name, "freedom": freedom, "stage2_s": seconds, "feasible": result.feasible}
    if not result.feasible:
        return row
    sim = mask_freedom_in_simulator(d, result.mask_json(), episodes=200)
    working = [int(p.robot) for p in result.parts]
    share = [float(sim.loc[sim.robot == f"robot_{i}", "choice share"].iloc[0]) for i in working]
    return {**row, "energy": result.energy, "choice_share": [round(x, 3) for x in share], "lowest_share": min(share)}


def bench_team_freedom() -> list[dict]:
    """The team plants at the energy-optimal assignment and with 5 % of each battery kept out of
    it: choice per working robot, and the energy that freedom costs."""
    rows = []
    for name in ("plant_12rooms_4robots.yaml", "plant_24rooms_8robots.yaml", "plant_48rooms_16robots.yaml"):
        base = None
        for f in (0.0, 0.05):
            r = _in_fresh_process(_team_freedom, name, f)
            base = r.get("energy") if f == 0.0 else base
            r["energy_over_optimal"] = r["energy"] / base - 1.0 if base and r.get("energy") else None
            rows.append(r)
            print(f"  freedom {f:g} {name}: {r.get('choice_share')}, {r['stage2_s']:.1f} s", file=sys.stderr)
    return rows


def scale_goals(scaling: pd.DataFrame) -> pd.DataFrame:
    """The goals for the three team plants, against the largest model Storm built here in
    the same run (by states, sparse or dd): absolute seconds and GB, and the ratio of times."""
    built = scaling[scaling.path.isin(["monolithic", "symbolic (dd)"]) & scaling.states.notna()]
    largest = built.loc[built.states.idxmax()] if len(built) else None
    goals = {
        "plant_12rooms_4robots.yaml": (60.0, 2.0, 4, None),
        "plant_24rooms_8robots.yaml": (60.0, None, 7, 0.03),
        "plant_48rooms_16robots.yaml": (300.0, 4.0, 14, 0.05),
    }
    rows = []
    for name, (seconds, gb, working, gap) in goals.items():
        r = scaling[(scaling.domain == name) & (scaling.path == "compositional")]
        if r.empty:
            continue
        r = r.iloc[0]
        rows.append(
            {
                "domain": name,
                "stage2_s": r.stage2_s,
                "goal_s": seconds,
                "peak_gb": r.peak_gb,
                "goal_gb": gb,
                "working_robots": r.working_robots,
                "goal_working": working,
                "lp_gap": r.get("lp_gap"),
                "goal_lp_gap": gap,
                "masks_pass_storm": r.mask_ok,
                "largest_storm_build": None
                if largest is None
                else f"{largest.domain} ({largest.path}, {int(largest.states):,} states)",
                "largest_build_s": None if largest is None else largest.build_seconds,
                "ratio_to_largest_build": None if largest is None else r.stage2_s / largest.build_seconds,
            }
        )
    return pd.DataFrame(rows)


def bench_full_learning() -> list[dict]:
    """200 episodes x 20 seeds x 2 conditions on 2 processes, wall time."""
    import json

    from assured_marl.learning.experiments import ExperimentConfig, run_experiment

    mask = json.loads((BUILD / "bench" / "mask.json").read_text())
    t = time.perf_counter()
    learning, evaluation = run_experiment(PAPER_DOMAIN, ExperimentConfig(evaluation_episodes=1000), mask, workers=2)
    return [
        {
            "episodes": len(learning),
            "evaluation_episodes": len(evaluation),
            "steps": int(learning.steps.sum() + evaluation.steps.sum()),
            "wall_s": time.perf_counter() - t,
            "workers": 2,
        }
    ]


def bench_robust(quick: bool = False) -> tuple[list[dict], pd.DataFrame]:
    """Robust stage 2 against nominal stage 2 in the same run (cost), and the fidelity of the
    robust mask's guarantee in the simulator (20 seeds x 200 greedy episodes of constrained
    learned policies; calibrated from 2,000 simulator episodes)."""
    from assured_marl.domain_loader import load_domain
    from assured_marl.robust_fidelity import FidelityConfig, fidelity

    cfg = FidelityConfig(seeds=2, episodes=20, greedy_episodes=20) if quick else FidelityConfig()
    out = fidelity(load_domain(PAPER_DOMAIN), cfg)
    return [out["summary"]], out["table"]


DEFAULT_TEAMS = "2,3"
"""The joint model's team sizes; with them (and not ``--quick``) the run is notebook 05's record."""


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--teams", default=DEFAULT_TEAMS, help="team sizes for the monolithic scaling rows")
    ap.add_argument("--quick", action="store_true", help="one repeat, fewer episodes")
    ap.add_argument(
        "--only",
        default="stage2,scaling,freedom,stage3,learning_run,robust",
        help="which tables to measure, comma-separated",
    )
    args = ap.parse_args(argv)
    only = set(args.only.split(","))
    _in_fresh_process(int)  # start the fork server while this process is still small
    out = BUILD / "bench"
    out.mkdir(parents=True, exist_ok=True)

    from assured_marl.abstraction.model import build_amdp
    from assured_marl.atomic import write_json, write_text
    from assured_marl.domain_loader import load_domain
    from assured_marl.synthesis.masks import mask_to_json
    from assured_marl.synthesis.pipeline import run_stage2

    amdp = build_amdp(load_domain(PAPER_DOMAIN))
    write_json(out / "mask.json", mask_to_json(amdp, run_stage2(amdp, compare_with_storm=False).mask))

    tables = {}
    if "stage2" in only:
        print("stage 2 ...", file=sys.stderr)
        tables["stage2"] = pd.DataFrame(bench_stage2(1 if args.quick else 3))
        tables["stage2_processes"] = pd.DataFrame(bench_stage2_processes(1 if args.quick else 3))
    if "scaling" in only:
        print("scaling ...", file=sys.stderr)
        tables["scaling"] = pd.DataFrame(
            bench_scaling([int(x) for x in args.teams.split(",") if x], symbolic=not args.quick)
        )
        tables["scale_goals"] = scale_goals(tables["scaling"])
        if not args.quick and args.teams == DEFAULT_TEAMS:  # every row notebook 05 plots, measured alone
            from assured_marl.scale_record import RECORD, write_record

            write_record(tables["scaling"])
            print(f"scaling record: {RECORD}", file=sys.stderr)
    if "freedom" in only and not args.quick:  # six team stage-2 runs, four of them on the 24- and 48-room plants
        print("team freedom ...", file=sys.stderr)
        tables["team_freedom"] = pd.DataFrame(bench_team_freedom())
    if "stage3" in only:
        print("stage 3 ...", file=sys.stderr)
        tables["stage3"] = pd.DataFrame(bench_stage3(500 if args.quick else 3000))
        tables["team_learning"] = pd.DataFrame(bench_team_learning(50 if args.quick else 200, quick=args.quick))
    if "robust" in only:
        print("robust ...", file=sys.stderr)
        summary, per_seed = bench_robust(args.quick)
        tables["robust"] = pd.DataFrame(summary)
        tables["robust_per_seed"] = per_seed
    if "learning_run" in only and not args.quick:
        tables["learning_run"] = pd.DataFrame(bench_full_learning())
    for name, df in tables.items():
        write_text(out / f"{name}.csv", df.to_csv(index=False, float_format="%.6g"))
        print(f"\n== {name} ({out / (name + '.csv')})")
        print(df.to_string(index=False, float_format=lambda x: f"{x:.4g}"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
