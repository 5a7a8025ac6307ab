"""Online adaptation on the vehicle (metaverse.tex Sec. III-B, Algorithm 1's deployment phase).

While the vehicle drives, :class:`OnlineAdapter` keeps

* a queue of recent LiDAR frames ``(t, cloud, pose, speed)`` (one every ``frame_period_s``), and
* the IMU rows and the pose trajectory of the last ``buffer_s`` seconds,

and every ``interval_s`` it *self-labels* the last ``window_s`` (M) seconds: the eq. 1 wavelet
cost of the IMU's z specific force (:class:`~traversability.labels.OnlineCost`), dropping the
newest ``settle_s`` seconds that still lie in the cone of influence of the buffer end, attached to
the wheel contact patches along the trajectory and rasterised into each frame's BEV grid (the
same :func:`~traversability.labels.make_label_points` / :func:`~traversability.labels.rasterise_labels`
as the offline dataset's ``window`` labels). The inner loop :func:`traversability.adapt.adapt`
then runs from the **meta-learned** weights on those frames, and the adapted weights are
published atomically (inference never sees half an update and never waits for adaptation).

This module is the public entry; the code lives in modules of one job each:

* :mod:`.online_config`: :class:`OnlineConfig` (the settings, resolved from a checkpoint);
* :mod:`.online_labels`: the self-labelling queues (frames, IMU cost buffer, trajectory), the
  settled labels and the update's batch;
* :mod:`.online_worker`: :class:`OnlineAdapter`, the on-vehicle worker (background thread or
  inline), the acceptance checks of an update, the weight swap and inference;
  :class:`AdaptationStats` (its counters); :func:`predict_shared`, one batched network pass for
  the frames of several adapters (a vector env's).
"""
from __future__ import annotations

from .online_config import MODES, OnlineConfig
from .online_worker import AdaptationStats, OnlineAdapter, PublishedWeights, predict_shared, shares_dense

__all__ = ["OnlineConfig", "OnlineAdapter", "AdaptationStats", "PublishedWeights", "MODES", "predict_shared",
           "shares_dense"]
