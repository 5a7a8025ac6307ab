"""OffRoadEnv: a pybullet vehicle on rough terrain, observed through a traversability cost map.

Action ``Box(-1, 1, (2,), float32)``: ``[steer, longitudinal]``; steering angle
``δ = a0 · max_steer``, target speed ``v* = (a1 + 1) / 2 · max_speed`` tracked by the vehicle's
speed controller (docs/INTERFACES.md). Out-of-range actions are clipped; non-finite raise.

Observation ``Dict``: ``cost_map`` (C=3, H, W) [mean, std, known] in the vehicle frame,
``state`` (10,) and ``path`` (P, 2), laid out in docs/INTERFACES.md; with ``map_speeds`` set,
``cost_map_speeds`` (S, H, W): the mean cost of driving each cell at each of those speeds.

Reward per step: ``w_p · progress [m] - w_c · cost - w_l · (offset / half_width)² - penalties +
lap bonus`` (weights in :class:`~offroad_env.config.RewardConfig`), where ``cost`` is
the traversability cost the vehicle experiences: the paper's eq. 1 (Morlet wavelet power of the
IMU's gravity-removed z specific force) averaged over the step, or, with ``reward_cost="rms"``,
the mean square of the gravity-removed z specific force over the step divided by 10 (m²/s⁴).
Every component is in ``info["reward_terms"]``. With ``stall_seconds > 0`` an episode whose
course progress over the last ``stall_seconds`` is below ``stall_progress`` m ends (terminated,
``info["stalled"]``) with ``stall_penalty``.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from traversability.labels import OnlineCost

from .config import EnvConfig, env_preset
from .costmaps import CostMapContract, encode, make_provider, provider_per_speed
from .costmaps.base import encode_speed_means
from .metrics import MotionStats
from .sim.config import CourseConfig, TerrainConfig, VehicleConfig, with_overrides
from .sim.estimator import PlanarEkf
from .sim.vehicle import VehicleCommand
from .sim.world import World

# what can end an episode, in the order info["ended_by"] names the first that holds ("time" if none:
# truncated at EnvConfig.max_episode_steps)
ENDINGS = ("lap_complete", "off_course", "rollover", "collision", "stalled")
STATE_FIELDS = ("speed", "yaw_rate", "roll", "pitch", "lateral_offset", "heading_error",
                "prev_steer", "prev_longitudinal", "half_width", "target_speed")
RESET_OPTIONS = ("classes", "scene", "vehicle", "course", "new_world", "start_arc")


class OffRoadEnv(gym.Env):
    metadata = {"render_modes": ["rgb_array", "human"], "render_fps": 10}

    def __init__(self, config: EnvConfig | None = None, preset: str = "default",
                 render_mode: str | None = None, **overrides: Any) -> None:
        config = config if config is not None else env_preset(preset)
        self.config: EnvConfig = config.with_overrides(**overrides) if overrides else config
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be one of {self.metadata['render_modes']}, got {render_mode!r}")
        self.render_mode = render_mode
        cfg, spec = self.config, self.config.cost_map
        self.metadata = {**self.metadata, "render_fps": int(cfg.control_rate)}
        options = dict(cfg.provider_options)
        if cfg.map_speeds and provider_per_speed(cfg.provider):
            options.setdefault("speeds", cfg.map_speeds)
        self.provider = make_provider(cfg.provider, spec, **options)
        map_dtype = np.uint8 if cfg.observation_dtype == "uint8" else np.float32
        high = 255 if map_dtype == np.uint8 else 1.0
        reach = cfg.path_points * cfg.path_spacing + 50.0
        obs_spaces = {
            "cost_map": spaces.Box(0, high, (3, spec.size, spec.size), map_dtype),
            "state": spaces.Box(-1e3, 1e3, (len(STATE_FIELDS),), np.float32),
            "path": spaces.Box(-reach, reach, (cfg.path_points, 2), np.float32),
        }
        if cfg.map_speeds:
            obs_spaces["cost_map_speeds"] = spaces.Box(0, high, (len(cfg.map_speeds), spec.size, spec.size), map_dtype)
        self.observation_space = spaces.Dict(obs_spaces)
        self.action_space = spaces.Box(-1.0, 1.0, (2,), np.float32)
        self._sim_cfg = cfg.sim
        self._worlds: list[World] = []
        self.world: World | None = None
        self._renderer: Any = None

    @property
    def sim_config(self):
        """The simulator config in force: ``config.sim`` with the task options of the latest
        ``reset(options=...)`` applied (they persist until changed)."""
        return self._sim_cfg

    # ----------------------------------------------------------------------------- worlds
    def _build_world(self) -> World:
        return World(self._sim_cfg, seed=int(self.np_random.integers(2**31 - 1)))

    def _select_world(self, rebuild: bool) -> World:
        mode = self.config.world_mode
        if rebuild or mode == "new":
            self._close_worlds()
        if not self._worlds:
            count = self.config.pool_size if mode == "pool" else 1
            self._worlds = [self._build_world() for _ in range(count)]
        if mode == "pool":
            return self._worlds[int(self.np_random.integers(len(self._worlds)))]
        return self._worlds[0]

    def _apply_options(self, options: dict[str, Any]) -> bool:
        """Task API: terrain class mix, scene, vehicle and course; True if a new world is needed."""
        unknown = sorted(set(options) - set(RESET_OPTIONS))
        if unknown:
            raise ValueError(f"reset options: unknown key(s) {unknown}; known: {list(RESET_OPTIONS)}")
        sim, rebuild = self._sim_cfg, bool(options.get("new_world", False))
        terrain: TerrainConfig = sim.terrain
        if "classes" in options:
            classes = options["classes"]
            classes = (classes,) if isinstance(classes, str) else tuple(classes)
            terrain = replace(terrain, classes=classes)
        if "scene" in options:
            terrain = replace(terrain, scene=options["scene"])
        vehicle: VehicleConfig = with_overrides(sim.vehicle, dict(options.get("vehicle", {})))
        course: CourseConfig = with_overrides(sim.course, dict(options.get("course", {})))
        new = replace(sim, terrain=terrain, vehicle=vehicle, course=course)
        if new != sim:
            self._sim_cfg, rebuild = new, True
        return rebuild

    @property
    def cost_map_contract(self) -> CostMapContract:
        """How to read the observation's cost map: the provider's contract, with the speeds of the
        observation's ``cost_map_speeds`` layers (``EnvConfig.map_speeds``; a provider whose cost
        does not depend on speed repeats its mean there)."""
        return replace(self.provider.contract, speeds=tuple(self.config.map_speeds))

    # ------------------------------------------------------------------------- gym API
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        rebuild = self._apply_options(dict(options or {}))
        if seed is not None:
            # a seeded reset is a function of its seed alone, so it builds its world(s) afresh
            # (a reused pybullet world keeps contact caches that make the settle differ slightly);
            # seed once, then reset without a seed to reuse the world cheaply
            rebuild = True
        self.world = world = self._select_world(rebuild)
        start = float((options or {}).get("start_arc", 0.0))
        world.place_vehicle(start)
        self._sensor_rng = np.random.default_rng(int(self.np_random.integers(2**31 - 1)))
        self.provider.bind_world(world)  # the privileged maps' terrain; the learned map's wheel layout
        self.provider.reset(np.random.default_rng(int(self.np_random.integers(2**31 - 1))))
        s = world.vehicle_state()
        self.ekf = PlanarEkf(gnss_noise=self._sim_cfg.gnss.position_noise,
                             speed_noise=self._sim_cfg.odometry.speed_noise,
                             lever_arm=self._sim_cfg.vehicle.wheelbase / 2)
        self.ekf.reset(np.array([*world.read_gnss(self._sensor_rng), s.yaw, 0.0, 0.0]))
        self.motion = MotionStats(dt=1.0 / self._sim_cfg.imu.rate)
        self._online_cost = OnlineCost(self._sim_cfg.imu.rate, buffer_s=12.0)
        q = world.course.query(s.position[0], s.position[1], s.yaw)
        self._course_index, self._progress, self._steps = q.index, 0.0, 0
        self._progress_log: list[float] = [0.0]  # course progress [m] after each step, for the stall test
        self._prev_action = np.zeros(2, dtype=np.float32)
        self._trail: list[np.ndarray] = [s.position[:2].copy()]
        self._returns = 0.0
        obs = self._observe()
        info = {"progress": 0.0, "course_length": world.course.length, "world_seed": world.seed}
        return obs, info

    def step(self, action: Any):
        phases = self.step_phases(action)
        pending = next(phases)
        try:
            phases.send(self.provider.finish_update(pending))
        except StopIteration as done:
            return done.value
        raise RuntimeError("OffRoadEnv.step_phases yielded twice")  # pragma: no cover

    def step_phases(self, action: Any):
        """:meth:`step` as a generator, for a vector env that batches the envs' map networks
        (:class:`offroad_env.vector.OffRoadVectorEnv`): it simulates the control period and
        yields the cost map's :class:`~offroad_env.costmaps.PendingMap` (``provider.begin_update``
        of the new sweep); sent the finished :class:`~offroad_env.costmaps.CostMap` it returns
        (``StopIteration.value``) what :meth:`step` returns."""
        if self.world is None:
            raise RuntimeError("OffRoadEnv.step called before reset()")
        a = np.asarray(action, dtype=np.float32).reshape(-1)
        if a.shape != (2,):
            raise ValueError(f"action must have shape (2,), got {np.shape(action)}")
        if not np.all(np.isfinite(a)):
            raise ValueError(f"action must be finite, got {a.tolist()}")
        a = np.clip(a, -1.0, 1.0)
        world, cfg, veh = self.world, self.config, self._sim_cfg.vehicle
        command = VehicleCommand(steer=float(a[0]) * veh.max_steer, target_speed=(float(a[1]) + 1) / 2 * veh.max_speed)
        rec = world.advance(command, 1.0 / cfg.control_rate, self._sensor_rng)
        self.provider.observe_motion(rec.imu)  # a learned map self-labels the IMU (metaverse provider)
        self._steps += 1
        self._prev_action = a
        self._estimate(rec)
        for t, vz, az, wx, wy in rec.motion:
            self.motion.add(vz, az, wx, wy)
        s = world.vehicle_state()
        self._trail.append(s.position[:2].copy())
        q = world.course.query(s.position[0], s.position[1], s.yaw)
        progress = world.course.progress_delta(self._course_index, q.index)
        self._course_index = q.index
        self._progress += progress
        cost = self._experienced_cost(rec.imu)
        off_course = abs(q.lateral_offset) > world.course.half_width + cfg.off_course_margin
        rolled = abs(s.rpy[0]) > cfg.rollover_angle or abs(s.rpy[1]) > cfg.rollover_angle
        lap = self._progress >= world.course.length - 1.0
        self._progress_log.append(self._progress)
        window = int(round(cfg.stall_seconds * cfg.control_rate))
        stalled = bool(window > 0 and len(self._progress_log) > window and not lap
                       and self._progress_log[-1] - self._progress_log[-1 - window] < cfg.stall_progress)
        if window > 0 and len(self._progress_log) > window + 1:
            del self._progress_log[0]
        w = cfg.reward
        terms = {
            "progress": w.progress_weight * progress,
            "cost": -w.cost_weight * cost,
            "lateral": -w.lateral_weight * min((q.lateral_offset / world.course.half_width) ** 2, 4.0),
            "off_course": -w.off_course_penalty * off_course,
            "rollover": -w.rollover_penalty * rolled,
            "collision": -w.collision_penalty * rec.collided,
            "lap_bonus": w.lap_bonus * lap,
            "stall": -w.stall_penalty * stalled,
        }
        terms = {k: float(v) for k, v in terms.items()}
        reward = float(sum(terms.values()))
        self._returns += reward
        terminated = bool(off_course or rolled or rec.collided or lap or stalled)
        truncated = bool(self._steps >= cfg.max_episode_steps and not terminated)
        pending, view = self._begin_observe(s)
        obs = self._finish_observe(view, (yield pending))
        info: dict[str, Any] = {
            "reward_terms": terms, "experienced_cost": cost, "progress": self._progress,
            "course_length": world.course.length, "lateral_offset": q.lateral_offset,
            "terrain_class": world.terrain_class_at(s.position[0], s.position[1]),
            "motion_step": self.motion.step_summary(), "motion_episode": self.motion.episode_summary(),
            "off_course": off_course, "rollover": rolled, "collision": rec.collided, "lap_complete": lap,
            "stalled": stalled,
            "true_pose": np.array([s.position[0], s.position[1], s.yaw]), "estimated_pose": self.ekf.state[:3],
        }
        map_info = self.provider.info()
        if map_info is not None:  # the learned map: online MSE and adaptation counters
            info["cost_map_info"] = map_info
        if terminated or truncated:
            info["success"] = bool(lap)
            # the first of the endings that holds (a lap ends it before anything else), else "time"
            info["ended_by"] = next((k for k in ENDINGS if info[k]), "time")
        if self.render_mode == "human":
            self.render()
        return obs, reward, terminated, truncated, info

    # ---------------------------------------------------------------------- internals
    def _estimate(self, rec: Any) -> None:
        # the attitude of each IMU sample as an AHRS would give it (ground truth here)
        self.ekf.propagate_imu(rec.imu, rec.poses, 1.0 / self._sim_cfg.imu.rate)
        rng = self._sensor_rng
        self.ekf.correct(rec.wheel_speed, self.world.read_gnss(rng), self.world.read_gnss_velocity(rng),
                         velocity_noise=self._sim_cfg.gnss.velocity_noise)

    def _experienced_cost(self, imu: np.ndarray) -> float:
        if len(imu) == 0:
            return 0.0
        if self.config.reward_cost == "rms":
            return float(np.mean((imu[:, 3] - 9.81) ** 2) / 10.0)
        self._online_cost.push(imu)
        _, c = self._online_cost.recent(len(imu) / self._sim_cfg.imu.rate)
        return float(np.mean(c)) if len(c) else 0.0

    def _observe(self, s: Any = None) -> dict[str, np.ndarray]:
        """The observation; ``s`` is the current ground-truth vehicle state if already read."""
        pending, view = self._begin_observe(s)
        return self._finish_observe(view, self.provider.finish_update(pending))

    def _begin_observe(self, s: Any = None) -> tuple[Any, tuple]:
        """The sweep and the provider's first half (:meth:`CostMapProvider.begin_update`):
        (pending map, what :meth:`_finish_observe` needs)."""
        cfg, world = self.config, self.world
        est = self.ekf.state  # [x, y, yaw, v, r] (a copy)
        s = world.vehicle_state() if s is None else s
        # one sweep every ``sweep_period`` steps (the first at reset); between sweeps the
        # provider gets no points and carries its map with the pose
        sweep = cfg.use_lidar and self._steps % cfg.sweep_period == 0
        cloud = world.scan(self._sensor_rng) if sweep else np.zeros((0, 3), np.float32)
        # Planar pose from the EKF; height, roll and pitch as an AHRS / GNSS altitude would give
        # them (ground truth here), so providers can level the cloud.
        pose = np.array([est[0], est[1], s.position[2], s.rpy[0], s.rpy[1], est[2]])
        return self.provider.begin_update(cloud, pose, float(est[3])), (est, s)

    def _finish_observe(self, view: tuple, cmap: Any) -> dict[str, np.ndarray]:
        cfg, world = self.config, self.world
        est, s = view
        self.last_cost_map = cmap
        mdtype = np.uint8 if cfg.observation_dtype == "uint8" else np.float32
        q = world.course.query(est[0], est[1], est[2])
        state = np.array([est[3], est[4], s.rpy[0], s.rpy[1], q.lateral_offset, q.heading_error,
                          self._prev_action[0], self._prev_action[1], world.course.half_width, cfg.target_speed],
                         dtype=np.float32)
        pts = world.course.waypoints_ahead(q.index, cfg.path_points, cfg.path_spacing) - est[:2]
        c, sn = np.cos(est[2]), np.sin(est[2])
        path = np.stack([c * pts[:, 0] + sn * pts[:, 1], -sn * pts[:, 0] + c * pts[:, 1]], axis=1)
        space = self.observation_space
        obs = {
            "cost_map": encode(cmap, cfg.cost_map, mdtype),
            "state": np.clip(state, space["state"].low, space["state"].high).astype(np.float32),
            "path": np.clip(path, space["path"].low, space["path"].high).astype(np.float32),
        }
        if cfg.map_speeds:
            obs["cost_map_speeds"] = encode_speed_means(cmap, cfg.cost_map, len(cfg.map_speeds), mdtype)
        return obs

    # ------------------------------------------------------------------ render / close
    def render(self) -> np.ndarray | None:
        if self.render_mode is None or self.world is None:
            return None
        from .render import TopDownRenderer

        if self._renderer is None or self._renderer.world is not self.world:
            if self._renderer is not None:
                self._renderer.close()
            self._renderer = TopDownRenderer(self.world, self.config.cost_map)
        frame = self._renderer.draw(self.world.vehicle_state(), np.asarray(self._trail), self.last_cost_map)
        if self.render_mode == "human":
            self._renderer.show(frame)
            return None
        return frame

    def _close_worlds(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
        for w in self._worlds:
            w.close()
        self._worlds, self.world, self._renderer = [], None, None

    def close(self) -> None:
        self._close_worlds()
        self.provider.close()  # stops the metaverse provider's adaptation worker
        super().close()

    def __getstate__(self) -> dict[str, Any]:
        """Pickles as its configuration; the unpickled env is fresh and needs ``reset()``."""
        return {"config": self.config, "render_mode": self.render_mode}

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__init__(config=state["config"], render_mode=state["render_mode"])


__all__ = ["ENDINGS", "OffRoadEnv", "STATE_FIELDS"]
