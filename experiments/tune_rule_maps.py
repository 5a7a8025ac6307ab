"""The fair-baseline search of the navigation benchmark: the same small grid of constants for each
rule-based map, driven by the same SMPPI controller on tuning worlds disjoint from the
evaluation worlds.

    python -m experiments.tune_rule_maps [--seeds 500 501] [--workers 2] [--out outputs/tune_rule_maps]

Each map gets four candidates: its shipped constants and three that loosen the terms that
saturate (a saturated rule-map cell is an obstacle to SMPPI, so an over-eager term walls off the
course). A candidate is scored by laps, then lower mean vertical acceleration (the paper's
measure of a smoother ride), then mean course progress, over the tuning worlds (reset seeds 500 and 501 of the ``evaluation`` preset; the
benchmark's worlds are 1000-1014). Prints the ranking and writes ``tuning.json``; the winners go
into :data:`experiments.navigation.TUNED_OPTIONS` by hand (docs/RESULTS.md records it).
Trials are reused when their summary exists, so a killed search resumes.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from traversability.atomic import atomic_write_json

from .attempt import AttemptSpec
from .navigation import reusable
from .trials import run_trials

CANDIDATES: dict[str, list[dict]] = {
    "elevation": [{}, {"max_step": 0.5}, {"max_step": 0.5, "max_spread_std": 0.3},
                  {"max_step": 0.8, "max_spread_std": 0.3}],
    "slope": [{}, {"max_roughness": 0.25}, {"max_slope_deg": 45.0, "max_roughness": 0.25},
              {"max_slope_deg": 45.0, "max_roughness": 0.5}],
}


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", nargs="+", type=int, default=[500, 501])
    ap.add_argument("--maps", nargs="+", default=list(CANDIDATES))
    ap.add_argument("--samples", type=int, default=2000)
    ap.add_argument("--preset", default="evaluation")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", default="outputs/tune_rule_maps")
    args = ap.parse_args(argv)
    out = Path(args.out)
    tasks = []
    for provider in args.maps:
        for i, cand in enumerate(CANDIDATES[provider]):
            for seed in args.seeds:
                run_dir = out / f"{provider}_{i}" / str(seed)
                options = {"config": cand} if cand else {}
                spec = AttemptSpec(provider=provider, provider_options=options, seed=seed, samples=args.samples,
                                   preset=args.preset, threads=1, progress_every=0)
                tasks.append({"kind": "smppi", "row": f"{provider}_{i}", "seed": seed, "spec": spec, "dir": str(run_dir),
                              "candidate": cand, "provider": provider})
    results, pending = {}, []
    for t in tasks:  # the navigation benchmark's rule: reused only if run with the same spec
        saved = reusable(t, argparse.Namespace(force=False, preset=args.preset))
        if saved is None:
            pending.append(t)
        else:
            results[t["dir"]] = saved
    print(f"{len(tasks)} trials, {len(results)} reused", file=sys.stderr)
    for task, summary in run_trials(pending, args.workers):
        results[task["dir"]] = summary
    ranking: dict[str, list[dict]] = {}
    for provider in args.maps:
        rows = []
        for i, cand in enumerate(CANDIDATES[provider]):
            runs = [results[t["dir"]] for t in tasks if t["row"] == f"{provider}_{i}"]
            rows.append({"candidate": cand, "laps": int(sum(r["success"] for r in runs)), "trials": len(runs),
                         "progress_mean_m": float(np.mean([r["progress_m"] for r in runs])),
                         "vertical_acc_mean": float(np.mean([r["motion"]["vertical_acc_mean"] for r in runs])),
                         "ended_by": [r["ended_by"] for r in runs]})
        rows.sort(key=lambda r: (-r["laps"], r["vertical_acc_mean"], -r["progress_mean_m"]))
        ranking[provider] = rows
        print(f"\n{provider}: (laps, mean progress, mean vertical acc.) on seeds {args.seeds}")
        for r in rows:
            print(f"  {json.dumps(r['candidate']) or '{}':50s} {r['laps']}/{r['trials']}  {r['progress_mean_m']:6.1f} m  "
                  f"{r['vertical_acc_mean']:.3f} m/s^2  {r['ended_by']}")
    result = {"seeds": args.seeds, "samples": args.samples, "preset": args.preset, "ranking": ranking}
    atomic_write_json(out / "tuning.json", result)
    return result


if __name__ == "__main__":
    main()
