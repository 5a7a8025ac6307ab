"""The navigation benchmark, the analogue of Table III (metaverse.tex Sec. IV-B2).

    python -m experiments.navigation                    # every row x 15 evaluation worlds
    python -m experiments.navigation --quick            # <= 3 min: the tiny scene, 3 s a row
    python -m experiments.navigation --rows privileged elevation --seeds 1000 1001

Each row drives the same vehicle on the same worlds: the ``evaluation`` preset
(``OffRoad-evaluation-v0``: rough, profiled-road and grassland ground with large irregular bumps, a
~200 m course, a vehicle outside the data's family), reset seeds 1000-1014 (the data's worlds come
from the collector's seed streams, the rule maps were tuned on seeds 500 and 501). SMPPI rows
(:func:`experiments.run_attempt`, ``--samples`` trajectories, the shipped ensemble) differ only in the
cost map: the rule-based ``elevation`` and ``slope`` maps with the constants of
``experiments/tune_rule_maps.py``, the ``pointwise`` network (no dense context), the non-meta ``baseline`` network, ``metaverse_static``,
``metaverse`` (online adaptation) and the ``privileged`` map as a reference. An ``sb3:<name>``
row drives a Stable-Baselines3 policy (``--sb3 NAME=path.zip``; by default the shipped
``examples/policies/ppo_fast.zip``) on the map it was trained on.

A trial succeeds on a full lap without leaving the course, colliding or rolling over (30 s with
< 1 m of progress ends it as stalled). A trial whose ``summary.json`` holds the same spec and
whose weight files (cost map, dynamics, policy) still have the sha256 it recorded is reused, so a
killed run resumes and new weights rerun the rows that read them; ``--workers`` runs them in parallel (one torch thread each). Outputs in
``--out``: ``<row>/<seed>/`` per trial (summary.json, trail.npz, trajectory.png),
``results.json``, ``table.md`` and ``table.csv`` (success with a 95 % Wilson interval, then the
mean and max of the six motion statistics in the paper's column order: mean of the trials' means,
max of their maxima) and ``trajectories.png`` (Fig. 5: each row's path on the first world,
coloured by vertical acceleration).
"""

from __future__ import annotations

import argparse
import dataclasses
from dataclasses import dataclass, field, replace
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

import offroad_env
from offroad_env.metrics import STAT_NAMES, STAT_UNITS, wilson_interval
from traversability.atomic import atomic_path, atomic_write_json, atomic_write_text

from .attempt import (HARNESS_COST, AttemptSpec, attempt_sim_config, digests_hold, sample_budget_config,
                      sim_config_digest)
from .trials import run_trials

# Constants of the rule-based maps, chosen by experiments/tune_rule_maps.py on tuning worlds
# 500 and 501 on 2026-12-16 (docs/RESULTS.md, section 4); each rule map had the same four candidates.
TUNED_OPTIONS: dict[str, dict] = {
    "elevation": {"config": {"max_step": 0.5}},  # 2/2 laps, 2.07 m/s^2 (shipped constants: 0/2)
    "slope": {"config": {"max_roughness": 0.25}},  # 2/2 laps, 1.91 m/s^2 (shipped constants: 0/2)
}
SMPPI_ROWS: dict[str, tuple[str, dict]] = {  # row -> (provider, provider options)
    "elevation": ("elevation", TUNED_OPTIONS["elevation"]),
    "slope": ("slope", TUNED_OPTIONS["slope"]),
    "elevation_default": ("elevation", {}),  # the providers' own constants, before the search
    "slope_default": ("slope", {}),
    "pointwise": ("pointwise", {}),  # the point-wise baseline (per pillar, no dense context)
    "baseline": ("baseline", {}),
    "metaverse_static": ("metaverse_static", {}),
    # the same map with each raster cell's non-traversability the highest of its model cells
    "metaverse_static_ntmax": ("metaverse_static", {"nontrav_reduce": "max"}),
    "metaverse": ("metaverse", {}),
    # adaptation of the mean alone: the map's std from the meta-learned weights (OnlineConfig.sigma)
    "metaverse_meta_sigma": ("metaverse", {"online": {"sigma": "meta"}}),
    # the updates inline at fixed points of the step (OnlineConfig.mode="sync"): reproducible, for
    # paired comparisons with --planner inline (a real-time loop runs them in a thread)
    "metaverse_sync": ("metaverse", {"online": {"mode": "sync"}}),
    "metaverse_sync_meta_sigma": ("metaverse", {"online": {"mode": "sync", "sigma": "meta"}}),
    "privileged": ("privileged", {}),
}
DEFAULT_ROWS = ("elevation", "slope", "pointwise", "baseline", "metaverse_static", "metaverse", "privileged")
ROW_TITLES = {"elevation": "Elevation Based", "slope": "Slope Based", "elevation_default": "Elevation (untuned)",
              "slope_default": "Slope (untuned)", "pointwise": "Point-wise network", "baseline": "Non-meta baseline network",
              "metaverse_static": "METAVerse (static)", "metaverse_static_ntmax": "METAVerse (static), flags max-fused",
              "metaverse": "METAVerse + online adaptation",
              "metaverse_meta_sigma": "METAVerse + online adaptation, meta-learned sigma",
              "metaverse_sync": "METAVerse + online adaptation (inline updates)",
              "metaverse_sync_meta_sigma": "METAVerse + online adaptation (inline updates), meta-learned sigma",
              "privileged": "Privileged map (reference)"}
DEFAULT_SB3 = Path(__file__).resolve().parents[1] / "examples" / "policies" / "ppo_fast.zip"  # PPO, 300k steps on OffRoad-fast-v0 (RESULTS.md)
EVAL_SEEDS = list(range(1000, 1015))


def row_dir(row: str) -> str:
    """A row's folder name (``sb3:ppo_fast`` -> ``sb3_ppo_fast``)."""
    return row.replace(":", "_")


def smppi_spec(args: argparse.Namespace, provider: str, options: dict, seed: int, controller_seed: int) -> AttemptSpec:
    """The attempt of an SMPPI row on world ``seed``: the benchmark's settings, the row's map."""
    return AttemptSpec(preset=args.preset, provider=provider, provider_options=options, seed=seed,
                       controller_seed=controller_seed, samples=args.samples, max_steps=args.max_steps,
                       dynamics=args.dynamics, threads=1, overlap=args.overlap, planner=args.planner,
                       map_speeds=tuple(args.map_speeds), cost_options=dict(args.cost_options), progress_every=0,
                       sample_budget_ms=args.sample_budget_ms)


def merged_options(base: dict, extra: dict) -> dict:
    """``base`` updated by ``extra``, nested dicts merged key by key (``{"online": {"mode": "sync"}}``
    with ``{"online": {"lr": 0.01}}`` keeps both keys)."""
    out = dict(base)
    for k, v in extra.items():
        out[k] = merged_options(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def plan_tasks(args: argparse.Namespace, sb3: dict[str, str]) -> list[dict]:
    tasks = []
    for row in args.rows:
        for seed, cs in [(seed, cs) for seed in args.seeds for cs in (args.controller_seeds or [seed])]:
            run_dir = Path(args.out) / row_dir(row) / (str(seed) if cs == seed else f"{seed}_c{cs}")
            task = {"row": row, "seed": seed, "controller_seed": cs, "dir": str(run_dir), "preset": args.preset,
                    "max_steps": args.max_steps}
            if row.startswith("sb3:"):
                model, _, provider = sb3[row[4:]].partition("@")
                task.update(kind="sb3", model=model, provider=provider or "fast")
            else:
                provider, options = SMPPI_ROWS[row]
                options = merged_options(options, args.provider_options)
                task.update(kind="smppi", spec=smppi_spec(args, provider, options, seed, cs))
            tasks.append(task)
    return tasks


def spec_record(spec: AttemptSpec) -> dict:
    """An attempt spec as its summary records it (JSON: tuples as lists)."""
    return json.loads(json.dumps(dataclasses.asdict(spec)))


def summary_sim_digest(summary: dict) -> str:
    """``sim_config_sha256`` of the simulator a saved trial's settings give today: its spec's
    preset, LiDAR rate and vehicle options (an SMPPI attempt), or its preset's (an SB3 one, which
    records no spec). A saved trial whose recorded digest differs ran under other defaults: it is
    not reused (:func:`reusable`) and a table of it is stale (``experiments.reproduce``)."""
    spec = summary.get("spec")
    if spec is None:
        return sim_config_digest(offroad_env.env_preset(summary["preset"]).sim)
    fields = {k: spec[k] for k in ("env_id", "preset", "lidar_rate", "vehicle_options") if k in spec}
    return sim_config_digest(attempt_sim_config(AttemptSpec(**fields)))


def reusable(task: dict, args: argparse.Namespace) -> dict | None:
    """The trial's saved summary if it was run with the same settings, the same simulator
    configuration and the same weight files (their sha256 as recorded in the summary)."""
    f = Path(task["dir"]) / "summary.json"
    if args.force or not f.exists():
        return None
    s = json.loads(f.read_text())
    if task["kind"] == "sb3":
        same = (s.get("preset") == args.preset and s.get("seed") == task["seed"] and s.get("provider") == task["provider"]
                and s.get("controller") == f"sb3:{Path(task['model']).name}")
    else:
        # a field added to AttemptSpec after the trial ran counts as its default there
        recorded = {**spec_record(AttemptSpec()), **(s.get("spec") or {})}
        same = recorded == spec_record(task["spec"]) and s.get("harness_cost") == HARNESS_COST
    # with the settings equal, the record's simulator is the task's; unrecorded: run again
    same = same and "sim_config_sha256" in s and s["sim_config_sha256"] == summary_sim_digest(s)
    if not same or not (Path(task["dir"]) / "trail.npz").exists() or not digests_hold(s.get("weights")):
        return None  # other settings or running cost, a missing trail, or weights that changed since (or unrecorded)
    s["row"] = task["row"]
    return s


def aggregate(runs: list[dict]) -> dict:
    """Success k/n with its 95 % Wilson interval; per statistic the mean of the trials' means and
    the max of their maxima; how the failures ended."""
    k, n = sum(bool(r["success"]) for r in runs), len(runs)
    motion = {}
    for name in STAT_NAMES:
        motion[f"{name}_mean"] = float(np.nanmean([r["motion"][f"{name}_mean"] for r in runs]))
        motion[f"{name}_max"] = float(np.nanmax([r["motion"][f"{name}_max"] for r in runs]))
    lo, hi = wilson_interval(k, n)
    return {"laps": k, "trials": n, "success_rate": k / n, "ci95": [lo, hi], "motion": motion,
            "progress_mean_m": float(np.mean([r["progress_m"] for r in runs])),
            "failures": [f"{r['ended_by']} at {r['progress_m']:.0f} m (seed {r['seed']})"
                         for r in runs if not r["success"]],
            "wall_s": float(sum(r["wall_s"] for r in runs)), "seeds": [r["seed"] for r in runs]}


def write_tables(rows: dict[str, dict], out: Path) -> None:
    cols = [f"{n} {s} [{STAT_UNITS[n]}]" for n in STAT_NAMES for s in ("mean", "max")]
    md = ["| Method | Success | 95 % interval | " + " | ".join(cols) + " |",
          "|---" * (3 + len(cols)) + "|"]
    csv = ["method,laps,trials,success_rate,ci95_low,ci95_high," + ",".join(
        f"{n}_{s}" for n in STAT_NAMES for s in ("mean", "max"))]
    for row, r in rows.items():
        vals = [r["motion"][f"{n}_{s}"] for n in STAT_NAMES for s in ("mean", "max")]
        title = ROW_TITLES.get(row, f"SB3 policy {row[4:]}" if row.startswith("sb3:") else row)
        md.append(f"| {title} | {r['laps']}/{r['trials']} ({r['success_rate']:.2f}) | {r['ci95'][0]:.2f}-"
                  f"{r['ci95'][1]:.2f} | " + " | ".join(f"{v:.3f}" for v in vals) + " |")
        csv.append(f"{row},{r['laps']},{r['trials']},{r['success_rate']:.4f},{r['ci95'][0]:.4f},{r['ci95'][1]:.4f},"
                   + ",".join(f"{v:.6g}" for v in vals))
    for name, lines in (("table.md", md), ("table.csv", csv)):
        atomic_write_text(out / name, "\n".join(lines) + "\n")
    timing = timing_lines(rows)
    if timing:
        atomic_write_text(out / "timing.md", "\n".join(timing) + "\n")


def timing_lines(rows: dict[str, dict]) -> list[str]:
    """``timing.md``: per SMPPI row of the real-time loop, the share of plans late, the planner's
    act() time, the K it planned with and wall / simulated time; [] when no row used that loop."""
    lines = []
    for row, r in rows.items():
        stats = [t.get("planner_stats") for t in r["runs"]]
        stats = [st for st in stats if st and st.get("requests")]
        if not stats:
            continue
        late, req = sum(st["late"] for st in stats), sum(st["requests"] for st in stats)
        act = [t["act_ms_median"] for t in r["runs"] if t.get("act_ms_median") is not None]
        p99 = [st["act_ms_p99"] for st in stats if st.get("act_ms_p99") is not None]
        ks = [st["samples_median"] for st in stats if st.get("samples_median") is not None]
        kmin = [st["samples_min"] for st in stats if st.get("samples_min") is not None]
        wall, sim = sum(t["wall_s"] for t in r["runs"]), sum(t.get("simulated_s") or 0.0 for t in r["runs"])
        k = f"{np.median(ks):.0f} (min {min(kmin):.0f})" if ks else "-"
        lines.append(f"| {ROW_TITLES.get(row, row)} | {late} of {req} ({late / req:.1%}) | "
                     f"{np.median(act):.0f} ms / {np.median(p99):.0f} ms | {k} | "
                     f"{wall / sim if sim else math.nan:.2f} |")
    if not lines:
        return []
    return ["| Method | plans late | act() median / p99 (median over trials) | K median (min) | wall / simulated |",
            "|---|---|---|---|---|", *lines]


def world_background(preset: str, seed: int) -> tuple[np.ndarray, float]:
    """The top-down terrain image of world ``seed`` of ``preset`` and the world's half-size [m]."""
    import gymnasium as gym

    import offroad_env
    from offroad_env.render import TopDownRenderer

    env = gym.make("OffRoad-v0", config=offroad_env.env_preset(preset).with_overrides(provider="privileged"))
    env.reset(seed=seed)
    world = env.unwrapped.world
    background = TopDownRenderer(world, env.unwrapped.config.cost_map).background
    half = world.config.terrain.size / 2
    env.close()
    return background, half


def plot_trajectories(rows: dict[str, dict], out: Path, preset: str, seed: int) -> None:
    """Fig. 5 analogue: every row's path on world ``seed`` over the top-down terrain, coloured by
    the step's max |vertical acceleration|."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    background, half = world_background(preset, seed)
    names = list(rows)
    cols = min(len(names), 4)
    nrows = (len(names) + cols - 1) // cols
    fig, axes = plt.subplots(nrows, cols, figsize=(4 * cols, 4 * nrows + 0.5), squeeze=False)
    sc = None
    for ax, row in zip(axes.ravel(), names):
        ax.imshow(background, extent=(-half, half, -half, half))
        f = out / row_dir(row) / str(seed) / "trail.npz"
        if f.exists():
            tr = np.load(f)
            sc = ax.scatter(tr["xy"][:, 0], tr["xy"][:, 1], c=np.abs(tr["vertical_acc"]), s=3, cmap="inferno",
                            vmin=0, vmax=15)
            run = next((r for r in rows[row]["runs"] if r["seed"] == seed), None)
            verdict = ("lap" if run["success"] else run["ended_by"]) if run else ""
            ax.set_title(f"{ROW_TITLES.get(row, row)}\n{verdict}", fontsize=9)
        ax.set_xticks([])
        ax.set_yticks([])
    for ax in axes.ravel()[len(names):]:
        ax.axis("off")
    if sc is not None:
        fig.colorbar(sc, ax=axes.ravel().tolist(), label="|vertical acceleration| [m/s²]", shrink=0.6)
    fig.suptitle(f"Trajectories on evaluation world {seed} ({preset})")
    with atomic_path(out / "trajectories.png") as tmp:
        fig.savefig(tmp, dpi=100, bbox_inches="tight")
    plt.close(fig)


@dataclass(frozen=True)
class NavigationRun:
    """One run of the benchmark: which rows on which worlds with which controller settings."""

    rows: tuple[str, ...] = ()  # SMPPI rows (SMPPI_ROWS) and sb3:<name>; empty: DEFAULT_ROWS + every policy
    sb3: tuple[tuple[str, str], ...] = ()  # (name, "path.zip[@PROVIDER]") of the sb3:<name> rows
    seeds: tuple[int, ...] = tuple(EVAL_SEEDS)  # reset seeds of the worlds
    controller_seeds: tuple[int, ...] = ()  # SMPPI sampler seeds tried on every world; empty: the world's seed
    overlap: bool = False  # plan while the simulator steps
    planner: str = "inline"  # "process": the real-time loop (takes both cores: workers = 1)
    map_speeds: tuple[float, ...] = ()  # m/s, per-speed maps read at each sample's speed
    preset: str = "evaluation"  # env preset of the worlds
    samples: int = 2000  # SMPPI sampled trajectories K
    dynamics: str = "ensemble"
    max_steps: int = 1200  # control steps per trial
    workers: int = 2  # trials in parallel (one per core)
    out: str = "outputs/navigation_eval"
    force: bool = False  # re-run trials whose summary.json exists
    quick: bool = False  # recorded in the results (a smoke run's settings)
    ray: str | None = None  # a Ray cluster's address ("auto", "host:port", "local"): the trials run there
    provider_options: dict = field(default_factory=dict)  # merged into every SMPPI row's own (nested dicts key by key)
    cost_options: dict = field(default_factory=dict)  # CostConfig fields of every SMPPI row's controller (AttemptSpec.cost_options)
    sample_budget_ms: float | None = None  # ms, process planner: K fitted to this act() time (AttemptSpec.sample_budget_ms)

    def quick_form(self) -> "NavigationRun":
        """The smoke run (<= 3 min on 2 cores): the tiny evaluation world, one seed, 30 steps, K = 500."""
        return replace(self, preset="tiny-evaluation", seeds=self.seeds[:1], max_steps=30, samples=500, quick=True)

    def with_default_rows(self) -> "NavigationRun":
        if self.rows:
            return self
        return replace(self, rows=tuple(DEFAULT_ROWS) + tuple(f"sb3:{name}" for name, _ in self.sb3))

    def check(self) -> None:
        known = dict(self.sb3)
        for row in self.rows:
            if row.startswith("sb3:") and row[4:] not in known:
                raise ValueError(f"row {row}: no policy given (sb3 {row[4:]}=path.zip)")
            if not row.startswith("sb3:") and row not in SMPPI_ROWS:
                raise ValueError(f"unknown row {row!r}; known: {list(SMPPI_ROWS)} and sb3:<name>")
        sample_budget_config(self.sample_budget_ms, self.planner, self.samples,
                             "NavigationRun.sample_budget_ms (--sample-budget-ms)")  # refused before any trial


def run_navigation(run: NavigationRun) -> dict:
    """Every trial of ``run`` (reusing those already on disk), the tables and Fig. 5; the results."""
    run = run.with_default_rows()
    run.check()
    sb3 = dict(run.sb3)
    out = Path(run.out)
    out.mkdir(parents=True, exist_ok=True)
    tasks = plan_tasks(run, sb3)
    runs: list[dict] = []
    pending = []
    for t in tasks:
        s = reusable(t, run)
        if s is not None:
            runs.append(s)
        else:
            pending.append(t)
    print(f"{len(tasks)} trials, {len(tasks) - len(pending)} reused, {len(pending)} to run on {run.workers} workers",
          file=sys.stderr)
    t0 = time.perf_counter()
    runs += [summary for _, summary in run_trials(pending, run.workers, run.ray)]
    rows = {}
    for row in run.rows:
        mine = sorted((r for r in runs if r["row"] == row), key=lambda r: (r["seed"], r.get("controller_seed", 0)))
        rows[row] = {**aggregate(mine), "runs": mine}
    meta = {"preset": run.preset, "seeds": list(run.seeds), "samples": run.samples, "dynamics": run.dynamics,
            "max_steps": run.max_steps, "controller_seeds": list(run.controller_seeds) or None,
            "overlap": run.overlap, "planner": run.planner, "wall_s_this_call": time.perf_counter() - t0,
            "quick": run.quick, "sb3": sb3, "provider_options": run.provider_options, "cost_options": run.cost_options,
            "sample_budget_ms": run.sample_budget_ms,
            "tuned_options": TUNED_OPTIONS, "date": time.strftime("%Y-%m-%d")}
    atomic_write_json(out / "results.json", {"meta": meta, "rows": rows})
    write_tables(rows, out)
    plot_trajectories(rows, out, run.preset, run.seeds[0])
    return {"meta": meta, "rows": rows}


def parse_run(argv: list[str] | None = None) -> NavigationRun:
    d = NavigationRun()
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--rows", nargs="+", default=[], help=f"rows: {list(SMPPI_ROWS)} and sb3:<name>")
    parser.add_argument("--sb3", nargs="*", default=None,
                        help="NAME=path.zip[@PROVIDER] policies (rows sb3:NAME) on the cost map they were trained on "
                             "(default fast; e.g. @metaverse); default: the shipped ppo_fast; a bare --sb3: none")
    parser.add_argument("--seeds", nargs="+", type=int, default=list(d.seeds), help="reset seeds of the worlds")
    parser.add_argument("--controller-seeds", nargs="+", type=int, default=[],
                        help="SMPPI sampler seeds tried on every world (default: one trial, the world's seed)")
    parser.add_argument("--overlap", action="store_true", help="plan while the simulator steps (AttemptSpec.overlap)")
    parser.add_argument("--planner", choices=("inline", "process"), default=d.planner,
                        help="AttemptSpec.planner (process: the real-time loop; it takes both cores, "
                             "so run it with --workers 1)")
    parser.add_argument("--map-speeds", type=lambda s: tuple(float(v) for v in s.split(",") if v), default=(),
                        help="comma-separated m/s: per-speed maps read at each sample's speed (AttemptSpec.map_speeds)")
    parser.add_argument("--preset", default=d.preset, help="env preset of the worlds (default: the evaluation scene)")
    parser.add_argument("--samples", type=int, default=d.samples, help="SMPPI sampled trajectories K")
    parser.add_argument("--dynamics", choices=("ensemble", "bicycle"), default=d.dynamics)
    parser.add_argument("--max-steps", type=int, default=d.max_steps)
    parser.add_argument("--workers", type=int, default=d.workers, help="trials in parallel (one per core)")
    parser.add_argument("--out", default=None, help=f"output folder (default {d.out}; --quick: outputs/navigation_quick)")
    parser.add_argument("--force", action="store_true", help="re-run trials whose summary.json exists")
    parser.add_argument("--quick", action="store_true",
                        help="smoke run (<= 3 min on 2 cores): tiny evaluation world, one seed, 30 steps, K=500")
    parser.add_argument("--provider-options", type=json.loads, default={}, metavar="JSON",
                        help="keyword arguments of every SMPPI row's map, merged into the row's own, e.g. "
                             "'{\"online\": {\"lr\": 0.01}}'")
    parser.add_argument("--cost-options", type=json.loads, default={}, metavar="JSON",
                        help="CostConfig fields of every SMPPI row's running cost, e.g. '{\"alpha_speed\": 5.0}'")
    parser.add_argument("--ray", default=None, metavar="ADDRESS",
                        help="run the trials on a Ray cluster (auto, host:port, or local); outputs come back here")
    parser.add_argument("--sample-budget-ms", type=float, default=None, metavar="MS",
                        help="with --planner process: fit SMPPI's K (at most --samples) to this act() time, e.g. 80 "
                             "(AttemptSpec.sample_budget_ms; default: --samples on every call)")
    a = parser.parse_args(argv)
    sb3 = [s.split("=", 1) for s in a.sb3] if a.sb3 is not None else (
        [("ppo_fast", str(DEFAULT_SB3))] if DEFAULT_SB3.exists() else [])
    run = NavigationRun(rows=tuple(a.rows), sb3=tuple((n, p) for n, p in sb3), seeds=tuple(a.seeds),
                        controller_seeds=tuple(a.controller_seeds), overlap=a.overlap, planner=a.planner,
                        map_speeds=a.map_speeds, preset=a.preset, samples=a.samples, dynamics=a.dynamics,
                        max_steps=a.max_steps, workers=a.workers, out=a.out or d.out, force=a.force, ray=a.ray,
                        provider_options=a.provider_options, cost_options=a.cost_options,
                        sample_budget_ms=a.sample_budget_ms)
    if a.quick:
        run = replace(run.quick_form(), out=a.out or "outputs/navigation_quick")
    try:
        run.with_default_rows().check()
    except ValueError as e:
        parser.error(str(e))
    return run


def main(argv: list[str] | None = None) -> dict:
    run = parse_run(argv)
    result = run_navigation(run)
    print((Path(run.out) / "table.md").read_text())
    return result


if __name__ == "__main__":
    main()
