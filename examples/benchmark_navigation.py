"""Table III analogue: SMPPI laps of OffRoad-v0 over several seeds, per cost-map provider.

    python examples/benchmark_navigation.py --providers privileged elevation --seeds 0 1 2 3
                                            [--controller-seeds 0 1] [--dynamics ensemble]
                                            [--out outputs/navigation]

Trials whose ``summary.json`` exists are reused (``--force`` re-runs them), so a killed run
resumes where it stopped.  Each (provider, seed, controller seed) is one lap attempt of
`examples/smppi_offroad.py` (no video): the seed picks the world and the episode, the controller
seed the sampler's random stream (by default the world's seed, one trial per world); a trial fails
when the vehicle leaves the course, rolls over or hits an obstacle before completing the lap, as
in the paper. Prints one row per provider: success rate and the six motion statistics (mean of
the per-trial means, max of the per-trial maxima), and writes ``results.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
import smppi_offroad  # noqa: E402

from offroad_env.metrics import format_header, format_row  # noqa: E402


def _die_with_parent() -> None:
    """Pool initialiser: on Linux, a worker gets SIGTERM when the benchmark process dies, so a
    killed benchmark leaves no trial running on (and writing into its output folder)."""
    try:
        import ctypes
        import signal

        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--providers", nargs="+", default=["privileged", "elevation", "slope"])
    parser.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2, 3])
    parser.add_argument("--controller-seeds", nargs="+", type=int, default=None,
                        help="sampler seeds tried on every world (default: one trial, the world's seed)")
    parser.add_argument("--dynamics", choices=("ensemble", "bicycle"), default="ensemble")
    parser.add_argument("--samples", type=int, default=5000)
    parser.add_argument("--preset", default=None)
    parser.add_argument("--out", default="outputs/navigation")
    parser.add_argument("--overlap", action="store_true", help="smppi_offroad.py --overlap (plan while the simulator steps)")
    parser.add_argument("--threads", type=int, default=1, help="torch threads per trial")
    parser.add_argument("--workers", type=int, default=1,
                        help="trials run in parallel processes (one torch thread each); 2 on a 2-core machine")
    parser.add_argument("--force", action="store_true",
                        help="re-run trials whose summary.json exists (default: reuse them, so a killed run resumes)")
    args = parser.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    results: dict[str, list[dict]] = {}
    pending: list[tuple[str, list[str]]] = []
    for provider in args.providers:
        trials = [(seed, cs) for seed in args.seeds for cs in (args.controller_seeds or [seed])]
        for seed, cs in trials:
            run_dir = out / (f"{provider}_{args.dynamics}_{seed}" + ("" if cs == seed else f"_c{cs}"))
            cli = ["--provider", provider, "--dynamics", args.dynamics, "--seed", str(seed), "--controller-seed",
                   str(cs), "--samples", str(args.samples), "--no-video", "--out", str(run_dir)]
            if args.preset:
                cli += ["--preset", args.preset]
            cli += ["--threads", str(args.threads)] + (["--overlap"] if args.overlap else [])
            done = run_dir / "summary.json"
            results.setdefault(provider, [])
            if done.exists() and not args.force:
                summary = json.loads(done.read_text())
                if (summary.get("samples", args.samples) == args.samples and summary.get("controller_seed", seed) == cs
                        and summary.get("overlap", False) == args.overlap):
                    print(f"{run_dir}: reusing summary.json", file=sys.stderr)
                    results[provider].append(summary)
                    continue
            pending.append((provider, cli))
    if args.workers > 1 and len(pending) > 1:
        import concurrent.futures as cf
        import multiprocessing as mp

        with cf.ProcessPoolExecutor(args.workers, mp_context=mp.get_context("spawn"),
                                    initializer=_die_with_parent) as pool:
            futures = {pool.submit(smppi_offroad.main, cli): provider for provider, cli in pending}
            for fut in cf.as_completed(futures):
                results[futures[fut]].append(fut.result())
    else:
        for provider, cli in pending:
            results[provider].append(smppi_offroad.main(cli))
    print(format_header())
    rows = {}
    for provider, runs in results.items():
        runs.sort(key=lambda r: (r["seed"], r["controller_seed"]))
        keys = [k for k in runs[0]["motion"] if k != "n_samples"]
        agg = {k: float(np.nanmax([r["motion"][k] for r in runs]) if k.endswith("_max")
                        else np.nanmean([r["motion"][k] for r in runs])) for k in keys}
        success = float(np.mean([r["success"] for r in runs]))
        rows[provider] = {"success_rate": success, "motion": agg, "runs": runs}
        print(format_row(agg, success, name=f"{provider}/{args.dynamics}"))
    tmp = out / "results.json.tmp"
    tmp.write_text(json.dumps(rows, indent=2, default=float))
    os.replace(tmp, out / "results.json")
    return rows


if __name__ == "__main__":
    main()
