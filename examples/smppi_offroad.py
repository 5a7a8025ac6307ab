"""Drive OffRoad-v0 for a lap with SMPPI, print the paper-style row, save a plot and a video.

    python examples/smppi_offroad.py [--dynamics ensemble|bicycle] [--provider metaverse]
                                     [--samples 5000] [--seed 0] [--controller-seed N]
                                     [--planner inline|process] [--out outputs/smppi]

The controller sees only the observation (cost map, estimated state, course path), the same
thing an RL policy gets. The cost map is the env's 64 m square (128 x 128 at 0.5 m) so that the
4 s horizon at 30 km/h stays on the map. Outputs: ``trajectory.png`` (the path coloured by
vertical acceleration, on the top-down terrain, crosses where adapted weights were swapped in),
``lap.mp4`` (the top-down view beside what the controller sees: the map's mean, its std with the
lethal cells in black, and the chosen plan in cyan), ``trail.npz`` and ``summary.json``.

The same attempt from Python, in a few lines::

    from experiments import AttemptSpec, run_attempt
    summary = run_attempt(AttemptSpec(samples=5000, planner="process"), out="outputs/smppi")
"""

from __future__ import annotations

import argparse
import json
import sys

from experiments import AttemptSpec, run_attempt
from offroad_env.metrics import format_header, format_row


def parse_spec(argv: list[str] | None = None) -> tuple[AttemptSpec, str]:
    """The command line as an :class:`AttemptSpec` and the output folder."""
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--env", default="OffRoad-v0")
    p.add_argument("--dynamics", choices=("ensemble", "bicycle"), default="ensemble")
    p.add_argument("--provider", default=None, help="cost-map provider (default: the env's)")
    p.add_argument("--provider-options", type=json.loads, default=None,
                   help='JSON keyword arguments of the provider, e.g. \'{"config": {"max_roughness": 0.25}}\'')
    p.add_argument("--samples", type=int, default=5000, help="SMPPI sampled trajectories K")
    p.add_argument("--seed", type=int, default=0, help="world and episode seed (env.reset)")
    p.add_argument("--controller-seed", type=int, default=None,
                   help="seed of the controller's sampling generator (default: --seed)")
    p.add_argument("--max-steps", type=int, default=1200)
    p.add_argument("--preset", default=None, help="env preset instead of the id's (e.g. tiny)")
    p.add_argument("--out", default="outputs/smppi")
    p.add_argument("--no-video", action="store_true")
    p.add_argument("--threads", type=int, default=1, help="torch threads (pybullet ray casts use the rest)")
    p.add_argument("--overlap", action="store_true",
                   help="plan the next action on the current observation while the simulator steps "
                        "(one control period of latency, as on a vehicle whose planner runs beside its sensing)")
    p.add_argument("--planner", choices=("inline", "process"), default="inline",
                   help="process: SMPPI in its own process (with --overlap implied) and a deadline of one "
                        "control period; a late plan applies the previous plan's next action")
    p.add_argument("--map-speeds", type=lambda s: tuple(float(v) for v in s.split(",") if v), default=(),
                   help="comma-separated speeds [m/s]: the map is also predicted at these and SMPPI's Stable "
                        "term reads each sample at its own speed, e.g. 1,3,5,7,9 (default: one map)")
    p.add_argument("--device", default="cpu", help="torch device of the controller and its dynamics (e.g. cuda)")
    p.add_argument("--sample-budget-ms", type=float, default=None, metavar="MS",
                   help="with --planner process: fit K (at most --samples) to this act() time, e.g. 80, so that a "
                        "slower host still plans every period (default: --samples on every call)")
    p.add_argument("--map-device", default=None,
                   help="torch device of the learned map's network and its online adaptation (e.g. cuda; "
                        "default: the provider's, cpu); the same as --provider-options '{\"device\": ...}'")
    p.add_argument("--lidar-rate", type=float, default=None,
                   help="LiDAR sweeps per second (the 10 Hz control rate divided by a whole number; default: "
                        "the preset's 10 Hz); the map carries itself between sweeps")
    p.add_argument("--stall-seconds", type=float, default=30.0,
                   help="end the attempt as failed ('stalled') after this long with < 1 m of progress")
    a = p.parse_args(argv)
    options = dict(a.provider_options or {})
    if a.map_device is not None:
        options["device"] = a.map_device
    try:
        spec = AttemptSpec(env_id=a.env, preset=a.preset, provider=a.provider, provider_options=options,
                           map_speeds=a.map_speeds, lidar_rate=a.lidar_rate, max_steps=a.max_steps,
                           stall_seconds=a.stall_seconds, seed=a.seed, controller_seed=a.controller_seed,
                           dynamics=a.dynamics, samples=a.samples, planner=a.planner, overlap=a.overlap,
                           threads=a.threads, device=a.device, sample_budget_ms=a.sample_budget_ms,
                           video=not a.no_video)
    except ValueError as e:  # a field the spec refuses, named by its message
        p.error(str(e))
    return spec, a.out


def late_hint(summary: dict, spec: AttemptSpec) -> str | None:
    """A line for a real-time run whose planner missed more than 5 % of its deadlines at a fixed
    K: the share, and the option that fits K to the deadline instead (None otherwise)."""
    st = summary.get("planner_stats") or {}
    if spec.sample_budget_ms is not None or not st.get("requests") or st.get("late_share", 0.0) <= 0.05:
        return None
    return (f"{st['late_share']:.0%} of the plans missed their deadline at K = {spec.samples} on this host "
            f"(a late step applies the previous plan's next action); --sample-budget-ms 80 fits K to the deadline")


def main(argv: list[str] | None = None) -> dict:
    spec, out = parse_spec(argv)
    summary = run_attempt(spec, out=out)
    hint = late_hint(summary, spec)
    if hint:
        print(hint, file=sys.stderr)
    print(format_header())
    print(format_row(summary["motion"], float(summary["success"]), name=f"SMPPI/{spec.dynamics}"))
    print(f"success={summary['success']} progress={summary['progress_m']:.0f}/{summary['course_length_m']:.0f} m "
          f"wall={summary['wall_s']:.0f} s act={summary['act_ms_median']:.0f} ms -> {out}/", file=sys.stderr)
    return summary


if __name__ == "__main__":
    main()
