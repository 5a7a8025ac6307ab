"""Suite-wide settings.

One torch intra-op thread in the test process, set before collection and again around every test
(so that a test or fixture that changes it, e.g. an evaluation with ``threads=2``, does not carry
its count into the next one). On the 2-core host the suite runs on, two threads lose badly as soon
as the other core has any other work: the dynamics fixture of ``test_dynamics.py`` trained in 41 s
with two threads beside one busy core and in 1.7 s with one, to bitwise the same weights.
Spawned processes (trial workers, planner processes, collectors) set their own counts.
"""
from __future__ import annotations

import pytest
import torch

torch.set_num_threads(1)


@pytest.fixture(autouse=True)
def _one_torch_thread():
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(1)
