"""The evaluation's tables (metaverse.tex Table II analogue and the frame scores), written as
Markdown and CSV side by side through :mod:`traversability.atomic`.
"""
from __future__ import annotations

import csv
from pathlib import Path
from typing import Sequence

import numpy as np

from .atomic import atomic_path, atomic_write_text


def mse(acc_row: np.ndarray) -> float:
    """Mean squared error of an accumulator row ``[summed squared error, cells]`` [units^2]; NaN
    without cells."""
    return float(acc_row[0] / acc_row[1]) if acc_row[1] else float("nan")


def write_table2(res: dict, n_steps: int, out: Path, extra: Sequence[str] = ()) -> list[list[str]]:
    """Table II analogue from :func:`~traversability.evaluate.adaptation_curves`' result: per
    category the MSE [normalised cost^2] unadapted and after ``n_steps`` steps, the Spearman rows,
    the labels' variance and labelled-cell counts; written to ``out/table2.md`` / ``.csv``."""
    cats, acc, lab = res["categories"], res["acc"], res["labels"]
    rows = [["Method", "Adaptation"] + cats + ["all"]]

    def row(name: str, label: str, adapt_flag: str, step: int) -> None:
        per = [mse(acc[name][step, c]) for c in range(len(cats))]
        tot = acc[name][step].sum(axis=0)
        rows.append([label, adapt_flag] + [f"{v:.3f}" for v in per] + [f"{mse(tot):.3f}"])

    row("baseline", "Baseline", "no", 0)
    row("metaverse", "METAVerse", "no", 0)
    row("metaverse", "METAVerse", f"yes ({n_steps} steps)", n_steps)
    for name in extra:
        row(name, name, "no", 0)
        row(name, name, f"yes ({n_steps} steps)", n_steps)
    for (name, step), per in res.get("spearman", {}).items():
        label = {"baseline": "Baseline", "metaverse": "METAVerse"}.get(name, name)
        rows.append([f"(Spearman) {label}", "no" if step == 0 else f"yes ({step} steps)"]
                    + [f"{per[c]:.3f}" for c in cats] + ["-"])
    var = [(s2 / n - (s / n) ** 2) if n else float("nan") for n, s, s2 in lab]
    n_all, s_all, s2_all = lab.sum(axis=0)
    rows.append(["(label variance)", "-"] + [f"{v:.3f}" for v in var]
                + [f"{(s2_all / n_all - (s_all / n_all) ** 2) if n_all else float('nan'):.3f}"])
    rows.append(["(labelled cells)", "-"] + [str(int(n)) for n, _, _ in lab] + [str(int(n_all))])
    write_rows(rows, out / "table2")
    return rows


def write_rows(rows: list[list[str]], stem: Path) -> None:
    """``rows`` (header first) as a Markdown table ``stem.md`` and a CSV ``stem.csv``, atomically."""
    md = ["| " + " | ".join(rows[0]) + " |", "|" + "---|" * len(rows[0])]
    md += ["| " + " | ".join(r) + " |" for r in rows[1:]]
    atomic_write_text(stem.with_suffix(".md"), "\n".join(md) + "\n")
    with atomic_path(stem.with_suffix(".csv")) as tmp, open(tmp, "w", newline="") as fh:
        csv.writer(fh).writerows(rows)


def write_nontrav_table(nt: dict, roles: Sequence[str], stem: Path) -> None:
    """The non-traversability sweep (per model, threshold and role: the share of observed cells
    marked, and the cell count) as ``stem.md`` / ``stem.csv``."""
    nt_rows = [["Model", "threshold"] + [f"{r} marked (cells)" for r in roles]
               + ["obstacle bodies flagged somewhere (bodies in view)", "frames"]]
    for name, sweep in nt.items():
        for th, rates in sweep.items():
            b = rates.get("obstacle_bodies", {"rate": float("nan"), "cells": 0})
            nt_rows.append([name, f"{th:.2f}"] + [f"{rates[r]['rate']:.3f} ({rates[r]['cells']})" for r in roles]
                           + [f"{b['rate']:.3f} ({b['cells']})", str(rates["_frames"]["cells"])])
    write_rows(nt_rows, stem)


def write_contrast_table(contrast: dict, stem: Path) -> None:
    """The map contrast (per model: mean predicted cost [label units] on bump cells and on bare
    ground, their ratio, the cell counts) as ``stem.md`` / ``stem.csv``."""
    c_rows = [["Model", "bump cells: mean predicted cost", "bare ground", "ratio",
               "ratio, 95 % episode bootstrap", "cells (bump / ground)"]]
    for name, c in contrast.items():
        iv = c.get("interval")
        c_rows.append([name, f"{c['bump']:.3f}", f"{c['ground']:.3f}", f"{c['ratio']:.2f}",
                       f"[{iv[0]:.2f}, {iv[1]:.2f}]" if iv else "-",
                       f"{c['cells']['bump']} / {c['cells']['ground']}"])
    write_rows(c_rows, stem)
