"""The adaptation benchmark, the analogue of Table IV and Fig. 6 (metaverse.tex Sec. IV-B3).

    python -m experiments.adaptation              # 5 trials with and 5 without adaptation
    python -m experiments.adaptation --quick      # <= 3 min smoke run on the tiny scene

The adaptation scene (``OffRoad-adaptation-v0``): bump fields of one footprint and look whose
hidden severity cycles by region (bump #1 hard, #2 soft and deformable, #3 hard and springy).
SMPPI with the shipped ensemble drives each world (reset seeds 2000-2004) twice, on the
meta-learned map without adaptation (``metaverse_static``) and with online adaptation
(``metaverse``); the trials run through :mod:`experiments.navigation` (resumable, parallel).

Outputs in ``--out``: the trials, ``table.md`` / ``table.csv`` (success and the mean / max motion
statistics per setting, as Table IV reports the means), ``bump_types.md`` and ``adaptation.json``
(per bump type, pooled over the trials: the map's mean predicted cost at the cells the wheels
then drove, against the cost the vehicle measured there, with and without adaptation; and how
often the adapted weights in use had been learned on the bump type under the car,
:func:`weights_type_match`),
``vertical_acc.png`` (Fig. 6b: |vertical acceleration| over time on the first world, both
settings, the first swap of adapted weights marked) and ``rotation.png`` (Fig. 6a: both paths
coloured by the rotational impact sqrt(roll rate^2 + pitch rate^2)).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from traversability.atomic import atomic_path, atomic_write_json, atomic_write_text

from .navigation import NavigationRun, run_navigation, world_background

SETTINGS = {"metaverse_static": "without adaptation", "metaverse": "with online adaptation"}
BUMP_TYPES = ("bump #1 (hard)", "bump #2 (soft)", "bump #3 (springy)")  # region index % 3, ADAPTATION_BUMP_PARAMS


def bump_table(out: Path, rows: dict, footer: str = "") -> dict:
    """Per setting and bump type: mean predicted vs measured cost and the MSE of the scored labels;
    ``bump_types.md`` gets the table, then ``footer``."""
    table: dict[str, dict] = {}
    for row in SETTINGS:
        pred, meas, kind = [], [], []
        for run in rows[row]["runs"]:
            tr = np.load(out / row / str(run["seed"]) / "trail.npz")
            if "scored" not in tr or len(tr["scored"]) == 0:
                continue
            pred.append(tr["scored"][:, 2])
            meas.append(tr["scored"][:, 3])
            kind.append(tr["scored_region"] % 3)
        table[row] = {}
        if not pred:
            continue
        p, m, k = np.concatenate(pred), np.concatenate(meas), np.concatenate(kind)
        for b, name in enumerate(BUMP_TYPES):
            sel = k == b
            if sel.any():
                table[row][name] = {"labels": int(sel.sum()), "predicted_mean": float(p[sel].mean()),
                                    "measured_mean": float(m[sel].mean()),
                                    "mse": float(np.mean((p[sel] - m[sel]) ** 2))}
    lines = ["| bump type | measured cost (mean) | predicted, without adaptation | MSE without | "
             "predicted, with adaptation | MSE with | labels (without / with) |", "|---|---|---|---|---|---|---|"]
    for name in BUMP_TYPES:
        a, b = table["metaverse_static"].get(name), table["metaverse"].get(name)
        if a is None or b is None:
            continue
        meas = (a["measured_mean"] * a["labels"] + b["measured_mean"] * b["labels"]) / (a["labels"] + b["labels"])
        lines.append(f"| {name} | {meas:.2f} | {a['predicted_mean']:.2f} | {a['mse']:.1f} | {b['predicted_mean']:.2f} | "
                     f"{b['mse']:.1f} | {a['labels']} / {b['labels']} |")
    atomic_write_text(out / "bump_types.md", "\n".join(lines) + "\n" + footer)
    return table


def weights_type_match(step_type: np.ndarray, updates: np.ndarray, delay_s: np.ndarray, window_s: np.ndarray,
                       control_rate: float = 10.0) -> dict | None:
    """How often the adapted weights in use were learned on the bump type under the car.

    ``step_type`` (T,): the bump type at each step's position; ``updates`` (U,): the steps at which
    adapted weights were swapped in; ``delay_s`` / ``window_s`` (U,): per swap, the time [s] from the
    newest label those weights used to their publication, and the window M [s] of labels they read.
    The weights swapped in at step u read the steps [u - (delay + M) rate, u - delay rate) (u is
    the step they were first used, in thread mode usually one after their publication: within the
    labels' own 0.1 s resolution).
    Over the steps after the first swap: ``all_same`` the share whose weights' window lies wholly
    on the current step's type, ``mean_share`` the mean share of the window's steps on it.
    None without a swap (the static map, or a recording from before the delays were kept)."""
    step_type, updates = np.asarray(step_type), np.asarray(updates, int)
    delay_s, window_s = np.asarray(delay_s, float), np.asarray(window_s, float)
    if len(updates) == 0 or len(delay_s) != len(updates) or len(window_s) != len(updates):
        return None
    all_same = share = n = 0
    for k, u in enumerate(updates):
        if not (np.isfinite(delay_s[k]) and np.isfinite(window_s[k])):
            continue
        hi = u - int(round(delay_s[k] * control_rate))
        lo = max(hi - int(round(window_s[k] * control_rate)), 0)
        window = step_type[lo:max(hi, 0)]
        if len(window) == 0:
            continue
        end = updates[k + 1] if k + 1 < len(updates) else len(step_type)
        for t in range(u, min(end, len(step_type))):
            on_it = window == step_type[t]
            all_same += bool(on_it.all())
            share += float(on_it.mean())
            n += 1
    return {"steps": n, "all_same": all_same / n, "mean_share": share / n} if n else None


def type_match_table(out: Path, rows: dict, row: str = "metaverse") -> dict | None:
    """:func:`weights_type_match` pooled over the adapted row's trials (bump type = region index % 3),
    with the number of trials it read; trials recorded before the trail kept the swaps' delays are
    counted as skipped."""
    steps = all_same = share = 0.0
    runs = rows.get(row, {}).get("runs", [])
    used = 0
    for run in runs:
        with np.load(out / row / str(run["seed"]) / "trail.npz") as tr:
            if "step_region" not in tr or "update_delay_s" not in tr:
                continue
            m = weights_type_match(tr["step_region"] % 3, tr["updates"], tr["update_delay_s"], tr["update_window_s"])
        used += 1
        if m is not None:
            steps += m["steps"]
            all_same += m["all_same"] * m["steps"]
            share += m["mean_share"] * m["steps"]
    if not steps:
        return None
    return {"steps": int(steps), "all_same": all_same / steps, "mean_share": share / steps,
            "trials": used, "trials_skipped": len(runs) - used}


def _save(fig, path: Path) -> None:
    import matplotlib.pyplot as plt

    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=100, bbox_inches="tight")
    plt.close(fig)


def plot_figures(out: Path, seed: int, preset: str, control_rate: float = 10.0) -> None:
    """Fig. 6b (vertical acceleration over time) and Fig. 6a (paths coloured by rotational impact)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    trails = {row: np.load(out / row / str(seed) / "trail.npz") for row in SETTINGS
              if (out / row / str(seed) / "trail.npz").exists()}
    fig, ax = plt.subplots(figsize=(9, 3.5))
    for row, tr in trails.items():
        t = np.arange(len(tr["vertical_acc"])) / control_rate
        ax.plot(t, np.abs(tr["vertical_acc"]), lw=0.8, label=SETTINGS[row])
        if len(tr["updates"]):
            ax.axvline(tr["updates"][0] / control_rate, color="k", ls="--", lw=1,
                       label=f"adaptation begins ({tr['updates'][0] / control_rate:.1f} s)")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("|vertical acceleration| [m/s²]\n(max per 0.1 s step)")
    ax.set_title(f"Vertical acceleration on adaptation world {seed}")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    _save(fig, out / "vertical_acc.png")

    background, half = world_background(preset, seed)
    fig, axes = plt.subplots(1, len(trails), figsize=(5 * len(trails), 5), squeeze=False)
    sc = None
    for ax, (row, tr) in zip(axes[0], trails.items()):
        ax.imshow(background, extent=(-half, half, -half, half))
        impact = np.hypot(tr["rates"][:, 0], tr["rates"][:, 1]) if "rates" in tr else np.zeros(len(tr["xy"]))
        sc = ax.scatter(tr["xy"][:, 0], tr["xy"][:, 1], c=impact, s=3, cmap="inferno", vmin=0, vmax=1.0)
        ax.set_title(SETTINGS[row], fontsize=10)
        ax.set_xticks([])
        ax.set_yticks([])
    if sc is not None:
        fig.colorbar(sc, ax=axes.ravel().tolist(), label="rotational impact sqrt(roll² + pitch² rate) [rad/s]",
                     shrink=0.7)
    _save(fig, out / "rotation.png")


def run_adaptation(out: str | Path, seeds: tuple[int, ...] = (2000, 2001, 2002, 2003, 2004), samples: int = 2000,
                   workers: int = 2, quick: bool = False, force: bool = False, planner: str = "inline",
                   ray: str | None = None, sample_budget_ms: float | None = None) -> dict:
    """Both settings on the adaptation worlds ``seeds`` (``quick``: the tiny scene, the first seed,
    100 steps, K = 500), the per-bump-type table and the Fig. 6 plots; the summary.
    ``sample_budget_ms``: the process planner's K fitted to that act() time (NavigationRun's)."""
    preset, max_steps = ("tiny-adaptation", 100) if quick else ("adaptation", 1500)
    seeds, samples = (tuple(seeds[:1]), 500) if quick else (tuple(seeds), samples)
    result = run_navigation(NavigationRun(rows=tuple(SETTINGS), preset=preset, seeds=seeds, samples=samples,
                                          max_steps=max_steps, workers=workers, out=str(out), force=force,
                                          planner=planner, quick=quick, ray=ray, sample_budget_ms=sample_budget_ms))
    out = Path(out)
    match = type_match_table(out, result["rows"])
    footer = "" if match is None else (
        f"\nAdapted weights in use learned wholly on the bump type under the car: "
        f"{match['all_same']:.2f} of {match['steps']} steps after the first update "
        f"(mean share of their window on it {match['mean_share']:.2f}; {match['trials']} trials, "
        f"{match['trials_skipped']} recorded without the swaps' delays skipped).\n")
    table = bump_table(out, result["rows"], footer)
    plot_figures(out, seeds[0], preset)
    summary = {"meta": {**result["meta"], "benchmark": "adaptation"}, "bump_types": table, "weights_type_match": match,
               "rows": {row: {k: v for k, v in r.items() if k != "runs"} for row, r in result["rows"].items()}}
    atomic_write_json(out / "adaptation.json", summary)
    return summary


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seeds", nargs="+", type=int, default=[2000, 2001, 2002, 2003, 2004])
    parser.add_argument("--samples", type=int, default=2000)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--planner", choices=("inline", "process"), default="inline",
                        help="process: the real-time loop (takes both cores: --workers 1)")
    parser.add_argument("--out", default=None, help="default outputs/adaptation_eval (--quick: outputs/adaptation_quick)")
    parser.add_argument("--quick", action="store_true", help="smoke run: tiny scene, one seed, 100 steps, K=500")
    parser.add_argument("--force", action="store_true")
    a = parser.parse_args(argv)
    out = a.out or ("outputs/adaptation_quick" if a.quick else "outputs/adaptation_eval")
    summary = run_adaptation(out, tuple(a.seeds), a.samples, a.workers, a.quick, a.force, a.planner)
    print((Path(out) / "bump_types.md").read_text())
    return summary


if __name__ == "__main__":
    main()
