"""Cost-map data types, the observation encoding and the provider registry.

The cost map is the observation channel ``cost_map`` of docs/INTERFACES.md: a vehicle-frame,
heading-aligned square grid centred on the vehicle. Cell ``(i, j)`` has centre

    x = (H/2 - i - 0.5) * res   (forward, metres)
    y = (W/2 - j - 0.5) * res   (left, metres)

so row 0 is farthest forward and column 0 farthest left. Channels: 0 mean cost, 1 std, 2 known
mask. The mean cost is the traversability cost of the paper (Sec. III-A, eq. 1 for the learned
map; the rule-based baselines of Sec. IV-B normalise their geometric cost to [0, 1]).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np

__all__ = [
    "CostMapSpec",
    "CostMap",
    "CostMapProvider",
    "CostMapContract",
    "cell_centres",
    "encode",
    "encode_speed_means",
    "decode",
    "world_to_cell",
    "register_provider",
    "make_provider",
    "available_providers",
    "saturated_mean_is_obstacle",
    "provider_per_speed",
]


@dataclass(frozen=True)
class CostMapSpec:
    """Geometry and encoding scales of the observation cost map.

    Defaults give a 64 x 64 grid of 0.5 m cells: a 32 m square centred on the vehicle.
    """

    size: int = 64  # cells per side, H = W (even, so the vehicle sits on a cell corner)
    resolution: float = 0.5  # metres per cell
    cost_scale: float = 1.0  # cost value (dimensionless) that encodes to 255
    std_scale: float = 1.0  # cost std (same unit as the cost) that encodes to 255

    def __post_init__(self) -> None:
        if not isinstance(self.size, (int, np.integer)) or isinstance(self.size, bool):
            raise ValueError(f"size must be an int, got {self.size!r}")
        if self.size < 2 or self.size % 2:
            raise ValueError(f"size must be an even int >= 2, got {self.size}")
        for name in ("resolution", "cost_scale", "std_scale"):
            v = getattr(self, name)
            if not isinstance(v, (int, float, np.floating)) or not math.isfinite(v) or v <= 0:
                raise ValueError(f"{name} must be a finite number > 0, got {v!r}")

    @property
    def extent(self) -> float:
        """Side length of the square map in metres."""
        return self.size * self.resolution


@dataclass
class CostMap:
    """A decoded cost map in the observation's cell convention (see module docstring).

    mean:  (H, W) float32, traversability cost (dimensionless, 0 = free); 0 where unknown.
    std:   (H, W) float32, std of the cost (same unit); ``spec.std_scale`` where unknown.
    known: (H, W) bool, True where the cell has been observed.
    speed_means: (S, H, W) float32 or None, the mean cost the map predicts for driving each cell
        at each of the speeds it was asked for (providers registered ``per_speed``; see
        ``EnvConfig.map_speeds``); 0 where unknown.
    """

    mean: np.ndarray
    std: np.ndarray
    known: np.ndarray
    speed_means: np.ndarray | None = None

    def __post_init__(self) -> None:
        self.mean = np.asarray(self.mean, dtype=np.float32)
        self.std = np.asarray(self.std, dtype=np.float32)
        self.known = np.asarray(self.known, dtype=bool)
        if self.mean.ndim != 2:
            raise ValueError(f"mean must be 2-D (H, W), got shape {self.mean.shape}")
        for name in ("std", "known"):
            if getattr(self, name).shape != self.mean.shape:
                raise ValueError(
                    f"{name} shape {getattr(self, name).shape} != mean shape {self.mean.shape}"
                )
        if not np.all(np.isfinite(self.mean)):
            raise ValueError("mean has non-finite values")
        if not np.all(np.isfinite(self.std)) or np.any(self.std < 0):
            raise ValueError("std must be finite and >= 0")
        if self.speed_means is not None:
            self.speed_means = np.asarray(self.speed_means, dtype=np.float32)
            if self.speed_means.ndim != 3 or self.speed_means.shape[1:] != self.mean.shape:
                raise ValueError(f"speed_means shape {self.speed_means.shape} is not (S,) + {self.mean.shape}")
            if not np.all(np.isfinite(self.speed_means)):
                raise ValueError("speed_means has non-finite values")


def cell_centres(spec: CostMapSpec) -> np.ndarray:
    """(H, W, 2) float64 vehicle-frame centres ``[x, y]`` in metres of every cell."""
    n, res = spec.size, spec.resolution
    k = np.arange(n, dtype=np.float64)
    xs = (n / 2 - k - 0.5) * res  # row i -> x
    ys = (n / 2 - k - 0.5) * res  # col j -> y
    out = np.empty((n, n, 2), dtype=np.float64)
    out[..., 0] = xs[:, None]
    out[..., 1] = ys[None, :]
    return out


def world_to_cell(xy: np.ndarray, spec: CostMapSpec) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Vehicle-frame points ``(..., 2)`` [m] -> (row, col, inside) integer cell indices.

    Inverse of :func:`cell_centres`: ``i = ceil(H/2 - x/res) - 1``, ``j = ceil(W/2 - y/res) - 1``,
    so cell ``i`` holds ``x in [(H/2 - i - 1) res, (H/2 - i) res)`` (the same half-open side as a
    world grid's ``floor`` at zero yaw).
    """
    xy = np.asarray(xy, dtype=np.float64)
    n, res = spec.size, spec.resolution
    i = np.ceil(n / 2 - xy[..., 0] / res).astype(np.int64) - 1
    j = np.ceil(n / 2 - xy[..., 1] / res).astype(np.int64) - 1
    inside = (i >= 0) & (i < n) & (j >= 0) & (j < n)
    return i, j, inside


def encode(cost_map: CostMap, spec: CostMapSpec, dtype: Any = np.uint8) -> np.ndarray:
    """Encode to the ``(3, H, W)`` observation array of docs/INTERFACES.md.

    uint8: ``round(255 * clip(mean / cost_scale, 0, 1))``, ``round(255 * clip(std / std_scale,
    0, 1))``, mask 255 / 0. Unknown cells are forced to mean 0 and std ``std_scale`` (255).
    float32: the same values divided by 255 (in [0, 1]).
    """
    dt = np.dtype(dtype)
    if dt not in (np.dtype(np.uint8), np.dtype(np.float32)):
        raise ValueError(f"dtype must be uint8 or float32, got {dt}")
    shape = (spec.size, spec.size)
    if cost_map.mean.shape != shape:
        raise ValueError(f"cost map shape {cost_map.mean.shape} != spec shape {shape}")
    known = cost_map.known
    s = np.where(known, np.clip(cost_map.std / spec.std_scale, 0.0, 1.0), 1.0)
    out = np.empty((3,) + shape, dtype=np.uint8)
    out[0] = _encode_means(cost_map.mean, known, spec)
    out[1] = np.rint(255.0 * s)
    out[2] = np.where(known, 255, 0)
    if dt == np.dtype(np.float32):
        return out.astype(np.float32) / np.float32(255.0)
    return out


def encode_speed_means(cost_map: CostMap, spec: CostMapSpec, n_speeds: int, dtype: Any = np.uint8) -> np.ndarray:
    """The ``(S, H, W)`` per-speed mean layers, encoded as :func:`encode`'s mean channel. A map
    without ``speed_means`` (its cost does not depend on speed) repeats its mean S times."""
    layers = cost_map.speed_means if cost_map.speed_means is not None else np.repeat(cost_map.mean[None], n_speeds, 0)
    if layers.shape[0] != n_speeds:
        raise ValueError(f"cost map has {layers.shape[0]} speed layers, the observation {n_speeds}")
    out = _encode_means(layers, cost_map.known, spec)
    return out.astype(np.float32) / np.float32(255.0) if np.dtype(dtype) == np.dtype(np.float32) else out


def _encode_means(mean: np.ndarray, known: np.ndarray, spec: CostMapSpec) -> np.ndarray:
    """uint8 ``round(255 * clip(mean / cost_scale, 0, 1))`` on known cells, 0 elsewhere; ``mean``
    (..., H, W) with ``known`` (H, W) broadcast over the leading axes."""
    return np.rint(255.0 * np.where(known, np.clip(mean / spec.cost_scale, 0.0, 1.0), 0.0)).astype(np.uint8)


def decode(obs: np.ndarray, spec: CostMapSpec) -> CostMap:
    """Inverse of :func:`encode` (up to the 1/255 quantisation of the uint8 form)."""
    obs = np.asarray(obs)
    shape = (3, spec.size, spec.size)
    if obs.shape != shape:
        raise ValueError(f"observation shape {obs.shape} != {shape}")
    if obs.dtype == np.uint8:
        f = obs.astype(np.float32) / np.float32(255.0)
    elif obs.dtype == np.float32:
        if not np.all(np.isfinite(obs)):
            raise ValueError("observation has non-finite values")
        f = obs
    else:
        raise ValueError(f"observation dtype must be uint8 or float32, got {obs.dtype}")
    return CostMap(mean=f[0] * spec.cost_scale, std=f[1] * spec.std_scale, known=f[2] > 0.5)


@dataclass(frozen=True)
class CostMapContract:
    """What a consumer of a provider's maps must know to read them (the SMPPI cost reads it
    instead of copying the numbers by hand): the raster and its scales, whether a mean cost
    at ``cost_scale`` marks an obstacle, and from which std a cell is too uncertain to drive."""

    resolution: float  # m per cell
    size: int  # cells per side
    cost_scale: float  # mean cost of a saturated cell (encode's 255)
    std_scale: float  # std of a saturated cell; the learned and privileged maps mark obstacles by it
    saturated_mean_is_obstacle: bool  # True: a mean at cost_scale is lethal (the rule-based maps)
    speeds: tuple[float, ...] = ()  # m/s of CostMap.speed_means (a per-speed provider), else ()
    # std (the std channel's unit) at or above which an observed cell is lethal by its uncertainty
    # (the paper's Track rule); None: the reader's own threshold (CostConfig.uncertainty_threshold)
    lethal_std: float | None = None


@dataclass
class PendingMap:
    """Half of a :meth:`CostMapProvider.begin_update`: either the finished map (``done``) or a
    network ``request`` (the learned map: its cloud and speed) and what the second half needs."""

    done: CostMap | None = None
    request: Any = None  # e.g. MapRequest of the learned map
    state: Any = None  # the provider's own, for finish_update


class CostMapProvider:
    """Base class of everything that turns a LiDAR sweep into a :class:`CostMap`.

    Subclasses implement :meth:`reset` and :meth:`update`; the other hooks are no-ops here and
    overridden by the providers that need them (the privileged maps read the world,
    the learned map self-labels the IMU and reports its adaptation, and must stop its worker).

    ``saturated_mean_is_obstacle``: whether a mean cost at ``cost_scale`` marks an obstacle. The
    rule-based maps have no other way to say "obstacle"; the privileged and learned maps mark
    obstacles by std = ``std_scale``, and a saturated mean there is a hard but drivable cell.
    """

    spec: CostMapSpec
    saturated_mean_is_obstacle: bool = True
    lethal_std: float | None = None  # see CostMapContract.lethal_std
    speeds: tuple[float, ...] = ()  # m/s at which the maps carry speed_means (per-speed providers)

    def reset(self, rng: np.random.Generator) -> None:
        """Forget all map state at the start of an episode (all randomness from ``rng``)."""
        raise NotImplementedError

    def update(self, cloud: np.ndarray, pose: Any, speed: float) -> CostMap:
        """Integrate one sweep and return the current cost map.

        cloud: (N, 3) float32 points in the vehicle frame [m].
        pose: estimated world pose ``(x, y, yaw)`` [m, m, rad] (providers here also accept the
            6-vector ``[x, y, z, roll, pitch, yaw]`` of docs/INTERFACES.md).
        speed: estimated speed [m/s].
        """
        raise NotImplementedError

    def begin_update(self, cloud: np.ndarray, pose: Any, speed: float) -> "PendingMap":
        """:meth:`update` in two halves, so that a vector env can batch what lies between them
        (the learned map's network pass, :func:`~traversability.online.predict_shared`): this half
        returns a :class:`PendingMap`, :meth:`finish_update` the map. Here the whole update runs in
        this half; the learned map overrides both."""
        return PendingMap(done=self.update(cloud, pose, speed))

    def finish_update(self, pending: "PendingMap", prediction: Any = None) -> CostMap:
        """The map of a :meth:`begin_update` (``prediction``: the network's output for its
        ``pending.request``, computed by the caller; None: this provider computes it)."""
        if pending.done is None:
            raise ValueError(f"{type(self).__name__}.finish_update: the pending update has no map")
        return pending.done

    def bind_world(self, world: Any) -> None:
        """Called at every reset with the episode's simulated world (before :meth:`reset`). A
        privileged map reads its terrain; a learned map only the vehicle's own wheel layout (which
        a real robot knows too), never the terrain."""

    def observe_motion(self, imu: np.ndarray) -> None:
        """The IMU samples of the last control period (a learned map labels itself with them)."""

    def info(self) -> dict[str, Any] | None:
        """Per-step diagnostics for the env's ``info["cost_map_info"]`` (None: nothing to say)."""
        return None

    def close(self) -> None:
        """Release workers and files."""

    @property
    def weights_files(self) -> tuple[str, ...]:
        """Files of learned weights the maps are computed from (none for a rule-based map); an
        experiment records their digests so that a changed file is never taken for the same run."""
        return ()

    @property
    def contract(self) -> CostMapContract:
        flag = self.saturated_mean_is_obstacle
        if not isinstance(flag, (bool, np.bool_)):
            raise ValueError(f"{type(self).__name__}.saturated_mean_is_obstacle must be a bool, got {flag!r}")
        lethal_std = self.lethal_std
        if lethal_std is not None and not (isinstance(lethal_std, (int, float)) and math.isfinite(lethal_std)
                                           and 0.0 < lethal_std <= self.spec.std_scale):
            raise ValueError(f"{type(self).__name__}.lethal_std must be None or in (0, std_scale = "
                             f"{self.spec.std_scale}], got {lethal_std!r}")
        return CostMapContract(self.spec.resolution, self.spec.size, self.spec.cost_scale, self.spec.std_scale,
                               bool(flag), tuple(float(v) for v in self.speeds),
                               None if lethal_std is None else float(lethal_std))


def saturated_mean_is_obstacle(provider: CostMapProvider) -> bool:
    """The provider's declaration (see :class:`CostMapProvider`)."""
    return provider.contract.saturated_mean_is_obstacle


ProviderFactory = Callable[..., CostMapProvider]
_REGISTRY: dict[str, ProviderFactory] = {}
_PER_SPEED: set[str] = set()


def register_provider(name: str, factory: ProviderFactory, *, overwrite: bool = False, per_speed: bool = False) -> None:
    """Register ``factory(spec, **kwargs) -> CostMapProvider`` under ``name``.

    ``per_speed``: the factory takes ``speeds`` (tuple of m/s) and its maps carry
    ``CostMap.speed_means`` at those speeds (a map whose cost depends on the speed it is driven
    at); other providers' maps do not depend on speed. Re-registering an existing name raises
    ``ValueError`` unless ``overwrite=True``.
    """
    if not isinstance(name, str) or not name:
        raise ValueError(f"name must be a non-empty str, got {name!r}")
    if not callable(factory):
        raise ValueError(f"factory for {name!r} must be callable")
    if name in _REGISTRY and not overwrite and _REGISTRY[name] is not factory:
        raise ValueError(f"cost-map provider {name!r} is already registered")
    _REGISTRY[name] = factory
    (_PER_SPEED.add if per_speed else _PER_SPEED.discard)(name)


def provider_per_speed(name: str) -> bool:
    """Whether the provider registered as ``name`` predicts its cost per driving speed."""
    if name not in _REGISTRY:
        raise ValueError(f"unknown cost-map provider {name!r}; known: {', '.join(available_providers())}")
    return name in _PER_SPEED


def available_providers() -> tuple[str, ...]:
    """Sorted names accepted by :func:`make_provider`."""
    return tuple(sorted(_REGISTRY))


def make_provider(name: str, spec: CostMapSpec | None = None, **kwargs: Any) -> CostMapProvider:
    """Build the provider registered as ``name`` for ``spec`` (default :class:`CostMapSpec`)."""
    if name not in _REGISTRY:
        raise ValueError(
            f"unknown cost-map provider {name!r}; known: {', '.join(available_providers())}"
        )
    provider = _REGISTRY[name](spec if spec is not None else CostMapSpec(), **kwargs)
    if not isinstance(provider, CostMapProvider):
        raise TypeError(f"cost-map provider {name!r}: its factory returned a {type(provider).__name__}, "
                        "not a subclass of offroad_env.costmaps.CostMapProvider")
    return provider
