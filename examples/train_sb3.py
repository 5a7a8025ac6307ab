"""Train a Stable-Baselines3 agent (PPO or SAC) on cost-map observations of OffRoad.

    python examples/train_sb3.py --algo ppo --env OffRoad-fast-v0 --steps 300000 --envs 2
    python examples/train_sb3.py --evaluate runs/sb3/ppo_final.zip --episodes 5
    python examples/train_sb3.py --curve runs/sb3 --algo ppo      # evaluate every checkpoint
    python examples/train_sb3.py --export runs/sb3/sac_final.zip --to policies/sac.zip  # for driving

The policy is SB3's ``MultiInputPolicy`` with SB3's default hyperparameters: a CNN on the
(3, 64, 64) uint8 cost map and an MLP on the state vector and the path. The env's reward is the
``"drive"`` reward (:func:`offroad_env.reward_preset`: small exit penalties, a 10 s stall limit
with the same penalty, a lateral-offset term), whatever the id's own (``--reward lap`` keeps
OffRoad-v0's lap reward). Worlds: a pool of 4 per env, drawn per reset (OffRoad-fast-v0).

Outputs in ``--run-dir``: checkpoints ``<algo>_<steps>_steps.zip`` every ``--checkpoint-every``
steps and at the end of training (SAC's replay buffer beside each, and at the end when a time box
stopped it; ``--resume`` continues from the newest), ``monitor/`` (SB3 Monitor CSVs: return, length
and course progress of every training episode), TensorBoard logs in ``tb/``, and after training
``<algo>_final.zip``, ``eval.json`` (the deterministic policy on ``--episodes`` worlds it never
trained on: reset seeds from ``--eval-seed``, 1000 by default) and ``curve.json`` /
``learning_curve.png`` (training-episode progress and the per-checkpoint evaluation).
"""

from __future__ import annotations

import argparse
import json
import re
import shutil
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np

import offroad_env  # noqa: F401  registers the ids
from experiments.policy_attempt import drive_policy, load_policy
from offroad_env.metrics import format_header, format_row
from traversability.atomic import atomic_path, atomic_write_json

EVAL_SEED = 1000  # reset seeds of the evaluation worlds (training worlds come from --seed's stream)


def env_config(env_id: str, preset: str | None, reward: str) -> offroad_env.EnvConfig:
    """The id's config (or ``preset``'s) with the named reward; ``drive`` adds the 10 s stall limit."""
    config = offroad_env.env_preset(preset or offroad_env.ENV_IDS.get(env_id, "default"))
    overrides: dict = {"reward": offroad_env.reward_preset(reward)}
    if reward == "drive" and config.stall_seconds == 0:
        overrides["stall_seconds"] = 10.0
    return config.with_overrides(**overrides)


def make_vec_env(env_id: str, n_envs: int, seed: int, config: offroad_env.EnvConfig, monitor_dir: Path | None,
                 append: bool = False):
    from stable_baselines3.common.env_util import make_vec_env as sb3_make_vec_env
    from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

    vec_cls = SubprocVecEnv if n_envs > 1 else DummyVecEnv
    return sb3_make_vec_env(env_id, n_envs=n_envs, seed=seed, vec_env_cls=vec_cls, env_kwargs={"config": config},
                            monitor_dir=str(monitor_dir) if monitor_dir else None,
                            monitor_kwargs={"info_keywords": ("progress",), "override_existing": not append})


def checkpoints(run_dir: Path, algo: str) -> list[tuple[int, Path]]:
    """``(steps, path)`` of the run's checkpoints, oldest first."""
    return sorted((int(m.group(1)), p) for p in Path(run_dir).glob(f"{algo}_*_steps.zip")
                  if (m := re.search(r"_(\d+)_steps\.zip$", p.name)))


def latest_checkpoint(run_dir: Path, algo: str) -> Path | None:
    found = checkpoints(run_dir, algo)
    return found[-1][1] if found else None


def WallClockLimit(seconds: float):
    """An SB3 callback that ends ``learn`` once ``seconds`` of wall time have passed."""
    import time

    from stable_baselines3.common.callbacks import BaseCallback

    class _Limit(BaseCallback):
        def _on_training_start(self) -> None:
            self._end = time.monotonic() + seconds

        def _on_step(self) -> bool:
            return time.monotonic() < self._end

    return _Limit()


def replay_buffer_beside(checkpoint: Path, algo: str) -> Path:
    """The replay buffer file that belongs to ``<algo>_<steps>_steps.zip`` (SB3's
    ``CheckpointCallback`` naming): ``<algo>_replay_buffer_<steps>_steps.pkl`` in the same folder."""
    return checkpoint.with_name(checkpoint.name.replace(f"{algo}_", f"{algo}_replay_buffer_", 1).replace(".zip", ".pkl"))


def train(args: argparse.Namespace) -> tuple[Path, int]:
    """Train (or resume) one run; the final model's path and its environment steps."""
    import torch
    from stable_baselines3 import PPO, SAC
    from stable_baselines3.common.callbacks import CheckpointCallback

    torch.set_num_threads(args.threads)
    algo_cls = {"ppo": PPO, "sac": SAC}[args.algo]
    run_dir = Path(args.run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    config = env_config(args.env, args.preset, args.reward)
    ckpt = latest_checkpoint(run_dir, args.algo) if args.resume else None
    venv = make_vec_env(args.env, args.envs, args.seed, config, run_dir / "monitor", append=ckpt is not None)
    tb = str(run_dir / "tb") if _has("tensorboard") else None
    if ckpt is not None:
        print(f"resuming from {ckpt}")
        model = algo_cls.load(ckpt, env=venv, tensorboard_log=tb)
        buffer = replay_buffer_beside(ckpt, args.algo)
        if args.algo == "sac":
            if buffer.exists():
                model.load_replay_buffer(buffer)
            else:
                print(f"warning: no replay buffer {buffer.name} beside {ckpt.name}: SAC goes on from an empty buffer",
                      file=sys.stderr)
    else:
        extra = {"n_steps": args.n_steps} if args.algo == "ppo" and args.n_steps else {}
        if args.algo == "sac":
            extra["buffer_size"] = args.buffer_size  # 1e6 images of 3x64x64 would not fit in memory
        model = algo_cls("MultiInputPolicy", venv, seed=args.seed, verbose=1, tensorboard_log=tb, **extra)
    callback = CheckpointCallback(save_freq=max(args.checkpoint_every // args.envs, 1), save_path=str(run_dir),
                                  name_prefix=args.algo, save_replay_buffer=args.algo == "sac")
    if args.max_minutes is not None:
        from stable_baselines3.common.callbacks import CallbackList

        callback = CallbackList([callback, WallClockLimit(args.max_minutes * 60.0)])
    remaining = args.steps if ckpt is None else max(args.steps - model.num_timesteps, 0)  # --steps is the total
    model.learn(total_timesteps=remaining, callback=callback, reset_num_timesteps=ckpt is None,
                progress_bar=_has("rich") and _has("tqdm"))
    final = run_dir / f"{args.algo}_final.zip"
    with atomic_path(final) as tmp:
        model.save(tmp)
    # the end point as a checkpoint too: the learning curve ends at the policy a run ships, and
    # --resume after a time box goes on from here, not from the last periodic checkpoint
    end = run_dir / f"{args.algo}_{model.num_timesteps}_steps.zip"
    if not end.exists():
        with atomic_path(end) as tmp:
            shutil.copyfile(final, tmp)  # the same model: its file, not a second serialisation
    if args.algo == "sac" and model.num_timesteps < args.steps:  # stopped early: keep the buffer to go on with
        with atomic_path(replay_buffer_beside(end, args.algo)) as tmp:
            model.save_replay_buffer(tmp)
    venv.close()
    return final, int(model.num_timesteps)


def evaluate(path: str | Path, env_id: str, episodes: int, seed: int, config: offroad_env.EnvConfig,
             verbose: bool = True) -> dict:
    """The deterministic policy on ``episodes`` worlds (reset seeds ``seed``, ``seed + 1``, ...),
    each built afresh and never in a training pool; progress [m], success and the motion row."""
    model = load_policy(path)
    env = gym.make(env_id, config=config.with_overrides(world_mode="reuse"))
    runs = []
    for ep in range(episodes):
        info, _, _ = drive_policy(model, env, seed + ep)
        runs.append({"seed": seed + ep, "progress_m": float(info["progress"]), "success": bool(info.get("success")),
                     "ended_by": info["ended_by"], "course_length_m": float(info["course_length"]),
                     "motion": info["motion_episode"]})
    env.close()
    mean = {k: float(np.nanmean([r["motion"][k] for r in runs])) for k in runs[0]["motion"]}
    result = {"model": str(path), "env": env_id, "episodes": episodes, "eval_seed": seed,
              "progress_mean_m": float(np.mean([r["progress_m"] for r in runs])),
              "success_rate": float(np.mean([r["success"] for r in runs])), "motion": mean, "runs": runs}
    if verbose:
        print(format_header())
        print(format_row(mean, result["success_rate"], name=Path(path).stem))
        print(f"mean progress {result['progress_mean_m']:.1f} m over {episodes} unseen worlds: "
              f"{[round(r['progress_m']) for r in runs]}")
    return result


def export_policy(src: str | Path, dst: str | Path) -> Path:
    """The saved model ``src`` without its optimisers' moments, written atomically to ``dst``: the
    policy's weights, hyperparameters and step count unchanged, Adam's state empty (about half of a
    SAC file). It drives as ``src`` does; resume training from the run's checkpoints, not from it."""
    model = load_policy(src)
    if type(model).__name__ == "SAC" and "sac" not in Path(dst).name:
        raise ValueError(f"--to {dst}: a SAC model's file name must contain 'sac' (load_policy tells SAC from PPO by it)")
    names, _ = model._get_torch_save_params()
    for name in names:
        if name.endswith("optimizer"):
            owner = model
            for part in name.split("."):
                owner = getattr(owner, part)
            owner.state.clear()
    with atomic_path(dst) as tmp:
        model.save(tmp)
    return Path(dst)


def training_episodes(run_dir: Path) -> dict[str, list[float]]:
    """Every training episode in the Monitor CSVs (one per env, appended on resume): the step at
    which it ended (its env's steps times the number of envs, which step in lockstep), return,
    length and course progress [m]."""
    files = sorted((Path(run_dir) / "monitor").glob("*.monitor.csv"))
    rows = []
    for f in files:
        lines = [ln for ln in f.read_text().splitlines() if ln and not ln.startswith("#") and not ln.startswith("r,")]
        vals = [tuple(float(v) for v in ln.split(",")[:4]) for ln in lines]  # r, l, t, progress
        ends = np.cumsum([v[1] for v in vals]) * len(files)
        rows += [(float(e), *v) for e, v in zip(ends, vals)]
    rows.sort(key=lambda r: r[0])
    return {"steps": [r[0] for r in rows], "return": [r[1] for r in rows], "length": [r[2] for r in rows],
            "progress": [r[4] for r in rows]}


def learning_curve(run_dir: Path, algo: str, env_id: str, episodes: int, seed: int,
                   config: offroad_env.EnvConfig, known: dict[int, dict] | None = None) -> dict:
    """Evaluate every checkpoint deterministically (cached in ``curve.json``) and plot it with the
    training episodes' progress in ``learning_curve.png``. ``known``: evaluations already made
    (steps -> :func:`evaluate`'s result, e.g. the final model's), not run again."""
    run_dir = Path(run_dir)
    cache = run_dir / "curve.json"
    curve = json.loads(cache.read_text()) if cache.exists() else {"checkpoints": {}}
    for steps, path in checkpoints(run_dir, algo):
        key = str(steps)
        if key not in curve["checkpoints"] or curve["checkpoints"][key].get("episodes") != episodes:
            r = (known or {}).get(steps) or evaluate(path, env_id, episodes, seed, config, verbose=False)
            curve["checkpoints"][key] = {k: r[k] for k in ("progress_mean_m", "success_rate", "episodes")}
            print(f"{path.name}: mean progress {r['progress_mean_m']:.1f} m", flush=True)
            atomic_write_json(cache, curve)
    curve["training"] = training_episodes(run_dir)
    atomic_write_json(cache, curve)
    _plot_curve(curve, run_dir / "learning_curve.png", f"{algo.upper()} on {env_id}")
    return curve


def _plot_curve(curve: dict, path: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4))
    tr = curve.get("training", {})
    if tr.get("steps"):
        p = np.asarray(tr["progress"])
        k = max(len(p) // 50, 1)
        smooth = np.convolve(p, np.ones(k) / k, mode="valid")
        ax.plot(tr["steps"], p, ".", ms=2, alpha=0.3, color="tab:blue")
        ax.plot(tr["steps"][k - 1:], smooth, color="tab:blue", label=f"training episodes (stochastic, mean of {k})")
    pts = sorted((int(s), v["progress_mean_m"]) for s, v in curve["checkpoints"].items())
    if pts:
        ax.plot(*zip(*pts), "o-", color="tab:red", label="checkpoints, deterministic, unseen worlds")
    ax.set_xlabel("environment steps")
    ax.set_ylabel("course progress per episode [m]")
    ax.set_title(title)
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110, bbox_inches="tight")
    plt.close(fig)


def _has(module: str) -> bool:
    try:
        __import__(module)
    except ImportError:
        return False
    return True


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--algo", choices=("ppo", "sac"), default="ppo")
    parser.add_argument("--env", default="OffRoad-fast-v0")
    parser.add_argument("--preset", default=None, help="env preset instead of the id's (e.g. tiny-fast)")
    parser.add_argument("--reward", choices=offroad_env.config.REWARD_PRESETS, default="drive")
    parser.add_argument("--steps", type=int, default=300_000, help="total environment steps")
    parser.add_argument("--envs", type=int, default=2, help="SubprocVecEnv workers (one per core)")
    parser.add_argument("--n-steps", type=int, default=None, help="PPO rollout length per env (SB3 default 2048)")
    parser.add_argument("--buffer-size", type=int, default=50_000, help="SAC replay buffer (transitions)")
    parser.add_argument("--threads", type=int, default=1, help="torch threads of the learner")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--run-dir", default="runs/sb3")
    parser.add_argument("--checkpoint-every", type=int, default=25_000)
    parser.add_argument("--resume", action="store_true")
    parser.add_argument("--max-minutes", type=float, default=None,
                        help="end training after this much wall time (the final model is saved; --resume goes on)")
    parser.add_argument("--evaluate", default=None, help="a saved model to evaluate instead of training")
    parser.add_argument("--curve", default=None, help="a run directory: evaluate its checkpoints, plot the curve")
    parser.add_argument("--export", default=None, help="a saved model to write without its optimiser state (--to)")
    parser.add_argument("--to", default=None, help="where --export writes (keep 'sac' in a SAC file's name)")
    parser.add_argument("--episodes", type=int, default=5, help="evaluation worlds")
    parser.add_argument("--eval-seed", type=int, default=EVAL_SEED)
    args = parser.parse_args(argv)
    if args.export:
        if not args.to:
            parser.error("--export needs --to PATH")
        print(f"wrote {export_policy(args.export, args.to)}")
        return {"exported": str(args.to)}
    config = env_config(args.env, args.preset, args.reward)
    if args.evaluate:
        return evaluate(args.evaluate, args.env, args.episodes, args.eval_seed, config)
    if args.curve:
        return learning_curve(Path(args.curve), args.algo, args.env, args.episodes, args.eval_seed, config)
    final, steps = train(args)
    print(f"saved {final}")
    result = evaluate(final, args.env, args.episodes, args.eval_seed, config)
    atomic_write_json(Path(args.run_dir) / "eval.json", result)
    learning_curve(Path(args.run_dir), args.algo, args.env, args.episodes, args.eval_seed, config,
                   known={steps: result})
    return result


if __name__ == "__main__":
    main()
