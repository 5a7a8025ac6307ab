"""ms per control step of SMPPI (K = 5000, T = 40) with the kinematic bicycle and with the
ensemble, side by side with pytorch_mppi's SMPPI on the same dynamics, cost, K and T; plus the
closed-loop mean running cost each reaches on the toy course, and the accuracy / time cost of
the ensemble width.  Median of several runs.  Run:

    .venv/bin/python benchmarks/bench_controller.py [--threads 2] [--repeats 15]
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).parent))
from _timing import median_seconds  # noqa: E402

from controllers.costs import CostConfig, RunningCost
from controllers.dynamics.bicycle import KinematicBicycle
from controllers.dynamics.ensemble import EnsembleConfig
from controllers.dynamics.synthetic import synthetic_sequences
from controllers.dynamics.train import TrainConfig, train_ensemble
from controllers.smppi import SMPPIConfig
from controllers.smppi_controller import ControllerConfig, SMPPIController
from controllers.toy_course import ToyCourse, run_closed_loop


def median_ms(fn, repeats: int, warmup: int = 3) -> float:
    return 1000.0 * median_seconds(fn, repeats=repeats, warmup=warmup)


class PytorchMppiController:
    """pytorch_mppi.SMPPI with the settings of our SMPPIConfig, driven by the observation."""

    def __init__(self, sc: SMPPIConfig, ccfg: CostConfig, dynamics: KinematicBicycle, seed: int = 0):
        from pytorch_mppi import SMPPI as PSMPPI
        self.ccfg, self.cost = ccfg, None
        torch.manual_seed(seed)  # pytorch_mppi draws from the global generator (benchmark only)
        self.ctrl = PSMPPI(lambda s, a: dynamics.step(s, a)[0], lambda s, a: self.cost(s), nx=4,
                           noise_sigma=torch.diag(torch.tensor(sc.noise_sigma)), num_samples=sc.num_samples,
                           horizon=sc.horizon, lambda_=sc.lambda_, u_min=torch.tensor(sc.derivative_min),
                           u_max=torch.tensor(sc.derivative_max), action_min=torch.tensor(sc.action_min),
                           action_max=torch.tensor(sc.action_max), w_action_seq_cost=sc.smoothness_weight,
                           delta_t=sc.dt)

    def bind(self, obs: dict) -> None:
        cm = torch.from_numpy(obs["cost_map"]).float() / 255.0
        s = obs["state"]
        self.cost = RunningCost(self.ccfg, cm, torch.from_numpy(obs["path"]), float(s[8]), float(s[9]))

    def act(self, obs: dict) -> np.ndarray:
        self.bind(obs)
        a = self.ctrl.command(torch.tensor([0.0, 0.0, 0.0, float(obs["state"][0])]))
        return a.detach().numpy().astype(np.float32)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--repeats", type=int, default=15)
    ap.add_argument("--steps", type=int, default=60, help="closed-loop steps")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    print(f"torch {torch.__version__}, threads {torch.get_num_threads()}")
    course = ToyCourse.straight_with_blob()
    ccfg = CostConfig(map_resolution=course.map_resolution)
    sc = SMPPIConfig()  # paper preset: K = 5000, T = 40
    obs = course.observe(np.zeros(3), 8.0, 0.0, np.zeros(2))
    bike = KinematicBicycle()

    ours = SMPPIController(ControllerConfig(smppi=sc, cost=ccfg), bike, generator=torch.Generator().manual_seed(0))
    theirs = PytorchMppiController(sc, ccfg, bike)
    theirs.bind(obs)
    rows = {}
    rows["ours act() kinematic"] = median_ms(lambda: ours.act(obs), args.repeats)
    rows["pytorch_mppi SMPPI act() kinematic"] = median_ms(lambda: theirs.act(obs), args.repeats)
    s0 = torch.tensor([0.0, 0.0, 0.0, 8.0])
    rows["ours optimiser only"] = median_ms(lambda: ours.optimizer.command(s0, ours.last_cost.total), args.repeats)
    rows["pytorch_mppi command only"] = median_ms(lambda: theirs.ctrl.command(s0), args.repeats)

    seqs = synthetic_sequences(60, 120, np.random.default_rng(0))
    width_rows = []
    for width in (64, 128):
        t0 = time.perf_counter()
        model, rep = train_ensemble(seqs, TrainConfig(ensemble=EnsembleConfig(hidden=width), epochs=60,
                                                      progress=False), torch.Generator().manual_seed(0))
        train_s = time.perf_counter() - t0
        ctl = SMPPIController(ControllerConfig(smppi=sc, cost=ccfg), model, generator=torch.Generator().manual_seed(0))
        with torch.no_grad():
            ms = median_ms(lambda: ctl.act(obs), max(5, args.repeats // 2))
        width_rows.append((width, ms, rep, train_s))
        rows[f"ours act() ensemble 5x(4 layers, width {width})"] = ms

    print("\n| configuration (K=5000, T=40) | ms per call (median) |\n|---|---|")
    for k, v in rows.items():
        print(f"| {k} | {v:.1f} |")
    ratio = rows["ours act() kinematic"] / rows["pytorch_mppi SMPPI act() kinematic"]
    print(f"\ntime ratio ours / pytorch_mppi (act, kinematic): {ratio:.2f}")
    print(f"time ratio ours / pytorch_mppi (optimiser only): "
          f"{rows['ours optimiser only'] / rows['pytorch_mppi command only']:.2f}")

    print("\n| width | act() ms | held-out NLL | 1-step pos err m | 40-step final pos err m "
          "| 40-step mean pos err m | bicycle 40-step final m | train s |\n|---|---|---|---|---|---|---|---|")
    for w, ms, r, ts in width_rows:
        print(f"| {w} | {ms:.1f} | {r.val_nll:.3f} | {r.one_step_pos_err_ensemble:.4f} | "
              f"{r.open_loop_final_pos_err_ensemble:.3f} | {r.open_loop_mean_pos_err_ensemble:.3f} | "
              f"{r.open_loop_final_pos_err_bicycle:.2f} | {ts:.1f} |")

    print(f"\nclosed loop, straight course with a mean-cost-0.9 blob, {args.steps} steps, kinematic plant:")
    print("| controller | mean q per step | mean abs(delta a) | max blob cost driven over | final speed m/s |"
          "\n|---|---|---|---|---|")
    for name, ctl in (("ours SMPPI", SMPPIController(ControllerConfig(smppi=sc, cost=ccfg), bike,
                                                   generator=torch.Generator().manual_seed(1))),
                      ("pytorch_mppi SMPPI", PytorchMppiController(sc, ccfg, bike, seed=1))):
        r = run_closed_loop(ctl, course, args.steps)
        print(f"| {name} | {r.stage_costs.mean():.3f} | {np.abs(np.diff(r.actions, axis=0)).mean():.4f} | "
              f"{r.max_blob_cost:.2f} | {r.speeds[-1]:.2f} |")


if __name__ == "__main__":
    main()
