"""Turn a :class:`TerrainPlan` into pybullet bodies (ground heightfield and feature bodies).

Collision groups (bit masks): ground and features ``GROUP_SOLID``; vegetation
``GROUP_VEGETATION`` (collides with nothing: the vehicle drives through it, rays still hit it);
the vehicle ``GROUP_VEHICLE`` (collides with solids only, invisible to the LiDAR's rays).
"""

from __future__ import annotations

import numpy as np
import pybullet as pb

from .terrain import FeatureSpec, HiddenParams, TerrainPlan

# Bullet gives static bodies the group StaticFilter (2) by default; every body here gets its
# group and mask set explicitly, with bits clear of Bullet's defaults.
GROUP_SOLID = 8
GROUP_VEGETATION = 16
GROUP_VEHICLE = 32
RAY_GROUP = 1  # Bullet's ray callbacks belong to DefaultFilter (1): a body whose mask lacks it is invisible to rays
SOLID_MASK = GROUP_VEHICLE | RAY_GROUP
VEGETATION_MASK = RAY_GROUP  # seen by rays, collides with nothing
LIDAR_RAY_MASK = GROUP_SOLID | GROUP_VEGETATION  # what the LiDAR sees
GROUND_RAY_MASK = GROUP_SOLID  # what a wheel stands on


def build_heightfield(client: int, plan: TerrainPlan) -> int:
    """The base ground. Bullet centres heightfields on (min + max) / 2: the body is raised by
    that midpoint so world z equals what the generator wrote."""
    h = plan.base_heights
    n = h.shape[0]
    res = plan.base_resolution
    shape = pb.createCollisionShape(
        pb.GEOM_HEIGHTFIELD,
        meshScale=[res, res, 1.0],
        heightfieldData=h.ravel().tolist(),  # index i + j * n: i along x (column), j along y (row)
        numHeightfieldRows=n,
        numHeightfieldColumns=n,
        flags=pb.GEOM_CONCAVE_INTERNAL_EDGE,
        physicsClientId=client,
    )
    mid = 0.5 * (float(h.min()) + float(h.max()))
    body = pb.createMultiBody(0, shape, basePosition=[0.0, 0.0, mid], physicsClientId=client)
    pb.changeDynamics(body, -1, lateralFriction=plan.config.ground_friction, physicsClientId=client)
    pb.setCollisionFilterGroupMask(body, -1, GROUP_SOLID, SOLID_MASK, physicsClientId=client)
    return body


def _cap_vertices(rx: float, ry: float, h: float, sink: float) -> np.ndarray:
    rho = np.linspace(0.0, 1.0, 5)[1:]
    t = np.linspace(0.0, 2 * np.pi, 12, endpoint=False)
    rr, tt = np.meshgrid(rho, t)
    top = np.stack([rx * rr * np.cos(tt), ry * rr * np.sin(tt), h * (1 - rr**2)], -1).reshape(-1, 3)
    base = np.stack([rx * np.cos(t), ry * np.sin(t), np.full_like(t, -sink)], -1)
    return np.vstack([[[0.0, 0.0, h]], top, base])


def _extruded(profile_x: np.ndarray, profile_z: np.ndarray, width: float, sink: float) -> np.ndarray:
    xs = np.concatenate([profile_x, profile_x[[-1, 0]]])
    zs = np.concatenate([profile_z, [-sink, -sink]])
    return np.vstack([np.stack([xs, np.full_like(xs, y), zs], -1) for y in (-width / 2, width / 2)])


def feature_shape(client: int, f: FeatureSpec) -> tuple[int, float]:
    """Collision shape of a feature and the z offset of its origin above the ground point."""
    d = f.dims
    if f.kind == "box":
        shape = pb.createCollisionShape(pb.GEOM_BOX, halfExtents=[d[0] / 2, d[1] / 2, d[2] / 2],
                                        physicsClientId=client)
        return shape, d[2] / 2 - f.sink
    if f.kind == "cylinder":
        shape = pb.createCollisionShape(pb.GEOM_CYLINDER, radius=d[0], height=d[1], physicsClientId=client)
        return shape, d[1] / 2 - f.sink
    if f.kind == "cap":
        verts = _cap_vertices(d[0], d[1], d[2], max(f.sink, 0.03))
    elif f.kind == "prism":
        base, top, width, h = d
        verts = _extruded(np.array([-base / 2, -top / 2, top / 2, base / 2]), np.array([0.0, h, h, 0.0]),
                          width, 0.08)
    elif f.kind == "hump":
        length, width, h = d
        x = np.linspace(-length / 2, length / 2, 11)
        verts = _extruded(x, h * np.sin(np.pi * (x / length + 0.5)), width, 0.08)
    else:
        raise ValueError(f"FeatureSpec.kind: unknown kind {f.kind!r}")
    shape = pb.createCollisionShape(pb.GEOM_MESH, vertices=verts.tolist(), physicsClientId=client)
    return shape, -f.sink


def _ground_orientation(plan: TerrainPlan, f: FeatureSpec) -> tuple[float, ...]:
    """Yaw about the local ground normal, so wide features follow the base slope."""
    e = 0.5
    gx = (plan.base_height(f.x + e, f.y) - plan.base_height(f.x - e, f.y)) / (2 * e)
    gy = (plan.base_height(f.x, f.y + e) - plan.base_height(f.x, f.y - e)) / (2 * e)
    normal = np.array([-gx, -gy, 1.0])
    normal /= np.linalg.norm(normal)
    axis = np.cross([0.0, 0.0, 1.0], normal)
    s = np.linalg.norm(axis)
    q_yaw = pb.getQuaternionFromEuler([0.0, 0.0, f.yaw])
    if s < 1e-9:
        return q_yaw
    angle = float(np.arcsin(min(s, 1.0)))
    q_tilt = pb.getQuaternionFromAxisAngle((axis / s).tolist(), angle)
    return pb.multiplyTransforms([0, 0, 0], q_tilt, [0, 0, 0], q_yaw)[1]


def build_feature(client: int, plan: TerrainPlan, f: FeatureSpec, params: HiddenParams | None = None) -> int:
    """Create one static feature body with hidden contact parameters (default: its region's)."""
    shape, dz = feature_shape(client, f)
    quat = _ground_orientation(plan, f)
    body = pb.createMultiBody(0, shape, basePosition=[f.x, f.y, f.z + dz], baseOrientation=quat,
                              physicsClientId=client)
    params = plan.regions[f.region].params if params is None else params
    if f.role == "vegetation":
        pb.setCollisionFilterGroupMask(body, -1, GROUP_VEGETATION, VEGETATION_MASK, physicsClientId=client)
        return body
    pb.setCollisionFilterGroupMask(body, -1, GROUP_SOLID, SOLID_MASK, physicsClientId=client)
    if f.role == "bump":
        pb.changeDynamics(body, -1, contactStiffness=params.contact_stiffness,
                          contactDamping=params.contact_damping, lateralFriction=1.0, physicsClientId=client)
    elif f.role == "puddle":
        pb.changeDynamics(body, -1, lateralFriction=0.35, physicsClientId=client)
    return body


def build_world_bodies(client: int, plan: TerrainPlan) -> tuple[int, list[int]]:
    """Build the ground and every feature; returns (ground id, feature body ids)."""
    ground = build_heightfield(client, plan)
    return ground, [build_feature(client, plan, f) for f in plan.features]
