"""Fixed drives whose trace hashes show that a change of the code left its behaviour alone.

    python -m experiments.behaviour_hash [--out outputs/behaviour_hash.json] [--compare OLD.json]

Each drive runs the lap example's command line (``examples/smppi_offroad.py``) in a fresh process
on a tiny world for a fixed number of steps, with reproducible settings (the inline planner, the
online adaptation in its ``sync`` mode), and reads ``trace_sha256`` from its summary: the SHA-256
of every applied action and every cost map the controller saw. Run it before and after a change on
the same machine and compare: equal hashes mean the same maps and the same actions, step for step.
(Floating-point results differ between CPUs, so hashes are compared on one host, not across hosts.)
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

from tqdm import tqdm

ROOT = Path(__file__).resolve().parents[1]
SYNC = json.dumps({"online": {"mode": "sync"}})
COMMON = ["--samples", "300", "--max-steps", "60", "--no-video", "--threads", "1"]
DRIVES: dict[str, list[str]] = {  # name -> the example's arguments
    # 200 steps: the online adaptation swaps in adapted weights (9 times on the tiny world)
    "metaverse": ["--preset", "tiny", "--provider", "metaverse", "--provider-options", SYNC, "--max-steps", "200"],
    "metaverse_speeds": ["--preset", "tiny", "--provider", "metaverse", "--provider-options", SYNC,
                         "--map-speeds", "1,3,5"],
    "metaverse_static": ["--preset", "tiny", "--provider", "metaverse_static"],
    "baseline": ["--preset", "tiny", "--provider", "baseline"],
    "elevation": ["--preset", "tiny", "--provider", "elevation", "--provider-options",
                  json.dumps({"config": {"max_step": 0.5}})],
    "slope": ["--preset", "tiny", "--provider", "slope"],
    "privileged": ["--preset", "tiny", "--provider", "privileged"],
    "bicycle": ["--preset", "tiny", "--provider", "privileged", "--dynamics", "bicycle", "--seed", "3"],
    "evaluation": ["--preset", "tiny-evaluation", "--provider", "metaverse", "--provider-options", SYNC],
}


def run_drive(args: list[str]) -> dict:
    """One drive in a fresh process; its summary."""
    with tempfile.TemporaryDirectory() as tmp:
        cmd = [sys.executable, str(ROOT / "examples" / "smppi_offroad.py"), *COMMON, *args, "--out", tmp]
        subprocess.run(cmd, check=True, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        return json.loads((Path(tmp) / "summary.json").read_text())


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", default="outputs/behaviour_hash.json")
    ap.add_argument("--compare", default=None, help="a previous --out file: exit 1 if any hash differs")
    ap.add_argument("--drives", nargs="+", default=list(DRIVES), choices=list(DRIVES))
    a = ap.parse_args(argv)
    hashes = {}
    for name in tqdm(a.drives, desc="drives"):
        s = run_drive(DRIVES[name])
        hashes[name] = {"trace_sha256": s["trace_sha256"], "steps": s["steps"], "progress_m": s["progress_m"]}
    out = Path(a.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(hashes, indent=1) + "\n")
    print(json.dumps(hashes, indent=1))
    if a.compare:
        old = json.loads(Path(a.compare).read_text())
        differ = [n for n in hashes if n in old and old[n]["trace_sha256"] != hashes[n]["trace_sha256"]]
        print("identical" if not differ else f"DIFFERENT: {differ}")
        return 1 if differ else 0
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
