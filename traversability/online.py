"""Online adaptation on the vehicle (metaverse.tex Sec. III-B, Algorithm 1's deployment phase).

While the vehicle drives, :class:`OnlineAdapter` keeps

* a queue of recent LiDAR frames ``(t, cloud, pose, speed)`` (one every ``frame_period_s``), and
* the IMU rows and the pose trajectory of the last ``buffer_s`` seconds,

and every ``interval_s`` it *self-labels* the last ``window_s`` (M) seconds: the eq. 1 wavelet
cost of the IMU's z specific force (:class:`~traversability.labels.OnlineCost`), dropping the
newest ``settle_s`` seconds that still lie in the cone of influence of the buffer end, attached to
the wheel contact patches along the trajectory and rasterised into each frame's BEV grid (the
same :func:`~traversability.labels.make_label_points` / :func:`~traversability.labels.rasterise_labels`
as the offline dataset's ``window`` labels). The inner loop :func:`traversability.adapt.adapt`
then runs from the **meta-learned** weights on those frames (as at meta-test time: each update
starts from theta*, not from the previous update), and the adapted weights are published.

Publishing is atomic: a published version is an immutable dict of tensors, swapped under a lock;
:meth:`OnlineAdapter.predict` copies a new version into its own module between two predictions,
so inference never sees half an update and never waits for adaptation. The inner loop runs on a
private copy of the network (``functional_call`` re-binds a module's parameters while it runs, so
the two threads must not share one).

Modes: ``"thread"`` (a background worker; the caller's step never waits) and ``"sync"``
(adaptation inline in :meth:`OnlineAdapter.step`, reproducible for tests and benchmarks).
An update whose loss is non-finite, whose parameter change exceeds ``max_update_norm``, or whose
adapted loss on its own frames exceeds the unadapted one by ``max_loss_ratio`` is rejected (the
last good weights stay) and counted; an exception inside the worker is counted and reported, and
a worker thread that died is restarted at the next update.
"""
from __future__ import annotations

import copy
import math
import os
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch

from .adapt import SCOPES, adapt, adapted_names, frame_loss
from .normalise import CostNormaliser, as_normaliser
from .labels import LabelPoints, OnlineCost, VehicleGeometry, frame_label_points, make_label_points, rasterise_labels
from .model.batch import FrameBatch, make_batch
from .model.loss import LossConfig
from .model.network import MetaVerseNet, Prediction

MODES = ("thread", "sync")


@dataclass(frozen=True)
class OnlineConfig:
    """Deployment-time adaptation (Sec. III-B). ``None`` fields come from the checkpoint's
    meta-training config (the inner loop's alpha, N_A and clip) via :meth:`resolved`."""

    mode: str = "thread"  # "thread" (background worker) or "sync" (inline, reproducible)
    scope: str = "head"  # "all" (the paper) or "head" (per-cell MLP only: 106 vs 502 ms for 3 steps, cpu preset)
    window_s: float | None = None  # s, M: the self-labelled past used by one update (None: the checkpoint's M)
    frames: int = 4  # frames of that window in one update's batch (evenly spaced)
    frame_period_s: float = 0.5  # s, spacing of the frames kept in the queue
    interval_s: float = 2.0  # s of driving between two updates
    settle_s: float = 2.0  # s, newest cost not yet used (cone of influence; 2 s: 2 % rms error, docs/METAVERSE.md)
    buffer_s: float = 30.0  # s of IMU kept for the wavelet transform (its low scales need context)
    steps: int | None = None  # N_A inner steps (None: the checkpoint's)
    lr: float | None = None  # alpha (None: the checkpoint's)
    grad_clip: float | None = None  # inner-step gradient clip (None: the checkpoint's)
    min_labelled_cells: int = 20  # an update needs at least this many labelled cells in all
    max_update_norm: float = 5.0  # L2 norm of (adapted - meta-learned) parameters beyond which an update is rejected
    max_loss_ratio: float = 2.0  # adapted / unadapted loss on the update's own frames beyond which it is rejected
    reset_per_episode: bool = True  # :meth:`OnlineAdapter.reset` returns to the meta-learned weights
    # CPUs the worker thread runs on (Linux; empty: the process's), e.g. the planner's core in a
    # real-time loop whose main thread owns the other
    worker_cpus: tuple[int, ...] = ()
    worker_nice: int = 0  # niceness added to the worker thread (Linux; > 0: it yields to a planner on its CPU)
    geometry: VehicleGeometry = field(default_factory=VehicleGeometry)  # wheel layout for the labels

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise ValueError(f"OnlineConfig.mode must be one of {MODES}, got {self.mode!r}")
        if self.scope not in SCOPES:
            raise ValueError(f"OnlineConfig.scope must be one of {SCOPES}, got {self.scope!r}")
        for name in ("window_s", "frame_period_s", "interval_s", "buffer_s", "max_update_norm", "max_loss_ratio"):
            v = getattr(self, name)
            if name == "window_s" and v is None:
                continue
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"OnlineConfig.{name} must be a finite number > 0, got {v!r}")
        if not (isinstance(self.settle_s, (int, float)) and 0 <= self.settle_s < self.buffer_s):
            raise ValueError(f"OnlineConfig.settle_s must be in [0, buffer_s), got {self.settle_s!r}")
        if not (isinstance(self.worker_nice, int) and 0 <= self.worker_nice <= 19):
            raise ValueError(f"OnlineConfig.worker_nice must be an int in [0, 19], got {self.worker_nice!r}")
        if not all(isinstance(c, int) and c >= 0 for c in self.worker_cpus):
            raise ValueError(f"OnlineConfig.worker_cpus must be CPU indices >= 0, got {self.worker_cpus!r}")
        object.__setattr__(self, "worker_cpus", tuple(self.worker_cpus))
        if self.frames < 1 or self.min_labelled_cells < 1:
            raise ValueError("OnlineConfig.frames and min_labelled_cells must be >= 1")
        if self.steps is not None and self.steps < 0 or self.lr is not None and not self.lr >= 0:
            raise ValueError(f"OnlineConfig.steps and lr must be >= 0, got {self.steps}, {self.lr}")

    def resolved(self, train_config: dict | None) -> "OnlineConfig":
        """Fill ``steps``/``lr``/``grad_clip``/``window_s`` from a checkpoint's ``train_config['config']``
        (``lr``: the checkpoint's ``adapt_lr`` where recorded, else its meta-training alpha)."""
        tc = (train_config or {}).get("config", {})
        import dataclasses

        return dataclasses.replace(
            self, steps=self.steps if self.steps is not None else int(tc.get("inner_steps", 3)),
            lr=self.lr if self.lr is not None else float((train_config or {}).get("adapt_lr", tc.get("inner_lr", 3e-3))),
            grad_clip=self.grad_clip if self.grad_clip is not None else float(tc.get("inner_grad_clip", 10.0)),
            window_s=self.window_s if self.window_s is not None else float(tc.get("window_s", 8.0)))


@dataclass
class AdaptationStats:
    """Counters reported in the env's ``info["adaptation"]``."""

    updates_applied: int = 0
    updates_rejected: int = 0  # non-finite loss, too large a change or a worse adapted loss
    updates_skipped: int = 0  # too few labelled cells in the window
    worker_errors: int = 0  # exceptions inside an update (the last good weights stay)
    worker_restarts: int = 0
    last_error: str = ""
    version: int = 0  # published weights version (0 = the meta-learned weights)
    last_update_time: float = math.nan  # s (driving clock) of the newest label the published weights used
    last_delay_s: float = math.nan  # s from that label to the moment the weights were published (driving clock)
    last_compute_s: float = math.nan  # wall s of the last update's inner loop
    last_loss_before: float = math.nan  # eq. 3 on the update's frames, meta-learned weights
    last_loss_after: float = math.nan  # the same with the adapted weights
    update_times: list = field(default_factory=list)  # driving-clock times at which weights were published

    def as_info(self) -> dict[str, Any]:
        """The counters as a plain dict; figures not measured yet are None (not NaN, so that two
        equal runs give equal infos)."""
        d = {k: (None if isinstance(v, float) and math.isnan(v) else v) for k, v in self.__dict__.items()}
        d["update_times"] = list(self.update_times)
        return d


@dataclass
class _Job:
    now: float  # driving clock at submission
    label_end: float  # newest settled label time
    frames: list  # (t, cloud, pose6, speed)
    labels: LabelPoints


class OnlineAdapter:
    """Self-labelling and the inner loop on the vehicle; see the module docstring.

    ``model``: meta-learned :class:`MetaVerseNet`; ``normaliser``: its checkpoint's label
    normalisation (:class:`~traversability.normalise.CostNormaliser`, or a number: a linear scale);
    ``imu_rate``: Hz of the IMU rows passed to :meth:`push_motion`.
    """

    def __init__(self, model: MetaVerseNet, normaliser: "CostNormaliser | float", cfg: OnlineConfig = OnlineConfig(),
                 imu_rate: float = 100.0, loss_cfg: LossConfig = LossConfig()) -> None:
        normaliser = as_normaliser(normaliser)
        if cfg.steps is None or cfg.lr is None or cfg.grad_clip is None or cfg.window_s is None:
            cfg = cfg.resolved(None)
        self.cfg, self.normaliser, self.imu_rate, self.loss_cfg = cfg, normaliser, float(imu_rate), loss_cfg
        self.model = model.eval()  # inference copy (its parameters are overwritten on a swap)
        self._worker_model = copy.deepcopy(model).eval()  # the inner loop's private copy
        self.meta_params = {n: p.detach().clone() for n, p in model.named_parameters()}
        self._names = adapted_names(model, cfg.scope)
        self._lock = threading.Lock()
        self._wake = threading.Condition(self._lock)
        self._job: _Job | None = None
        self._running = False
        self._closed = False
        self._thread: threading.Thread | None = None
        self._epoch = 0  # bumped by every reset that drops the weights: results of older jobs are dropped
        self.reset(force=True)

    # ------------------------------------------------------------------------- episode
    def reset(self, force: bool = False) -> None:
        """Forget the queues; return to the meta-learned weights (if ``reset_per_episode``)."""
        with self._lock:
            self._job = None
            self._frames: deque = deque(maxlen=max(2, int(math.ceil(self.cfg.window_s / self.cfg.frame_period_s)) + 8))
            self._cost = OnlineCost(self.imu_rate, buffer_s=self.cfg.buffer_s)
            self._imu_pushes = 0  # IMU pushes so far: the key of the settled-cost cache
            self._settled: tuple[int, np.ndarray, np.ndarray] | None = None
            n = int(round(self.cfg.buffer_s * self.imu_rate))
            self._traj_t: deque = deque(maxlen=n)
            self._traj_pose: deque = deque(maxlen=n)
            self._last_frame_t = -math.inf
            self._last_submit = -math.inf
            self._now = 0.0
            if force or self.cfg.reset_per_episode:
                self._published = (0, self.meta_params)
                self.stats = AdaptationStats()
                self._epoch += 1
        self._loaded_version = -1
        self._sync_inference_weights()

    # -------------------------------------------------------------------------- inputs
    def push_motion(self, imu: np.ndarray, poses: np.ndarray) -> None:
        """IMU rows ``(n, 7)`` [t, ax, ay, az, wx, wy, wz] (specific force m/s^2, rad/s) and poses
        ``(m, 7)`` [t, x, y, z, roll, pitch, yaw] (world, m / rad) of one control period."""
        imu, poses = np.asarray(imu, np.float64), np.asarray(poses, np.float64)
        if poses.ndim != 2 or poses.shape[1] != 7 or not np.all(np.isfinite(poses)):
            raise ValueError(f"poses must be finite with shape (m, 7), got {poses.shape}")
        if len(imu):
            self._cost.push(imu)
            self._imu_pushes += 1
        with self._lock:
            for row in poses:
                if not self._traj_t or row[0] > self._traj_t[-1]:
                    self._traj_t.append(row[0])
                    self._traj_pose.append(row[1:])
            if len(poses):
                self._now = max(self._now, float(poses[-1, 0]))

    def push_frame(self, t: float, cloud: np.ndarray, pose: np.ndarray, speed: float) -> None:
        """A LiDAR sweep ``cloud (N, 3)`` [m, vehicle frame] at time ``t`` [s], vehicle pose
        ``[x, y, z, roll, pitch, yaw]`` and speed [m/s]; kept if ``frame_period_s`` has passed."""
        if t - self._last_frame_t < self.cfg.frame_period_s - 1e-9:
            return
        pose = np.asarray(pose, np.float64).reshape(-1)
        if pose.shape != (6,) or not np.all(np.isfinite(pose)) or not math.isfinite(speed):
            raise ValueError("push_frame: pose must be a finite 6-vector and speed finite")
        with self._lock:
            self._frames.append((float(t), np.array(cloud, np.float32, copy=True), pose, float(speed)))
            self._last_frame_t = float(t)

    # ------------------------------------------------------------------------ labelling
    def settled_labels(self, since: float = -math.inf) -> LabelPoints:
        """Self-labelled world points of the buffer whose cost has settled (time > ``since``)."""
        if self._settled is None or self._settled[0] != self._imu_pushes:
            # the wavelet transform of the whole buffer (~10 ms): once per IMU push, however
            # many callers (the update and the provider's online MSE) ask in one step
            self._settled = (self._imu_pushes, *self._cost.recent(self.cfg.buffer_s, settle_s=self.cfg.settle_s))
        _, t, c = self._settled
        with self._lock:
            traj_t, traj_pose = np.asarray(self._traj_t), np.asarray(self._traj_pose)
        keep = t > since
        if keep.sum() < 2 or len(traj_t) < 2:
            return LabelPoints(np.empty((0, 2)), np.empty(0, np.float32), np.empty(0), np.empty(0, np.float32))
        return make_label_points(traj_t, traj_pose.reshape(-1, 6), t[keep], c[keep], self.cfg.geometry)

    def build_batch(self, frames: list, labels: LabelPoints, label_end: float) -> FrameBatch | None:
        """The update's batch: frames of ``(label_end - M, label_end]`` labelled with the driving
        of that span (the ``window`` labels of meta-training); None if too few cells are labelled."""
        c, grid = self.cfg, self.model.cfg.grid
        t0 = label_end - c.window_s
        inside = [f for f in frames if t0 < f[0] <= label_end]
        if not inside:
            return None
        pick = np.unique(np.linspace(0, len(inside) - 1, min(c.frames, len(inside))).round().astype(int))
        clouds, speeds, costs, masks = [], [], [], []
        for k in pick:
            t, cloud, pose, speed = inside[k]
            cost, mask = rasterise_labels(frame_label_points(labels, pose, t0, label_end), grid)
            if mask.any():
                clouds.append(cloud), speeds.append(speed), costs.append(cost), masks.append(mask)
        if not clouds or sum(int(m.sum()) for m in masks) < c.min_labelled_cells:
            return None
        return make_batch(clouds, np.asarray(speeds), np.stack(costs), np.stack(masks), self.model.cfg, self.normaliser)

    # ------------------------------------------------------------------------ the loop
    def step(self, now: float | None = None) -> None:
        """Call once a control period: submits an update every ``interval_s`` (sync: runs it)."""
        now = self._now if now is None else float(now)
        if now - self._last_submit < self.cfg.interval_s - 1e-9:
            return
        label_end = now - self.cfg.settle_s
        if not self._traj_t or label_end - self._traj_t[0] < 0.5 * self.cfg.window_s:
            return  # not yet half a window of settled driving
        self._last_submit = now
        labels = self.settled_labels(since=label_end - self.cfg.window_s)
        with self._lock:
            job = _Job(now, label_end, list(self._frames), labels)
        if self.cfg.mode == "sync":
            self._run(job, self._epoch)
            return
        with self._lock:
            if self._closed:
                return
            self._job = job  # latest wins: a job not yet started is replaced
            self._wake.notify()
        self._ensure_worker()

    def _ensure_worker(self) -> None:
        if self._thread is not None and self._thread.is_alive():
            return
        if self._thread is not None:
            self.stats.worker_restarts += 1
        self._thread = threading.Thread(target=self._worker, name="metaverse-adapt", daemon=True)
        self._thread.start()

    def _worker(self) -> None:
        try:
            if self.cfg.worker_cpus and hasattr(os, "sched_setaffinity"):
                os.sched_setaffinity(threading.get_native_id(), self.cfg.worker_cpus)
            if self.cfg.worker_nice and hasattr(os, "setpriority"):
                tid = threading.get_native_id()  # on Linux a thread's id names it to setpriority
                os.setpriority(os.PRIO_PROCESS, tid, os.getpriority(os.PRIO_PROCESS, tid) + self.cfg.worker_nice)
            self._serve()
        except BaseException as exc:  # reported in info; the next update restarts the thread
            self.stats.last_error = f"worker died: {type(exc).__name__}: {exc}"
            with self._lock:
                self._running = False
            raise

    def _serve(self) -> None:
        while True:
            with self._lock:
                while self._job is None and not self._closed:
                    self._wake.wait()
                if self._closed:
                    return
                job, self._job, epoch = self._job, None, self._epoch
                self._running = True
            try:
                self._run(job, epoch)
            finally:
                with self._lock:
                    self._running = False

    def _run(self, job: _Job, epoch: int) -> None:
        """One update; every failure keeps the last good weights and is counted."""
        try:
            batch = self.build_batch(job.frames, job.labels, job.label_end)
            if batch is None:
                self.stats.updates_skipped += 1
                return
            t0 = time.perf_counter()
            new, before, after = self._adapt(batch)
            compute = time.perf_counter() - t0
        except Exception as exc:  # noqa: BLE001  the worker must survive any single update
            self.stats.worker_errors += 1
            self.stats.last_error = f"{type(exc).__name__}: {exc}"
            return
        with self._lock:
            if epoch != self._epoch:
                return  # the episode was reset while this update ran
            s = self.stats
            s.last_loss_before, s.last_loss_after, s.last_compute_s = before, after, compute
            if new is None:
                s.updates_rejected += 1
                return
            s.version += 1
            self._published = (s.version, new)
            s.updates_applied += 1
            s.last_update_time = job.label_end
            s.last_delay_s = max(self._now, job.now) - job.label_end
            s.update_times.append(max(self._now, job.now))

    def _adapt(self, batch: FrameBatch) -> tuple[dict | None, float, float]:
        """Adapted weights (or None if rejected) and eq. 3 before / after on the batch."""
        c, m = self.cfg, self._worker_model
        params = self.meta_params
        with torch.no_grad():
            before = float(frame_loss(m, params, batch, self.loss_cfg, nontrav=False))
        try:
            new = adapt(m, params, batch, c.steps, c.lr, c.scope, self.loss_cfg, grad_clip=c.grad_clip)
        except FloatingPointError:
            return None, before, math.nan
        with torch.no_grad():
            after = float(frame_loss(m, new, batch, self.loss_cfg, nontrav=False))
            delta = math.sqrt(sum(float(((new[n] - params[n]) ** 2).sum()) for n in self._names))
        ok = (math.isfinite(after) and math.isfinite(delta) and delta <= c.max_update_norm
              and after <= c.max_loss_ratio * max(before, 1e-6)
              and all(bool(torch.isfinite(new[n]).all()) for n in self._names))
        return ({n: new[n].detach().clone() for n in self._names} if ok else None), before, after

    # ----------------------------------------------------------------------- inference
    def _sync_inference_weights(self) -> None:
        with self._lock:
            version, params = self._published
        if version == self._loaded_version:
            return
        with torch.no_grad():
            own = dict(self.model.named_parameters())
            for n, p in params.items():
                own[n].copy_(p)
        self._loaded_version = version

    @property
    def loaded_version(self) -> int:
        """The weights version the last :meth:`predict` used."""
        return self._loaded_version

    def predict(self, cloud: np.ndarray, speed: float, speeds: tuple[float, ...] = ()) -> Prediction:
        """The network's maps for one sweep with the newest published weights (never a mix);
        ``speeds`` [m/s]: the cost at each of them too (``Prediction.mu_at``)."""
        self._sync_inference_weights()
        return self.model.predict([cloud], [speed], speeds)

    def wait_idle(self, timeout: float = 30.0) -> bool:
        """Block until no update is pending or running (tests, benchmarks); True if idle."""
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            with self._lock:
                if self._job is None and not self._running:
                    return True
            time.sleep(0.005)
        return False

    @property
    def worker_alive(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def close(self) -> None:
        """Stop the worker thread (idempotent)."""
        with self._lock:
            self._closed = True
            self._job = None
            self._wake.notify_all()
        if self._thread is not None:
            self._thread.join(timeout=10.0)
            self._thread = None

    def __del__(self) -> None:  # a forgotten close() must not leave a thread waiting forever
        try:
            self.close()
        except Exception:  # noqa: BLE001
            pass


__all__ = ["OnlineConfig", "OnlineAdapter", "AdaptationStats", "MODES"]
