"""A parametric four-wheel vehicle in pybullet: chassis, suspension, Ackermann steering, 4WD.

Structure per corner: chassis → prismatic suspension joint (z) → [front: revolute steering
knuckle (z)] → revolute wheel (y). The suspension is a spring-damper applied as joint force
each physics step, ``F = m_c g + k q + c q̇`` (``q`` the compression) (``m_c`` the chassis mass share of the
corner, so the design ride height is the static equilibrium). The URDF is generated from a
:class:`VehicleConfig`; joint limits give the suspension travel, so the vehicle can bottom out
and roll over.

Commands: steering angle δ (bicycle front angle, + = left; turned into the two Ackermann
wheel angles ``tan δ_in = L / (R - t/2)``, ``tan δ_out = L / (R + t/2)``, ``R = L / tan δ``,
rate-limited) and a target speed tracked by a PI speed controller that sets an equal drive or
brake torque on the four wheels; traction control takes the drive torque off a wheel that spins
faster than the ground beneath it (``VehicleConfig.traction_control``), as the brake never
drives a wheel backwards.
"""

from __future__ import annotations

import math
import os
import tempfile
from dataclasses import dataclass

import pybullet as pb

from .config import VehicleConfig

CORNERS = ("front_left", "front_right", "rear_left", "rear_right")


def _box_inertia(m: float, x: float, y: float, z: float) -> tuple[float, float, float]:
    return m * (y * y + z * z) / 12, m * (x * x + z * z) / 12, m * (x * x + y * y) / 12


def vehicle_urdf(cfg: VehicleConfig) -> str:
    """URDF text of the vehicle described by ``cfg``.

    The chassis link origin is its centre of mass and the vehicle frame: mid-wheelbase, on the
    centreline, ``cg_height`` m above the wheel centres (pybullet reports a base's position at
    its inertial frame, so the two must coincide)."""
    ixx, iyy, izz = _box_inertia(cfg.mass, cfg.chassis_length, cfg.chassis_width, cfg.chassis_height)
    r, w, mw = cfg.wheel_radius, cfg.wheel_width, cfg.wheel_mass
    wi = (mw * (3 * r * r + w * w) / 12, mw * r * r / 2)
    parts = [
        '<?xml version="1.0"?>\n<robot name="offroad_vehicle">',
        f'<link name="chassis"><inertial><origin xyz="0 0 0"/><mass value="{cfg.mass}"/>'
        f'<inertia ixx="{ixx}" iyy="{iyy}" izz="{izz}" ixy="0" ixz="0" iyz="0"/></inertial>'
        f'<collision><origin xyz="0 0 {cfg.body_offset}"/><geometry><box size="{cfg.chassis_length} '
        f'{cfg.chassis_width} {cfg.chassis_height}"/></geometry></collision></link>',
    ]
    small = 'ixx="0.05" iyy="0.05" izz="0.05" ixy="0" ixz="0" iyz="0"'
    for name in CORNERS:
        x = cfg.wheelbase / 2 if name.startswith("front") else -cfg.wheelbase / 2
        y = cfg.track / 2 if name.endswith("left") else -cfg.track / 2
        travel = cfg.suspension_travel
        parts.append(f'<link name="{name}_strut"><inertial><mass value="5"/><inertia {small}/></inertial></link>')
        parts.append(
            f'<joint name="{name}_suspension" type="prismatic"><parent link="chassis"/><child link="{name}_strut"/>'
            f'<origin xyz="{x} {y} {-cfg.cg_height}"/><axis xyz="0 0 1"/>'
            f'<limit lower="{-travel}" upper="{travel}" effort="1e6" velocity="100"/></joint>'
        )
        parent = f"{name}_strut"
        if name.startswith("front"):
            parts.append(f'<link name="{name}_knuckle"><inertial><mass value="5"/><inertia {small}/></inertial></link>')
            parts.append(
                f'<joint name="{name}_steer" type="revolute"><parent link="{parent}"/><child link="{name}_knuckle"/>'
                f'<origin xyz="0 0 0"/><axis xyz="0 0 1"/>'
                f'<limit lower="-1.2" upper="1.2" effort="1e5" velocity="10"/></joint>'
            )
            parent = f"{name}_knuckle"
        parts.append(
            f'<link name="{name}_wheel"><inertial><mass value="{mw}"/>'
            f'<inertia ixx="{wi[0]}" iyy="{wi[1]}" izz="{wi[0]}" ixy="0" ixz="0" iyz="0"/></inertial>'
            f'<collision><origin xyz="0 0 0"/><geometry><sphere radius="{r}"/>'
            f'</geometry></collision></link>'
        )
        parts.append(
            f'<joint name="{name}_spin" type="continuous"><parent link="{parent}"/><child link="{name}_wheel"/>'
            f'<origin xyz="0 0 0"/><axis xyz="0 1 0"/></joint>'
        )
    parts.append("</robot>")
    return "\n".join(parts)


def ackermann_angles(delta: float, wheelbase: float, track: float) -> tuple[float, float]:
    """(left, right) front-wheel angles [rad] for a bicycle angle ``delta`` [rad]."""
    if abs(delta) < 1e-6:
        return 0.0, 0.0
    radius = wheelbase / math.tan(delta)  # signed, + = turning left
    left = math.atan(wheelbase / (radius - track / 2))
    right = math.atan(wheelbase / (radius + track / 2))
    return left, right


@dataclass
class VehicleCommand:
    steer: float = 0.0  # rad, bicycle front angle, + = left
    target_speed: float = 0.0  # m/s


class Vehicle:
    """One vehicle body in a pybullet client, with its suspension and speed controller."""

    def __init__(self, client: int, cfg: VehicleConfig) -> None:
        self.client, self.cfg = client, cfg
        fd, path = tempfile.mkstemp(suffix=".urdf", prefix="offroad_vehicle_")
        try:
            with os.fdopen(fd, "w") as f:
                f.write(vehicle_urdf(cfg))
            self.body = pb.loadURDF(path, [0, 0, 2.0], useFixedBase=False, physicsClientId=client,
                                    flags=pb.URDF_USE_INERTIA_FROM_FILE)
        finally:
            os.unlink(path)
        names = {pb.getJointInfo(self.body, j, physicsClientId=client)[1].decode(): j
                 for j in range(pb.getNumJoints(self.body, physicsClientId=client))}
        self.suspension = [names[f"{c}_suspension"] for c in CORNERS]
        self.steer_joints = [names["front_left_steer"], names["front_right_steer"]]
        self.wheels = [names[f"{c}_spin"] for c in CORNERS]
        self.links = list(range(-1, len(names)))
        all_joints = list(names.values())
        pb.setJointMotorControlArray(self.body, all_joints, pb.VELOCITY_CONTROL, forces=[0.0] * len(all_joints),
                                     physicsClientId=client)
        for j in self.wheels:
            pb.changeDynamics(self.body, j, lateralFriction=cfg.tyre_friction, rollingFriction=0.0,
                              spinningFriction=0.0, physicsClientId=client)
        pb.changeDynamics(self.body, -1, linearDamping=0.0, angularDamping=0.0,
                          activationState=pb.ACTIVATION_STATE_DISABLE_SLEEPING, physicsClientId=client)
        self.corner_load = (cfg.mass * 9.81) / 4  # N, static spring preload per corner
        self.command = VehicleCommand()
        self._steer = 0.0
        self._steer_sent: float | None = None
        self._speed_integral = 0.0
        self._friction_scale = 1.0

    # ------------------------------------------------------------------------------ state
    def reset_pose(self, x: float, y: float, z: float, yaw: float) -> None:
        """Place the chassis at rest with its wheel centres ``z`` m above ground height... plus clearance."""
        quat = pb.getQuaternionFromEuler([0.0, 0.0, yaw])
        pb.resetBasePositionAndOrientation(self.body, [x, y, z], quat, physicsClientId=self.client)
        pb.resetBaseVelocity(self.body, [0, 0, 0], [0, 0, 0], physicsClientId=self.client)
        for j in self.suspension + self.steer_joints + self.wheels:
            pb.resetJointState(self.body, j, 0.0, 0.0, physicsClientId=self.client)
        self.command = VehicleCommand()
        self._steer = 0.0
        self._steer_sent = None
        self._speed_integral = 0.0

    def set_tyre_friction_scale(self, scale: float) -> None:
        """Scale the tyres' friction (the region's hidden ground friction)."""
        if abs(scale - self._friction_scale) < 1e-3:
            return
        self._friction_scale = scale
        for j in self.wheels:
            pb.changeDynamics(self.body, j, lateralFriction=self.cfg.tyre_friction * scale,
                              physicsClientId=self.client)

    # --------------------------------------------------------------------------- actuation
    def apply(self, dt: float, speed: float) -> None:
        """Apply suspension, steering and drive forces for one physics step of ``dt`` s."""
        cfg, cid = self.cfg, self.client
        states = pb.getJointStates(self.body, self.suspension, physicsClientId=cid)
        # q > 0: the wheel has moved up (compression); the spring pushes it back down.
        forces = [self.corner_load + cfg.suspension_stiffness * q + cfg.suspension_damping * qd
                  for q, qd, *_ in states]
        # A negative joint force pushes the strut (child) down and the chassis up.
        pb.setJointMotorControlArray(self.body, self.suspension, pb.TORQUE_CONTROL,
                                     forces=[-f for f in forces], physicsClientId=cid)
        step = cfg.max_steer_rate * dt
        target = min(max(self.command.steer, -cfg.max_steer), cfg.max_steer)
        self._steer += min(max(target - self._steer, -step), step)
        if self._steer != self._steer_sent:  # position targets persist: send only changes
            left, right = ackermann_angles(self._steer, cfg.wheelbase, cfg.track)
            pb.setJointMotorControlArray(self.body, self.steer_joints, pb.POSITION_CONTROL,
                                         targetPositions=[left, right], forces=[2e4, 2e4],
                                         positionGains=[0.6, 0.6], physicsClientId=cid)
            self._steer_sent = self._steer
        err = self.command.target_speed - speed
        self._speed_integral = min(max(self._speed_integral + err * dt, -2.0), 2.0)
        torque = cfg.speed_gain * err + cfg.speed_integral_gain * self._speed_integral
        torque = min(max(torque, -cfg.max_brake_torque), cfg.max_drive_torque)
        if self.command.target_speed < 0.05 and abs(speed) < 0.3:
            torque = -cfg.speed_gain * speed  # hold still
        if torque >= 0:
            torques = self._traction_limited(torque, speed) if cfg.traction_control else [torque] * 4
        else:  # a brake opposes each wheel's own spin and never drives it backwards
            torques = [-math.copysign(min(-torque, 2000.0 * abs(w)), w) for w in self.wheel_rates()]
        pb.setJointMotorControlArray(self.body, self.wheels, pb.TORQUE_CONTROL, forces=torques,
                                     physicsClientId=cid)

    def _traction_limited(self, torque: float, speed: float) -> list[float]:
        """The drive ``torque`` [N m] per wheel after traction control: full up to a surface speed
        of ``|speed| (1 + traction_slip) + traction_margin`` [m/s], none from ``traction_band`` m/s
        above it, linear between (the wheel then slows to the ground's speed, and gets it back)."""
        cfg = self.cfg
        allowed = abs(speed) * (1.0 + cfg.traction_slip) + cfg.traction_margin
        r, band = cfg.wheel_radius, cfg.traction_band
        return [torque * min(max((allowed + band - w * r) / band, 0.0), 1.0) for w in self.wheel_rates()]

    def wheel_rates(self) -> list[float]:
        """The four wheels' spin rates [rad/s] (``CORNERS`` order; x the wheel radius: surface speed)."""
        return [st[1] for st in pb.getJointStates(self.body, self.wheels, physicsClientId=self.client)]

    @property
    def steer_angle(self) -> float:
        return self._steer
