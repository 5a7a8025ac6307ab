"""Checkpoints of the METAVerse network: one file carries weights, the model config, its preset
name, the label normalisation (:class:`traversability.normalise.CostNormaliser`, under
``label_transform``; files from before it carry only ``label_scale``, read as a linear one), the
training config and, while training, the optimiser and progress to resume from. ``load_checkpoint``
puts the normaliser object in ``payload["normaliser"]``.

Writes are atomic (temporary file, fsync, ``os.replace``). Loading uses
``torch.load(weights_only=True)``; a truncated, foreign or mismatched file raises
:class:`CheckpointError` (a ``ValueError``) whose message starts with the path and says what is wrong.
"""
from __future__ import annotations

import dataclasses
import os
from pathlib import Path
from typing import Any

import torch

from ..normalise import CostNormaliser, as_normaliser
from ..atomic import atomic_path
from .config import ModelConfig, model_preset
from .network import MetaVerseNet

FORMAT = "offroad-metaverse-model"
VERSION = 1
KINDS = ("baseline", "metaverse", "pointwise")  # pointwise: the point-wise baseline (no dense context)


WEIGHTS_DIR = Path(__file__).resolve().parents[1] / "weights"


def shipped_path(kind: str, preset: str = "cpu") -> Path:
    """Where the package keeps its trained weights: ``traversability/weights/<kind>_<preset>.pt``
    (docs/MODEL_CARD.md)."""
    if kind not in KINDS:
        raise ValueError(f"checkpoint kind must be one of {KINDS}, got {kind!r}")
    return WEIGHTS_DIR / f"{kind}_{preset}.pt"


def load_shipped(kind: str = "metaverse", preset: str = "cpu") -> tuple["MetaVerseNet", dict]:
    """The shipped weights of ``kind`` ("metaverse", "baseline" or "pointwise") and ``preset``."""
    return load_checkpoint(shipped_path(kind, preset), preset=preset, kind=kind)


class CheckpointError(ValueError):
    """A checkpoint that cannot be used; the message starts with the file's path."""


def save_checkpoint(path: str | os.PathLike, model: MetaVerseNet, *, kind: str, preset: str,
                    normaliser: "CostNormaliser | float | None" = None, label_scale: float | None = None,
                    train_config: dict | None = None, extra: dict[str, Any] | None = None) -> Path:
    """Atomically write ``model`` and its metadata to ``path``. ``normaliser``: the label
    normalisation the model was trained in (``label_scale=s`` is short for a linear one).
    ``extra`` (e.g. optimiser state, step, epoch) must be loadable with ``weights_only=True``."""
    if kind not in KINDS:
        raise ValueError(f"checkpoint kind must be one of {KINDS}, got {kind!r}")
    if (normaliser is None) == (label_scale is None):
        raise ValueError("save_checkpoint: give exactly one of normaliser and label_scale")
    norm = as_normaliser(normaliser if normaliser is not None else label_scale)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    payload = {"format": FORMAT, "version": VERSION, "kind": kind, "preset": preset,
               "model_config": model.cfg.to_dict(), "label_scale": float(norm.c_ref),
               "label_transform": norm.to_dict(),
               "state_dict": {k: v.detach().cpu() for k, v in model.state_dict().items()},
               "train_config": train_config or {}, "extra": extra or {}}
    with atomic_path(path) as tmp:
        torch.save(payload, tmp)
    return path


def resolve_device(name: str, field: str = "device") -> torch.device:
    """``torch.device(name)``, checked: a ``ValueError`` naming ``field`` where the name is not a
    device or where it asks for CUDA on a machine without it (never a failure mid-episode)."""
    try:
        dev = torch.device(name)
    except (RuntimeError, TypeError) as e:
        raise ValueError(f"{field}: {name!r} is not a torch device ({e})") from e
    if dev.type == "cuda":
        if not torch.cuda.is_available():
            raise ValueError(f"{field}: {name!r} asked for, but torch sees no CUDA device on this machine")
        if dev.index is not None and dev.index >= torch.cuda.device_count():
            raise ValueError(f"{field}: {name!r} asked for, but torch sees {torch.cuda.device_count()} CUDA devices")
    elif dev.type != "cpu":
        raise ValueError(f"{field}: {name!r}: only 'cpu' and 'cuda[:N]' are supported")
    return dev


def load_checkpoint(path: str | os.PathLike, *, preset: str | None = None, kind: str | None = None,
                    map_location: str | torch.device = "cpu") -> tuple[MetaVerseNet, dict]:
    """Load ``(model, payload)``. ``preset`` / ``kind``, if given, must match the file's."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"{path}: no such checkpoint file")
    try:
        payload = torch.load(path, map_location=map_location, weights_only=True)
    except Exception as e:  # truncated zip, pickle of a foreign class, not a torch file at all
        raise CheckpointError(f"{path}: not a readable checkpoint ({type(e).__name__}: {e})") from e
    if not isinstance(payload, dict) or payload.get("format") != FORMAT:
        raise CheckpointError(f"{path}: not an {FORMAT} checkpoint (foreign file)")
    if payload.get("version") != VERSION:
        raise CheckpointError(f"{path}: unsupported checkpoint version {payload.get('version')!r}")
    for key in ("kind", "preset", "model_config", "label_scale", "state_dict"):
        if key not in payload:
            raise CheckpointError(f"{path}: checkpoint lacks {key!r}")
    if preset is not None and payload["preset"] != preset:
        raise CheckpointError(f"{path}: checkpoint of preset {payload['preset']!r}, expected {preset!r}")
    if kind is not None and payload["kind"] != kind:
        raise CheckpointError(f"{path}: checkpoint of kind {payload['kind']!r}, expected {kind!r}")
    try:
        cfg = ModelConfig.from_dict(payload["model_config"])
    except (TypeError, ValueError) as e:
        raise CheckpointError(f"{path}: bad model config ({e})") from e
    if payload["preset"] in ("paper", "cpu", "tiny") and cfg != dataclasses.replace(
            model_preset(payload["preset"]), context=cfg.context, nontrav_rays=cfg.nontrav_rays,
            sensor_origin=cfg.sensor_origin):
        raise CheckpointError(f"{path}: model config differs from preset {payload['preset']!r}")
    try:
        payload["normaliser"] = (CostNormaliser.from_dict(payload["label_transform"]) if "label_transform" in payload
                                 else as_normaliser(float(payload["label_scale"])))
    except (TypeError, ValueError) as e:
        raise CheckpointError(f"{path}: bad label normalisation ({e})") from e
    model = MetaVerseNet(cfg)
    try:
        model.load_state_dict(payload["state_dict"], strict=True)
    except RuntimeError as e:
        raise CheckpointError(f"{path}: weights do not fit the model config ({e})") from e
    bad = [k for k, v in payload["state_dict"].items() if v.is_floating_point() and not torch.isfinite(v).all()]
    if bad:
        raise CheckpointError(f"{path}: non-finite weights in {bad[:3]}")
    return model.to(map_location), payload
