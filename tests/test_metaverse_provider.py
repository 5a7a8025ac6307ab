"""The learned map in the env: the ``metaverse`` / ``metaverse_static`` providers, the online
adaptation worker (traversability/online.py) and their faults. Real parts throughout: the
pybullet world, the real network (tiny preset, or the shipped cpu weights), real checkpoint files."""
from __future__ import annotations

import subprocess
import sys
import threading
import time
from dataclasses import replace

import gymnasium as gym
import numpy as np
import pybullet as pb
import pytest
import torch

import offroad_env  # noqa: F401
from controllers.pure_pursuit import pure_pursuit_action
from offroad_env import env_preset
from offroad_env.costmaps import available_providers, saturated_mean_is_obstacle
from offroad_env.env import OffRoadEnv
from traversability.model.checkpoint import CheckpointError, save_checkpoint
from traversability.model.config import model_preset
from traversability.model.network import MetaVerseNet
from traversability.online import OnlineAdapter, OnlineConfig, PublishedWeights

FAST_ONLINE = {"mode": "sync", "window_s": 4.0, "interval_s": 1.0, "settle_s": 1.0}


@pytest.fixture(scope="module")
def tiny_weights(tmp_path_factory):
    """A tiny-preset METAVerse checkpoint that has never seen any world, and that predicts a
    cost well above what the gentle tiny-easy ground gives (~15 label units against ~1)."""
    torch.manual_seed(0)
    model = MetaVerseNet(model_preset("tiny"))
    with torch.no_grad():
        model.head_out.bias[0] += 1.5
    path = tmp_path_factory.mktemp("weights") / "tiny.pt"
    save_checkpoint(path, model, kind="metaverse", preset="tiny", label_scale=10.0,
                    train_config={"config": {"inner_lr": 0.1, "inner_steps": 5, "inner_grad_clip": 10.0}})
    return path


def tiny_env(weights, preset: str = "tiny", provider: str = "metaverse", **online) -> OffRoadEnv:
    cfg = env_preset(preset)
    opts = {"weights": str(weights), "online": {**FAST_ONLINE, **online}}
    return OffRoadEnv(config=cfg.with_overrides(provider=provider, provider_options=opts, max_episode_steps=400))


def pursue(obs) -> np.ndarray:
    """Follow the observed path at a moderate speed (the map does not steer it)."""
    return pure_pursuit_action(obs, lookahead=7.0, longitudinal=-0.25)


def drive(env: OffRoadEnv, seed: int, steps: int):
    obs, _ = env.reset(seed=seed)
    maps, info = [], {}
    for _ in range(steps):
        obs, _, term, trunc, info = env.step(pursue(obs))
        maps.append(obs["cost_map"].copy())
        if term or trunc:
            break
    return maps, info


def test_metaverse_is_the_default_of_offroad_v0_and_registered():
    assert {"metaverse", "metaverse_static"} <= set(available_providers())
    assert env_preset("default").provider == "metaverse"
    assert env_preset("adaptation").provider == "metaverse"
    env = gym.make("OffRoad-v0", config=env_preset("tiny"))  # the shipped weights, offline
    obs, _ = env.reset(seed=0)
    obs, _, _, _, info = env.step(np.zeros(2, np.float32))
    assert not saturated_mean_is_obstacle(env.unwrapped.provider)
    # the controller reads the map's own uncertainty threshold, not the paper's 0.5
    from controllers.costs import CostConfig, stable_and_lethal

    contract = env.unwrapped.cost_map_contract
    cost = CostConfig.for_map(contract)
    assert contract.lethal_std == env.unwrapped.provider.config.lethal_std == cost.uncertainty_threshold == 0.6
    cm = torch.zeros(3, 4, 4)
    cm[1], cm[2] = 0.55 / contract.std_scale, 1.0  # observed cells of std 0.55: the blind zone's rim
    assert not stable_and_lethal(cost, cm)[1].any()
    assert stable_and_lethal(CostConfig(), cm)[1].all()  # the paper's 0.5 would make them obstacles
    assert obs["cost_map"][2].mean() > 0.05  # the network observed part of the map
    assert info["cost_map_info"]["adaptation"]["version"] == 0
    env.close()
    # the self-labels take the wheel layout of the vehicle driving (the evaluation vehicle's 3.3 m)
    env = gym.make("OffRoad-evaluation-v0", config=env_preset("tiny-evaluation"))
    env.reset(seed=0)
    veh = env.unwrapped.sim_config.vehicle
    queues = env.unwrapped.provider.adapter.queues
    assert (queues.cfg.geometry.wheelbase, queues.cfg.geometry.track) == (veh.wheelbase, veh.track) != (2.9, 1.65)
    env.close()


def test_gymnasium_and_sb3_checkers_pass_on_metaverse(tiny_weights):
    from gymnasium.utils.env_checker import check_env
    from stable_baselines3.common.env_checker import check_env as sb3_check

    for provider in ("metaverse", "metaverse_static"):
        env = tiny_env(tiny_weights, provider=provider)
        check_env(env, skip_render_check=True)
        sb3_check(env, warn=False)
        env.close()


def test_same_seed_same_rollout_in_sync_mode_with_updates(tiny_weights):
    a, b = tiny_env(tiny_weights), tiny_env(tiny_weights)
    ma, ia = drive(a, 3, 60)
    mb, ib = drive(b, 3, 60)
    assert ia["cost_map_info"]["adaptation"]["updates_applied"] >= 2
    assert len(ma) == len(mb)
    for x, y in zip(ma, mb):
        np.testing.assert_array_equal(x, y)
    assert ia["cost_map_info"]["online_mse"] == ib["cost_map_info"]["online_mse"]
    a.close(), b.close()


def test_adaptation_lowers_the_online_mse_on_a_world_the_weights_never_saw(tiny_weights):
    results = {}
    for provider in ("metaverse", "metaverse_static"):
        env = tiny_env(tiny_weights, preset="tiny-easy", provider=provider)
        _, info = drive(env, 5, 150)
        results[provider] = info["cost_map_info"]
        env.close()
    adapted, static = results["metaverse"], results["metaverse_static"]
    assert adapted["adaptation"]["updates_applied"] >= 5 and adapted["adaptation"]["updates_rejected"] == 0
    assert static["adaptation"] is None
    assert adapted["scored_labels"] > 500 and static["scored_labels"] > 500
    assert adapted["online_mse"] < 0.7 * static["online_mse"], (adapted["online_mse"], static["online_mse"])


def test_bad_weights_raise_at_make_naming_the_file(tmp_path):
    missing = tmp_path / "nope.pt"
    with pytest.raises(CheckpointError, match="nope.pt"):
        gym.make("OffRoad-v0", config=env_preset("tiny").with_overrides(provider_options={"weights": str(missing)}))
    truncated = tmp_path / "cut.pt"
    truncated.write_bytes(b"\x80\x02not a checkpoint")
    with pytest.raises(CheckpointError, match="cut.pt"):
        OffRoadEnv(config=env_preset("tiny").with_overrides(provider_options={"weights": str(truncated)}))
    with pytest.raises(ValueError, match="mode"):
        OffRoadEnv(config=env_preset("tiny").with_overrides(provider_options={"online": {"mode": "later"}}))


def test_a_branch_reading_rays_runs_in_the_env_and_a_foreign_sensor_origin_is_refused(tmp_path):
    torch.manual_seed(0)
    for origin, name in (((0.6, 0.0, 1.2), "ok.pt"), ((0.0, 0.0, 2.0), "elsewhere.pt")):
        model = MetaVerseNet(replace(model_preset("tiny"), nontrav_rays=True, sensor_origin=origin))
        save_checkpoint(tmp_path / name, model, kind="metaverse", preset="tiny", label_scale=10.0)
    env = tiny_env(tmp_path / "ok.pt")
    try:
        obs, _ = env.reset(seed=0)
        for _ in range(5):
            obs, *_ = env.step(pursue(obs))
        assert np.all(np.isfinite(obs["cost_map"]))
    finally:
        env.close()
    env = tiny_env(tmp_path / "elsewhere.pt")
    try:
        with pytest.raises(ValueError, match="sensor_origin"):
            env.reset(seed=0)
    finally:
        env.close()


def test_a_device_the_machine_lacks_raises_at_make_naming_the_field(tiny_weights):
    bad = ["tpu", "cuda:99"] + ([] if torch.cuda.is_available() else ["cuda"])
    for name in bad:
        with pytest.raises(ValueError, match=r"MetaverseMapConfig\.device"):
            OffRoadEnv(config=env_preset("tiny").with_overrides(provider_options={"weights": str(tiny_weights),
                                                                                   "device": name}))


@pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA device on this machine")
def test_the_map_and_its_adaptation_on_cuda_match_the_cpu(tiny_weights):
    """The same drive in sync mode with the network and its inner loop on the GPU: the same
    updates, the maps equal to float rounding."""
    maps, infos = {}, {}
    for dev in ("cpu", "cuda"):
        cfg = env_preset("tiny").with_overrides(provider="metaverse", max_episode_steps=400, provider_options={
            "weights": str(tiny_weights), "online": FAST_ONLINE, "device": dev})
        env = OffRoadEnv(config=cfg)
        maps[dev], infos[dev] = drive(env, 3, 40)
        env.close()
    assert infos["cuda"]["cost_map_info"]["adaptation"]["updates_applied"] >= 1
    assert (infos["cuda"]["cost_map_info"]["adaptation"]["updates_applied"]
            == infos["cpu"]["cost_map_info"]["adaptation"]["updates_applied"])
    for a, b in zip(maps["cpu"][:10], maps["cuda"][:10]):  # before float differences can steer apart
        tol = 2.0 if a.dtype == np.uint8 else 2.0 / 255  # at most a count or two of the uint8 scale
        np.testing.assert_allclose(a.astype(np.float64), b.astype(np.float64), atol=tol)


def _adapter(weights_cfg=None, **cfg) -> OnlineAdapter:
    torch.manual_seed(0)
    model = MetaVerseNet(model_preset("tiny"))
    return OnlineAdapter(model, 10.0, OnlineConfig(**{"steps": 2, "lr": 0.05, "grad_clip": 10.0, **cfg}))


_EXIT_WHILE_ADAPTING = """
import time
import numpy as np, torch
from traversability.model import MetaVerseNet, model_preset
from traversability.online import OnlineAdapter, OnlineConfig
torch.manual_seed(0)
ad = OnlineAdapter(MetaVerseNet(model_preset("tiny")), 10.0, OnlineConfig(
    steps=1_000_000, lr=0.05, grad_clip=10.0, window_s=4.0, interval_s=1.0, settle_s=1.0))
rng = np.random.default_rng(0)
for k in range(60):  # 6 s of synthetic driving: the first update starts after 1 s + settling
    t = ad._now + 0.1
    ts = t - 0.1 + np.arange(1, 11) * 0.01
    imu = np.zeros((10, 7))
    imu[:, 0], imu[:, 3] = ts, 9.81 + 3.0 * np.sin(2 * np.pi * 2.0 * ts)
    ad.push_motion(imu, np.array([[t, 5.0 * t, 0.0, 0.0, 0.0, 0.0, 0.0]]))
    ad.push_frame(t, rng.uniform([0, -10, -0.5], [30, 10, 0.5], (800, 3)).astype(np.float32),
                  np.array([5.0 * t, 0, 0, 0, 0, 0.0]), 5.0)
    ad.step(t)
time.sleep(0.3)
print("worker busy at exit:", ad.worker_alive)
"""


def test_a_process_that_never_closes_its_adapter_exits_cleanly_mid_update():
    """A script that leaves while the worker thread is inside an update (no close(), as a user's
    script that never closes its env): the adapter is closed at exit, not torn down under torch
    (without the exit hook this aborted with "terminate called without an active exception",
    status 134, three runs of three). The update (a million inner steps, hours of work) is
    abandoned at its next inner step, so the exit neither waits for it nor outlasts close()'s join
    (with the join alone, 100 inner steps outlasted it once under the suite's load beside a training
    run and the process aborted)."""
    t0 = time.perf_counter()
    run = subprocess.run([sys.executable, "-c", _EXIT_WHILE_ADAPTING], capture_output=True, text=True, timeout=120)
    assert "worker busy at exit: True" in run.stdout, run.stdout + run.stderr
    assert run.returncode == 0 and "terminate called" not in run.stderr, run.stderr[-2000:]
    assert time.perf_counter() - t0 < 60.0  # no 10 s join timed out before the exit


def test_the_swap_is_atomic_under_concurrent_inference():
    """Inference never mixes two versions, and the weights in use carry their own delay while
    newer versions are published."""
    ad = _adapter()
    names = list(ad.meta_params)
    stop = threading.Event()

    def publish():
        k = 0
        while not stop.is_set():
            k += 1
            new = {n: torch.full_like(ad.meta_params[n], float(k)) for n in names}
            with ad._lock:  # what the worker does when an update is accepted
                ad._published = PublishedWeights(k, new, float(k))

    t = threading.Thread(target=publish)
    t.start()
    seen = set()
    cloud = np.random.default_rng(0).uniform([0, -20, -1], [40, 20, 1], (500, 3)).astype(np.float32)
    try:
        for _ in range(200):
            ad.predict(cloud, 3.0)
            if ad.loaded_version == 0:  # the meta-learned weights, before the first publication
                continue
            values = {float(p.detach().flatten()[0]) for p in ad.model.parameters()}
            assert len(values) == 1, "inference saw parameters of two versions"
            # the delay reported with the weights in use is theirs, not the newest publication's
            assert values == {ad.loaded_delay_s} and ad.loaded_version == ad.loaded_delay_s
            seen |= values
    finally:
        stop.set()
        t.join()
    assert len(seen) > 3  # many versions were swapped in while inference ran
    ad.close()


def _feed(ad: OnlineAdapter, seconds: float, rng) -> None:
    """Synthetic driving: 10 Hz frames over bumpy IMU rows along a straight line at 5 m/s."""
    t0 = ad._now
    for k in range(int(seconds * 10)):
        t = t0 + (k + 1) * 0.1
        ts = t - 0.1 + np.arange(1, 11) * 0.01
        imu = np.zeros((10, 7))
        imu[:, 0], imu[:, 3] = ts, 9.81 + 3.0 * np.sin(2 * np.pi * 2.0 * ts)
        ad.push_motion(imu, np.array([[t, 5.0 * t, 0.0, 0.0, 0.0, 0.0, 0.0]]))
        cloud = rng.uniform([0, -10, -0.5], [30, 10, 0.5], (800, 3)).astype(np.float32)
        ad.push_frame(t, cloud, np.array([5.0 * t, 0, 0, 0, 0, 0.0]), 5.0)
        ad.step(t)


@pytest.mark.parametrize("scope", ["head", "all"])
def test_meta_sigma_keeps_the_meta_learned_sigma_beside_the_adapted_mean(scope):
    """OnlineConfig.sigma='meta': once adapted weights are in use, mu is theirs and sigma the
    meta-learned network's (the same sweep through the meta-learned model); 'adapted' gives both
    from the adapted weights."""
    rng = np.random.default_rng(2)
    cloud = rng.uniform([0, -20, -1], [40, 20, 1], (800, 3)).astype(np.float32)
    preds = {}
    for source in ("adapted", "meta"):
        ad = _adapter(mode="sync", scope=scope, sigma=source, window_s=4.0, interval_s=1.0, settle_s=1.0)
        meta = ad.predict(cloud, 4.0)
        _feed(ad, 6.0, rng)
        assert ad.stats.version >= 1
        preds[source] = (meta, ad.predict(cloud, 4.0))
        assert ad.loaded_version >= 1
        ad.close()
    (meta_a, adapted), (meta_m, mixed) = preds["adapted"], preds["meta"]
    torch.testing.assert_close(meta_a.sigma, meta_m.sigma)
    assert (adapted.sigma - meta_a.sigma).abs().max() > 1e-4  # the adapted head moved sigma
    torch.testing.assert_close(mixed.sigma, meta_m.sigma, rtol=1e-5, atol=1e-6)  # ... the option keeps it
    assert (mixed.mu - meta_m.mu).abs().max() > 1e-4  # and the mean is adapted
    with pytest.raises(ValueError, match="OnlineConfig.sigma"):
        OnlineConfig(sigma="median")


def test_worker_errors_keep_the_last_good_weights_and_the_worker_stops_on_close(monkeypatch):
    rng = np.random.default_rng(1)
    ad = _adapter(mode="thread", window_s=4.0, interval_s=1.0, settle_s=1.0)
    _feed(ad, 6.0, rng)
    assert ad.wait_idle(30)
    good = ad.stats.version
    assert good >= 1 and ad.worker_alive
    monkeypatch.setattr(ad, "_adapt", lambda batch: (_ for _ in ()).throw(RuntimeError("injected")))
    _feed(ad, 3.0, rng)
    assert ad.wait_idle(30)
    assert ad.stats.worker_errors >= 1 and "injected" in ad.stats.last_error
    assert ad.stats.version == good and ad.worker_alive  # last good weights, worker still serving
    ad.close()
    assert not ad.worker_alive
    assert not any(th.name == "metaverse-adapt" and th.is_alive() for th in threading.enumerate())


def test_non_finite_or_exploding_updates_are_rejected():
    rng = np.random.default_rng(2)
    ad = _adapter(mode="sync", window_s=4.0, interval_s=1.0, settle_s=1.0, lr=1e6, grad_clip=0.0)
    _feed(ad, 8.0, rng)
    assert ad.stats.updates_rejected >= 2 and ad.stats.updates_applied == 0 and ad.stats.version == 0
    for n, p in ad.model.named_parameters():
        torch.testing.assert_close(p, ad.meta_params[n])
    ad.reset()
    assert ad.stats.updates_rejected == 0  # reset per episode


def test_make_close_cycles_leave_no_thread_and_no_client(tiny_weights):
    before = {th.ident for th in threading.enumerate()}
    cfg = env_preset("tiny").with_overrides(provider_options={"weights": str(tiny_weights),
                                                              "online": {"mode": "thread"}})
    for i in range(50):
        env = gym.make("OffRoad-v0", config=cfg)
        if i % 10 == 0:  # a world, a worker started by a few steps, then close
            env.reset(seed=i)
            env.step(np.zeros(2, np.float32))
            env.unwrapped.provider.adapter.step(1e9)  # starts the worker (an update with no frames: skipped)
            assert env.unwrapped.provider.adapter.worker_alive
        env.close()
    time.sleep(0.2)
    left = [th for th in threading.enumerate() if th.ident not in before and th.is_alive()]
    assert not left, left
    assert not any(pb.isConnected(c) for c in range(256))


@pytest.mark.filterwarnings("ignore::pytest.PytestUnhandledThreadExceptionWarning")  # the thread is killed on purpose
def test_a_dead_worker_thread_is_restarted_and_counted(monkeypatch):
    rng = np.random.default_rng(3)
    ad = _adapter(mode="thread", window_s=4.0, interval_s=1.0, settle_s=1.0)
    real_run = ad._run

    def die(job, epoch):  # something the per-update guard does not catch ends the thread
        raise SystemExit("worker killed")

    monkeypatch.setattr(ad, "_run", die)
    _feed(ad, 4.0, rng)
    deadline = time.monotonic() + 10
    while ad.worker_alive and time.monotonic() < deadline:
        time.sleep(0.01)
    assert not ad.worker_alive and "worker died" in ad.stats.last_error
    monkeypatch.setattr(ad, "_run", real_run)
    _feed(ad, 3.0, rng)  # the next update starts a new worker
    assert ad.wait_idle(30)
    assert ad.stats.worker_restarts >= 1 and ad.worker_alive and ad.stats.updates_applied >= 1
    ad.close()


def test_a_slower_lidar_sweeps_every_nth_step_and_the_map_carries_between(tiny_weights):
    """``sim.lidar.rate = control_rate / 4``: the world casts on steps 0, 4, 8, ...; between
    sweeps the network does not run and the map is the raster of the last sweep, resampled
    at the new pose (at a standstill: unchanged)."""
    cfg = env_preset("tiny")
    slow = cfg.with_overrides(sim=replace(cfg.sim, lidar=replace(cfg.sim.lidar, rate=2.5)),
                              provider="metaverse_static", provider_options={"weights": str(tiny_weights)})
    assert slow.sweep_period == 4 and cfg.sweep_period == 1
    env = OffRoadEnv(config=slow)
    env.reset(seed=0)
    scans, predicts = [], []
    real_scan, real_predict = env.world.scan, env.provider.adapter.predict
    env.world.scan = lambda rng: scans.append(env._steps) or real_scan(rng)
    env.provider.adapter.predict = lambda *a: predicts.append(env._steps) or real_predict(*a)
    pv = env.provider
    rasters = []
    for _ in range(9):
        obs = env.step(np.array([0.0, -1.0], np.float32))[0]  # brake: the raster stays put
        rasters.append((pv.origin, pv.mean.copy(), pv.nontrav.copy(), pv.known.copy()))
    assert scans == [4, 8] and predicts == [4, 8]
    for k in (1, 2):  # steps 2-3 carry the raster of step 1 (the reset's sweep)
        assert rasters[k][0] == rasters[0][0]
        for a, b in zip(rasters[k][1:], rasters[0][1:]):
            np.testing.assert_array_equal(a, b)
    assert not np.array_equal(rasters[3][1], rasters[2][1])  # step 4's sweep is fused
    assert obs["cost_map"][2].mean() > 0.05  # the map is observed
    env.close()
    with pytest.raises(ValueError, match="sim.lidar.rate"):
        cfg.with_overrides(sim=replace(cfg.sim, lidar=replace(cfg.sim.lidar, rate=3.0)))
    with pytest.raises(ValueError, match="sim.lidar.rate"):
        cfg.with_overrides(sim=replace(cfg.sim, lidar=replace(cfg.sim.lidar, rate=20.0)))


def _fuse_nontrav(pv, nt: np.ndarray, observed: np.ndarray) -> None:
    """One sweep of non-traversability ``nt`` (model grid) at the origin, everything else flat."""
    z = np.zeros_like(nt)
    pv._fuse(z, z, nt, np.zeros((0,) + nt.shape, np.float32), observed, 0.0, 0.0, 0.0)


def _lethal_at(pv, x: float, y: float) -> bool:
    """Whether the observation marks the cell under vehicle-frame point (x, y) lethal (std =
    std_scale on a known cell)."""
    cm = pv._sample(0.0, 0.0, 0.0)
    i, j = int(pv.spec.size / 2 - x / pv.spec.resolution), int(pv.spec.size / 2 - y / pv.spec.resolution)
    return bool(cm.known[i, j] and cm.std[i, j] >= pv.spec.std_scale)


def test_nontrav_hold_keeps_a_flag_that_later_sweeps_lower_and_max_keeps_a_narrow_one(tiny_weights):
    """A cell flagged at 0.9 by one sweep, then seen at 0.1 by three: the blend (weight 0.5)
    brings it to 0.2, under the threshold; a hold of 0.9 keeps 0.9^4 = 0.66 of the peak. And a
    raster cell that holds one flagged model cell among flat ones is flagged under the "max"
    reduction, not under the mean."""
    from offroad_env.costmaps.base import CostMapSpec
    from offroad_env.costmaps.metaverse import MetaverseMapConfig, MetaverseProvider

    spec = CostMapSpec(size=16, resolution=4.0)  # raster cells hold several of the tiny model's 1.6 m cells
    grid = model_preset("tiny").grid
    gx, gy = grid.cell_centres()
    shape = (len(gx), len(gy))
    i0, j0 = int(np.argmin(np.abs(gx - 3.0))), int(np.argmin(np.abs(gy - 0.0)))
    x0, y0 = float(gx[i0]), float(gy[j0])
    observed = np.ones(shape, bool)
    flagged, low = np.zeros(shape, np.float32), np.zeros(shape, np.float32)
    flagged[i0, j0], low[i0, j0] = 0.9, 0.1
    lethal = {}
    for name, kw in {"blend": {}, "hold": {"nontrav_hold": 0.9}}.items():
        pv = MetaverseProvider(spec, MetaverseMapConfig(weights=str(tiny_weights), preset="tiny", adapt=False,
                                                        nontrav_reduce="max", **kw))
        pv._recentre(0.0, 0.0)
        _fuse_nontrav(pv, flagged, observed)
        first = _lethal_at(pv, x0, y0)
        for _ in range(3):
            _fuse_nontrav(pv, low, observed)
        lethal[name] = (first, _lethal_at(pv, x0, y0))
        pv.close()
    assert lethal["blend"] == (True, False)
    assert lethal["hold"] == (True, True)
    # a lone flagged model cell: its raster cell's mean is diluted by the flat model cells in it
    one = np.zeros(shape, np.float32)
    one[i0, j0] = 0.5
    seen = {}
    for reduce in ("mean", "max"):
        pv = MetaverseProvider(spec, MetaverseMapConfig(weights=str(tiny_weights), preset="tiny", adapt=False,
                                                        nontrav_reduce=reduce))
        pv._recentre(0.0, 0.0)
        _fuse_nontrav(pv, one, observed)
        seen[reduce] = float(pv.nontrav.max())
        pv.close()
    assert seen["max"] == pytest.approx(0.5) and seen["mean"] < 0.4
    with pytest.raises(ValueError, match="nontrav_hold"):
        MetaverseMapConfig(nontrav_hold=1.0)
    with pytest.raises(ValueError, match="nontrav_reduce"):
        MetaverseMapConfig(nontrav_reduce="median")
