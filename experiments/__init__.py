"""The top layer: one lap attempt as a function (:func:`run_attempt`) and the paper's experiments.

``experiments.attempt`` holds the glue from an env to the SMPPI controller and the driving loop;
the experiment modules (navigation, adaptation, rule-map tuning, the full reproduction) call it.
This package may import every other package; nothing imports it but examples and benchmarks.
"""
from .attempt import AttemptSpec, controller_for, controller_spec, make_env, run_attempt

__all__ = ["AttemptSpec", "controller_for", "controller_spec", "make_env", "run_attempt"]
