"""What the plans before a collision predicted, against what the car then did.

    .venv/bin/python benchmarks/collision_plans.py --provider pointwise --seed 1002 [--steps 200] [--last 12]
                                                  [--preset evaluation] [--controller-seed N] [--cost-options JSON]
                                                  [--vehicle-options JSON] [--figure plans.png]

Replays one navigation trial in process (``_replay.replay_trial``: the Table III trial, K = 5000,
the shipped ensemble, ``--overlap --planner inline``) and, for each of the last ``--last`` plans,
relative to the obstacle nearest the car at the end (``obstacle`` below; placed in the plan's
frame by the estimated pose):

* ``feasible``: the share of the K sampled rollouts that never pay alpha1 (off course, on an
  inflated lethal cell, off the map, or over the lateral-acceleration limit when the cost has
  one): 0 means every sample the plan could weigh ends badly;
* ``clearance``: the softmax-weighted mean rollout's smallest distance to the obstacle's edge [m];
* ``model yaw`` / ``car yaw``: the heading change [deg] over the next ``--ahead`` control periods
  that the controller's dynamics model predicts for the actions that were then *applied* (every
  member, ``--copies`` trajectory samples: mean [5 %, 95 %]), and the car's true heading change
  over the same periods; ``model v`` / ``car v`` likewise for the speed at their end [m/s].

A model that turns less than the car in closed loop puts the car where no plan meant it to be.
``--figure`` draws six of the plans over their cost maps (grey: mean cost, red: lethal cells,
cyan: every 50th sample, blue: the weighted mean plan, black: the car's true path, magenta: the
obstacles).
"""
from __future__ import annotations

import argparse
import math
from collections import deque

import gymnasium as gym
import numpy as np
import torch

from _replay import add_replay_arguments, in_vehicle_frame, replay_options, replay_trial, wrap_angle


class TruePath(gym.Wrapper):
    """Records the true and estimated poses (x, y, yaw) at the reset and after each step, and the
    applied actions."""

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        self.true: list[np.ndarray] = []
        self.estimated: list[np.ndarray] = []
        self.actions: list[np.ndarray] = []
        self.obstacles: list = []

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        world = self.env.unwrapped.world
        vs = world.vehicle_state()
        pose = np.array([vs.position[0], vs.position[1], vs.yaw])
        self.true, self.estimated, self.actions = [pose], [pose.copy()], []
        self.obstacles = [f for f in world.plan.features if f.role == "obstacle"]
        return obs, info

    def step(self, action):
        self.actions.append(np.asarray(action, np.float32).copy())
        obs, r, term, trunc, info = self.env.step(action)
        self.true.append(np.asarray(info["true_pose"], float))
        self.estimated.append(np.asarray(info["estimated_pose"], float))
        return obs, r, term, trunc, info


class PlanLog:
    """``on_plan`` hook: keeps the last ``keep`` plans (rollouts, weights, Track hits, map, start)."""

    def __init__(self, keep: int) -> None:
        self.plans: deque[dict] = deque(maxlen=keep)
        self.count = 0

    def __call__(self, controller, obs, action) -> None:
        opt = controller.optimizer
        states = opt.last_states
        cost = controller.last_cost
        hit = (cost(states, propagate_nonfinite=False) >= 0.5 * controller.config.cost.alpha_track).any(0)
        if math.isfinite(controller.config.cost.lateral_accel_limit):
            hit |= cost.lateral_excess(states).any(0).bool()
        self.plans.append(dict(index=self.count, states=states[..., :3].clone(), speeds=states[..., 3].clone(),
                               weights=None if opt.last_weights is None else opt.last_weights.clone(),
                               hit=hit, cost_map=np.array(obs["cost_map"]), path=np.array(obs["path"]),
                               start=controller.last_start, dynamics=opt.dynamics,
                               lethal_std=controller.config.cost.uncertainty_threshold / controller.config.cost.std_scale,
                               resolution=controller.config.cost.map_resolution, dt=controller.config.smppi.dt))
        self.count += 1


@torch.no_grad()
def model_ahead(plan: dict, actions: np.ndarray, copies: int) -> tuple[np.ndarray, np.ndarray]:
    """Heading changes [rad] and end speeds [m/s] of ``copies`` rollouts of the plan's dynamics
    model under ``actions`` (n, 2) from the plan's start."""
    state0, past = plan["start"]
    a = torch.as_tensor(actions, dtype=torch.float32)[:, None, :].repeat(1, copies, 1)
    x = plan["dynamics"].rollout(state0, a, past=past, generator=torch.Generator().manual_seed(0))
    return (x[-1, :, 2] - state0[2]).numpy(), x[-1, :, 3].numpy()


def plan_rows(log: PlanLog, path: TruePath, obstacle, ahead: int, copies: int) -> list[dict]:
    """One row per kept plan: see the module docstring."""
    rows = []
    for p in log.plans:
        j = p["index"]  # planned on the observation after j steps; its answer is applied at step j + 1
        est = path.estimated[j]
        ox, oy = in_vehicle_frame(est, obstacle.x, obstacle.y)
        row = dict(plan=j, speed=float(p["speeds"][0].mean()), feasible=float((~p["hit"]).float().mean()),
                   clearance=math.nan, model_yaw=math.nan, model_lo=math.nan, model_hi=math.nan,
                   car_yaw=math.nan, model_v=math.nan, car_v=math.nan)
        if p["weights"] is not None:
            mean_xy = (p["weights"][None, :, None] * p["states"][..., :2]).sum(1)
            row["clearance"] = float((torch.hypot(mean_xy[:, 0] - ox, mean_xy[:, 1] - oy) - obstacle.dims[0]).min())
        if p["start"] is not None and j + 1 + ahead <= len(path.actions):
            dyaw, v = model_ahead(p, np.stack(path.actions[j + 1:j + 1 + ahead]), copies)
            t0, t1 = path.true[j + 1], path.true[j + 1 + ahead]
            row.update(model_yaw=math.degrees(dyaw.mean()), model_lo=math.degrees(np.percentile(dyaw, 5)),
                       model_hi=math.degrees(np.percentile(dyaw, 95)), car_yaw=math.degrees(wrap_angle(t1[2] - t0[2])),
                       model_v=float(v.mean()), car_v=math.hypot(*(t1[:2] - path.true[j + ahead][:2])) / p["dt"])
        rows.append(row)
    return rows


def draw(log: PlanLog, path: TruePath, file: str) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    plans = list(log.plans)
    chosen = plans[:: max(1, len(plans) // 6)][:6]
    fig, axes = plt.subplots(2, 3, figsize=(15, 10))
    for ax, p in zip(axes.flat, chosen):
        cm = p["cost_map"].astype(np.float32) / (255.0 if p["cost_map"].dtype == np.uint8 else 1.0)
        H, W = cm.shape[1:]
        half_x, half_y = H / 2 * p["resolution"], W / 2 * p["resolution"]
        extent = [half_y, -half_y, -half_x, half_x]  # left (+y) on the left, forward (+x) up
        ax.imshow(cm[0], extent=extent, cmap="Greys", vmin=0, vmax=1)
        lethal = cm[1] >= p["lethal_std"] - 1e-6
        if cm.shape[0] >= 3:
            lethal &= cm[2] > 0.5
        ax.imshow(np.ma.masked_where(~lethal, lethal), extent=extent, cmap="autumn", alpha=0.9)
        st = p["states"]
        for k in range(0, st.shape[1], 50):
            ax.plot(st[:, k, 1], st[:, k, 0], lw=0.3, color="c", alpha=0.4)
        if p["weights"] is not None:
            m = (p["weights"][None, :, None] * st[..., :2]).sum(1)
            ax.plot(m[:, 1], m[:, 0], color="b", lw=2)
        ax.plot(p["path"][:, 1], p["path"][:, 0], "g--")
        est = path.estimated[p["index"]]
        for ob in path.obstacles:
            x, y = in_vehicle_frame(est, ob.x, ob.y)
            if abs(x) < half_x and abs(y) < half_y:
                ax.add_patch(plt.Circle((y, x), ob.dims[0], fill=False, color="m", lw=2))
        fut = np.array([in_vehicle_frame(est, *t[:2]) for t in path.true[p["index"]:p["index"] + 40]])
        ax.plot(fut[:, 1], fut[:, 0], "k", lw=2)
        ax.set_xlim(12, -12)
        ax.set_ylim(-4, 24)
        ax.set_title(f"plan {p['index']}, {p['speeds'][0].mean():.1f} m/s")
    fig.tight_layout()
    fig.savefig(file, dpi=80)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_replay_arguments(ap, provider="pointwise", seed=1002, steps=200)
    ap.add_argument("--last", type=int, default=12, help="plans before the end to report")
    ap.add_argument("--ahead", type=int, default=5, help="control periods of the model-versus-car comparison")
    ap.add_argument("--copies", type=int, default=64, help="trajectory samples of the model per plan")
    ap.add_argument("--figure", default=None, help="PNG of six of the plans")
    a = ap.parse_args()
    log = PlanLog(a.last + a.ahead + 1)
    s, path = replay_trial(a.provider, a.seed, TruePath, on_plan=log, **replay_options(a))
    end = path.true[-1]
    ob = min(path.obstacles, key=lambda o: math.hypot(o.x - end[0], o.y - end[1]))
    print(f"ended by {s['ended_by']} at {s['progress_m']:.1f} m after {s['steps']} steps; nearest obstacle: "
          f"{ob.kind} at ({ob.x:.2f}, {ob.y:.2f}), radius {ob.dims[0]:.2f} m, "
          f"{math.hypot(ob.x - end[0], ob.y - end[1]) - ob.dims[0]:.2f} m from the chassis centre at the end")
    print(f"| plan | start speed [m/s] | feasible | clearance [m] | model yaw, {a.ahead} periods [deg] | car yaw [deg] "
          "| model v [m/s] | car v [m/s] |\n|---|---|---|---|---|---|---|---|")
    f = lambda v, d=1: "-" if not math.isfinite(v) else f"{v:.{d}f}"  # noqa: E731  (the trial ended first)
    for r in plan_rows(log, path, ob, a.ahead, a.copies)[-a.last:]:
        spread = "" if not math.isfinite(r["model_yaw"]) else f" [{f(r['model_lo'])}, {f(r['model_hi'])}]"
        print(f"| {r['plan']} | {f(r['speed'])} | {f(r['feasible'], 3)} | {f(r['clearance'], 2)} "
              f"| {f(r['model_yaw'])}{spread} | {f(r['car_yaw'])} | {f(r['model_v'])} | {f(r['car_v'])} |")
    if a.figure:
        draw(log, path, a.figure)
        print(f"figure: {a.figure}")


if __name__ == "__main__":
    main()
