"""ms per control step of SMPPI (K = 5000, T = 40) with the kinematic bicycle and with the
ensemble, side by side with pytorch_mppi's SMPPI on the same dynamics, cost, K and T; plus the
closed-loop mean running cost each reaches on the toy course, and the time of act() with each
trained ensemble given (default: the shipped weights) beside its held-out accuracy (read from the
weights' JSON, written by ``python -m controllers.dynamics.train``).  Median of several runs.

    .venv/bin/python benchmarks/bench_controller.py [--threads 1] [--repeats 15] [--weights A.pt B.pt]
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import torch

from _timing import median_seconds

from controllers.costs import CostConfig, RunningCost
from controllers.dynamics.bicycle import KinematicBicycle
from controllers.dynamics.checkpoint import load_ensemble
from controllers.smppi import SMPPIConfig
from controllers.smppi_controller import ControllerConfig, SMPPIController
from controllers.toy_course import ToyCourse, run_closed_loop


SHIPPED = Path(__file__).resolve().parents[1] / "controllers" / "dynamics" / "weights" / "ensemble.pt"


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
    ap.add_argument("--threads", type=int, default=1, help="torch threads (the example drives with 1)")
    ap.add_argument("--repeats", type=int, default=15)
    ap.add_argument("--steps", type=int, default=60, help="closed-loop steps")
    ap.add_argument("--weights", type=Path, nargs="*", default=[SHIPPED], help="trained ensembles to time")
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
    plain = SMPPIController(ControllerConfig(smppi=sc, cost=ccfg, ancillary_speeds=()), bike,
                            generator=torch.Generator().manual_seed(0))
    rows["ours act() kinematic, no ancillary candidates (plain SMPPI, like pytorch_mppi)"] = \
        median_ms(lambda: plain.act(obs), args.repeats)
    s0 = torch.tensor([0.0, 0.0, 0.0, 8.0])
    rows["ours optimiser only"] = median_ms(lambda: ours.optimizer.command(s0, ours.last_cost.total), args.repeats)
    rows["pytorch_mppi command only"] = median_ms(lambda: theirs.ctrl.command(s0), args.repeats)

    width_rows = []
    for path in args.weights:
        model = load_ensemble(path)
        meta = json.loads(path.with_suffix(".json").read_text())
        ctl = SMPPIController(ControllerConfig(smppi=sc, cost=ccfg), model, generator=torch.Generator().manual_seed(0))
        ms = median_ms(lambda: ctl.act(obs), max(5, args.repeats // 2))
        cfg = model.config
        name = f"ours act() ensemble {cfg.n_members}x({cfg.n_layers} layers, width {cfg.hidden}, {cfg.activation})"
        rows[name] = ms
        width_rows.append((path.name, cfg, ms, meta.get("training", {})))

    print("\n| configuration (K=5000, T=40) | ms per call (median) |\n|---|---|")
    for k, v in rows.items():
        print(f"| {k} | {v:.1f} |")
    ratio = rows["ours act() kinematic"] / rows["pytorch_mppi SMPPI act() kinematic"]
    print(f"\ntime ratio ours / pytorch_mppi (act, kinematic): {ratio:.2f}")
    print(f"time ratio ours / pytorch_mppi (act, kinematic, no candidates): "
          f"{rows['ours act() kinematic, no ancillary candidates (plain SMPPI, like pytorch_mppi)'] / rows['pytorch_mppi SMPPI act() kinematic']:.2f}")
    print(f"time ratio ours / pytorch_mppi (optimiser only): "
          f"{rows['ours optimiser only'] / rows['pytorch_mppi command only']:.2f}")

    print("\n| weights | width | activation | act() ms | held-out val NLL | 1-step pos err m (ens / bicycle) "
          "| 40-step pos err m (ens / bicycle) | rough 40-step m | train s |\n|---|---|---|---|---|---|---|---|---|")
    for name, cfg, ms, tr in width_rows:
        rep, tab = tr.get("report", {}), tr.get("heldout_table", {})
        al, ro = tab.get("all", {}), tab.get("rough", {})
        print(f"| {name} | {cfg.hidden} | {cfg.activation} | {ms:.1f} | {rep.get('val_nll', float('nan')):.3f} | "
              f"{al.get('pos_e_1', float('nan')):.4f} / {al.get('pos_b_1', float('nan')):.4f} | "
              f"{al.get('pos_e_40', float('nan')):.3f} / {al.get('pos_b_40', float('nan')):.3f} | "
              f"{ro.get('pos_e_40', float('nan')):.3f} | {rep.get('train_seconds', float('nan')):.0f} |")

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
