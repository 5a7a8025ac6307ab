"""Settings of one training run of the METAVerse network (the non-meta baseline or METAVerse,
MAML Algorithm 1): :class:`TrainConfig`, with its sizes per preset (docs/METAVERSE.md).
"""
from __future__ import annotations

from dataclasses import dataclass

from .meta import MetaConfig
from .model.config import CONTEXTS, model_preset
from .model.loss import LossConfig

MODES = ("baseline", "meta")


@dataclass(frozen=True)
class TrainConfig:
    """What one training run does. ``for_preset`` gives the sizes per preset (docs/METAVERSE.md)."""

    mode: str = "meta"  # "baseline" (FrameDataset, no meta-objective) or "meta" (MAML)
    preset: str = "cpu"  # model preset name
    context: str = "unet"  # the network's dense context: "unet" (METAVerse, the baseline) or "pointwise"
    epochs: int = 60  # passes over the (sub-sampled) training windows / frames
    steps_per_epoch: int = 0  # outer steps per epoch; 0 = a full pass over the training windows
    tasks_per_step: int = 16  # N (meta) ; frames per step for the baseline = tasks_per_step * n_frames
    n_frames: int = 8  # LiDAR frames per meta-train and per meta-eval window (paper: 8)
    window_s: float = 8.0  # s, M = K: spans of the meta-train (past) and meta-eval (future) windows (paper: 8)
    outer_lr: float = 3e-4  # beta, Adam
    grad_clip: float = 1.0  # max L2 norm of each (meta-)gradient step; 0 = off (the paper does not say)
    inner_grad_clip: float = 0.0  # max L2 norm of an inner-loop gradient; 0 = off (paper)
    inner_lr: float = 1e-4  # alpha
    inner_steps: int = 3  # N_A
    first_order: bool = False
    scope: str = "all"  # inner-loop parameters: "all" (paper) or "head"
    anchor: float = 0.0  # meta: weight of the unadapted meta-eval loss in each task loss (0 = Algorithm 1)
    init: str = ""  # checkpoint whose weights start the training (e.g. the baseline's); "" = fresh weights
    nontrav_weight: float = 1.0  # PU term weight
    prior: float = 0.9  # PU class prior (traversable share assumed among observed, never-driven cells)
    nll_beta: float = 0.0  # beta-NLL exponent on eq. 3's sigma (model/loss.py), in [0, 1]; 0 = eq. 3
    seed: int = 0
    split_seed: int = 0
    label_transform: str = "log"  # label normalisation fitted on the training labels: "log" or "linear"
    label_quantile: float = 0.995  # "log": the cost that maps to 1 is this quantile of the training labels
    workers: int = 1  # DataLoader worker processes (pillarisation runs there)
    threads: int = 0  # torch intra-op threads in the trainer; 0 = leave torch's default
    checkpoint_minutes: float = 5.0
    max_minutes: float = 0.0  # stop (and checkpoint) after this wall time; 0 = no limit
    val_windows: int = 64  # windows (or frame groups) of the validation split scored after each epoch

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise ValueError(f"TrainConfig.mode must be one of {MODES}, got {self.mode!r}")
        model_preset(self.preset)
        if self.context not in CONTEXTS:
            raise ValueError(f"TrainConfig.context must be one of {CONTEXTS}, got {self.context!r}")
        if self.context == "pointwise" and self.mode != "baseline":
            raise ValueError("TrainConfig.context 'pointwise' is the point-wise baseline: mode must be 'baseline'")
        for name in ("epochs", "tasks_per_step", "n_frames"):
            if getattr(self, name) < 1:
                raise ValueError(f"TrainConfig.{name} must be >= 1, got {getattr(self, name)}")
        if not 0 < self.label_quantile <= 1:
            raise ValueError(f"TrainConfig.label_quantile must be in (0, 1], got {self.label_quantile}")
        _ = (self.meta, self.loss)  # built once here: their own checks, on the values the training will use

    @classmethod
    def for_preset(cls, mode: str, preset: str, **overrides) -> "TrainConfig":
        """Defaults per preset: ``paper`` = the paper's values; ``cpu`` = sized for 2 cores, <= 60 min;
        ``tiny`` = seconds, for tests."""
        base = {
            "paper": dict(epochs=60, steps_per_epoch=0, tasks_per_step=16, n_frames=8, inner_lr=1e-4),
            "cpu": dict(epochs=100, steps_per_epoch=25, tasks_per_step=4, n_frames=4, window_s=3.0, inner_lr=1e-2,
                        outer_lr=5e-4, inner_grad_clip=10.0, first_order=False, scope="head", anchor=1.0, max_minutes=40.0,
                        val_windows=32, workers=0),
            "tiny": dict(epochs=1, steps_per_epoch=2, tasks_per_step=2, n_frames=2, inner_lr=1e-2, val_windows=2),
        }[preset]
        if preset == "cpu" and mode == "baseline":
            base["max_minutes"] = 55.0  # the baseline from fresh weights; METAVerse then starts from it
        return cls(mode=mode, preset=preset, **{**base, **overrides})

    @property
    def meta(self) -> MetaConfig:
        return MetaConfig(self.inner_steps, self.inner_lr, self.first_order, self.scope, self.inner_grad_clip,
                          self.anchor)

    @property
    def loss(self) -> LossConfig:
        return LossConfig(self.nontrav_weight, self.prior, nll_beta=self.nll_beta)
