"""The evaluation's figures (metaverse.tex Fig. 4a analogue, one frame's maps by one model and by all, training curves),
written through :func:`traversability.atomic.atomic_path` (matplotlib, Agg backend).
"""
from __future__ import annotations

from pathlib import Path
from typing import Sequence

import numpy as np

from .atomic import atomic_path
from .episode_reader import Episode
from .evaluate_tables import mse
from .ground_truth import GROUND, role_grid
from .model.network import MetaVerseNet
from .normalise import CostNormaliser


def plot_fig4a(res: dict, out: Path, extra: Sequence[str] = ()) -> None:
    """Fig. 4a analogue ``out/fig4a.png``: MSE over all categories [normalised cost^2] against
    adaptation steps, per model of :func:`~traversability.evaluate.adaptation_curves`' result."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5, 3.4))
    for name, label in (("metaverse", "METAVerse"), ("baseline", "Baseline"), *((e, e) for e in extra)):
        a = res["acc"][name].sum(axis=1)
        ax.plot(np.arange(len(a)), [mse(r) for r in a], marker="o", label=label)
    ax.set_xlabel("adaptation steps on tau(t-M, t)")
    ax.set_ylabel("MSE on tau(t, t+K) [normalised cost$^2$]")
    ax.grid(alpha=0.3)
    ax.legend()
    _save(fig, out / "fig4a.png", dpi=120)


def plot_training(runs: dict[str, Path], path: Path) -> bool:
    """Validation loss and MSE against wall time from each run's TensorBoard log (``run/tb``);
    False (no figure) if none has a log."""
    try:
        from tensorboard.backend.event_processing.event_accumulator import EventAccumulator
    except ImportError:
        return False
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(9, 3.4))
    drawn = False
    for label, run in runs.items():
        if not (run / "tb").is_dir():
            continue
        ea = EventAccumulator(str(run / "tb"))
        ea.Reload()
        tags = ea.Tags().get("scalars", [])
        first = [e.wall_time for t in tags for e in ea.Scalars(t)]
        if not first:
            continue
        t0 = min(first)
        for ax, tag in zip(axes, ("val/val_loss", "val/val_mse")):
            if tag in tags:
                ev = ea.Scalars(tag)
                ax.plot([(e.wall_time - t0) / 60 for e in ev], [e.value for e in ev], marker=".", label=label)
                drawn = True
    for ax, name in zip(axes, ("validation loss (eq. 3 + PU)", "validation MSE [normalised cost$^2$]")):
        ax.set_xlabel("training wall time [min]")
        ax.set_title(name, fontsize=9)
        ax.grid(alpha=0.3)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=8)
    fig.tight_layout()
    if drawn:
        with atomic_path(path) as tmp:
            fig.savefig(tmp, dpi=110)
    plt.close(fig)
    return drawn


def _truth_panel(ax, ep: Episode, k: int, g) -> None:
    """The world's bodies by role over the frame's LiDAR heights, and the cells then driven."""
    from matplotlib.colors import ListedColormap

    pts = ep.points(k)
    roles = role_grid(ep.footprints, ep.footprint_role, ep.pose[k], g)
    hmax = np.full(g.H * g.W, np.nan)
    i, j, v = g.cell_index(pts)
    np.fmax.at(hmax, (i * g.W + j)[v], pts[v, 2])
    lab = ep.label_points(k)
    ext = (g.y_min, g.y_max, g.x_min, g.x_max)
    ax.imshow(hmax.reshape(g.shape), origin="lower", extent=ext, cmap="Greys", interpolation="nearest")
    ax.imshow(np.where(roles == GROUND, np.nan, roles), origin="lower", extent=ext, interpolation="nearest",
              cmap=ListedColormap(["tab:blue", "tab:red", "tab:green", "gold"]), vmin=-0.5, vmax=3.5)
    ax.plot(lab[:, 1], lab[:, 0], ",", color="black", alpha=0.3)
    ax.set_title("truth: bump blue, vegetation red, obstacle green, puddle gold;\n"
                 "grey: LiDAR height; black: driven (labels)", fontsize=8)


def _bev_axes(axes, g) -> None:
    for ax in axes:
        ax.set_xlim(g.y_max, g.y_min)  # y (left) grows to the left
        ax.set_ylim(g.x_min, g.x_max)
        ax.set_xlabel("y [m] (left)")


def _save(fig, path: Path, dpi: int = 110) -> None:
    """Lay out, write atomically, close."""
    import matplotlib.pyplot as plt

    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=dpi)
    plt.close(fig)


def _frame_title(ep: Episode, k: int) -> str:
    return f"{ep.path.name} frame {k}, {ep.class_names[ep.terrain_class[k]]}, speed {ep.speed[k]:.1f} m/s"


def plot_frame(model: MetaVerseNet, ep: Episode, k: int, norm: CostNormaliser, path: Path) -> None:
    """One frame, bird's-eye (x forward up, y left to the left): the world's bodies with the frame's
    LiDAR heights and the cells the vehicle then drove; the dense predicted mean and std [label
    units]; non-traversability on the observed cells."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    g = model.cfg.grid
    pred = model.predict([ep.points(k)], [float(ep.speed[k])])
    obs = pred.occupied[0].numpy()
    ext = (g.y_min, g.y_max, g.x_min, g.x_max)
    fig, axes = plt.subplots(1, 4, figsize=(16, 4.4))
    _truth_panel(axes[0], ep, k, g)
    panels = [(norm.inverse(pred.mu[0].numpy()), "predicted mean cost [label units]", "viridis", None),
              (pred.std[0].numpy(), "predicted std sqrt(sigma) [normalised]", "magma", None),
              (np.where(obs, pred.nontrav_prob[0].numpy(), np.nan), "non-traversability (observed cells)",
               "inferno", (0, 1))]
    for ax, (img, title, cmap, lim) in zip(axes[1:], panels):
        kw = {"vmin": lim[0], "vmax": lim[1]} if lim else {}
        h = ax.imshow(img, origin="lower", extent=ext, cmap=cmap, interpolation="nearest", **kw)
        ax.set_title(title, fontsize=9)
        fig.colorbar(h, ax=ax, fraction=0.046)
    _bev_axes(axes, g)
    axes[0].set_ylabel("x [m] (forward)")
    fig.suptitle(_frame_title(ep, k), fontsize=10)
    _save(fig, path)


def plot_frame_models(models: dict[str, tuple[MetaVerseNet, CostNormaliser]], ep: Episode, k: int,
                      path: Path) -> None:
    """The same frame by every model: the truth, then per model its predicted mean cost on one
    colour scale shared by all models [label units] (so a flat map looks flat) and its
    non-traversability on the observed cells; one row per model."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    g = next(iter(models.values()))[0].cfg.grid
    ext = (g.y_min, g.y_max, g.x_min, g.x_max)
    preds = {name: model.predict([ep.points(k)], [float(ep.speed[k])]) for name, (model, _) in models.items()}
    means = {name: models[name][1].inverse(p.mu[0].numpy()) for name, p in preds.items()}
    lo = min(float(np.nanmin(m)) for m in means.values())
    hi = max(float(np.nanmax(m)) for m in means.values())
    fig, axes = plt.subplots(len(models), 3, figsize=(12, 4.2 * len(models)), squeeze=False)
    for r, (name, pred) in enumerate(preds.items()):
        if r == 0:
            _truth_panel(axes[r, 0], ep, k, g)
        else:
            axes[r, 0].axis("off")
        h = axes[r, 1].imshow(means[name], origin="lower", extent=ext, cmap="viridis", interpolation="nearest",
                              vmin=lo, vmax=hi)
        axes[r, 1].set_title(f"{name}: predicted mean cost [label units]", fontsize=9)
        fig.colorbar(h, ax=axes[r, 1], fraction=0.046)
        obs = pred.occupied[0].numpy()
        h = axes[r, 2].imshow(np.where(obs, pred.nontrav_prob[0].numpy(), np.nan), origin="lower", extent=ext,
                              cmap="inferno", interpolation="nearest", vmin=0, vmax=1)
        axes[r, 2].set_title(f"{name}: non-traversability (observed cells)", fontsize=9)
        fig.colorbar(h, ax=axes[r, 2], fraction=0.046)
        _bev_axes(axes[r], g)
        axes[r, 0].set_ylabel("x [m] (forward)")
    fig.suptitle(_frame_title(ep, k) + "; mean cost on one scale for all models", fontsize=10)
    _save(fig, path)
