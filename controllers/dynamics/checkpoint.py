"""Ensemble weights on disk: ``<path>.pt`` (a ``state_dict``, normalisers included) and
``<path>.json`` (format tag, the ``EnsembleConfig``, optional training provenance).

Loading the shipped weights (``controllers/dynamics/weights/ensemble.{pt,json}``) needs only
this module and the ensemble, not the trainer (controllers/dynamics/training.py).
"""
from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Optional

import torch

from controllers.dynamics.ensemble import EnsembleConfig, ProbabilisticEnsemble
from traversability.atomic import atomic_path, atomic_write_text

FORMAT = "offroad-metaverse/ensemble/v1"  # the JSON's "format" tag


def save_ensemble(model: ProbabilisticEnsemble, path: str | os.PathLike,
                  extra: Optional[dict] = None) -> tuple[Path, Path]:
    """Write ``<path>.pt`` (state_dict incl. normalisers) and ``<path>.json`` (config, plus
    ``extra`` under ``"training"`` when given: JSON-able provenance), atomically; subnormal
    weights are set to zero first (``ProbabilisticEnsemble.flush_subnormals_``)."""
    base = Path(path).with_suffix("")
    pt, js = base.with_suffix(".pt"), base.with_suffix(".json")
    model.flush_subnormals_()
    sd = {k: v.detach().cpu() for k, v in model.state_dict().items()}
    with atomic_path(pt) as tmp:
        torch.save(sd, tmp)
    meta = {"format": FORMAT, "config": model.config_dict()}
    if extra is not None:
        meta["training"] = extra
    atomic_write_text(js, json.dumps(meta, indent=2))
    return pt, js


def load_ensemble(path: str | os.PathLike, map_location: str | torch.device = "cpu") -> ProbabilisticEnsemble:
    """Inverse of ``save_ensemble`` (``torch.load(weights_only=True)``); subnormal weights
    are set to zero (``ProbabilisticEnsemble.flush_subnormals_``)."""
    base = Path(path).with_suffix("")
    meta = json.loads(base.with_suffix(".json").read_text())
    if meta.get("format") != FORMAT:
        raise ValueError(f"{base}.json: unknown format {meta.get('format')!r}")
    model = ProbabilisticEnsemble(EnsembleConfig(**meta["config"]))
    sd = torch.load(base.with_suffix(".pt"), map_location=map_location, weights_only=True)
    model.load_state_dict(sd)
    for k, v in model.state_dict().items():
        if not torch.isfinite(v).all():
            raise ValueError(f"{base}.pt: parameter {k} is not finite")
    model.flush_subnormals_()  # weights saved before the flush was part of saving
    return model.eval()
