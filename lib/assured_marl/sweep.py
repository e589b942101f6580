"""Sweeps: a grid of (domain, bounds, alpha, gamma, epsilon, discount, seed) cells, each written to a file
of its own, atomically, so an interrupted sweep loses nothing and a rerun skips what is done.

The grid runs on any ``concurrent.futures`` executor: a local process pool by default, or a
Dask cluster through ``distributed.Client(address).get_executor()`` (``--dask ADDRESS`` or
``DASK_SCHEDULER_ADDRESS``). The verified masks are derived once per (domain, bounds) here, with
Storm, and shipped to the cells, so workers need no model checker.

A configuration file (its paths are relative to the file itself)::

    output: build/sweep            # cells go to <output>/cells/<cell id>.csv
    domains: [data/nuclear_plant.yaml]
    bounds: [{c1: 0.8, c2: 0.35, c3: 0.2}, {c3: 0.15}]   # each overrides the domain file's
    alpha: [0.3]
    gamma: [0.7]
    epsilon: [0.5, 0.2]
    discount_seconds: [60]         # gamma per this many simulated seconds; 0: per decision
    seeds: [0, 1, 2]               # root seeds, one cell each
    episodes: 200
    conditions: [constrained, unconstrained]
    greedy_rollouts: 10            # greedy rollouts after each rolled-out learning episode
    greedy_every: 5                # roll out after episode 0, every 5th and the last; 1: every episode
"""

from __future__ import annotations

import hashlib
import itertools
import json
import math
import os
import reprlib
import time
from concurrent.futures import FIRST_COMPLETED, Executor, wait
from dataclasses import dataclass, field
from pathlib import Path

from assured_marl.atomic import MANIFEST, write_json, write_text
from assured_marl.domain import Domain, DomainError
from assured_marl.domain_loader import load_domain, read_yaml
from assured_marl.learning.configs import CONDITIONS, ExperimentConfig, QConfig, rolled_out_episodes
from assured_marl.paths import anchored
from assured_marl.size_limits import Limits, SizeError, check_cells, check_learn
from assured_marl.workers import capped_workers, worker_pool

_Q, _E = QConfig(), ExperimentConfig()  # a sweep's defaults are the dataclasses'


class SweepError(ValueError):
    """A sweep configuration that cannot be used (one line)."""


CONFIG_KEYS = ("output", "domains", "bounds", "alpha", "gamma", "epsilon", "discount_seconds", "seeds", "episodes", "conditions", "greedy_rollouts", "greedy_every")  # fmt: skip
"""The keys a sweep configuration takes (see the module's docstring); any other is an error."""


@dataclass(frozen=True)
class Cell:
    """One point of the grid."""

    domain: str
    bounds: tuple[tuple[str, float], ...]
    alpha: float
    gamma: float
    epsilon: float
    seed: int
    episodes: int
    conditions: tuple[str, ...]
    greedy_rollouts: int = 10
    greedy_every: int = _E.greedy_every  # in the key: cells of two cadences never mix
    discount_seconds: float = _Q.discount_seconds  # in the key: a resumed sweep never mixes two
    domain_sha256: str = (
        ""  # the domain file's content: an edited file, or another file of the same name, is a new cell
    )
    path: str = field(default="", compare=False)  # the domain file, resolved against the config's folder

    def key(self) -> dict:
        """The cell's parameters, as a stable string."""
        return {
            "domain": self.domain,
            "bounds": dict(self.bounds),
            "alpha": self.alpha,
            "gamma": self.gamma,
            "epsilon": self.epsilon,
            "seed": self.seed,
            "episodes": self.episodes,
            "conditions": list(self.conditions),
            "greedy_rollouts": self.greedy_rollouts,
            "greedy_every": self.greedy_every,
            "discount_seconds": self.discount_seconds,
            "domain_sha256": self.domain_sha256,
        }

    @property
    def id(self) -> str:
        """A short hash of :attr:`key`: the cell's folder name."""
        digest = hashlib.sha1(json.dumps(self.key(), sort_keys=True).encode()).hexdigest()[:10]
        return f"{Path(self.domain).stem}-a{self.alpha:g}-g{self.gamma:g}-e{self.epsilon:g}-s{self.seed}-{digest}"


def _short(value) -> str:
    """A value for an error message: a few of its items at most (a file's list may be huge)."""
    return reprlib.repr(value)


def load_config(path: str | Path, limits: Limits | None = None) -> tuple[dict, list[Cell]]:
    """Read a sweep config; errors name the file, the field and the value. A grid above
    ``limits.max_cells`` is refused before it is built."""
    src = str(path)
    try:
        raw = read_yaml(path)  # the domain files' reader: aliases, nesting and size bounded
    except DomainError as exc:
        raise SweepError(str(exc)) from None
    if not isinstance(raw, dict):
        raise SweepError(f"{src}: expected a mapping (got {type(raw).__name__})")
    unknown = sorted(str(k) for k in raw if k not in CONFIG_KEYS)
    if unknown:
        raise SweepError(f"{src}: {unknown[0][:100]}: unknown key (use {', '.join(CONFIG_KEYS)})")

    def listed(key, default, kind):
        v = raw.get(key, default)
        v = v if isinstance(v, list) else [v]
        if not v:
            raise SweepError(f"{src}: {key}: expected a non-empty list (got [])")
        for x in v:
            if kind is float and (isinstance(x, bool) or not isinstance(x, (int, float))):
                raise SweepError(f"{src}: {key}: expected numbers (got {_short(x)})")
            if kind is float and isinstance(x, int) and abs(x) > 1e300:  # float() would overflow
                raise SweepError(f"{src}: {key}: number too large (got a {len(str(abs(x)))}-digit number)")
            if kind is int and (isinstance(x, bool) or not isinstance(x, int)):
                raise SweepError(f"{src}: {key}: expected integers (got {_short(x)})")
            if kind is str and not isinstance(x, str):
                raise SweepError(f"{src}: {key}: expected file names (got {_short(x)})")
        return v

    domains = listed("domains", None, str) if raw.get("domains") is not None else None
    if not domains:
        raise SweepError(f"{src}: domains: missing field (got None)")
    base = Path(path).resolve().parent  # a sweep config's paths are relative to the config file
    digests = {}
    for d in domains:
        if not (base / d).exists():
            raise SweepError(f"{src}: domains: no such file (got {d!r}, looked in {base})")
        try:
            load_domain(base / d)  # a bad domain file is one line now, not a failure in every cell
            digests[d] = hashlib.sha256((base / d).read_bytes()).hexdigest()
        except (DomainError, OSError) as exc:
            raise SweepError(f"{src}: domains: {exc}") from None
    bounds = raw.get("bounds", [{}]) or [{}]
    if not isinstance(bounds, list):
        raise SweepError(f"{src}: bounds: expected a list of {{c1, c2, c3}} entries (got {_short(bounds)})")
    for b in bounds:
        if not isinstance(b, dict) or set(b) - {"c1", "c2", "c3"}:
            raise SweepError(f"{src}: bounds: each entry takes c1, c2 and c3 only (got {_short(b)})")
        for k, v in b.items():
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not 0.0 <= v <= 1.0:
                raise SweepError(f"{src}: bounds: {k} must be a number in [0, 1] (got {_short(v)})")
    episodes = raw.get("episodes", _Q.episodes)
    if isinstance(episodes, bool) or not isinstance(episodes, int) or episodes < 1:
        raise SweepError(f"{src}: episodes: must be a positive integer (got {_short(episodes)})")
    conditions = raw.get("conditions", sorted(CONDITIONS))
    conditions = conditions if isinstance(conditions, list) else [conditions]
    bad = [c for c in conditions if not isinstance(c, str) or c not in CONDITIONS]
    if bad or not conditions:
        raise SweepError(f"{src}: conditions: use {', '.join(CONDITIONS)} (got {_short(bad[0] if bad else [])})")
    conditions = tuple(conditions)
    rollouts = raw.get("greedy_rollouts", _E.greedy_rollouts)
    if isinstance(rollouts, bool) or not isinstance(rollouts, int) or rollouts < 0:
        raise SweepError(f"{src}: greedy_rollouts: must be a whole number >= 0 (got {_short(rollouts)})")
    every = raw.get("greedy_every", _E.greedy_every)
    if isinstance(every, bool) or not isinstance(every, int) or every < 1:
        raise SweepError(f"{src}: greedy_every: must be a whole number >= 1 (got {_short(every)})")
    output = raw.get("output", "build/sweep")
    if not isinstance(output, str) or not output.strip():
        raise SweepError(f"{src}: output: expected a folder name (got {_short(output)})")
    axes = [
        domains,
        bounds,
        listed("alpha", [_Q.alpha], float),
        listed("gamma", [_Q.gamma], float),
        listed("epsilon", [_Q.epsilon], float),
        listed("discount_seconds", [_Q.discount_seconds], float),
        listed("seeds", [0], int),
    ]
    bad_seed = [x for x in axes[-1] if x < 0]
    if bad_seed:
        raise SweepError(f"{src}: seeds: must be >= 0 (got {_short(bad_seed[0])})")
    try:
        check_cells(src, math.prod(len(a) for a in axes), limits or Limits())
        check_learn(
            episodes=episodes,
            seeds=1,
            conditions=len(conditions),
            evaluate=0,
            greedy_rollouts=rollouts,
            rolled_out=rolled_out_episodes(episodes, every),
            limits=limits or Limits(),
        )
    except SizeError as exc:
        raise SweepError(f"{src}: {str(exc).removeprefix('learn: ')} in each cell") from None
    for name, values in zip(("alpha", "gamma", "epsilon", "discount_seconds"), axes[2:6]):
        for v in values:  # the learner's own check, here rather than in every worker
            try:
                QConfig(**{name: float(v)})
            except ValueError as exc:
                raise SweepError(f"{src}: {name}: {str(exc).split(': ', 1)[1]}") from None
    cells = [
        Cell(
            domain=d,
            bounds=tuple(sorted((k, float(v) + 0.0) for k, v in b.items())),  # + 0.0 below too: -0.0 is 0
            alpha=float(a) + 0.0,
            gamma=float(g) + 0.0,
            epsilon=float(e) + 0.0,
            seed=int(s),
            episodes=episodes,
            conditions=conditions,
            greedy_rollouts=rollouts,
            greedy_every=every,
            discount_seconds=float(t) + 0.0,
            domain_sha256=digests[d],
            path=str(base / d),
        )
        for d, b, a, g, e, t, s in itertools.product(*axes)
    ]
    cells = list({c.id: c for c in cells}.values())  # a value listed twice is one cell
    return {"output": str(base / output)}, cells


def _domain(cell: Cell) -> Domain:
    d = load_domain(cell.path or anchored(cell.domain))
    b = dict(cell.bounds)
    return d.with_constraints(b.get("c1"), b.get("c2"), b.get("c3")) if b else d


def run_cell(cell: Cell, mask: dict | None, out_dir: str) -> str:
    """Learn for one cell and write its rows to ``<out_dir>/<cell id>.csv`` (atomically)."""

    d = _domain(cell)
    cfg = ExperimentConfig(
        conditions=cell.conditions,
        seeds=1,
        root_seed=cell.seed,
        q=QConfig(
            alpha=cell.alpha,
            gamma=cell.gamma,
            epsilon=cell.epsilon,
            episodes=cell.episodes,
            discount_seconds=cell.discount_seconds,
        ),
        evaluation_episodes=0,
        greedy_rollouts=cell.greedy_rollouts,
        greedy_every=cell.greedy_every,
    )
    # imported here, not at the top: a bad config is refused before Storm and pandas load (a second)
    from assured_marl.learning.experiments import run_experiment

    learning, _ = run_experiment(d, cfg, mask if "constrained" in cell.conditions else None, workers=1)
    for k, v in cell.key().items():
        if k not in ("conditions", "bounds"):
            learning[k if k != "seed" else "root_seed"] = v
    for k, v in dict(cell.bounds).items():
        learning[k] = v
    path = Path(out_dir) / f"{cell.id}.csv"
    write_text(path, learning.to_csv(index=False, float_format="%.10g"))
    return str(path)


def _masks(cells: list[Cell]) -> dict[tuple, dict | None]:
    """Stage 2 once per (domain, bounds) of the cells that learn inside a mask."""
    from assured_marl.synthesis.pipeline import mask_for_learning

    out = {}
    for c in cells:
        k = (c.domain, c.bounds)
        if k not in out and "constrained" in c.conditions:
            out[k] = mask_for_learning(_domain(c))
    return out


DASK_CONNECT_SECONDS = 10.0
"""How long ``--dask ADDRESS`` waits for the scheduler before it fails."""

WORKERLESS_SECONDS = 30.0
"""How long a Dask sweep waits with cells left and no worker at all before it fails."""


HANDSHAKE_MAX_BYTES = 1 << 20
"""A Dask handshake is a few hundred bytes; a length above this is not one."""


def _probe_scheduler(address: str) -> None:
    """For a plain TCP address, check within :data:`DASK_CONNECT_SECONDS` that a Dask server
    answers there: a scheduler speaks first, with a message whose 8-byte header is its length.
    Without this a server that accepts and stays silent makes ``Client`` wait for ever (its
    handshake read has no timeout), and one that answers with other bytes makes it try to
    allocate whatever length they spell (2.8 EiB for an HTTP reply)."""
    import socket
    import struct

    from distributed.comm.addressing import parse_address, parse_host_port

    scheme, loc = parse_address(address)
    if scheme != "tcp":
        return  # TLS and the other transports: Client's own checks
    host, port = parse_host_port(loc)
    deadline = time.monotonic() + DASK_CONNECT_SECONDS
    with socket.create_connection((host, port), timeout=DASK_CONNECT_SECONDS) as sock:
        header = b""
        while len(header) < 8:
            sock.settimeout(max(deadline - time.monotonic(), 0.001))
            try:
                chunk = sock.recv(8 - len(header))
            except TimeoutError:
                raise TimeoutError("the server there accepted the connection but said nothing") from None
            if not chunk:
                raise OSError("the server there closed the connection without a Dask handshake")
            header += chunk
    (length,) = struct.unpack("<Q", header)
    if not 0 < length <= HANDSHAKE_MAX_BYTES:
        raise ValueError(f"the server there is not a Dask scheduler (its first bytes are {header[:8]!r})")


def executor_for(dask_address: str | None, workers: int | None) -> tuple[Executor, object]:
    """A Dask executor when an address is given (or in ``DASK_SCHEDULER_ADDRESS``), otherwise a
    local process pool. Returns ``(executor, client_or_None)``. A scheduler that cannot be
    reached within :data:`DASK_CONNECT_SECONDS`, or a malformed address, is one line."""
    address = dask_address or os.environ.get("DASK_SCHEDULER_ADDRESS")
    if address:
        from distributed import Client

        try:
            _probe_scheduler(address)
            client = Client(address, timeout=DASK_CONNECT_SECONDS)
        except (OSError, TimeoutError, ValueError, TypeError, MemoryError) as exc:
            reason = str(exc).splitlines()[0][:100] if str(exc) else type(exc).__name__
            raise SweepError(
                f"--dask: cannot reach a Dask scheduler at {address[:100]!r} within {DASK_CONNECT_SECONDS:g} s ({reason})"
            ) from None
        return client.get_executor(), client
    return worker_pool(capped_workers(workers)), None


def _finished(futures: dict, client, progress: bool):
    """Yield futures as they finish; fail, in one line, if a Dask cluster has had no worker for
    :data:`WORKERLESS_SECONDS` while cells are left (it would otherwise wait forever)."""
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=len(futures), desc="cells", unit="cell")
    pending, alone_since = set(futures), None
    try:
        while pending:
            done, pending = wait(pending, timeout=1.0, return_when=FIRST_COMPLETED)
            yield from done
            if bar is not None:
                bar.update(len(done))
            if done or client is None:
                alone_since = None
                continue
            if client.scheduler_info().get("workers"):
                alone_since = None
            elif alone_since is None:
                alone_since = time.monotonic()
            elif time.monotonic() - alone_since > WORKERLESS_SECONDS:
                for f in pending:
                    f.cancel()
                raise SweepError(
                    f"sweep: every Dask worker is gone and {len(pending)} cell(s) are left; finished cells are kept, rerun to resume"
                )
    finally:
        if bar is not None:
            bar.close()


SWEEP_FILES = ("cells", "sweep.json")
"""What a sweep writes into its output folder (besides the manifest); a rerun resumes there."""


def _check_output(config_path, out: Path) -> None:
    """Refuse, in one line, an output folder that holds anything a sweep did not write: the
    sweep would write ``sweep.json`` and ``cells/`` over the user's files (the config itself,
    with ``output: .``)."""
    if not out.exists():
        return
    if not out.is_dir():
        raise SweepError(f"{config_path}: output: exists and is not a folder (got {str(out)[:200]!r})")
    foreign = sorted(p.name for p in out.iterdir() if p.name not in (*SWEEP_FILES, MANIFEST))
    if foreign:
        raise SweepError(
            f"{config_path}: output: folder holds files a sweep did not write (got {foreign[:3]}; use an empty or new folder)"
        )


def run_sweep(
    config_path: str | Path,
    *,
    executor: Executor | None = None,
    workers: int | None = None,
    dask_address: str | None = None,
    progress: bool = False,
    limits: Limits | None = None,
) -> dict:
    """Run every cell not done yet. Returns counts: ``done`` before, ``ran``, ``failed``.
    A grid above ``limits`` (default :class:`~assured_marl.size_limits.Limits`) is refused."""
    conf, cells = load_config(config_path, limits)
    out = anchored(conf["output"])
    _check_output(config_path, out)
    cell_dir = out / "cells"
    cell_dir.mkdir(parents=True, exist_ok=True)
    write_json(out / "sweep.json", {"config": str(config_path), "cells": [{"id": c.id, **c.key()} for c in cells]})
    write_json(out / MANIFEST, {"command": "sweep", "files": list(SWEEP_FILES)})
    todo = [c for c in cells if not (cell_dir / f"{c.id}.csv").exists()]
    masks = _masks(todo)
    for k, m in masks.items():
        if m is None:
            raise SweepError(f"{config_path}: bounds: stage 2 is infeasible for {k[0]} with {dict(k[1])}")
    own = executor is None
    client = None
    if own:
        executor, client = executor_for(dask_address, workers)
    ran = failed = 0
    errors = []
    try:
        futures = {executor.submit(run_cell, c, masks.get((c.domain, c.bounds)), str(cell_dir)): c for c in todo}
        if client is None:
            client = getattr(executor, "_client", None)  # a Dask executor passed in
        it = _finished(futures, client, progress)
        for f in it:
            try:
                f.result()
                ran += 1
            except Exception as exc:  # a lost worker: the cell is simply not done; rerun to finish
                failed += 1
                errors.append(f"{futures[f].id}: {type(exc).__name__}: {exc}")
    finally:
        if own:
            executor.shutdown()
            if client is not None:
                client.close()
    return {
        "cells": len(cells),
        "done_before": len(cells) - len(todo),
        "ran": ran,
        "failed": failed,
        "errors": errors,
        "output": str(out),
    }
