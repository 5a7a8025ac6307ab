"""Speed of the METAVerse network: inference a frame (pillarisation included; its U-Net on the
channels-last canvas, and on the NCHW one as the baseline, in the same run) against the bare
U-Net forward, an adaptation call (N_A = 3 steps) per scope, and one task of a meta-training step
(first and second order).

    .venv/bin/python benchmarks/bench_metaverse.py --preset cpu --threads 2
    .venv/bin/python benchmarks/bench_metaverse.py --preset paper --device cuda   # on a GPU

Clouds are real frames from ``--data`` if given (else uniform synthetic clouds of ``--points``
points), labels synthetic (speed does not depend on their values). Medians of ``--repeats`` runs.
"""
from __future__ import annotations

import argparse
import json
import platform

import numpy as np
import torch

from _timing import median_seconds

from traversability.adapt import adapt, parameters_of
from traversability.meta import MetaConfig, meta_gradient
from traversability.model import MetaVerseNet, make_batch, model_preset, pillarize


def clouds(args, n: int) -> list[np.ndarray]:
    if args.data:
        from traversability.dataset import open_dataset
        ep = open_dataset(args.data).episodes[0]
        return [ep.points(k % ep.n_frames) for k in range(n)]
    rng = np.random.default_rng(0)
    return [rng.uniform([-2, -30, -2], [55, 30, 2], (args.points, 3)).astype(np.float32) for _ in range(n)]


def sync(device: str) -> None:
    if device.startswith("cuda"):
        torch.cuda.synchronize()


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--preset", default="cpu")
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--data", default=None)
    ap.add_argument("--points", type=int, default=6000)
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--frames", type=int, default=4, help="frames per window in the step timings")
    ap.add_argument("--skip-meta", action="store_true")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    cfg = model_preset(args.preset)
    dev = args.device
    model = MetaVerseNet(cfg).to(dev)
    one = clouds(args, 1)
    rows = {}

    def infer():
        with torch.no_grad():
            p = pillarize(one, cfg).to(dev)
            out = model(p, torch.tensor([5.0], device=dev))
            sync(dev)
        return out

    def infer_nchw():  # the same, the U-Net on the NCHW canvas (the layout before channels-last)
        with torch.no_grad():
            p = pillarize(one, cfg).to(dev)
            context = model.unet if cfg.context == "unet" else model.pointwise
            out = model(p, torch.tensor([5.0], device=dev), dense=context(model.pillar_net(p)))
            sync(dev)
        return out

    canvas = torch.randn(1, cfg.pillar_channels, cfg.grid.H, cfg.grid.W, device=dev)

    def unet():
        with torch.no_grad():
            model.unet(canvas)
            sync(dev)

    rows["infer_ms"] = 1e3 * median_seconds(infer, args.repeats, 2)
    rows["infer_nchw_ms"] = 1e3 * median_seconds(infer_nchw, args.repeats, 2)
    rows["infer_ms_again"] = 1e3 * median_seconds(infer, args.repeats, 2)  # drift check of the pair
    rows["pillarize_ms"] = 1e3 * median_seconds(lambda: pillarize(one, cfg), args.repeats, 2)
    rows["bare_unet_ms"] = 1e3 * median_seconds(unet, args.repeats, 2)
    rows["points_per_frame"] = int(len(one[0]))
    n = args.frames
    rng = np.random.default_rng(1)

    def batch():
        cost = rng.uniform(0, 3, (n,) + cfg.grid.shape).astype(np.float32)
        mask = rng.random((n,) + cfg.grid.shape) < 0.02
        return make_batch(clouds(args, n), np.full(n, 5.0), cost, mask, cfg, 3.0).to(dev)

    sup, qry = batch(), batch()
    params = parameters_of(model)
    for scope in ("all", "head"):  # one call of N_A = 3 steps (head: the U-Net runs once a call)
        rows[f"adapt_3_steps_{scope}_ms"] = 1e3 * median_seconds(
            lambda: (adapt(model, params, sup, 3, 1e-3, scope), sync(dev)), args.repeats, 1)
    if not args.skip_meta:
        for fo in (True, False):
            mc = MetaConfig(inner_steps=3, inner_lr=1e-3, first_order=fo)
            rows[f"meta_task_{'first' if fo else 'second'}_order_ms"] = 1e3 * median_seconds(
                lambda: (meta_gradient(model, [(sup, qry)], mc), sync(dev)), max(3, args.repeats // 2), 1)
    rows.update(preset=args.preset, device=dev if dev == "cpu" else torch.cuda.get_device_name(),
                threads=args.threads, frames_per_window=n, cpu=platform.processor() or platform.machine(),
                torch=torch.__version__)
    print(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
