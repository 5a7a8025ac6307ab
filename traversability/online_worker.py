"""The on-vehicle adaptation worker (metaverse.tex Sec. III-B, Algorithm 1's deployment phase).

:class:`OnlineAdapter` feeds the self-labelling queues (:class:`~traversability.online_labels.SelfLabelQueues`)
and every ``interval_s`` submits an update on the last ``window_s`` (M) seconds of settled labels;
the inner loop :func:`traversability.adapt.adapt` then runs from the **meta-learned** weights on
those frames (as at meta-test time: each update starts from theta*, not from the previous update),
and the adapted weights are published.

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

import atexit
import copy
import dataclasses
import math
import os
import threading
import time
import weakref
from dataclasses import dataclass, field
from typing import Any, NamedTuple

import numpy as np
import torch

from .adapt import adapt, adapted_names, frame_loss
from .labels import LabelPoints, VehicleGeometry
from .model.batch import FrameBatch
from .model.loss import LossConfig
from .model.network import MetaVerseNet, Prediction
from .normalise import CostNormaliser, as_normaliser
from .online_config import OnlineConfig
from .online_labels import SelfLabelQueues, UpdateJob, build_update_batch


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


class PublishedWeights(NamedTuple):
    """One published version of the adapted parameters, immutable once published."""

    version: int  # 0: the meta-learned weights
    params: dict  # name -> tensor, the adapted parameters (the meta-learned ones for version 0)
    delay_s: float  # s (driving clock) from the newest label these weights used to their publication; NaN for 0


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
        self._job: UpdateJob | None = None
        self._running = False
        self._closed = False
        self._thread: threading.Thread | None = None
        self._epoch = 0  # bumped by every reset that drops the weights: results of older jobs are dropped
        self.reset(force=True)

    def set_geometry(self, geometry: VehicleGeometry) -> None:
        """The vehicle's wheel layout for the self-labels, from the next :meth:`reset` on."""
        if not isinstance(geometry, VehicleGeometry):
            raise TypeError(f"set_geometry needs a VehicleGeometry, got {type(geometry).__name__}")
        self.cfg = dataclasses.replace(self.cfg, geometry=geometry)

    # ------------------------------------------------------------------------- episode
    def reset(self, force: bool = False) -> None:
        """Forget the queues; return to the meta-learned weights (if ``reset_per_episode``)."""
        with self._lock:
            self._job = None
            self.queues = SelfLabelQueues(self.cfg, self.imu_rate, self._lock)
            self._last_submit = -math.inf
            if force or self.cfg.reset_per_episode:
                self._published = PublishedWeights(0, self.meta_params, math.nan)
                self.stats = AdaptationStats()
                self._epoch += 1
        self._loaded = PublishedWeights(-1, {}, math.nan)
        self._sync_inference_weights()

    # -------------------------------------------------------------------------- inputs
    def push_motion(self, imu: np.ndarray, poses: np.ndarray) -> None:
        """IMU rows ``(n, 7)`` [t, ax, ay, az, wx, wy, wz] (specific force m/s^2, rad/s) and poses
        ``(m, 7)`` [t, x, y, z, roll, pitch, yaw] (world, m / rad) of one control period."""
        self.queues.push_motion(imu, poses)

    def push_frame(self, t: float, cloud: np.ndarray, pose: np.ndarray, speed: float) -> None:
        """A LiDAR sweep ``cloud (N, 3)`` [m, vehicle frame] at time ``t`` [s], vehicle pose
        ``[x, y, z, roll, pitch, yaw]`` and speed [m/s]; kept if ``frame_period_s`` has passed."""
        self.queues.push_frame(t, cloud, pose, speed)

    @property
    def _now(self) -> float:
        """Driving clock [s]: the newest pose time pushed this episode (0 before the first)."""
        return self.queues.now

    # ------------------------------------------------------------------------ labelling
    def settled_labels(self, since: float = -math.inf) -> LabelPoints:
        """Self-labelled world points of the buffer whose cost has settled (time > ``since`` [s])."""
        return self.queues.settled_labels(since)

    def build_batch(self, frames: list, labels: LabelPoints, label_end: float) -> FrameBatch | None:
        """The update's batch: frames of ``(label_end - M, label_end]`` [s] labelled with the driving
        of that span (the ``window`` labels of meta-training); None if too few cells are labelled."""
        return build_update_batch(frames, labels, label_end, self.cfg, self.model.cfg, self.normaliser)

    # ------------------------------------------------------------------------ the loop
    def step(self, now: float | None = None) -> None:
        """Call once a control period: submits an update every ``interval_s`` (sync: runs it)."""
        now = self._now if now is None else float(now)
        if now - self._last_submit < self.cfg.interval_s - 1e-9:
            return
        label_end = now - self.cfg.settle_s
        if not self.queues.traj_t or label_end - self.queues.traj_t[0] < 0.5 * self.cfg.window_s:
            return  # not yet half a window of settled driving
        self._last_submit = now
        labels = self.settled_labels(since=label_end - self.cfg.window_s)
        with self._lock:
            job = UpdateJob(now, label_end, list(self.queues.frames), labels)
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
        """Start the worker thread if none is alive (a restart is counted)."""
        if self._thread is not None and self._thread.is_alive():
            return
        if self._thread is not None:
            self.stats.worker_restarts += 1
        self._thread = threading.Thread(target=self._worker, name="metaverse-adapt", daemon=True)
        _RUNNING.add(self)
        self._thread.start()

    def _worker(self) -> None:
        """The worker thread: pinned and niced as configured, then :meth:`_serve` until closed."""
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
        """Run the latest submitted job, one at a time, until :meth:`close`."""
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

    def _run(self, job: UpdateJob, epoch: int) -> None:
        """One update; every failure keeps the last good weights and is counted."""
        try:
            batch = self.build_batch(job.frames, job.labels, job.label_end)
            if batch is None:
                self.stats.updates_skipped += 1
                return
            t0 = time.perf_counter()
            new, before, after = self._adapt(batch)
            compute = time.perf_counter() - t0
        except _Closed:
            return  # closed mid-update: nothing is published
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
            published = max(self._now, job.now)
            self._published = PublishedWeights(s.version, new, published - job.label_end)
            s.updates_applied += 1
            s.last_update_time, s.last_delay_s = job.label_end, self._published.delay_s
            s.update_times.append(published)

    def _stop_if_closed(self, step: int, loss: float) -> None:
        """``adapt``'s per-step hook: once :meth:`close` was called the update is abandoned at the
        next inner step, so that close() (and the exit hook below) never waits for a long update
        and the thread is out of torch before the interpreter tears it down."""
        if self._closed:
            raise _Closed

    def _adapt(self, batch: FrameBatch) -> tuple[dict | None, float, float]:
        """Adapted weights (or None if rejected) and eq. 3 before / after on the batch."""
        c, m = self.cfg, self._worker_model
        params = self.meta_params
        batch = batch.to(m.device)  # the labels are built on the CPU; the inner loop runs where the network is
        with torch.no_grad():
            before = float(frame_loss(m, params, batch, self.loss_cfg, nontrav=False))
        try:
            new = adapt(m, params, batch, c.steps, c.lr, c.scope, self.loss_cfg, grad_clip=c.grad_clip,
                        on_step=self._stop_if_closed)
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
        """Copy the newest published weights into the inference model (between two predictions)."""
        with self._lock:
            published = self._published
        if published.version == self._loaded.version:
            return
        with torch.no_grad():
            own = dict(self.model.named_parameters())
            for n, p in published.params.items():
                own[n].copy_(p)
        self._loaded = published

    @property
    def loaded_version(self) -> int:
        """The weights version the last :meth:`predict` used."""
        return self._loaded.version

    @property
    def loaded_delay_s(self) -> float:
        """s (driving clock) from the newest label of the weights the last :meth:`predict` used to
        their publication; NaN for the meta-learned weights. Unlike ``stats.last_delay_s`` (the
        newest publication's), it belongs to the weights in use even when a newer version was
        published after that prediction."""
        return self._loaded.delay_s

    def predict(self, cloud: np.ndarray, speed: float, speeds: tuple[float, ...] = ()) -> Prediction:
        """The network's maps for one sweep with the newest published weights (never a mix);
        ``speeds`` [m/s]: the cost at each of them too (``Prediction.mu_at``). With
        ``OnlineConfig.sigma = "meta"`` and adapted weights in use, sigma is the meta-learned one."""
        self._sync_inference_weights()
        return self.model.predict([cloud], [speed], speeds, sigma_params=self._sigma_params())

    def _sigma_params(self) -> dict[str, torch.Tensor] | None:
        """The meta-learned sigma's parameters where ``OnlineConfig.sigma = "meta"`` and adapted
        weights are in use, else None (call after :meth:`_sync_inference_weights`)."""
        meta_sigma = self.cfg.sigma == "meta" and self._loaded.version != 0
        return {n: self.meta_params[n] for n in self._names} if meta_sigma else None

    @property
    def adapts_head_only(self) -> bool:
        """Whether every adapted parameter is the head's (``scope = "head"``): then the pillar
        net, the U-Net and the non-traversability branch keep the checkpoint's weights."""
        return set(self._names) <= set(adapted_names(self.model, "head"))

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
        """Whether the worker thread runs."""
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
        _RUNNING.discard(self)

    def __del__(self) -> None:  # a forgotten close() must not leave a thread waiting forever
        try:
            self.close()
        except Exception:  # noqa: BLE001
            pass


class _Closed(Exception):
    """Raised inside an update's inner loop once its adapter is closed."""


# Adapters whose worker thread was started and not closed. The thread is a daemon, but one still
# inside a torch call when the interpreter tears torch down aborts the process ("terminate called
# without an active exception"): an env the user never closed is closed at exit instead.
_RUNNING: "weakref.WeakSet[OnlineAdapter]" = weakref.WeakSet()


@atexit.register
def _close_running_adapters() -> None:
    for adapter in list(_RUNNING):
        try:
            adapter.close()
        except Exception:  # noqa: BLE001  exit must go on
            pass


__all__ = ["OnlineAdapter", "AdaptationStats"]


def shares_dense(adapters: list[OnlineAdapter]) -> bool:
    """Whether ``adapters`` can share one batched pillar net, U-Net and non-traversability pass:
    each adapts its head only, and their networks hold the same weights everywhere else (the same
    checkpoint, the same configuration)."""
    if not adapters or not all(a.adapts_head_only for a in adapters):
        return False
    first = adapters[0].model
    head = set(adapted_names(first, "head"))
    shared = {n: p for n, p in first.named_parameters() if n not in head}
    for a in adapters[1:]:
        if a.model.cfg != first.cfg or a.model.device != first.device:
            return False
        own = dict(a.model.named_parameters())
        if any(not torch.equal(own[n], p) for n, p in shared.items()):
            return False
    return True


def predict_shared(adapters: list[OnlineAdapter], clouds: list[np.ndarray], speeds: list[float],
                   levels: tuple[float, ...] = (), checked: bool = False) -> list[Prediction]:
    """:meth:`OnlineAdapter.predict` for several adapters at once (one frame each, e.g. the envs of
    a vector env): the pillars, the U-Net and the non-traversability branch run once on the batch
    of all frames, then each adapter's own (adapted) head on its frame's features. The same maps
    as one :meth:`~OnlineAdapter.predict` per adapter, to float rounding (a convolution over a batch
    may sum in another order). Falls back to one call per adapter where :func:`shares_dense` does
    not hold (``checked=True``: the caller has verified it)."""
    if len(adapters) != len(clouds) or len(clouds) != len(speeds):
        raise ValueError(f"predict_shared: {len(adapters)} adapters, {len(clouds)} clouds, {len(speeds)} speeds")
    if len(adapters) <= 1 or not (checked or shares_dense(adapters)):
        return [a.predict(c, s, levels) for a, c, s in zip(adapters, clouds, speeds)]
    for a in adapters:
        a._sync_inference_weights()
    m0 = adapters[0].model
    p = m0.pillarize(clouds)
    dense, nt = m0.shared_maps(p)
    out = []
    for i, a in enumerate(adapters):
        mu, sigma, mu_at = a.model.head_maps(p, [speeds[i]], dense[i:i + 1], levels, a._sigma_params())
        out.append(Prediction(mu, sigma, nt[i:i + 1], p.occupied[i:i + 1], mu_at).cpu())
    return out
