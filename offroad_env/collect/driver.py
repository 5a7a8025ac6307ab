"""Data-collection driver: pure pursuit along the course with random detours and speeds.

The paper's dataset (Sec. IV-A) was driven by people over varied terrain at varied speeds; this
driver plays that part in the simulator. It is *not* a navigation controller (``controllers/``):
it knows the course and the obstacle positions from the world (ground truth), so it can keep the
vehicle driving for long unattended runs.

- Path: pure pursuit (Coulter 1992) from the rear axle towards a target point ``L_d`` m of arc
  ahead, ``L_d = lookahead_base + lookahead_gain * v`` (m, v in m/s),
  ``delta = atan(2 L sin(alpha) / l_d)`` (L wheelbase, alpha the bearing of the target from the
  rear axle in the vehicle frame, l_d its distance), clipped to the vehicle's ``max_steer``.
- Detours: the target point is offset from the centreline by ``d(s)``, a smooth random function
  of the distance driven ``s``: knots every 20-40 m with offsets uniform in ``±d_max``
  (``d_max = course half-width - vehicle half-width - edge_margin``, the vehicle's half-width
  ``max(chassis_width / 2, track / 2 + wheel_radius)``), cosine-interpolated, so the wheels
  cross the whole width of the course, not only the centreline. Near an obstacle on the course
  the offset is kept on a side of the obstacle with room to pass. Beyond ``d_max + 0.5`` m (a
  slide) or with a heading error over 0.4 rad (a kick off a bump) the driver heads back to the
  centreline at <= 4 m/s.
- Speed: piecewise constant, a new target uniform in ``speed_range`` every 3-10 s, capped in
  curves by ``v <= sqrt(max_lateral_accel / kappa)`` (kappa the largest course curvature over
  the next ``3 v + 10`` m); the command moves towards it at <= ``speed_slew`` = 1.5 m/s^2.
- Excitation (``excitation = X > 0``, default 0 = off): to put large steering and speed actions
  at speed into the data (a learned dynamics model is only trustworthy where it has seen data),
  an Ornstein-Uhlenbeck perturbation ``p`` of stationary std ``X`` (action units, ``a0 = steer /
  max_steer``) and correlation time ``excitation_tau`` s is added to the pure-pursuit steering,
  ``p_{k+1} = p_k e^{-dt/tau} + X sqrt(1 - e^{-2 dt/tau}) N(0, 1)``, and the speed targets are
  steps uniform in ``excitation_speed_range`` held ``excitation_speed_hold`` s, eased on at
  ``excitation_speed_slew``. Safety: the part of ``p`` that steers towards the nearer edge is
  scaled down to 0 as the offset predicted 1 s ahead nears ``d_max``, ``p`` is scaled by
  ``excitation_obstacle_scale`` while an obstacle is within ``obstacle_approach`` m ahead, and it
  is off while recovering.
- Standing stops (``stops = P > 0``, default 0 = off): a planner commands full throttle or full
  lock from rest, so a dynamics model needs starts from rest in its data. With probability ``P``
  a new speed segment is a stop: the command eases to 0 at the usual slew, the vehicle is held at
  rest (|forward speed| below ``stop_rest_speed``) for ``stop_hold`` s (the stop ends
  ``STOP_DEADLINE`` s after it began in any case, which can cut the hold short), and the next
  segment's target is then commanded at once, without the slew (a step from rest, as a sampled
  plan gives it; not while recovering, and not if the car never came to rest).
- Recovery: none. :meth:`CollectionDriver.check` reports why an episode must end (off course,
  collision, rollover, stuck); the collector then ends the episode and keeps what was driven
  (re-placing the vehicle would put a jump into the pose trajectory the labels are built from).

Every random draw comes from the ``np.random.Generator`` passed to the constructor.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from offroad_env.sim.vehicle import VehicleCommand
from offroad_env.sim.world import StepRecord, VehicleState, World
from traversability.pure_pursuit import pure_pursuit_steer


STOP_DEADLINE = 15.0  # s, a standing stop ends after this even if the vehicle never came to rest


@dataclass(frozen=True)
class DriverConfig:
    """Parameters of :class:`CollectionDriver`."""

    lookahead_base: float = 4.0  # m, pure-pursuit lookahead at standstill
    lookahead_gain: float = 0.6  # s, extra lookahead per m/s of speed
    speed_range: tuple[float, float] = (3.0, 12.0)  # m/s, range of the random target speeds
    speed_hold: tuple[float, float] = (3.0, 10.0)  # s, duration of one constant-speed segment
    max_lateral_accel: float = 2.0  # m/s^2, curve speed cap v <= sqrt(a / kappa) (low-friction grass holds ~3.5)
    speed_slew: float = 1.5  # m/s^2, the commanded speed moves towards its target at most this fast
    detour_spacing: tuple[float, float] = (20.0, 40.0)  # m of distance driven between detour knots
    edge_margin: float = 0.4  # m, kept between the vehicle's side and the course edge by the detours
    obstacle_clearance: float = 0.8  # m, wanted between the vehicle's side and an obstacle
    obstacle_approach: float = 30.0  # m before an obstacle where the offset starts to move over
    recovery_margin: float = 0.5  # m beyond d_max at which the driver heads back to the centreline ...
    recovery_heading: float = 0.4  # rad, or when |heading error| exceeds this (after a kick or a slide) ...
    recovery_speed: float = 4.0  # m/s, ... at no more than this speed
    off_course_margin: float = 2.0  # m beyond the half-width at which the vehicle counts as off course
    max_tilt: float = 0.7  # rad, |roll| or |pitch| beyond this is a rollover
    stuck_speed: float = 0.5  # m/s, slower than this (while asked for more) counts as stuck ...
    stuck_time: float = 4.0  # s, ... for this long
    excitation: float = 0.0  # action units (a0), std of the steering perturbation; 0 = off, in [0, 1]
    excitation_tau: float = 1.0  # s, correlation time of the steering perturbation
    excitation_speed_range: tuple[float, float] = (1.0, 15.0)  # m/s, speed targets while exciting
    excitation_speed_hold: tuple[float, float] = (1.5, 5.0)  # s, one speed step while exciting
    excitation_speed_slew: float = 4.0  # m/s^2, command slew while exciting
    excitation_edge_band: float = 1.5  # m, the outward perturbation fades to 0 over this band inside d_max
    excitation_obstacle_scale: float = 0.3  # perturbation factor while an obstacle is ahead, in [0, 1]
    stops: float = 0.0  # probability in [0, 1] that a new speed segment is a standing stop; 0 = off
    stop_hold: tuple[float, float] = (1.0, 3.0)  # s held at rest per stop
    stop_rest_speed: float = 0.1  # m/s, forward speed below which a stopping vehicle counts as at rest

    def __post_init__(self) -> None:
        for name in ("lookahead_base", "max_lateral_accel", "speed_slew", "obstacle_approach", "max_tilt", "recovery_speed", "recovery_heading",
                     "stuck_speed", "stuck_time", "excitation_tau", "excitation_speed_slew",
                     "excitation_edge_band", "stop_rest_speed"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"DriverConfig.{name} must be a finite number > 0, got {v!r}")
        for name in ("lookahead_gain", "edge_margin", "obstacle_clearance", "off_course_margin",
                     "recovery_margin"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise ValueError(f"DriverConfig.{name} must be a finite number >= 0, got {v!r}")
        for name in ("excitation", "excitation_obstacle_scale", "stops"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and 0 <= v <= 1):
                raise ValueError(f"DriverConfig.{name} must be a finite number in [0, 1], got {v!r}")
        for name in ("speed_range", "speed_hold", "detour_spacing", "excitation_speed_range",
                     "excitation_speed_hold", "stop_hold"):
            lo, hi = getattr(self, name)
            if not (0 < lo <= hi and math.isfinite(hi)):
                raise ValueError(f"DriverConfig.{name} must be (lo, hi) with 0 < lo <= hi, got {(lo, hi)}")


def normalised_action(command: VehicleCommand, max_steer: float, max_speed: float) -> np.ndarray:
    """The command as the normalised action of docs/INTERFACES.md, ``(2,)`` in [-1, 1]:
    ``a0 = steer / max_steer`` (rad / rad), ``a1 = 2 target_speed / max_speed - 1`` (m/s / m/s)."""
    a = np.array([command.steer / max_steer, 2.0 * command.target_speed / max_speed - 1.0])
    return np.clip(a, -1.0, 1.0)


def _obstacles_on_course(world: World) -> np.ndarray:
    """``(K, 3)`` [arc length m, lateral offset m, radius m] of obstacles that reach into the course."""
    course, rows = world.course, []
    for f in world.plan.features:
        if f.role != "obstacle":
            continue
        radius = max(f.dims[0], f.dims[1]) if f.kind == "cap" else f.dims[0]
        offset, idx = course.signed_offset(np.array([f.x, f.y]))
        if abs(float(offset)) - radius < course.half_width:
            rows.append((float(course.arc[int(idx)]), float(offset), float(radius)))
    return np.asarray(rows, dtype=float).reshape(-1, 3)


class CollectionDriver:
    """Drives one :class:`World`'s vehicle; call :meth:`command` once per control period."""

    def __init__(self, world: World, rng: np.random.Generator, cfg: DriverConfig = DriverConfig()):
        self.world, self.rng, self.cfg = world, rng, cfg
        vc, course = world.config.vehicle, world.course
        # m, half the vehicle's width: the (sphere) wheels stick out past the chassis box
        self.half_width = max(vc.chassis_width / 2, vc.track / 2 + vc.wheel_radius)
        self.d_max = max(course.half_width - self.half_width - cfg.edge_margin, 0.0)  # m
        self.obstacles = _obstacles_on_course(world)
        dyaw = np.diff(np.unwrap(np.append(course.tangent_yaw, course.tangent_yaw[0])))
        kappa = np.abs(dyaw) / course.spacing  # 1/m, per centreline sample
        k = max(int(round(2.0 / course.spacing)), 1)  # smooth over ~4 m
        self.curvature = np.convolve(np.concatenate([kappa[-k:], kappa, kappa[:k]]),
                                     np.ones(2 * k + 1) / (2 * k + 1), "valid")
        q = self._query()
        self.index, self.distance = q.index, 0.0  # nearest sample; m driven along the course
        self._knots_s = [0.0]
        self._knots_d = [float(np.clip(q.lateral_offset, -self.d_max, self.d_max))]
        self._extend_knots(200.0)
        self.speed_target, self._speed_until = 0.0, 0.0
        self.stopping, self._at_rest = False, False  # the current speed segment is a standing stop; reached
        self._launch = False  # the next command steps to its target without the slew
        self.time, self._slow_since = 0.0, None
        self.last_steer = 0.0
        self.command_speed = max(self.world.vehicle_state().forward_speed, 0.0)  # m/s, slew-limited
        self._sides: dict[int, float] = {}  # obstacle -> side (+1 left) chosen for passing it
        self._lateral = q.lateral_offset  # m, vehicle's offset at the last command
        self.perturbation = 0.0  # action units (a0), OU steering perturbation state (excitation)
        self.last_perturbation = 0.0  # rad, the (safety-scaled) perturbation added at the last command

    # ------------------------------------------------------------------------- helpers
    def _query(self):
        s = self.world.vehicle_state()
        return self.world.course.query(float(s.position[0]), float(s.position[1]), s.yaw)

    def _extend_knots(self, upto: float) -> None:
        lo, hi = self.cfg.detour_spacing
        while self._knots_s[-1] < upto:
            self._knots_s.append(self._knots_s[-1] + float(self.rng.uniform(lo, hi)))
            self._knots_d.append(float(self.rng.uniform(-self.d_max, self.d_max)))

    def detour_offset(self, distance: float) -> float:
        """Random detour offset d(s) [m] (+ = left) at ``distance`` m driven, obstacles ignored."""
        self._extend_knots(distance + 100.0)
        ks = np.asarray(self._knots_s)
        i = int(np.clip(np.searchsorted(ks, distance, "right") - 1, 0, len(ks) - 2))
        u = (distance - ks[i]) / (ks[i + 1] - ks[i])
        w = 0.5 - 0.5 * math.cos(math.pi * min(max(u, 0.0), 1.0))
        return (1 - w) * self._knots_d[i] + w * self._knots_d[i + 1]

    def target_offset(self, arc: float, distance: float, arc_vehicle: float | None = None) -> float:
        """Wanted lateral offset [m] at course arc length ``arc`` (wrapped), ``distance`` m driven.

        Obstacles on the course bound the detour: from when ``arc`` (the target point) comes
        ``obstacle_approach`` m before one until the vehicle (at ``arc_vehicle``) has passed it, the
        offset is kept on one side of it (the side the vehicle was on when the approach began,
        unless that side has no room or contradicts the sides chosen for the other obstacles in
        reach), far enough for the vehicle to clear it by ``obstacle_clearance`` (within ``d_max``)."""
        d = self.detour_offset(distance)
        course, vc, cfg = self.world.course, self.world.config.vehicle, self.cfg
        arc_vehicle = arc if arc_vehicle is None else arc_vehicle
        wrap = lambda a: (a + course.length / 2) % course.length - course.length / 2  # noqa: E731
        active = []
        for k, (s_o, d_o, r) in enumerate(self.obstacles):
            past_t, past_v = wrap(arc - s_o), wrap(arc_vehicle - s_o)  # m past the obstacle
            if -cfg.obstacle_approach <= past_t and past_v <= vc.chassis_length / 2 + 1.5:
                active.append((k, d_o, r, min(max((past_t + cfg.obstacle_approach) / (0.5 * cfg.obstacle_approach),
                                                  0.0), 1.0)))
            else:
                self._sides.pop(k, None)
        if not active:
            return d
        clear = self.half_width + cfg.obstacle_clearance

        def bounds(items) -> tuple[float, float]:  # offsets allowed by (d_o, r, side) items
            lo, hi = -self.d_max, self.d_max
            for d_o, r, side in items:
                if side > 0:
                    lo = max(lo, min(d_o + r + clear, self.d_max))
                else:
                    hi = min(hi, max(d_o - r - clear, -self.d_max))
            return lo, hi

        chosen = [(d_o, r, self._sides[k]) for k, d_o, r, _ in active if k in self._sides]
        for k, d_o, r, _ in active:
            if k in self._sides:
                continue
            pref = 1.0 if self._lateral >= d_o else -1.0  # the side the vehicle is on ...
            fits = [sd for sd in (pref, -pref)  # ... unless it has no room or conflicts with the others
                    if sd * d_o + r + clear <= self.d_max and bounds(chosen + [(d_o, r, sd)])[0]
                    <= bounds(chosen + [(d_o, r, sd)])[1]]
            self._sides[k] = fits[0] if fits else min((pref, -pref), key=lambda sd: sd * d_o + r)
            chosen.append((d_o, r, self._sides[k]))
        lo, hi = bounds(chosen)
        if lo > hi:  # no offset clears them all: clear the nearest
            k, d_o, r, _ = max(active, key=lambda a: a[3])
            lo, hi = bounds([(d_o, r, self._sides[k])])
        w = max(w_k for *_, w_k in active)
        return (1 - w) * d + w * min(max(d, lo), hi)

    def curve_speed_limit(self, index: int, speed: float) -> float:
        """Speed cap [m/s] from the largest curvature in the next ``3 v + 10`` m."""
        course = self.world.course
        n = int((3.0 * speed + 10.0) / course.spacing) + 1
        kappa = float(np.max(self.curvature[(index + np.arange(n)) % len(self.curvature)]))
        return math.sqrt(self.cfg.max_lateral_accel / max(kappa, 1e-6))

    # ---------------------------------------------------------------------------- API
    def command(self, dt: float) -> VehicleCommand:
        """Command for the next ``dt`` s (advances the driver's clock and speed schedule)."""
        world, cfg, course = self.world, self.cfg, self.world.course
        vc = world.config.vehicle
        state = world.vehicle_state()
        q = course.query(float(state.position[0]), float(state.position[1]), state.yaw)
        self.distance += course.progress_delta(self.index, q.index)
        self.index = q.index
        exciting = cfg.excitation > 0
        v = max(state.forward_speed, 0.0)
        if (self.stopping and not self._at_rest and abs(state.forward_speed) < cfg.stop_rest_speed
                and self.command_speed == 0.0):
            self._at_rest = True  # hold it there (or until the stop's deadline)
            self._speed_until = min(self._speed_until, self.time + float(self.rng.uniform(*cfg.stop_hold)))
        if self.time >= self._speed_until:
            self._launch, self.stopping = self.stopping and self._at_rest, False  # a step only from rest
            if cfg.stops > 0 and not self._launch and self.rng.uniform() < cfg.stops:
                self.stopping, self._at_rest, self.speed_target = True, False, 0.0
                self._speed_until = self.time + STOP_DEADLINE
            else:
                rng_v, hold = ((cfg.excitation_speed_range, cfg.excitation_speed_hold) if exciting
                               else (cfg.speed_range, cfg.speed_hold))
                self.speed_target = float(self.rng.uniform(*rng_v))
                self._speed_until = self.time + float(self.rng.uniform(*hold))
        self.time += dt
        ld = cfg.lookahead_base + cfg.lookahead_gain * v
        arc_t = q.arc_length + ld
        x, y, yaw = course.pose_at(arc_t)
        self._lateral = q.lateral_offset
        recovering = (abs(q.lateral_offset) > self.d_max + cfg.recovery_margin
                      or abs(q.heading_error) > cfg.recovery_heading)
        d = 0.0 if recovering else self.target_offset(arc_t % course.length, self.distance + ld, q.arc_length)
        tx, ty = x - math.sin(yaw) * d, y + math.cos(yaw) * d
        h = state.yaw
        rx = state.position[0] - math.cos(h) * vc.wheelbase / 2  # rear axle
        ry = state.position[1] - math.sin(h) * vc.wheelbase / 2
        dx, dy = tx - rx, ty - ry
        alpha = math.atan2(dy, dx) - h
        steer = pure_pursuit_steer(alpha, math.hypot(dx, dy), vc.wheelbase)
        if exciting:
            steer += self._excite(dt, q, v, recovering) * vc.max_steer
        steer = min(max(steer, -vc.max_steer), vc.max_steer)
        self.last_steer = steer
        speed = min(self.speed_target, self.curve_speed_limit(q.index, v), vc.max_speed)
        if recovering:
            speed = min(speed, cfg.recovery_speed)
        # ease onto the new speed (hard braking on low-friction ground spins the vehicle)
        step = (cfg.excitation_speed_slew if exciting and not recovering else cfg.speed_slew) * dt
        if self._launch and not recovering:  # a step from rest
            step = math.inf
        self._launch = False
        self.command_speed = min(max(speed, self.command_speed - step), self.command_speed + step)
        speed = self.command_speed
        return VehicleCommand(steer=steer, target_speed=speed)

    def _excite(self, dt: float, q, v: float, recovering: bool) -> float:
        """Advance the OU steering perturbation by ``dt`` s; its safety-scaled value (action units)."""
        cfg, course = self.cfg, self.world.course
        a = math.exp(-dt / cfg.excitation_tau)
        self.perturbation = a * self.perturbation + cfg.excitation * math.sqrt(1 - a * a) * float(self.rng.normal())
        p = self.perturbation
        if recovering:
            p = 0.0
        else:
            pred = q.lateral_offset + v * math.sin(q.heading_error) * 1.0  # m, offset ~1 s ahead (+ = left)
            if p * pred > 0:  # steers towards the nearer edge (+ steer = left)
                p *= min(max((self.d_max - abs(pred)) / cfg.excitation_edge_band, 0.0), 1.0)
            ahead = (self.obstacles[:, 0] - q.arc_length) % course.length if len(self.obstacles) else ()
            if any(a_o <= cfg.obstacle_approach or a_o >= course.length - 5.0 for a_o in ahead):
                p *= cfg.excitation_obstacle_scale
        self.last_perturbation = p
        return p

    def check(self, rec: StepRecord, state: VehicleState | None = None) -> str | None:
        """Why the episode must end after the period that produced ``rec`` (None: keep going):
        ``"collision"``, ``"rollover"``, ``"off_course"`` or ``"stuck"``."""
        state = state or self.world.vehicle_state()
        cfg, course = self.cfg, self.world.course
        if rec.collided:
            return "collision"
        if abs(state.rpy[0]) > cfg.max_tilt or abs(state.rpy[1]) > cfg.max_tilt:
            return "rollover"
        q = course.query(float(state.position[0]), float(state.position[1]), state.yaw)
        if abs(q.lateral_offset) > course.half_width + cfg.off_course_margin:
            return "off_course"
        if state.forward_speed < cfg.stuck_speed and self.speed_target > 2 * cfg.stuck_speed:
            self._slow_since = self.time if self._slow_since is None else self._slow_since
            if self.time - self._slow_since > cfg.stuck_time:
                return "stuck"
        else:
            self._slow_since = None
        return None
