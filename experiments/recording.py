"""What an attempt records per step, for its summary, plots and video.

Per step: the true position ``xy`` [m, world frame], the step's max |vertical acceleration|
[m/s^2] and max |roll|, |pitch| rate [rad/s] (non-finite values, before the IMU has a window, are
recorded as 0), the steps at which the learned map swapped in adapted weights (with, per swap, the
delay [s] from the newest label those weights used to their publication and the window M [s] they
read), and, with video,
every second step's frame (the top-down view beside the controller's view).
"""
from __future__ import annotations

import sys
from typing import Any, Mapping

import gymnasium as gym
import numpy as np
import torch


class AttemptRecorder:
    def __init__(self, env: gym.Env, planner: Any, video: bool = False, progress_every: int = 50) -> None:
        self.env, self.planner = env, planner
        self.video, self.progress_every = bool(video), int(progress_every)
        self.trail: list[np.ndarray] = []
        self.accel: list[float] = []
        self.rates: list[list[float]] = []
        self.updates: list[int] = []  # step indices at which adapted weights were swapped in
        # per swap: s from the newest label the weights used to their publication, and the window M [s]
        self.update_delays: list[float] = []
        self.update_windows: list[float] = []
        self.frames: list[np.ndarray] = []
        self._version = 0

    @property
    def steps(self) -> int:
        return len(self.trail)

    def add(self, obs: Mapping[str, Any], info: Mapping[str, Any]) -> None:
        """One step's ``info`` (and its observation, for the progress line)."""
        step = info["motion_step"]
        self.trail.append(info["true_pose"][:2])
        acc = step["vertical_acc_max"]
        self.accel.append(acc if np.isfinite(acc) else 0.0)
        rr, pr = step["roll_rate_max"], step["pitch_rate_max"]
        self.rates.append([rr, pr] if np.isfinite(rr) and np.isfinite(pr) else [0.0, 0.0])
        adaptation = (info.get("cost_map_info") or {}).get("adaptation")
        if adaptation and adaptation["weights_version_in_use"] != self._version:
            self._version = adaptation["weights_version_in_use"]
            self.updates.append(self.steps - 1)
            self.update_delays.append(_finite_or_nan(adaptation.get("delay_s_in_use")))
            self.update_windows.append(_finite_or_nan(adaptation.get("window_s")))
        if self.video and self.steps % 2 == 0:
            self.frames.append(video_frame(self.env, self.planner.controller))
        if self.progress_every and self.steps % self.progress_every == 0:
            recent = self.planner.recent_act_ms()
            print(f"step {self.steps:4d}  progress {info['progress']:6.1f} / {info['course_length']:.0f} m  "
                  f"speed {obs['state'][0]:4.1f} m/s  act {np.median(recent) if recent else float('nan'):.0f} ms",
                  file=sys.stderr)

    def arrays(self) -> dict[str, np.ndarray]:
        return {"xy": np.asarray(self.trail, np.float32).reshape(-1, 2),
                "vertical_acc": np.asarray(self.accel, np.float32),
                "updates": np.asarray(self.updates, int),
                "update_delay_s": np.asarray(self.update_delays, np.float64),
                "update_window_s": np.asarray(self.update_windows, np.float64),
                "rates": np.asarray(self.rates, np.float32).reshape(-1, 2)}


def _finite_or_nan(value: Any) -> float:
    """``value`` as a float where it is a finite number, else NaN (a counter not measured yet)."""
    return float(value) if isinstance(value, (int, float)) and np.isfinite(value) else float("nan")


def chosen_plan(controller: Any) -> np.ndarray | None:
    """(T, 2) vehicle-frame positions [m] of the highest-weight rollout of the last ``act()``
    (None for a controller in another process)."""
    if controller is None:
        return None
    opt = controller.optimizer
    w, states = getattr(opt, "last_weights", None), getattr(opt, "last_states", None)
    if w is None or states is None:
        return None
    return states[:, int(torch.argmax(w)), :2].detach().cpu().numpy()


def video_frame(env: gym.Env, controller: Any) -> np.ndarray:
    """The top-down view beside what the controller sees (mean | std and lethal cells, its plan)."""
    from offroad_env.render import cost_map_panels

    top = env.render()
    p = top.shape[0] // 2
    panels = cost_map_panels(env.unwrapped.last_cost_map, env.unwrapped.config.cost_map, chosen_plan(controller),
                             pixels=p)
    column = np.concatenate([panels[:, :p], panels[:, p + 4:]], axis=0)  # mean above, std / lethal below
    return np.concatenate([top, column], axis=1)
