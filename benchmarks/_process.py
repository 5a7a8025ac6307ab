"""Shared process options of the benchmark scripts: the CPU to pin to, torch's threads and the
allocator setting of :mod:`traversability.process_memory`."""
from __future__ import annotations

import argparse
import os

MEMORY_HELP = ("traversability.process_memory's allocator setting ({who} makes it by default); "
               "process-wide once on, so compare 'on' and 'off' in separate runs")


def add_process_options(ap: argparse.ArgumentParser, who: str, threads: int | None = 1) -> None:
    """``--cpu`` (pin the process), ``--keep-freed-memory on|off`` (``who``: what makes the setting
    outside the benchmark) and, unless ``threads`` is None, ``--threads`` (default ``threads``)."""
    ap.add_argument("--cpu", type=int, default=None, help="pin the process to this CPU (default: no pinning)")
    ap.add_argument("--keep-freed-memory", choices=("on", "off"), default="on", help=MEMORY_HELP.format(who=who))
    if threads is not None:
        ap.add_argument("--threads", type=int, default=threads, help="torch intra-op threads")


def apply_process_options(args: argparse.Namespace, keep_memory_here: bool = True) -> None:
    """Pin to ``args.cpu``, make the allocator setting (unless ``keep_memory_here`` is False: the
    benchmarked code makes it itself) and set torch's threads (``args.threads``, else 1)."""
    import torch

    if args.cpu is not None:
        os.sched_setaffinity(0, [args.cpu])
    if keep_memory_here and args.keep_freed_memory == "on":
        from traversability.process_memory import keep_freed_memory

        keep_freed_memory()
    torch.set_num_threads(getattr(args, "threads", 1))
