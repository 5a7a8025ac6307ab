"""One frame of the shipped METAVerse map's inference (pillars, U-Net, head, non-traversability)
against the same network run the way training lays it out, in one process, rounds alternating.

    .venv/bin/python benchmarks/bench_map_inference.py [--data data/heldout] [--frames 20] [--rounds 5] [--cpu N] [--keep-freed-memory on|off]

"inference": what the env runs (``MetaVerseNet.pillarize``, ``shared_maps``, ``head_maps``): the
canvas scattered cell-major (channels-last), the head as batched products with its 2-output layer
transposed.  "training layout": the same weights and frames with autograd's code paths (the
channel-major canvas, then a copy to channels-last for the U-Net; the head as ``nn.Linear`` on the
permuted cells), run with no parameter requiring a gradient so that autograd records nothing.
Prints the median ms a frame of each, their ratio and the largest difference of the maps.
Frames: real clouds of the first episode of ``--data``, else uniform synthetic clouds.
"""
from __future__ import annotations

import argparse
import itertools

import numpy as np
import torch

from _process import add_process_options, apply_process_options
from _timing import sample_seconds

from traversability.model.checkpoint import load_shipped


def frames(data: str | None, n: int) -> list[np.ndarray]:
    if data:
        from traversability.dataset import open_dataset

        ep = open_dataset(data).episodes[0]
        return [ep.points(k * max(1, ep.n_frames // n) % ep.n_frames) for k in range(n)]
    rng = np.random.default_rng(0)
    return [rng.uniform([-2, -30, -2], [55, 30, 2], (5000, 3)).astype(np.float32) for _ in range(n)]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", default=None)
    ap.add_argument("--frames", type=int, default=20)
    ap.add_argument("--rounds", type=int, default=5)
    add_process_options(ap, "the env's learned map")
    args = ap.parse_args()
    apply_process_options(args)
    model = load_shipped("metaverse")[0].eval()
    model.requires_grad_(False)
    clouds = frames(args.data, args.frames)
    speed = torch.tensor([6.0])

    def inference(c):
        with torch.no_grad():
            p = model.pillarize([c])
            dense, nt = model.shared_maps(p)
            mu, sigma, _ = model.head_maps(p, speed, dense)
        return mu, sigma, nt

    def training_layout(c):
        p = model.pillarize([c])
        with torch.enable_grad():  # autograd's code paths; nothing requires a gradient
            canvas = model.pillar_net(p, True)
        with torch.no_grad():
            dense = model.unet(canvas.contiguous(memory_format=torch.channels_last))
        with torch.enable_grad():
            mu, sigma, _ = model(p, speed, dense=dense, with_nontrav=False)
            nt = model.nontrav_logits(p, True)
        return mu, sigma, model.gate_flat_cells(p, nt)

    diff = 0.0
    for c in clouds[:3]:
        a, b = inference(c), training_layout(c)
        diff = max(diff, *(float((x - y).abs().max()) for x, y in zip(a, b)))
    times = {"inference": [], "training layout": []}
    for _ in range(args.rounds):
        for name, fn in (("inference", inference), ("training layout", training_layout)):
            frame = itertools.cycle(clouds)
            times[name] += sample_seconds(lambda: fn(next(frame)), repeats=len(clouds), warmup=2)
    med = {k: 1e3 * float(np.median(v)) for k, v in times.items()}
    print(f"torch {torch.__version__}, threads {torch.get_num_threads()}, {len(clouds)} frames x {args.rounds} rounds, "
          f"freed memory kept: {args.keep_freed_memory}")
    print("| path | median ms a frame | ratio |\n|---|---|---|")
    for name, m in med.items():
        print(f"| {name} | {m:.1f} | {m / med['training layout']:.2f} |")
    print(f"largest difference of mu, sigma, non-traversability logit: {diff:.1e}")


if __name__ == "__main__":
    main()
