"""``metaverse`` and ``metaverse_static``: the learned METAVerse cost map (metaverse.tex Sec. III).

Each LiDAR sweep goes through the network (:class:`traversability.model.network.MetaVerseNet`,
``mu``, eq. 3's ``sigma`` and the non-traversability logit on its 0.4 m forward grid); the
predictions of observed cells are fused into a world-frame rolling raster at the observation's
resolution (the newest prediction weighs ``blend``: adaptation changes the weights, so older
predictions fade), and the vehicle-frame observation grid is sampled from that raster. The
non-traversability probability can be fused to keep what was flagged: ``nontrav_reduce = "max"``
takes the highest of the model cells that fall into a raster cell (a narrow rock covers one
0.4 m model cell, which the mean shares with its flat neighbours), and ``nontrav_hold`` keeps a
cell's peak over the sweeps that observe it, decaying by that factor per sweep, so that a rock
the near sweeps see less well (its top above the upper beams, its foot in the blind zone) stays
flagged as the vehicle comes closer. The defaults (mean, no hold) are the plain blend. With
``metaverse`` the network's weights are adapted online (:class:`traversability.online.OnlineAdapter`,
Sec. III-B) from self-labels of the IMU the env passes through :meth:`MetaverseProvider.observe_motion`;
``metaverse_static`` keeps the meta-learned weights; ``baseline`` is the same map from the non-meta
baseline network (the same architecture trained by plain regression on the same data, Sec. IV-A).

Channels (docs/INTERFACES.md): mean = ``mu`` in normalised cost units (the checkpoint's
:class:`traversability.normalise.CostNormaliser`: [0, 1], 1 from the top 0.5 % of training costs on), std = ``sqrt(sigma)`` (eq. 3's sigma is a
variance), and where the non-traversability probability is at least ``nontrav_threshold`` the std
is ``spec.std_scale``: the controller's Track term treats such cells as lethal, exactly as it
treats the high-uncertainty cells of the paper. The mean is never an obstacle flag here
(``saturated_mean_is_obstacle = False``).

``info()`` gives the online MSE of the map against the labels the vehicle measures afterwards on
the cells it drove (label units^2: the map's mean at a wheel's cell when its cost settled, mapped
back to label units by the normaliser's inverse, against that cost) and the adaptation counters.

Weights: ``weights=None`` takes the shipped ``traversability/weights/metaverse_cpu.pt``; a missing,
truncated or foreign file raises :class:`traversability.model.checkpoint.CheckpointError` naming it
when the provider is built (at ``gym.make``), never mid-episode.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from traversability.model.config import NONTRAV_THRESHOLD
from traversability.speeds import validated_speeds

from .base import CostMap, CostMapProvider, CostMapSpec, PendingMap, cell_centres, register_provider
from .raster import centred_origin, raster_cell, shifted, validate_cloud

__all__ = ["MapRequest", "MetaverseMapConfig", "MetaverseProvider", "predict_requests"]


@dataclass(frozen=True)
class MapRequest:
    """The network pass one sweep needs: whose weights (``adapter``), the cloud ``(N, 3)``
    [m, vehicle frame, float32], the speed [m/s] and the per-speed levels [m/s]."""

    adapter: Any  # traversability.online.OnlineAdapter
    cloud: np.ndarray
    speed: float
    speeds: tuple[float, ...]


@dataclass(frozen=True)
class MetaverseMapConfig:
    weights: str | None = None  # checkpoint path; None = the shipped metaverse_<preset>.pt
    preset: str = "cpu"  # model preset of the shipped weights
    kind: str = "metaverse"  # shipped weights taken when weights=None: "metaverse", "baseline" (non-meta) or "pointwise" (no dense context)
    adapt: bool = True  # online adaptation (``metaverse``) or the meta-learned weights (``metaverse_static``)
    online: Any = None  # traversability.online.OnlineConfig (None: its defaults)
    nontrav_threshold: float = NONTRAV_THRESHOLD  # probability at or above which a cell is lethal (the evaluation's too)
    # std (normalised cost units: sqrt of eq. 3's sigma) from which an observed cell is lethal by
    # the network's uncertainty, the reader's threshold (CostMapContract.lethal_std; the flagged
    # cells have std = std_scale). The paper's rule reads 0.5: on this network's maps the cells at
    # the rim of the LiDAR's blind zone around the vehicle reach just over 0.5 (the course's cells
    # 0.33 at the median, 0.38-0.40 at the 90th percentile), a ring that the 1.2 m inflation grew
    # over the vehicle itself (docs/RESULTS.md, "The blind zone's rim")
    lethal_std: float = 0.6
    blend: float = 0.5  # weight of the newest prediction of a cell against the fused value
    # how a raster cell's new non-traversability value comes from the model cells inside it
    nontrav_reduce: str = "mean"  # "mean" or "max"
    # per-sweep retention (0 <= h < 1) of a cell's peak probability: each sweep that observes the
    # cell sets peak = max(new, h * peak) and the cell is lethal where max(fused, peak) >= the
    # threshold; 0: the blended value alone
    nontrav_hold: float = 0.0
    known_dilation: int = 1  # model cells around LiDAR-occupied cells that count as observed
    raster_margin: float = 8.0  # m of world raster beyond the farther of the model's and the map's reach
    mse_interval_s: float = 1.0  # s between two online-MSE updates
    speeds: tuple[float, ...] = ()  # m/s, speeds at which the map also predicts the cost (CostMap.speed_means)
    # torch intra-op threads of the process, set when the map is built (None: torch's default,
    # one per core); 1 where several env processes share the cores (docs/PERFORMANCE.md)
    torch_threads: int | None = None
    # torch device of the network and of its online adaptation ("cpu", "cuda", "cuda:1"); the
    # clouds are pillarised and the labels built on the CPU, the maps come back to it
    device: str = "cpu"
    # keep freed memory in the process (glibc's mmap / trim thresholds, set when the map is built;
    # traversability.process_memory): the network's MB-sized activations reuse their pages instead
    # of faulting them in every frame (0.75x a frame's inference); process-wide, not undone
    keep_freed_memory: bool = True

    def __post_init__(self) -> None:
        if not 0.0 < self.nontrav_threshold <= 1.0:
            raise ValueError(f"MetaverseMapConfig.nontrav_threshold must be in (0, 1], got {self.nontrav_threshold!r}")
        if not (isinstance(self.lethal_std, (int, float)) and math.isfinite(self.lethal_std) and self.lethal_std > 0):
            raise ValueError(f"MetaverseMapConfig.lethal_std must be a finite std > 0, got {self.lethal_std!r}")
        if not 0.0 < self.blend <= 1.0:
            raise ValueError(f"MetaverseMapConfig.blend must be in (0, 1], got {self.blend!r}")
        if self.nontrav_reduce not in ("mean", "max"):
            raise ValueError(f"MetaverseMapConfig.nontrav_reduce must be 'mean' or 'max', got {self.nontrav_reduce!r}")
        if not (isinstance(self.nontrav_hold, (int, float)) and 0.0 <= self.nontrav_hold < 1.0):
            raise ValueError(f"MetaverseMapConfig.nontrav_hold must be in [0, 1), got {self.nontrav_hold!r}")
        if self.known_dilation < 0 or not self.raster_margin >= 0 or not self.mse_interval_s > 0:
            raise ValueError("MetaverseMapConfig: known_dilation, raster_margin must be >= 0, mse_interval_s > 0")
        object.__setattr__(self, "speeds", validated_speeds("MetaverseMapConfig.speeds", self.speeds, allow_single=True))
        if self.torch_threads is not None and not (isinstance(self.torch_threads, int) and self.torch_threads >= 1):
            raise ValueError(f"MetaverseMapConfig.torch_threads must be None or an int >= 1, got {self.torch_threads!r}")
        if not isinstance(self.device, str):
            raise ValueError(f"MetaverseMapConfig.device must be a torch device name, got {self.device!r}")
        if not isinstance(self.keep_freed_memory, bool):
            raise ValueError(f"MetaverseMapConfig.keep_freed_memory must be a bool, got {self.keep_freed_memory!r}")


class MetaverseProvider(CostMapProvider):
    """The learned map; see the module docstring."""

    saturated_mean_is_obstacle = False  # obstacles are std = std_scale cells (non-traversability)

    @property
    def lethal_std(self) -> float:
        """The std [normalised cost units] from which a cell is lethal (``MetaverseMapConfig.lethal_std``)."""
        return float(self.config.lethal_std)

    def __init__(self, spec: CostMapSpec, config: MetaverseMapConfig | None = None, **overrides: Any) -> None:
        # imported here: `import offroad_env` stays light (torch loads with the first learned map)
        from traversability.model.checkpoint import load_checkpoint, resolve_device, shipped_path
        from traversability.model.loss import LossConfig
        from traversability.online import OnlineAdapter, OnlineConfig

        cfg = replace(config or MetaverseMapConfig(), **overrides)
        self.spec, self.config = spec, cfg
        if cfg.keep_freed_memory:
            from traversability.process_memory import keep_freed_memory

            keep_freed_memory()
        if cfg.torch_threads is not None:
            import torch

            torch.set_num_threads(cfg.torch_threads)
        path = cfg.weights if cfg.weights is not None else shipped_path(cfg.kind, cfg.preset)
        model, payload = load_checkpoint(path)  # CheckpointError naming the file if unusable
        model.to(resolve_device(cfg.device, "MetaverseMapConfig.device"))
        self.weights_path = str(path)
        self.normaliser = payload["normaliser"]  # label units <-> the map's normalised [0, 1]
        online = cfg.online if cfg.online is not None else OnlineConfig()
        if isinstance(online, dict):
            online = OnlineConfig(**online)
        self.adapter = OnlineAdapter(model, self.normaliser, online.resolved(payload.get("train_config")),
                                     loss_cfg=LossConfig.of_checkpoint(payload.get("train_config")))
        self.grid, self.model_config = model.cfg.grid, model.cfg
        gx, gy = self.grid.cell_centres()
        self._model_xy = np.stack(np.meshgrid(gx, gy, indexing="ij"), axis=-1).reshape(-1, 2)  # vehicle frame
        self._centres = cell_centres(spec).reshape(-1, 2)
        reach = max(math.hypot(max(abs(self.grid.x_min), abs(self.grid.x_max)),
                               max(abs(self.grid.y_min), abs(self.grid.y_max))), spec.extent / math.sqrt(2))
        self._g = 2 * int(math.ceil((reach + cfg.raster_margin) / spec.resolution))
        self._rng: np.random.Generator | None = None
        self.reset(np.random.default_rng(0))

    # ----------------------------------------------------------------------- episode
    def bind_world(self, world: Any) -> None:
        """The self-labels use this vehicle's wheelbase and track (``world.config.vehicle``; m)."""
        from traversability.labels import VehicleGeometry

        v = world.config.vehicle
        mount = tuple(float(m) for m in world.config.lidar.mount_xyz)
        if self.model_config.nontrav_rays and max(abs(a - b) for a, b in zip(mount, self.model_config.sensor_origin)) > 1e-6:
            raise ValueError(f"{self.weights_path}: the network's rays start at ModelConfig.sensor_origin "
                             f"{self.model_config.sensor_origin} m but this world's LidarConfig.mount_xyz is {mount} m")
        self.adapter.set_geometry(VehicleGeometry(wheelbase=float(v.wheelbase), track=float(v.track)))

    def reset(self, rng: np.random.Generator) -> None:
        """Forget the map and the queues; back to the meta-learned weights (per episode)."""
        self._rng = rng
        g = self._g
        self.mean = np.zeros((g, g), np.float32)
        self.var = np.zeros((g, g), np.float32)
        self.nontrav = np.zeros((g, g), np.float32)
        self.nontrav_peak = np.zeros((g, g), np.float32)  # held peak (nontrav_hold > 0)
        self.mean_at = np.zeros((len(self.config.speeds), g, g), np.float32)  # per-speed means
        self.known = np.zeros((g, g), bool)
        self.origin: tuple[int, int] | None = None
        self.adapter.reset()
        self._clock: float | None = None  # s, time of the newest IMU row of this episode
        self._sq_err, self._n_err, self._last_mse_t, self._mse_label_t = 0.0, 0, -math.inf, -math.inf
        self._recent_err: list[float] = []
        self._scored: list[np.ndarray] = []  # (n, 4) blocks: x [m], y [m], predicted, measured (label units)

    @property
    def weights_files(self) -> tuple[str, ...]:
        return (self.weights_path,)

    @property
    def speeds(self) -> tuple[float, ...]:  # m/s of the maps' speed_means
        return self.config.speeds

    def observe_motion(self, imu: np.ndarray) -> None:
        """The IMU rows ``(n, 7)`` of the control period that just ended (the env calls this
        before :meth:`update`); they are self-labelled for adaptation and the online MSE."""
        imu = np.asarray(imu, np.float64)
        if imu.ndim != 2 or imu.shape[1] != 7:
            raise ValueError(f"imu must have shape (n, 7), got {imu.shape}")
        if len(imu):
            self.adapter.push_motion(imu, np.empty((0, 7)))
            self._clock = float(imu[-1, 0])

    # ------------------------------------------------------------------------ raster
    def _recentre(self, x: float, y: float) -> None:
        g = self._g
        new = centred_origin(x, y, self.spec.resolution, g)
        if self.origin is not None and max(abs(new[0] - self.origin[0]), abs(new[1] - self.origin[1])) < g // 8:
            return  # re-centre by whole cells, and only once the vehicle has moved g/8 cells
        if self.origin is not None:
            di, dj = new[0] - self.origin[0], new[1] - self.origin[1]
            self.mean = shifted(self.mean, di, dj, 0.0)
            self.var = shifted(self.var, di, dj, 0.0)
            self.nontrav = shifted(self.nontrav, di, dj, 0.0)
            self.nontrav_peak = shifted(self.nontrav_peak, di, dj, 0.0)
            if len(self.mean_at):
                self.mean_at = np.stack([shifted(m, di, dj, 0.0) for m in self.mean_at])
            self.known = shifted(self.known, di, dj, False)
        self.origin = new

    def _index(self, wxy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """World points (n, 2) -> flat raster index (n,), inside mask (n,)."""
        g = self._g
        a, b, inside = raster_cell(wxy[:, 0], wxy[:, 1], self.origin, self.spec.resolution, g)
        return np.where(inside, a * g + b, 0), inside

    @staticmethod
    def _to_world(xy: np.ndarray, x: float, y: float, yaw: float) -> np.ndarray:
        c, s = math.cos(yaw), math.sin(yaw)
        return np.stack([x + c * xy[:, 0] - s * xy[:, 1], y + s * xy[:, 0] + c * xy[:, 1]], axis=1)

    def _fuse(self, mu: np.ndarray, sigma: np.ndarray, nt: np.ndarray, mu_at: np.ndarray, observed: np.ndarray,
              x: float, y: float, yaw: float) -> None:
        sel = observed.reshape(-1)
        idx, inside = self._index(self._to_world(self._model_xy[sel], x, y, yaw))
        idx = idx[inside]
        if idx.size == 0:
            return
        n = np.bincount(idx, minlength=self._g ** 2)
        hit = n > 0
        b, cfg = self.config.blend, self.config
        was_known = self.known.reshape(-1)[hit]

        def blend_into(layer: np.ndarray, new: np.ndarray) -> None:
            flat = layer.reshape(-1)
            flat[hit] = np.where(was_known, (1 - b) * flat[hit] + b * new, new)

        def cell_mean(values: np.ndarray) -> np.ndarray:
            v = values.reshape(-1)[sel][inside]
            return (np.bincount(idx, weights=v, minlength=self._g ** 2)[hit] / n[hit]).astype(np.float32)

        for layer, values in [(self.mean, mu), (self.var, sigma)] + list(zip(self.mean_at, mu_at)):
            blend_into(layer, cell_mean(values))
        if cfg.nontrav_reduce == "max":
            top = np.zeros(self._g ** 2, np.float32)
            np.maximum.at(top, idx, nt.reshape(-1)[sel][inside])
            new_nt = top[hit]
        else:
            new_nt = cell_mean(nt)
        blend_into(self.nontrav, new_nt)
        if cfg.nontrav_hold > 0.0:
            peak = self.nontrav_peak.reshape(-1)
            peak[hit] = np.where(was_known, np.maximum(new_nt, cfg.nontrav_hold * peak[hit]), new_nt)
        self.known.reshape(-1)[hit] = True

    # ------------------------------------------------------------------------ update
    def update(self, cloud: np.ndarray, pose: Any, speed: float) -> CostMap:
        return self.finish_update(self.begin_update(cloud, pose, speed))

    def begin_update(self, cloud: np.ndarray, pose: Any, speed: float) -> PendingMap:
        """Everything of :meth:`update` before the network: the raster re-centred, the IMU's
        labels scored and queued, the adaptation stepped; then a :class:`MapRequest` for the
        sweep (no request and the map itself when there is no sweep)."""
        cloud = validate_cloud(cloud)
        p = np.asarray(pose, np.float64).reshape(-1)
        if p.shape == (3,):
            p = np.array([p[0], p[1], 0.0, 0.0, 0.0, p[2]])
        if p.shape != (6,) or not np.all(np.isfinite(p)):
            raise ValueError(f"pose must be a finite (x, y, yaw) or 6-vector, got {np.asarray(pose).tolist()}")
        if not math.isfinite(speed):
            raise ValueError(f"speed must be finite, got {speed!r}")
        x, y, yaw = float(p[0]), float(p[1]), float(p[5])
        self._recentre(x, y)
        ad = self.adapter
        if self._clock is not None:  # the episode's clock starts with its first IMU rows
            ad.push_motion(np.empty((0, 7)), np.concatenate([[self._clock], p])[None])
            self._score_online()  # before this sweep overwrites the cells just driven
            if self.config.adapt:
                if len(cloud):
                    ad.push_frame(self._clock, cloud, p, float(speed))
                ad.step(self._clock)
        if not len(cloud):  # no sweep this step: nothing observed, the raster carries the map
            return PendingMap(done=self._sample(x, y, yaw))
        request = MapRequest(self.adapter, cloud.astype(np.float32, copy=False), float(speed), self.config.speeds)
        return PendingMap(request=request, state=(x, y, yaw))

    def finish_update(self, pending: PendingMap, prediction: Any = None) -> CostMap:
        """Fuse the sweep's prediction (``prediction``: the network's output for
        ``pending.request``, e.g. from a vector env's batched pass; None: predicted here)."""
        if pending.done is not None:
            return pending.done
        from scipy.ndimage import binary_dilation

        req = pending.request
        pred = prediction if prediction is not None else req.adapter.predict(req.cloud, req.speed, req.speeds)
        mu = pred.mu[0].numpy().clip(min=0.0)
        mu_at = pred.mu_at[0].numpy().clip(min=0.0) if pred.mu_at is not None else np.zeros((0,) + mu.shape, np.float32)
        sigma = pred.sigma[0].numpy()
        nt = pred.nontrav_prob[0].numpy()
        observed = pred.occupied[0].numpy()
        if self.config.known_dilation:
            observed = binary_dilation(observed, iterations=self.config.known_dilation)
        x, y, yaw = pending.state
        self._fuse(mu, sigma, nt, mu_at, observed, x, y, yaw)
        return self._sample(x, y, yaw)

    def nontrav_layer(self) -> np.ndarray:
        """The world raster's non-traversability probability as the map reads it ``(g, g)``: the
        blended value, or with ``nontrav_hold`` its maximum with the held peak."""
        if self.config.nontrav_hold > 0.0:
            return np.maximum(self.nontrav, self.nontrav_peak)
        return self.nontrav

    def _sample(self, x: float, y: float, yaw: float) -> CostMap:
        n = self.spec.size
        idx, inside = self._index(self._to_world(self._centres, x, y, yaw))
        known = inside & self.known.reshape(-1)[idx]
        mean = np.where(known, self.mean.reshape(-1)[idx], 0.0)
        std = np.sqrt(np.maximum(self.var.reshape(-1)[idx], 0.0))
        lethal = self.nontrav_layer().reshape(-1)[idx] >= self.config.nontrav_threshold
        std = np.where(known & ~lethal, np.minimum(std, self.spec.std_scale), self.spec.std_scale)
        speed_means = None
        if self.config.speeds:
            speed_means = np.where(known, self.mean_at.reshape(len(self.config.speeds), -1)[:, idx], 0.0)
            speed_means = speed_means.reshape(-1, n, n)
        return CostMap(mean.reshape(n, n), std.reshape(n, n), known.reshape(n, n), speed_means)

    # -------------------------------------------------------------------- online MSE
    def _score_online(self) -> None:
        """Compare newly settled labels with the map's mean at their cells (label units)."""
        if self._clock - self._last_mse_t < self.config.mse_interval_s:
            return
        self._last_mse_t = self._clock
        labels = self.adapter.settled_labels(since=self._mse_label_t)
        if labels.t.size == 0:
            return
        self._mse_label_t = float(labels.t[-1])
        idx, inside = self._index(labels.xy)
        ok = inside & self.known.reshape(-1)[idx]
        if not ok.any():
            return
        predicted = self.normaliser.inverse(self.mean.reshape(-1)[idx[ok]])
        err = (predicted - labels.cost[ok]) ** 2
        self._scored.append(np.column_stack([labels.xy[ok], predicted, labels.cost[ok]]).astype(np.float32))
        self._sq_err += float(err.sum())
        self._n_err += int(ok.sum())
        self._recent_err.append(float(err.mean()))

    def info(self) -> dict[str, Any]:
        """Online MSE (label units^2, episode so far and the latest second; None before the first
        settled label) and the adaptation counters (None for ``metaverse_static``)."""
        a = self.adapter.stats.as_info()
        a["worker_alive"] = self.adapter.worker_alive
        a["weights_version_in_use"] = self.adapter.loaded_version
        delay = self.adapter.loaded_delay_s  # s from the newest label of the weights in use to their publication
        a["delay_s_in_use"] = delay if math.isfinite(delay) else None
        a["window_s"] = self.adapter.cfg.window_s  # s, M: the self-labelled past one update reads
        return {"online_mse": self._sq_err / self._n_err if self._n_err else None,
                "online_mse_latest": self._recent_err[-1] if self._recent_err else None,
                "scored_labels": self._n_err, "adaptation": a if self.config.adapt else None}

    def scored_labels_log(self) -> np.ndarray:
        """Every label scored this episode: (N, 4) float32 rows ``[x, y, predicted, measured]``
        (world m; the map's mean at the cell when the label settled, and the label, in label
        units), the raw material of the online MSE."""
        return np.concatenate(self._scored) if self._scored else np.zeros((0, 4), np.float32)

    def close(self) -> None:
        """Stop the adaptation worker (idempotent)."""
        self.adapter.close()


def predict_requests(requests: list[MapRequest], checked: bool = False) -> list[Any]:
    """The network's outputs for several providers' :class:`MapRequest` (one sweep each), in one
    batched pass where their adapters share everything but the head
    (:func:`traversability.online.predict_shared`; ``checked=True``: the caller has verified that
    with :func:`~traversability.online.shares_dense`), else one pass each; same order as ``requests``.
    The requests must ask for the same per-speed levels (providers of one config do)."""
    from traversability.online import predict_shared

    levels = {tuple(r.speeds) for r in requests}
    if len(levels) > 1:
        raise ValueError(f"predict_requests: the requests ask for different per-speed levels {sorted(levels)}")
    return predict_shared([r.adapter for r in requests], [r.cloud for r in requests], [r.speed for r in requests],
                          levels.pop() if levels else (), checked=checked)


register_provider("metaverse", lambda spec, **kw: MetaverseProvider(spec, **kw), overwrite=True, per_speed=True)
register_provider("metaverse_static", lambda spec, **kw: MetaverseProvider(spec, adapt=False, **kw), overwrite=True,
                  per_speed=True)
register_provider("baseline", lambda spec, **kw: MetaverseProvider(spec, adapt=False, kind="baseline", **kw),
                  overwrite=True, per_speed=True)
# the point-wise baseline: the same pipeline, a network that judges each pillar by its own points
register_provider("pointwise", lambda spec, **kw: MetaverseProvider(spec, adapt=False, kind="pointwise", **kw),
                  overwrite=True, per_speed=True)
