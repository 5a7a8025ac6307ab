"""Every table of docs/RESULTS.md from the shipped weights, by one command.

    python -m experiments.reproduce                  # the full protocol (see below for its time)
    python -m experiments.reproduce --quick          # a smoke run of every stage (tiny worlds, minutes)
    python -m experiments.reproduce --stages table3  # one stage; the others' outputs are kept
    python -m experiments.reproduce --stages table3 --nav-seeds 1015 1016 ...  # Table III on other worlds

Stages, each resumable (a trial or an evaluation whose outputs exist is reused while the weight
files it read keep the sha256 it recorded: new shipped weights rerun what reads them; ``--force``
redoes everything):

* ``table2`` -- Table II: the cost maps' MSE before and after adaptation on a held-out collection
  the weights never saw (collected first if ``--heldout`` is missing: 16 episodes of 60 s, seed
  4242), for the non-meta baseline, METAVerse and the point-wise network
  (:func:`traversability.evaluate.evaluate`).
* ``table3`` -- Table III: every navigation row on the same evaluation worlds with the same
  controller settings (:func:`experiments.navigation.run_navigation`): elevation and slope (their
  tuned constants), point-wise, the non-meta baseline, METAVerse, METAVerse + online adaptation,
  the privileged map, and the shipped SB3 policies (PPO and SAC on the learned map, PPO on the privileged map).
  Beside it the SMPPI rows' ride binned by speed and compared at equal speeds, with world-bootstrap
  intervals (:mod:`experiments.motion_by_speed`).
* ``table4`` -- Table IV / Fig. 6: with and without adaptation on the adaptation worlds
  (:func:`experiments.adaptation.run_adaptation`).

Writes ``OUT/results.md`` (the tables, with the date, host CPU, command and each stage's wall
time) and ``OUT/reproduce.json``; each stage's own outputs and figures under ``OUT/<stage>/``.
"""
from __future__ import annotations

import argparse
import json
import platform
import shlex
import sys
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from traversability.atomic import atomic_write_json, atomic_write_text

STAGES = ("table2", "table3", "table4")
EXAMPLES = Path(__file__).resolve().parents[1] / "examples"
POLICIES = (("ppo_learned", f"{EXAMPLES / 'policies' / 'ppo_learned.zip'}@metaverse"),
            ("sac_learned", f"{EXAMPLES / 'policies' / 'sac_learned.zip'}@metaverse"),
            ("ppo_fast", f"{EXAMPLES / 'policies' / 'ppo_fast.zip'}@fast"))
TABLE3_ROWS = ("elevation", "slope", "pointwise", "baseline", "metaverse_static", "metaverse", "privileged",
               "sb3:ppo_learned", "sb3:sac_learned", "sb3:ppo_fast")


@dataclass(frozen=True)
class ReproduceConfig:
    out: str = "outputs/results"
    stages: tuple[str, ...] = STAGES
    quick: bool = False  # tiny worlds, one seed a row, short attempts: every stage in minutes
    nav_seeds: tuple[int, ...] = tuple(range(1000, 1015))  # 15 evaluation worlds (the paper's 15 trials a row)
    adapt_seeds: tuple[int, ...] = (2000, 2001, 2002, 2003, 2004)  # Table IV: 5 trials a setting
    samples: int = 5000  # SMPPI's K, the paper's
    planner: str = "process"  # the real-time loop: the planner on the second core, one trial at a time
    workers: int = 1  # trials in parallel (1 with the process planner: it takes both cores)
    heldout: str = "data/heldout"  # Table II's held-out collection
    force: bool = False
    ray: str | None = None  # a Ray cluster's address: Tables III and IV's trials run there
    # ms, process planner: K (at most ``samples``) fitted to this act() time, for a host where
    # K = 5000 does not fit the 100 ms period (controllers.sample_budget); None: K on every call
    sample_budget_ms: float | None = None

    def __post_init__(self) -> None:
        bad = [s for s in self.stages if s not in STAGES]
        if bad:
            raise ValueError(f"ReproduceConfig.stages: unknown {bad}; known {STAGES}")


def _shipped(kind: str) -> str:
    from traversability.model.checkpoint import shipped_path

    return str(shipped_path(kind, "cpu"))


def ensure_heldout(cfg: ReproduceConfig) -> Path:
    """The held-out collection (collected when absent: resumable, as the collector is)."""
    from offroad_env.collect.collector import main as collect

    if cfg.quick:  # two short tiny episodes beside the outputs
        path, episodes, extra = Path(cfg.out) / "table2" / "heldout_tiny", 2, ["--seconds", "12", "--preset", "tiny",
                                                                              "--workers", "1", "--no-progress"]
    else:
        path, episodes, extra = Path(cfg.heldout), 16, ["--seconds", "60", "--workers", "2"]
    if not (path / "collection.json").exists() or len(list(path.glob("ep*.h5"))) < episodes:
        collect(["--out", str(path), "--episodes", str(episodes), "--seed", "4242", *extra])
    return path


def run_table2(cfg: ReproduceConfig) -> dict:
    from traversability.evaluate import EvalConfig, evaluate

    out = Path(cfg.out) / "table2"
    weights = _shipped_digests()
    # the saved table is reused while it was scored with the shipped weights; else scored again
    if (out / "eval.json").exists() and not cfg.force and _table2_weights_hold(Path(cfg.out), weights):
        return json.loads((out / "eval.json").read_text())
    data = ensure_heldout(cfg)
    # quick: the Fig. 4a curve up to the checkpoint's N_A only (evaluate raises max_steps to it), a
    # tenth of the frames for the frame scores, one torch thread (two on a shared 2-core host cost
    # several times the time of one)
    ecfg = EvalConfig(max_windows=4, max_steps=0, nontrav_frames=8) if cfg.quick else EvalConfig()
    result = evaluate(data, _shipped("baseline"), _shipped("metaverse"), out, ecfg, threads=1 if cfg.quick else 2,
                      split="all", extra={"pointwise": _shipped("pointwise")})
    atomic_write_json(out / "weights.json", weights)  # the weights this table was scored with
    return result


def run_table3(cfg: ReproduceConfig) -> dict:
    from .navigation import NavigationRun, run_navigation

    run = NavigationRun(rows=TABLE3_ROWS, sb3=POLICIES, seeds=cfg.nav_seeds, samples=cfg.samples,
                        planner=cfg.planner, workers=cfg.workers, out=str(Path(cfg.out) / "table3"), force=cfg.force,
                        ray=cfg.ray, sample_budget_ms=cfg.sample_budget_ms)
    if cfg.quick:  # inline, two trials at a time: no deadline to meet on a busy machine
        run = replace(run.quick_form(), planner="inline", workers=2, sample_budget_ms=None)
    result = run_navigation(run)
    write_motion_by_speed(Path(run.out), laps_only=not cfg.quick)
    return result


def write_motion_by_speed(table3: Path, laps_only: bool = True) -> dict:
    """The SMPPI rows' ride binned by speed and compared at equal speeds, against the adapted
    METAVerse row (:mod:`experiments.motion_by_speed`, seed 0): ``motion_by_speed.md``, ``.json``
    and ``.png`` beside Table III. ``laps_only`` keeps the lapped trials (the quick form's short
    trials lap none, so it reads them all)."""
    from . import motion_by_speed as mbs

    edges = mbs.parse_edges(mbs.DEFAULT_BINS)
    smppi_rows = [r for r in TABLE3_ROWS if not r.startswith("sb3:") and (table3 / r).is_dir()]
    rows = mbs.read_run(table3, smppi_rows, laps_only)
    reference = "metaverse" if "metaverse" in rows else None
    table = mbs.by_speed(rows, edges, boot=2000, rng=np.random.default_rng(0), reference=reference)
    note = ("Each control period's max |vertical acceleration| [m/s^2] by the car's speed over it, "
            + ("lapped trials only" if laps_only else "every trial")
            + "; speed-matched: each row's bin means weighted by the pooled speed distribution; intervals: "
            "a world bootstrap (2,000 draws, seed 0), the difference paired by world "
            "(`python -m experiments.motion_by_speed`).")
    atomic_write_text(table3 / "motion_by_speed.md", note + "\n\n" + mbs.markdown(table, edges, reference) + "\n")
    atomic_write_json(table3 / "motion_by_speed.json", table)
    mbs.plot(table, edges, table3 / "motion_by_speed.png")
    return table


def run_table4(cfg: ReproduceConfig) -> dict:
    from .adaptation import run_adaptation

    planner, workers = ("inline", 2) if cfg.quick else (cfg.planner, cfg.workers)
    return run_adaptation(Path(cfg.out) / "table4", cfg.adapt_seeds, cfg.samples, workers, quick=cfg.quick,
                          force=cfg.force, planner=planner, ray=cfg.ray,
                          sample_budget_ms=None if cfg.quick else cfg.sample_budget_ms)


def host_cpu() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                import os

                return f"{line.split(':', 1)[1].strip()}, {os.cpu_count()} CPUs"
    except OSError:
        pass
    return platform.processor() or platform.machine()


def _shipped_digests() -> dict[str, str]:
    """sha256 of the shipped weight files Table II scores."""
    from .attempt import file_digests

    return file_digests(tuple(_shipped(k) for k in ("baseline", "metaverse", "pointwise")))


def _table2_weights_hold(out: Path, now: dict[str, str] | None = None) -> bool:
    """Whether ``out/table2`` was scored with the shipped weight files (its ``weights.json``
    against ``now``, default :func:`_shipped_digests`)."""
    record = out / "table2" / "weights.json"
    return record.exists() and json.loads(record.read_text()) == (_shipped_digests() if now is None else now)


def stale_reason(out: Path, stage: str) -> str | None:
    """Why the saved outputs of ``stage`` under ``out`` no longer describe the shipped weights and
    the current simulator (None when they do): Table II scored with other weight files, or trials
    of Tables III / IV that read weight files whose sha256 changed since, or that ran under a
    simulator configuration other than the one their settings give today (the test
    :func:`experiments.navigation.reusable` applies before it reuses a trial)."""
    from .attempt import digests_hold
    from .navigation import summary_sim_digest

    if stage == "table2":
        return None if _table2_weights_hold(out) else "scored with weight files other than the shipped ones"
    results = out / stage / "results.json"
    if not results.exists():
        return None
    known: dict[str, str | None] = {}  # each weight file hashed once for all the trials
    runs = [r for row in json.loads(results.read_text())["rows"].values() for r in row["runs"]]
    reasons = []
    stale = sum(not digests_hold(r.get("weights"), known) for r in runs)
    if stale:
        reasons.append(f"{stale} of {len(runs)} trials read weight files that changed since")
    other_sim = sum(r.get("sim_config_sha256") != summary_sim_digest(r) for r in runs)
    if other_sim:
        reasons.append(f"{other_sim} of {len(runs)} trials ran under another simulator configuration")
    return "; ".join(reasons) or None


def write_report(cfg: ReproduceConfig, walls: dict[str, float], command: str) -> Path:
    """``OUT/results.md``: when, where, how and how long, then each stage's tables."""
    out = Path(cfg.out)
    lines = [f"# Results ({'quick smoke run' if cfg.quick else 'full protocol'})", "",
             f"- date: {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}", f"- host: {host_cpu()}",
             f"- command: `{command}`",
             "- wall time: " + ", ".join(f"{k} {v / 60:.1f} min" for k, v in walls.items()), ""]
    sources = {"table2": ("Table II (MSE of the normalised cost, before / after adaptation)", ["table2/table2.md"]),
               "table3": ("Table III (navigation)", ["table3/table.md", "table3/motion_by_speed.md"]),
               "table4": ("Table IV (adaptation)", ["table4/table.md", "table4/bump_types.md"])}
    for stage in STAGES:
        title, files = sources[stage]
        present = [f for f in files if (out / f).exists()]
        if not present:
            continue
        lines += [f"## {title}", ""]
        if stage not in cfg.stages:
            reason = stale_reason(out, stage)
            if reason:  # a stale table is not reported as a result
                lines += [f"_Not rerun by this call, and stale: {reason}; rerun with `--stages {stage}`._", ""]
                continue
            lines += ["_Saved by an earlier call, not rerun by this one; its trials' weight files are unchanged._", ""]
        for f in present:
            lines += [(out / f).read_text().rstrip(), ""]
    path = out / "results.md"
    atomic_write_text(path, "\n".join(lines) + "\n")
    return path


def reproduce(cfg: ReproduceConfig, command: str = "python -m experiments.reproduce") -> dict:
    """Run ``cfg.stages`` in order; the wall time of each [s] and the report's path."""
    from tqdm import tqdm

    runners = {"table2": run_table2, "table3": run_table3, "table4": run_table4}
    Path(cfg.out).mkdir(parents=True, exist_ok=True)
    walls: dict[str, float] = {}
    for stage in tqdm(cfg.stages, desc="stages", unit="stage"):
        t0 = time.perf_counter()
        runners[stage](cfg)
        walls[stage] = time.perf_counter() - t0
    report = write_report(cfg, walls, command)
    summary = {"config": {k: (list(v) if isinstance(v, tuple) else v) for k, v in cfg.__dict__.items()},
               "wall_s": walls, "host": host_cpu(), "report": str(report)}
    atomic_write_json(Path(cfg.out) / "reproduce.json", summary)
    return summary


def main(argv: list[str] | None = None) -> dict:
    d = ReproduceConfig()
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", default=None, help=f"default {d.out} (--quick: outputs/results_quick)")
    ap.add_argument("--stages", nargs="+", default=list(STAGES), choices=STAGES)
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--samples", type=int, default=d.samples, help="SMPPI's K")
    ap.add_argument("--planner", choices=("inline", "process"), default=d.planner)
    ap.add_argument("--workers", type=int, default=d.workers)
    ap.add_argument("--heldout", default=d.heldout)
    ap.add_argument("--nav-seeds", type=int, nargs="+", default=list(d.nav_seeds), metavar="SEED",
                    help="Table III's evaluation worlds (reset seeds; default 1000-1014)")
    ap.add_argument("--force", action="store_true")
    ap.add_argument("--ray", default=None, metavar="ADDRESS", help="run the trials on a Ray cluster (auto, host:port, local)")
    ap.add_argument("--sample-budget-ms", type=float, default=None, metavar="MS",
                    help="fit the process planner's K (at most --samples) to this act() time, e.g. 80, on a host "
                         "where K = 5000 misses the 100 ms period (default: K on every call)")
    a = ap.parse_args(argv)
    cfg = ReproduceConfig(out=a.out or ("outputs/results_quick" if a.quick else d.out), stages=tuple(a.stages),
                          quick=a.quick, samples=a.samples, planner=a.planner, workers=a.workers, heldout=a.heldout,
                          nav_seeds=tuple(a.nav_seeds),
                          force=a.force, ray=a.ray, sample_budget_ms=a.sample_budget_ms)
    summary = reproduce(cfg, "python -m experiments.reproduce " + shlex.join(argv if argv is not None else sys.argv[1:]))
    print(Path(summary["report"]).read_text())
    return summary


if __name__ == "__main__":
    main()
