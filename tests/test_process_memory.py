"""Freed memory kept in the process (traversability.process_memory): the MB-sized tensors of a
convolution stack, freed and allocated again frame after frame, stop faulting their pages in
(a fresh process with and without the setting)."""
import subprocess
import sys

import pytest

from offroad_env.costmaps.metaverse import MetaverseMapConfig
from controllers.planner_process import PlannerSpec

CHURN = """
import resource, sys
import torch
torch.set_num_threads(1)
if sys.argv[1] == "keep":
    from traversability.process_memory import keep_freed_memory
    assert keep_freed_memory() and keep_freed_memory()  # idempotent
w1, w2, w3 = torch.randn(16, 32, 3, 3), torch.randn(16, 16, 3, 3), torch.randn(32, 32)
x = torch.randn(1, 32, 128, 128)
def frame():  # a U-Net level's worth of 1-2 MB activations, created and freed
    h = torch.nn.functional.group_norm(torch.relu(torch.nn.functional.conv2d(x, w1, padding=1)), 4)
    h2 = torch.relu(torch.nn.functional.conv2d(h, w2, padding=1))
    return float((torch.cat((h, h2), 1).permute(0, 2, 3, 1) @ w3).sum())
for _ in range(3):  # warm up: the heap grows to its working size once
    frame()
before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
for _ in range(40):
    frame()
print(resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before)
"""


def _faults(mode: str) -> int:
    out = subprocess.run([sys.executable, "-c", CHURN, mode], check=True, capture_output=True, text=True)
    return int(out.stdout.strip())


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc's mallopt")
def test_kept_freed_memory_stops_the_page_faults_of_reallocated_blocks():
    plain, kept = _faults("plain"), _faults("keep")
    # without it the frames fault pages in again (measured: 4,000-27,000 over 20 frames, depending on
    # glibc's own adjustment of its mmap threshold); with it a few hundred at most
    assert plain > 1000, plain
    assert kept < plain / 5, (kept, plain)


def test_the_options_take_only_bools():
    with pytest.raises(ValueError, match="MetaverseMapConfig.keep_freed_memory"):
        MetaverseMapConfig(keep_freed_memory="yes")
    with pytest.raises(ValueError, match="PlannerSpec.keep_freed_memory"):
        PlannerSpec(keep_freed_memory=1)
