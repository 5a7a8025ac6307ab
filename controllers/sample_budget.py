"""How many samples fit a planner's deadline: SMPPI's K fitted to a time budget.

A real-time planner answers once a control period (100 ms at 10 Hz). SMPPI's act() time grows
about linearly with the number of sampled sequences K, and a host, or the same host under load,
can be twice as slow as another (docs/PERFORMANCE.md: K = 5000 takes 55-60 ms on one 2-core AMD
EPYC host and 94 ms on another). A plan that misses its deadline is replaced by the previous plan's
next action, so a K that does not fit the period turns the planner into an open-loop replay of old
plans. :class:`SampleBudget` keeps K within ``[min_samples, max_samples]`` so that act() takes at
most ``budget_s``:

* after a call that took longer than the budget, K drops at once to what the call's rate would
  have fitted, with a margin (``K * margin * budget / t``);
* after ``grow_after`` calls in a row under ``grow_below`` of the budget, K grows by
  ``grow_factor`` (never past ``max_samples``, the configured K).

The rule is multiplicative decrease, slow additive-like increase: one slow call (a page fault, a
neighbour's burst) costs a few calls of fewer samples, not a run of late plans. Every K is a
multiple of ``quantum`` (buffers of a few shapes are reused rather than one per call).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

__all__ = ["SampleBudgetConfig", "SampleBudget"]


@dataclass(frozen=True)
class SampleBudgetConfig:
    budget_s: float = 0.08  # s, the act() time K is fitted to (80 % of a 10 Hz period)
    min_samples: int = 500  # K never drops below this
    margin: float = 0.9  # after a slow call, K is fitted to this fraction of the budget
    grow_below: float = 0.75  # a call under this fraction of the budget counts towards growing
    grow_after: int = 5  # that many such calls in a row grow K
    grow_factor: float = 1.1  # by this factor
    quantum: int = 100  # K is a multiple of this

    def __post_init__(self) -> None:
        if not (math.isfinite(self.budget_s) and self.budget_s > 0):
            raise ValueError(f"SampleBudgetConfig.budget_s must be a finite number > 0 [s], got {self.budget_s!r}")
        if not (isinstance(self.quantum, int) and self.quantum >= 1):
            raise ValueError(f"SampleBudgetConfig.quantum must be an int >= 1, got {self.quantum!r}")
        if not (isinstance(self.min_samples, int) and self.min_samples >= self.quantum):
            raise ValueError(f"SampleBudgetConfig.min_samples must be an int >= quantum ({self.quantum}), "
                             f"got {self.min_samples!r}")
        if not 0 < self.margin <= 1:
            raise ValueError(f"SampleBudgetConfig.margin must be in (0, 1], got {self.margin!r}")
        if not 0 < self.grow_below < 1:
            raise ValueError(f"SampleBudgetConfig.grow_below must be in (0, 1), got {self.grow_below!r}")
        if not (isinstance(self.grow_after, int) and self.grow_after >= 1):
            raise ValueError(f"SampleBudgetConfig.grow_after must be an int >= 1, got {self.grow_after!r}")
        if not self.grow_factor > 1:
            raise ValueError(f"SampleBudgetConfig.grow_factor must be > 1, got {self.grow_factor!r}")


class SampleBudget:
    """``budget.samples`` is the K to use for the next call; ``budget.observe(seconds)`` reports
    how long the last call took with it. ``max_samples`` is the configured K (the start)."""

    def __init__(self, max_samples: int, config: SampleBudgetConfig = SampleBudgetConfig()) -> None:
        if not (isinstance(max_samples, int) and max_samples >= config.min_samples):
            raise ValueError(f"SampleBudget: max_samples must be an int >= min_samples ({config.min_samples}), "
                             f"got {max_samples!r}")
        self.config, self.max_samples = config, max_samples
        self.samples = max_samples
        self._fast_calls = 0

    def _quantised(self, k: float) -> int:
        c = self.config
        k = int(k // c.quantum) * c.quantum
        return max(c.min_samples, min(self.max_samples, k))

    def observe(self, seconds: float) -> int:
        """Report the last call's act() time [s]; returns the K for the next call."""
        c = self.config
        if not (math.isfinite(seconds) and seconds >= 0):
            raise ValueError(f"SampleBudget.observe: seconds must be finite and >= 0, got {seconds!r}")
        if seconds > c.budget_s:
            self.samples = self._quantised(self.samples * c.margin * c.budget_s / seconds)
            self._fast_calls = 0
        elif seconds < c.grow_below * c.budget_s and self.samples < self.max_samples:
            self._fast_calls += 1
            if self._fast_calls >= c.grow_after:
                grown = self._quantised(self.samples * c.grow_factor)
                self.samples = grown if grown > self.samples else self._quantised(self.samples + c.quantum)
                self._fast_calls = 0
        else:
            self._fast_calls = 0
        return self.samples
