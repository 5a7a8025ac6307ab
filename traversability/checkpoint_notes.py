"""Record what was decided about a trained checkpoint in its ``train_config``, without retraining.

    python -m traversability.checkpoint_notes CHECKPOINT --adapt-lr 0.001 \\
        --note adapt_lr_choice="validation split, 3 head steps: MSE 0.0363 -> 0.0364" [--out OUT]
    python -m traversability.checkpoint_notes CHECKPOINT            # print the notes

``--adapt-lr`` sets the SGD step alpha of the online adaptation (metaverse.tex Sec. III-B, the inner
step of Algorithm 1 used at deployment), which :mod:`traversability.evaluate` and
:class:`traversability.online_config.OnlineConfig` (``lr=None``) read from the file; choose it on a
validation split (``python -m traversability.evaluate --split val --adapt-lr A``, docs/MODEL_CARD.md).
``--note KEY=TEXT`` adds free text such as which epoch was selected or what the run continued from.
The file is rewritten atomically (in place unless ``--out``); the weights, the label normalisation,
the model config and the rest of the training config are kept as they are.
"""
from __future__ import annotations

import argparse
import math
import os
from pathlib import Path

from .model.checkpoint import load_checkpoint, save_checkpoint

# keys the training commands write themselves: a note must not overwrite them
RESERVED = ("config", "split", "data", "nontrav", "adapt_lr")


def parse_note(text: str) -> tuple[str, str]:
    """``KEY=TEXT`` -> (key, text); a ``ValueError`` says what is wrong with it."""
    key, sep, value = text.partition("=")
    key = key.strip()
    if not sep or not key.isidentifier():
        raise ValueError(f"--note {text!r}: expected KEY=TEXT with KEY a name such as selected or continued_from")
    if key in RESERVED:
        raise ValueError(f"--note {key}: a key the training commands write ({', '.join(RESERVED)}); "
                         "set adapt_lr with --adapt-lr")
    if not value.strip():
        raise ValueError(f"--note {key}: empty text")
    return key, value.strip()


def annotate(path: str | os.PathLike, *, adapt_lr: float | None = None, notes: dict[str, str] | None = None,
             out: str | os.PathLike | None = None) -> Path:
    """Write the checkpoint at ``path`` to ``out`` (default: ``path``) with ``adapt_lr`` [SGD step,
    > 0] and ``notes`` added to its ``train_config``; returns the written path."""
    if adapt_lr is not None and not (isinstance(adapt_lr, (int, float)) and math.isfinite(adapt_lr) and adapt_lr > 0):
        raise ValueError(f"adapt_lr must be a finite number > 0, got {adapt_lr!r}")
    model, payload = load_checkpoint(path)
    train_config = dict(payload.get("train_config") or {})
    if adapt_lr is not None:
        train_config["adapt_lr"] = float(adapt_lr)
    train_config.update(notes or {})
    return save_checkpoint(out if out is not None else path, model, kind=payload["kind"], preset=payload["preset"],
                           normaliser=payload["normaliser"], train_config=train_config, extra=payload.get("extra"))


def describe(path: str | os.PathLike) -> str:
    """The checkpoint's kind, preset, adaptation step and free-text notes, one per line."""
    _, payload = load_checkpoint(path)
    tc = payload.get("train_config") or {}
    lines = [f"{path}: {payload['kind']}, preset {payload['preset']}",
             f"adapt_lr: {tc['adapt_lr']}" if "adapt_lr" in tc else "adapt_lr: not recorded (the meta-training alpha is used)"]
    lines += [f"{k}: {v}" for k, v in tc.items() if k not in RESERVED and isinstance(v, str)]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(prog="python -m traversability.checkpoint_notes",
                                 description=__doc__.split("\n\n")[0])
    ap.add_argument("checkpoint")
    ap.add_argument("--adapt-lr", type=float, default=None, help="SGD step of the online adaptation (> 0)")
    ap.add_argument("--note", action="append", default=[], metavar="KEY=TEXT", help="free-text note; repeatable")
    ap.add_argument("--out", default=None, help="write here instead of rewriting the checkpoint in place")
    a = ap.parse_args(argv)
    try:
        notes = dict(parse_note(n) for n in a.note)
        if a.adapt_lr is not None or notes:
            written = annotate(a.checkpoint, adapt_lr=a.adapt_lr, notes=notes, out=a.out)
            print(f"wrote {written}")
        print(describe(a.out or a.checkpoint))
    except ValueError as e:
        ap.error(str(e))


if __name__ == "__main__":
    main()
