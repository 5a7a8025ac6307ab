"""SMPPI in its own process, with a deadline: the planner of a real-time loop.

The env (simulator, LiDAR, cost map, adaptation worker) and the planner share one Python
process badly: their threads take turns on one interpreter lock.  :class:`PlannerProcess` runs an
:class:`~controllers.smppi_controller.SMPPIController` in a child process instead.  The
observation goes to it through shared memory (two slots, written alternately; the child copies a
slot out as soon as it is told about it), the plan comes back through a pipe: the action to apply
and the actions the plan holds for the steps after it.

``request(obs)`` hands an observation over and returns at once; ``collect()`` waits for the
answer until the request's deadline (``deadline_s`` after ``request``, by default one control
period) and never longer.  A loop that plans while the simulator steps passes the action being
applied meanwhile, ``request(obs, committed_action=a_k)``: the planner then plans from one period
ahead (``SMPPIController.act``) and the answer is the action for the period after ``a_k``.  A late
answer is not waited for: ``collect`` returns the next action of the newest plan it has (the previous plan's next action, then the one after, ...), and when a plan
is used up, its last steering with full braking.  A dead planner (killed, crashed) is started
again in the background; until it answers, the same fallback applies.  ``close()`` stops the child
and leaves no process behind.

The child is a ``spawn`` process (no fork of the parent's threads and locks); it builds its
controller from a picklable :class:`PlannerSpec` and sets its own torch thread count and, if
given, its CPU affinity, so that the planner and the env do not oversubscribe the cores.
"""
from __future__ import annotations

import multiprocessing as mp
import os
import time
from dataclasses import dataclass, field
from typing import Mapping, Optional

import numpy as np

from controllers.dynamics.bicycle import BicycleConfig
from controllers.sample_budget import SampleBudget, SampleBudgetConfig
from controllers.smppi_controller import ControllerConfig, SMPPIController

BRAKE = -1.0  # longitudinal action of the fallback once a plan is used up (full braking)


@dataclass(frozen=True)
class PlannerSpec:
    """Everything the child needs to build the controller (picklable)."""

    config: ControllerConfig = field(default_factory=ControllerConfig)
    dynamics: str = "bicycle"  # "bicycle" (the kinematic model of ``bicycle``) or a path to ensemble weights
    bicycle: BicycleConfig = field(default_factory=BicycleConfig)
    seed: int = 0  # seed of the controller's sampling generator (torch.Generator)
    threads: int = 1  # torch intra-op threads of the planner process
    cpus: tuple[int, ...] = ()  # CPU affinity of the planner process (empty: inherit the parent's)
    device: str = "cpu"  # torch device of the controller and its dynamics, e.g. "cuda"
    # K fitted to an act() time budget (controllers.sample_budget), the configured K its ceiling;
    # None: the configured K on every call, however long it takes
    sample_budget: Optional[SampleBudgetConfig] = None
    # keep freed memory in the planner process (traversability.process_memory); act()'s gain was
    # not told from the measured host's noise (docs/PERFORMANCE.md)
    keep_freed_memory: bool = True

    def __post_init__(self) -> None:
        if not (isinstance(self.threads, int) and self.threads >= 1):
            raise ValueError(f"PlannerSpec.threads must be an int >= 1, got {self.threads!r}")
        if not isinstance(self.keep_freed_memory, bool):
            raise ValueError(f"PlannerSpec.keep_freed_memory must be a bool, got {self.keep_freed_memory!r}")
        if self.sample_budget is not None:
            if not isinstance(self.sample_budget, SampleBudgetConfig):
                raise ValueError(f"PlannerSpec.sample_budget must be a SampleBudgetConfig or None, "
                                 f"got {self.sample_budget!r}")
            try:  # the budget's own rule, checked here so that the parent, not the child, refuses it
                SampleBudget(self.config.smppi.num_samples, self.sample_budget)
            except ValueError as e:
                raise ValueError(f"PlannerSpec.sample_budget (for the configured K): {e}") from None


def build_controller(spec: PlannerSpec) -> SMPPIController:
    """The controller ``spec`` describes (also what the child process runs)."""
    import torch

    if spec.dynamics == "bicycle":
        from controllers.dynamics.bicycle import KinematicBicycle

        model = KinematicBicycle(spec.bicycle)
    else:
        from controllers.dynamics.checkpoint import load_ensemble

        model = load_ensemble(spec.dynamics, map_location=spec.device)
    device = torch.device(spec.device)
    generator = torch.Generator(device=device).manual_seed(spec.seed)
    return SMPPIController(spec.config, model, device=device, generator=generator)


Layout = dict  # observation key -> (shape tuple, numpy dtype string)


def observation_layout(space) -> Layout:
    """``{key: (shape, dtype)}`` of a gymnasium ``Dict`` observation space or of one observation."""
    items = space.spaces.items() if hasattr(space, "spaces") else space.items()
    return {k: (tuple(np.shape(v)), np.dtype(v.dtype).str) for k, v in items}


class _Slots:
    """Two shared-memory copies of one observation layout."""

    def __init__(self, layout: Layout, buffers: list) -> None:
        self.views = []
        for buf in buffers:
            views, offset = {}, 0
            for key, (shape, dtype) in layout.items():
                n = int(np.prod(shape, dtype=np.int64)) * np.dtype(dtype).itemsize
                views[key] = np.frombuffer(buf, dtype=dtype, count=int(np.prod(shape)), offset=offset).reshape(shape)
                offset += n
            self.views.append(views)

    @staticmethod
    def nbytes(layout: Layout) -> int:
        return sum(int(np.prod(s, dtype=np.int64)) * np.dtype(d).itemsize for s, d in layout.values())


def _serve(spec: PlannerSpec, layout: Layout, buffers: list, conn) -> None:
    """The child: build the controller, then answer requests until told to stop."""
    if spec.cpus and hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, spec.cpus)
    if spec.keep_freed_memory:
        from traversability.process_memory import keep_freed_memory

        keep_freed_memory()
    import torch

    torch.set_num_threads(spec.threads)
    slots = _Slots(layout, buffers)
    controller = build_controller(spec)
    budget = (SampleBudget(spec.config.smppi.num_samples, spec.sample_budget)
              if spec.sample_budget is not None else None)
    warm = False  # the first call allocates the samples' buffers: its time says nothing of the host
    conn.send(("ready", os.getpid()))
    while True:
        try:
            msgs = [conn.recv()]
            while conn.poll():
                msgs.append(conn.recv())
        except (EOFError, OSError):
            return
        request = None
        for msg in msgs:  # resets in order; of the plan requests only the newest counts
            if msg[0] == "stop":
                return
            if msg[0] == "reset":
                controller.reset()
                request = None
            elif msg[0] == "plan":
                request = msg
        if request is None:
            continue
        _, seq, slot, committed = request
        obs = {k: v.copy() for k, v in slots.views[slot].items()}
        samples = controller.optimizer.config.num_samples
        if budget is not None:
            samples = budget.samples
            controller.optimizer.set_num_samples(samples)
        t0 = time.perf_counter()
        try:
            action = controller.act(obs, committed_action=committed)
            plan = controller.optimizer.A.detach().cpu().numpy().astype(np.float32)
            secs = time.perf_counter() - t0
            if budget is not None and warm:
                budget.observe(secs)
            warm = True
            conn.send(("plan", seq, action, plan, secs, samples, committed is not None))
        except Exception as exc:  # noqa: BLE001  reported to the parent, which falls back
            conn.send(("error", seq, f"{type(exc).__name__}: {exc}"))


@dataclass
class PlannerStats:
    requests: int = 0
    on_time: int = 0  # answers collected before their deadline
    late: int = 0  # steps that applied a fallback action
    restarts: int = 0  # planner processes started again after one died
    errors: list[str] = field(default_factory=list)  # exceptions the planner reported
    compute_s: list[float] = field(default_factory=list)  # planner-side act() time of each answer
    samples: list[int] = field(default_factory=list)  # K each answer was planned with

    @property
    def late_share(self) -> float:
        return self.late / self.requests if self.requests else 0.0


class PlannerProcess:
    """``PlannerProcess(spec, layout)``; ``request(obs[, committed_action])`` + ``collect()`` (or
    ``act(obs)``); ``reset()``; ``close()``.  ``deadline_s``: seconds from ``request`` to the latest
    ``collect`` return (the control period of a real-time loop).

    Steps are counted in requests: the answer to request ``n`` is for step ``n`` (applied at once)
    or, with a committed action, for step ``n + 1`` (applied after the committed one), and its
    plan holds the actions of the steps after that; a late answer is replaced by the newest plan's
    action for the step the last request is for."""

    def __init__(self, spec: PlannerSpec, layout: Layout, deadline_s: float = 0.1,
                 start_timeout_s: float = 120.0) -> None:
        if not deadline_s > 0:
            raise ValueError(f"deadline_s must be > 0, got {deadline_s!r}")
        self.spec, self.layout, self.deadline_s = spec, dict(layout), float(deadline_s)
        self._ctx = mp.get_context("spawn")
        nbytes = max(_Slots.nbytes(self.layout), 1)
        self._buffers = [self._ctx.RawArray("B", nbytes) for _ in range(2)]
        self._slots = _Slots(self.layout, self._buffers)
        self.stats = PlannerStats()
        self._seq = 0
        self._pending: Optional[tuple[int, float]] = None  # (seq, deadline) of the open request
        self._step = 0  # the step the last request's answer is for (seq, or seq + 1 with a committed action)
        self._plan = np.array([[0.0, BRAKE]], np.float32)  # the newest plan (actions of the coming steps)
        self._plan_seq = 0  # the request the newest plan answers
        self._plan_step = 0  # the step of the newest plan's entry 0 (its entry j is for step + j)
        self._reset_seq = 0  # answers to requests up to this one belong to an earlier episode
        self._proc = None
        self._conn = None
        self._ready = False
        self._start()
        self._wait_ready(start_timeout_s)

    # -------------------------------------------------------------------- process
    def _start(self) -> None:
        parent, child = self._ctx.Pipe()
        self._proc = self._ctx.Process(target=_serve, args=(self.spec, self.layout, self._buffers, child),
                                       daemon=True, name="smppi-planner")
        self._proc.start()
        child.close()
        self._conn, self._ready = parent, False

    def _wait_ready(self, timeout: float) -> None:
        end = time.perf_counter() + timeout
        while not self._ready:
            if not self._receive(max(end - time.perf_counter(), 0.0)):
                if not self.alive:
                    raise RuntimeError(f"the planner process exited with code {self._proc.exitcode} while starting")
                if time.perf_counter() >= end:
                    raise TimeoutError(f"the planner process was not ready within {timeout} s")

    @property
    def alive(self) -> bool:
        return self._proc is not None and self._proc.is_alive()

    @property
    def pid(self) -> Optional[int]:
        return self._proc.pid if self._proc is not None else None

    def _restart_if_dead(self) -> None:
        if self._proc is not None and not self._proc.is_alive():
            self._conn.close()
            self._proc.join(timeout=1.0)
            self.stats.restarts += 1
            self._start()
            self._pending = None

    def _receive(self, timeout: float) -> bool:
        """Handle one message if one comes within ``timeout`` s; False if none came."""
        try:
            if not self._conn.poll(timeout):
                return False
            msg = self._conn.recv()
        except (EOFError, OSError):
            return False
        if msg[0] == "ready":
            self._ready = True
        elif msg[0] == "plan":
            _, seq, action, plan, secs, samples, ahead = msg
            self.stats.compute_s.append(float(secs))
            self.stats.samples.append(int(samples))
            if seq > self._reset_seq:
                # entry j of the plan is for the j-th step after the one its request's answer is for
                self._plan = np.concatenate([np.asarray(action, np.float32)[None], plan]).astype(np.float32)
                self._plan_seq, self._plan_step = seq, seq + int(ahead)
        elif msg[0] == "error":
            self.stats.errors.append(msg[2])
        return True

    # -------------------------------------------------------------------- control
    def request(self, observation: Mapping, committed_action=None) -> None:
        """Hand ``observation`` to the planner and return at once; ``committed_action`` (2,): the
        action applied while the planner plans (the answer is then for the period after it)."""
        if committed_action is not None:
            committed_action = np.asarray(committed_action, np.float32)
            if committed_action.shape != (2,) or not np.isfinite(committed_action).all():
                raise ValueError(f"committed_action must be 2 finite numbers, got {committed_action!r}")
        self._restart_if_dead()
        self._seq += 1
        slot = self._seq % 2
        for key, view in self._slots.views[slot].items():
            if key not in observation:
                raise ValueError(f"observation lacks {key!r}")
            value = np.asarray(observation[key])
            if value.shape != view.shape:
                raise ValueError(f"observation[{key!r}] has shape {value.shape}, the layout {view.shape}")
            view[...] = value
        self._pending = (self._seq, time.perf_counter() + self.deadline_s)
        self._step = self._seq + (committed_action is not None)
        self.stats.requests += 1
        if self._ready:
            try:
                self._conn.send(("plan", self._seq, slot, committed_action))
            except (BrokenPipeError, OSError):
                pass  # dead: restarted at the next request; this one falls back

    def collect(self, wait_s: Optional[float] = None) -> np.ndarray:
        """The action for the last request: the planner's if it answers before the deadline
        (``wait_s`` s after the request instead, if given), otherwise the fallback; never later."""
        if self._pending is None:
            raise RuntimeError("collect() without a request()")
        seq, deadline = self._pending
        if wait_s is not None:
            deadline += wait_s - self.deadline_s
        while True:
            left = deadline - time.perf_counter()
            if not self._receive(max(left, 0.0)):
                break
            if self._plan_seq == seq:
                self._pending = None
                self.stats.on_time += 1
                return self.fallback_action()
            if left <= 0:
                break
        self._pending = None
        self.stats.late += 1
        self._restart_if_dead()
        return self.fallback_action()

    def fallback_action(self) -> np.ndarray:
        """The newest plan's action for the step the last request is for (its entry 0 when the plan
        answers that request), or once the plan is used up its last steering and full braking."""
        j = self._step - self._plan_step
        if j < len(self._plan):
            return self._plan[j].copy()
        return np.array([self._plan[-1, 0], BRAKE], np.float32)

    def act(self, observation: Mapping) -> np.ndarray:
        """``request`` then ``collect``: a deadline-bounded ``SMPPIController.act``."""
        self.request(observation)
        return self.collect()

    def reset(self) -> None:
        """Reset the planner's controller (new episode) and drop the fallback plan."""
        self._pending = None
        self._plan, self._plan_seq = np.array([[0.0, BRAKE]], np.float32), self._seq
        self._plan_step = self._step = self._seq
        self._reset_seq = self._seq
        if self._ready and self.alive:
            try:
                self._conn.send(("reset",))
            except (BrokenPipeError, OSError):
                pass

    def close(self) -> None:
        """Stop the planner process (idempotent); no process is left behind."""
        if self._proc is None:
            return
        try:
            self._conn.send(("stop",))
        except (BrokenPipeError, OSError):
            pass
        self._proc.join(timeout=5.0)
        if self._proc.is_alive():
            self._proc.kill()
            self._proc.join(timeout=5.0)
        self._conn.close()
        self._proc = None

    def __enter__(self) -> "PlannerProcess":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __del__(self) -> None:
        try:
            self.close()
        except Exception:  # noqa: BLE001  interpreter shutdown
            pass
