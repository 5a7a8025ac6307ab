"""Markdown table of lap attempts from the ``summary.json`` files of ``python -m experiments.navigation``.

    python -m experiments.navigation_table outputs/navigation_mv [more folders ...]

One row per (provider, dynamics, samples, overlap) found (an SB3 policy's attempts, which have no
dynamics or K, one row per (provider, policy)): laps / attempts with a 95 % Wilson
interval, how the failed attempts ended, the laps' wall time against their simulated time
(median ratio: <= 1 is real time), the median act() time, the vertical acceleration (mean of
the per-attempt means, max of the maxima), and for learned maps the mean online MSE and the
adaptation updates applied / rejected per attempt.
"""
from __future__ import annotations

import argparse
import json
import math
from collections import defaultdict
from pathlib import Path

import numpy as np

from offroad_env.metrics import wilson_interval


def wilson(k: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """95 % Wilson score interval of a success rate k / n."""
    return wilson_interval(k, n, z)


def rows(folders: list[Path]) -> list[dict]:
    groups: dict[tuple, list[dict]] = defaultdict(list)
    for folder in folders:
        for f in sorted(folder.glob("**/summary.json")):
            s = json.loads(f.read_text())
            # a policy's attempt records its controller, and neither dynamics nor K
            driver = s.get("dynamics") or s.get("controller", "?")
            groups[(s["provider"], driver, s.get("samples"), s.get("overlap", False))].append(s)
    out = []
    for (provider, dynamics, samples, overlap), runs in groups.items():
        k, n = sum(r["success"] for r in runs), len(runs)
        fails = [f"{r['ended_by']} at {r['progress_m']:.0f} m (world {r['seed']}, sampler {r['controller_seed']})"
                 for r in runs if not r["success"]]
        laps = [r for r in runs if r["success"]]
        ratio = [r["wall_s"] / r["simulated_s"] for r in laps if r.get("simulated_s")]
        maps = [r["map"] for r in runs if r.get("map")]
        acts = [r["act_ms_median"] for r in runs if "act_ms_median" in r]  # none for a policy's attempts
        mses = [m["online_mse"] for m in maps if m.get("online_mse") is not None]  # none before a map scored a label
        out.append({
            "name": f"{provider} / {dynamics}" + (f", K = {samples}" if samples else "") + (", overlap" if overlap else ""),
            "k": k, "n": n, "ci": wilson(k, n), "fails": fails,
            "wall": [r["wall_s"] for r in laps], "ratio": float(np.median(ratio)) if ratio else math.nan,
            "act_ms": float(np.median(acts)) if acts else math.nan,
            "acc_mean": float(np.nanmean([r["motion"]["vertical_acc_mean"] for r in runs])),
            "acc_max": float(np.nanmax([r["motion"]["vertical_acc_max"] for r in runs])),
            "mse": float(np.mean(mses)) if mses else math.nan,
            "updates": (float(np.mean([m.get("updates_applied", 0) for m in maps])),
                        float(np.mean([m.get("updates_rejected", 0) for m in maps]))) if maps else None,
        })
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("folders", type=Path, nargs="+")
    args = ap.parse_args()
    print("| map / dynamics | laps | 95 % interval | laps' wall time | wall / simulated (median) | act() median | "
          "vertical acc. mean / max [m/s²] | online MSE | updates applied / rejected per attempt | how the others ended |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for r in rows(args.folders):
        wall = f"{min(r['wall']):.0f}-{max(r['wall']):.0f} s" if r["wall"] else "-"
        upd = f"{r['updates'][0]:.0f} / {r['updates'][1]:.0f}" if r["updates"] and r["updates"][0] else "-"
        mse = f"{r['mse']:.1f}" if math.isfinite(r["mse"]) else "-"
        act = f"{r['act_ms']:.0f} ms" if math.isfinite(r["act_ms"]) else "-"
        print(f"| {r['name']} | **{r['k']} of {r['n']}** ({r['k'] / r['n']:.2f}) | {r['ci'][0]:.2f}-{r['ci'][1]:.2f} | "
              f"{wall} | {r['ratio']:.2f} | {act} | {r['acc_mean']:.2f} / {r['acc_max']:.1f} | {mse} | "
              f"{upd} | {'; '.join(r['fails']) or '-'} |")


if __name__ == "__main__":
    main()
