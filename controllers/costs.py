"""Running cost of the controller (METAVerse sec. IV-C, eq. 4; Kim et al. 2022):

    q(x_t) = alpha1 * Track(x_t) + alpha2 * Stable(x_t) + alpha3 * Speed(x_t),
    alpha = (10000, 10, 1), every term in [0, 1]:

* Track = 1 if the rollout position is off the course (distance to the path polyline >
  course half-width; the last path segment is extended as a ray), on a cell whose
  uncertainty (std channel, physical units) >= ``uncertainty_threshold`` (unknown cells carry
  std = std_scale), on an obstacle (mean cost >= ``obstacle_threshold``; lethal cells are
  grown by ``obstacle_inflation``), or off the map; else 0 (or, with ``track_edge_ramp`` > 0,
  a ramp 0 -> 1 over the last ``track_edge_ramp`` m before such a place). The lethal cells are
  checked at every point of ``footprint_offsets`` (m along the state's heading from its
  position, the chassis centre): ``(0.0,)`` by default, the paper's point vehicle; ``(-1.6, 0.0,
  1.6)`` with the 1.2 m inflation covers the simulator's 4.8 x 1.9 m chassis (docs/CONTROLLER.md
  has what it did to the laps). The course edge is checked at the position alone, as the env's
  off-course test is.
* Stable = mean-cost channel / cost_scale at the position (bilinear, in [0, 1]). With
  ``map_speeds`` (S speeds, m/s) and per-speed layers (the observation's ``cost_map_speeds``),
  Stable is read at the rollout state's own speed: trilinear in (x, y, speed), the speed clamped
  to ``[map_speeds[0], map_speeds[-1]]`` and interpolated linearly between neighbouring speeds, so
  that slowing over a costly patch costs what the map predicts at the slower speed.
* Speed = min(((v - v_target) / v_target)^2, 1).
* With a finite ``lateral_accel_limit`` (an addition to the paper), a rollout step whose lateral
  acceleration ``|v| |yaw rate|`` passes the limit costs ``alpha1`` as a Track step does: plans
  that take a bend faster than the tyres can hold are as bad as leaving the course.

Both terms come from one bilinear ``grid_sample`` of two fields (``align_corners=False``),
with the cell convention of docs/INTERFACES.md: cell (i, j) centre
``x = (H/2 - i - 0.5) res, y = (W/2 - j - 0.5) res``.  The fields are stored transposed
(W, H), so that the normalised coordinates are simply ``(-x / half_x, -y / half_y)``:

* ``mean``, the Stable field;
* ``safe``, a signed margin in m, ``min(R (1 - 2 lethal), half_width - dist)`` clipped to
  [-R, R] (``R = max(1 m, track_edge_ramp)``): > 0 on course and off lethal cells.  Track is
  ``1[safe <= 0]`` (binary, the paper) or ``clip(1 - safe / track_edge_ramp, 0, 1)``, ``safe``
  being the minimum of the position's and of ``clear = R (1 - 2 lethal)`` at the other
  footprint points (a separate field, border-padded: a footprint point beyond the map's edge
  is judged by the edge's cells).

The distance to the path is rasterised once per call on a coarser grid covering the same
extent (``path_raster_resolution``) and upsampled bilinearly to the map grid.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import torch
from torch.nn import functional as F

from traversability.speeds import validated_speeds

from controllers.scratch import ScratchBuffers


@dataclass(frozen=True)
class CostConfig:
    alpha_track: float = 10000.0  # alpha1
    alpha_stable: float = 10.0  # alpha2
    alpha_speed: float = 1.0  # alpha3
    map_resolution: float = 0.5  # m per cost-map cell (OffRoad-v0's observation)
    cost_scale: float = 1.0  # mean cost at uint8 255 (docs/INTERFACES.md)
    std_scale: float = 1.0  # std at uint8 255
    uncertainty_threshold: float = 0.5  # std (same units as std_scale) at or above which Track = 1
    obstacle_threshold: float = 1.0  # mean cost at or above which Track = 1 (> cost_scale disables)
    path_raster_resolution: float = 2.0  # m, cell of the distance-to-path raster (bilinearly interpolated)
    off_map_is_track: bool = True  # Track = 1 outside the map (needs map half-extent > v T dt)
    unknown_is_track: bool = False  # Track = 1 on unobserved cells (mask channel 0); else unknown_cost
    unknown_cost: float = 0.3  # Stable cost [0, 1] of an unobserved cell
    obstacle_inflation: float = 1.2  # m, lethal cells grown by this radius (vehicle half-width + margin)
    track_edge_ramp: float = 0.0  # m inside the course edge over which Track ramps 0 -> 1 (0: binary, the paper)
    default_target_speed: float = 30.0 / 3.6  # m/s, used when the observation gives <= 0
    map_speeds: tuple[float, ...] = ()  # m/s, speeds of the per-speed mean layers (empty: one mean map)
    # m along the heading from the state's position (the chassis centre) where lethal cells are
    # checked; (0.0,): a point vehicle (the paper); (-1.6, 0.0, 1.6) with obstacle_inflation covers
    # the 4.8 x 1.9 m chassis
    footprint_offsets: tuple[float, ...] = (0.0,)
    # m/s^2; a rollout step whose lateral acceleration |v yaw_rate| passes it costs alpha_track, as a
    # Track step does (inf: no limit, the paper). The yaw rate is the yaw change between successive
    # states over control_period.
    lateral_accel_limit: float = math.inf
    control_period: float = 0.1  # s between successive rollout states (SMPPIConfig.dt)

    def __post_init__(self) -> None:
        offs = tuple(self.footprint_offsets) if isinstance(self.footprint_offsets, (tuple, list)) else None
        if not offs or not all(isinstance(d, (int, float)) and math.isfinite(d) for d in offs) or 0.0 not in offs:
            raise ValueError("CostConfig.footprint_offsets must be a non-empty tuple of finite m that includes 0.0 "
                             f"(the position itself), got {self.footprint_offsets!r}")
        object.__setattr__(self, "footprint_offsets", tuple(float(d) for d in offs))
        for name in ("obstacle_inflation", "track_edge_ramp"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise ValueError(f"CostConfig.{name} must be a finite number >= 0, got {v!r}")
        if not (isinstance(self.unknown_cost, (int, float)) and 0.0 <= self.unknown_cost <= 1.0):
            raise ValueError(f"CostConfig.unknown_cost must be in [0, 1], got {self.unknown_cost!r}")
        for name in ("alpha_track", "alpha_stable", "alpha_speed"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"CostConfig.{name} must be finite and >= 0, got {v!r}")
        if not (isinstance(self.lateral_accel_limit, (int, float)) and self.lateral_accel_limit > 0
                and not math.isnan(self.lateral_accel_limit)):
            raise ValueError(f"CostConfig.lateral_accel_limit must be > 0 m/s^2 (inf: none), got {self.lateral_accel_limit!r}")
        for name in ("map_resolution", "cost_scale", "std_scale", "uncertainty_threshold",
                     "obstacle_threshold", "path_raster_resolution", "default_target_speed", "control_period"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"CostConfig.{name} must be a finite number > 0, got {v!r}")
        object.__setattr__(self, "map_speeds", validated_speeds("CostConfig.map_speeds", self.map_speeds))

    @classmethod
    def for_map(cls, contract: Any, **overrides: Any) -> "CostConfig":
        """The cost that reads a cost map as its provider's contract says (``contract``: any object
        with ``resolution`` [m], ``cost_scale``, ``std_scale``, ``saturated_mean_is_obstacle`` and
        ``speeds`` [m/s], and optionally ``lethal_std``, such as an OffRoad env's
        ``cost_map_contract``): a saturated mean is lethal (``obstacle_threshold = cost_scale``)
        only where the map marks obstacles that way, else never (``2 cost_scale``); a std is lethal
        from the map's ``lethal_std`` where it gives one (``uncertainty_threshold``); ``overrides``
        set the other fields."""
        lethal = 1.0 if bool(contract.saturated_mean_is_obstacle) else 2.0
        fields = dict(map_resolution=float(contract.resolution), cost_scale=float(contract.cost_scale),
                      std_scale=float(contract.std_scale), obstacle_threshold=float(contract.cost_scale) * lethal,
                      map_speeds=tuple(contract.speeds))
        lethal_std = getattr(contract, "lethal_std", None)
        if lethal_std is not None:
            fields["uncertainty_threshold"] = float(lethal_std)
        return cls(**{**fields, **overrides})


def path_distance(points: torch.Tensor, path: torch.Tensor) -> torch.Tensor:
    """Distance (m) from points (N, 2) to the polyline path (P, 2); last segment is a ray."""
    if path.shape[0] == 1:
        return (points - path[0]).norm(dim=-1)
    ax, ay = path[:-1, 0], path[:-1, 1]  # (S,)
    abx, aby = path[1:, 0] - ax, path[1:, 1] - ay
    inv_l2 = 1.0 / (abx * abx + aby * aby).clamp_min(1e-12)
    hi = torch.ones_like(inv_l2)
    hi[-1] = math.inf
    apx = points[:, :1] - ax  # (N, S)
    apy = points[:, 1:] - ay
    s = torch.minimum((apx * abx + apy * aby).mul_(inv_l2).clamp_min_(0.0), hi)
    dx = apx.sub_(s * abx)
    dy = apy.sub_(s * aby)
    return (dx * dx).add_(dy * dy).min(dim=1).values.sqrt_()


def dilate(mask: torch.Tensor, radius_cells: int) -> torch.Tensor:
    """Boolean (H, W) mask grown by a (2r+1) square: ORs of shifted copies, rows then columns
    (on CPU ~5x faster than a separable ``max_pool2d`` of the float mask)."""
    r = int(radius_cells)
    if r <= 0:
        return mask
    H, W = mask.shape
    p = F.pad(mask.to(torch.uint8).view(1, H, W), (r, r, r, r)).view(H + 2 * r, W + 2 * r)
    rows = p[:, :W].clone()
    for i in range(1, 2 * r + 1):
        rows.bitwise_or_(p[:, i:i + W])
    out = rows[:H].clone()
    for i in range(1, 2 * r + 1):
        out.bitwise_or_(rows[i:i + H])
    return out.bool()


def stable_and_lethal(c: CostConfig, cost_map: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None]:
    """The Stable field, the lethal cells (before inflation) and the known mask (None when the map
    has no known channel or ``unknown_is_track``) of ``cost_map`` (C >= 2, H, W) in [0, 1].

    Lethal: std (channel 1 x ``std_scale``) >= ``uncertainty_threshold``, or mean (channel 0 x
    ``cost_scale``) >= ``obstacle_threshold``. Unobserved cells (known mask 0: the LiDAR's blind
    zone, occlusions) are not lethal: they cost ``unknown_cost`` so that observed low-cost ground
    is preferred."""
    mean = cost_map[0]  # already / cost_scale, in [0, 1]
    std = cost_map[1] * c.std_scale
    lethal = (std >= c.uncertainty_threshold) | (mean * c.cost_scale >= c.obstacle_threshold - 1e-6)
    known = None
    if cost_map.shape[0] >= 3 and not c.unknown_is_track:
        known = cost_map[2] > 0.5
        lethal = lethal & known
        mean = torch.where(known, mean, torch.full_like(mean, c.unknown_cost))
    return mean, lethal, known


class RunningCost:
    """Cost bound to one observation; call on states (..., 4) -> per-state cost q (...).

    ``cost_map`` (C >= 2, H, W) float in [0, 1] (uint8 / 255), vehicle frame; ``path`` (P, 2) m;
    ``speed_maps`` (S, H, W) in [0, 1], the mean at each of ``config.map_speeds`` (required when
    those are set).
    """

    def __init__(self, config: CostConfig, cost_map: torch.Tensor, path: torch.Tensor,
                 half_width: float, target_speed: float, scratch: ScratchBuffers | None = None,
                 speed_maps: torch.Tensor | None = None) -> None:
        c = config
        # buffers for the (T, K) intermediates of a rollout's cost, shared between calls when
        # the caller passes its own (controllers/scratch.py)
        self.scratch = scratch if scratch is not None else ScratchBuffers()
        if cost_map.ndim != 3 or cost_map.shape[0] < 2:
            raise ValueError(f"cost_map must be (C>=2, H, W), got {tuple(cost_map.shape)}")
        if path.ndim != 2 or path.shape[1] != 2 or path.shape[0] < 1:
            raise ValueError(f"path must be (P>=1, 2), got {tuple(path.shape)}")
        if not (math.isfinite(half_width) and half_width > 0):
            raise ValueError(f"course half-width must be > 0 m, got {half_width!r}")
        self.config = c
        dev, dt = cost_map.device, cost_map.dtype
        _, H, W = cost_map.shape
        self.half_x, self.half_y = 0.5 * H * c.map_resolution, 0.5 * W * c.map_resolution
        mean, lethal, known = stable_and_lethal(c, cost_map)
        self.speed_volume = None
        if c.map_speeds:
            S = len(c.map_speeds)
            if speed_maps is None or tuple(speed_maps.shape) != (S, H, W):
                got = None if speed_maps is None else tuple(speed_maps.shape)
                raise ValueError(f"speed_maps must be ({S}, {H}, {W}) for CostConfig.map_speeds {c.map_speeds}, got {got}")
            layers = speed_maps.to(dev, dt)
            if known is not None:
                layers = torch.where(known, layers, torch.full_like(layers, c.unknown_cost))
            # (1, 1, S, W, H): grid_sample's z runs over the speeds, x over the map's rows
            self.speed_volume = layers.transpose(1, 2).contiguous()[None, None]
            self._speeds = torch.tensor(c.map_speeds, device=dev, dtype=dt)
        # The rollout is a point: grow lethal cells by the vehicle's half-width (+ margin).
        lethal = dilate(lethal, int(math.ceil(c.obstacle_inflation / c.map_resolution)))
        # distance-to-path raster over the same extent, cell convention as the cost map
        Hd = max(2, round(2 * self.half_x / c.path_raster_resolution))
        Wd = max(2, round(2 * self.half_y / c.path_raster_resolution))
        rx, ry = 2 * self.half_x / Hd, 2 * self.half_y / Wd
        xs = (Hd / 2 - torch.arange(Hd, device=dev, dtype=dt) - 0.5) * rx
        ys = (Wd / 2 - torch.arange(Wd, device=dev, dtype=dt) - 0.5) * ry
        pts = torch.stack(torch.meshgrid(xs, ys, indexing="ij"), dim=-1).reshape(-1, 2)
        R = max(1.0, c.track_edge_ramp)
        margin = (half_width - path_distance(pts, path.to(dev, dt))).reshape(1, 1, Hd, Wd)
        # clipped after the upsampling: the distance is close to linear between raster nodes
        margin = F.interpolate(margin, size=(H, W), mode="bilinear", align_corners=False)[0, 0].clamp_(-R, R)
        clear = lethal.to(dt).mul_(-2.0 * R).add_(R)
        safe = torch.minimum(clear, margin)
        offsets = [d for d in c.footprint_offsets if d != 0.0]
        self._offsets = torch.tensor(offsets, device=dev, dtype=dt) if offsets else None
        self.clear = clear.t().contiguous()[None, None] if offsets else None
        # transposed (W, H): grid_sample's x coordinate then runs along the map's rows (x)
        self.maps = torch.stack((mean, safe), dim=0).transpose(1, 2).contiguous().unsqueeze(0)
        self._pad = "zeros" if c.off_map_is_track else "border"
        self._gscale = torch.tensor([-1.0 / self.half_x, -1.0 / self.half_y], device=dev, dtype=dt)
        self.half_width = half_width
        self.v_target = target_speed if (math.isfinite(target_speed) and target_speed > 0) else c.default_target_speed

    def __call__(self, states: torch.Tensor, propagate_nonfinite: bool = True) -> torch.Tensor:
        """q(x) for states (..., 4) -> (...).  With ``propagate_nonfinite`` a non-finite
        position gives a non-finite cost (``grid_sample`` alone would hide it)."""
        c = self.config
        shape = states.shape[:-1]
        # grid (1, T, K, 2) for (T, K, 4) rollouts, (1, N, 1, 2) otherwise; grid_sample reads
        # strided grids as fast as contiguous ones, so rollouts in a (T, 4, K) layout stay views
        xy = states[..., :2]
        if xy.ndim == 3:  # (T, K, 2) rollouts: the scaled positions go to a scratch (T, 2, K) buffer
            g = self.scratch.get("grid", (xy.shape[0], 2, xy.shape[1]), xy.device, xy.dtype).transpose(1, 2)
            g = torch.mul(xy, self._gscale, out=g).unsqueeze(0)
        else:
            g = (xy * self._gscale).reshape(1, -1, 1, 2)
        m = F.grid_sample(self.maps, g, mode="bilinear", padding_mode=self._pad, align_corners=False)
        m = m.reshape(2, -1)  # a view: grid_sample's output is contiguous
        if self.speed_volume is not None:
            m[0] = self._stable_at_speed(g, states[..., 3])
        if self._offsets is not None:
            torch.minimum(m[1], self._clear_at_footprint(g, states[..., 2]), out=m[1])
        if c.track_edge_ramp > 0:
            track = torch.sub(1.0, m[1], alpha=1.0 / c.track_edge_ramp, out=m[1]).clamp_(0.0, 1.0)
        else:
            track = (m[1] <= 0).to(m.dtype)
        q = torch.add(m[0].mul_(c.alpha_stable), track, alpha=c.alpha_track, out=m[0])
        v = states[..., 3]  # the speed term goes into row 1, free once q holds the track term
        speed = torch.mul(v, 1.0 / self.v_target, out=m[1].view(v.shape)).sub_(1.0).square_().clamp_max_(1.0)
        q = q.view(shape).add_(speed, alpha=c.alpha_speed)
        if propagate_nonfinite:
            q.add_((states[..., 0] + states[..., 1]).mul_(0.0))
        return q

    def _clear_at_footprint(self, g: torch.Tensor, yaw: torch.Tensor) -> torch.Tensor:
        """The smallest ``clear`` (m, <= 0 on an inflated lethal cell) over the footprint points
        off the positions: ``g`` (1, A, B, 2) the positions as ``grid_sample`` reads them, ``yaw``
        the headings of the same (A, B) states -> (A * B,)."""
        heading = torch.stack((torch.cos(yaw), torch.sin(yaw)), dim=-1).mul_(self._gscale).reshape(1, -1, 2)
        O = self._offsets.numel()
        pts = g.reshape(1, -1, 2) + self._offsets.view(O, 1, 1) * heading  # (O, A * B, 2)
        out = F.grid_sample(self.clear, pts.reshape(1, -1, 1, 2), mode="bilinear", padding_mode="border",
                            align_corners=False)
        return out.view(O, -1).amin(dim=0)

    def speed_coordinate(self, v: torch.Tensor) -> torch.Tensor:
        """grid_sample's normalised z (``align_corners=False``) of speeds ``v`` [m/s]: the
        fractional index into ``map_speeds`` (piecewise linear, clamped to the end speeds) mapped to
        the layer centres, so trilinear sampling interpolates linearly between neighbouring speeds."""
        sp = self._speeds
        S = sp.numel()
        vc = v.clamp(float(sp[0]), float(sp[-1]))
        i = torch.bucketize(vc, sp).clamp_(1, S - 1)
        lo, hi = sp[i - 1], sp[i]
        frac = (i - 1).to(v.dtype) + (vc - lo) / (hi - lo)
        return (2.0 * frac + 1.0) / S - 1.0

    def _stable_at_speed(self, g: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
        """Mean cost at each state's position and speed: ``g`` (1, A, B, 2) the scaled positions,
        ``v`` speeds of the same (A, B) states -> (A * B,)."""
        z = self.speed_coordinate(v.reshape(g.shape[1:3]))
        grid = torch.cat([g, z[None, ..., None]], dim=-1).unsqueeze(1)  # (1, 1, A, B, 3)
        out = F.grid_sample(self.speed_volume, grid, mode="bilinear", padding_mode=self._pad, align_corners=False)
        return out.reshape(-1)

    def total(self, states: torch.Tensor) -> torch.Tensor:
        """Summed running cost over time: states (T, K, 4) -> (K,).  Non-finite positions are
        caught at the last step: every rollout integrates its positions, so a NaN or inf at
        any step reaches x_T."""
        q = self(states, propagate_nonfinite=False)
        limit = self.config.lateral_accel_limit
        if math.isfinite(limit) and states.shape[0] > 1:
            q[1:].add_(self.lateral_excess(states), alpha=self.config.alpha_track)
        q = q.sum(0)
        return q.add_((states[-1, :, 0] + states[-1, :, 1]).mul_(0.0))

    def lateral_excess(self, states: torch.Tensor) -> torch.Tensor:
        """1 where a rollout step's lateral acceleration ``|v| |d yaw| / control_period`` [m/s^2]
        passes ``lateral_accel_limit``, else 0: states (T, K, 4) -> (T - 1, K), for the steps
        1..T-1 (the yaw change from the state before; wrapped to (-pi, pi])."""
        c = self.config
        dyaw = torch.diff(states[..., 2], dim=0).add_(math.pi).remainder_(2 * math.pi).sub_(math.pi)
        lateral = dyaw.abs_().mul_(states[1:, :, 3].abs()).mul_(1.0 / c.control_period)
        return (lateral > c.lateral_accel_limit).to(states.dtype)
