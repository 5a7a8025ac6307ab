"""Train a Stable-Baselines3 agent (PPO or SAC) on cost-map observations of OffRoad.

    python examples/train_sb3.py --algo ppo --env OffRoad-fast-v0 --steps 200000 --envs 2
    python examples/train_sb3.py --evaluate runs/sb3/ppo_final.zip --episodes 3

The policy is SB3's ``MultiInputPolicy``: a CNN on the (3, 64, 64) uint8 cost map and an MLP on
the state vector and the path. Checkpoints (``runs/sb3/<algo>_<steps>_steps.zip``) are written
every ``--checkpoint-every`` steps and training resumes from the newest one with ``--resume``;
TensorBoard logs go to ``runs/sb3/tb``. Evaluation prints the paper-style motion row.
"""

from __future__ import annotations

import argparse
import re
from pathlib import Path

import gymnasium as gym
import numpy as np

import offroad_env  # noqa: F401  registers the ids
from offroad_env.metrics import format_header, format_row


def make_vec_env(env_id: str, n_envs: int, seed: int, preset: str | None):
    from stable_baselines3.common.env_util import make_vec_env as sb3_make_vec_env
    from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

    kwargs = {"config": offroad_env.env_preset(preset)} if preset else {}
    vec_cls = SubprocVecEnv if n_envs > 1 else DummyVecEnv
    return sb3_make_vec_env(env_id, n_envs=n_envs, seed=seed, vec_env_cls=vec_cls, env_kwargs=kwargs)


def latest_checkpoint(run_dir: Path, algo: str) -> Path | None:
    found = [(int(m.group(1)), p) for p in run_dir.glob(f"{algo}_*_steps.zip")
             if (m := re.search(r"_(\d+)_steps\.zip$", p.name))]
    return max(found)[1] if found else None


def train(args: argparse.Namespace) -> Path:
    from stable_baselines3 import PPO, SAC
    from stable_baselines3.common.callbacks import CheckpointCallback

    algo_cls = {"ppo": PPO, "sac": SAC}[args.algo]
    run_dir = Path(args.run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    venv = make_vec_env(args.env, args.envs, args.seed, args.preset)
    ckpt = latest_checkpoint(run_dir, args.algo) if args.resume else None
    tb = str(run_dir / "tb") if _has_tensorboard() else None
    if ckpt is not None:
        print(f"resuming from {ckpt}")
        model = algo_cls.load(ckpt, env=venv, tensorboard_log=tb)
        buffer = ckpt.with_name(ckpt.name.replace(f"{args.algo}_", f"{args.algo}_replay_buffer_").replace(".zip", ".pkl"))
        if args.algo == "sac" and buffer.exists():
            model.load_replay_buffer(buffer)
    else:
        extra = {"n_steps": args.n_steps, "batch_size": 64} if args.algo == "ppo" else {"buffer_size": 50_000}
        model = algo_cls("MultiInputPolicy", venv, seed=args.seed, verbose=1, tensorboard_log=tb, **extra)
    callback = CheckpointCallback(save_freq=max(args.checkpoint_every // args.envs, 1), save_path=str(run_dir),
                                  name_prefix=args.algo, save_replay_buffer=args.algo == "sac")
    remaining = args.steps if ckpt is None else max(args.steps - model.num_timesteps, 0)  # --steps is the total
    model.learn(total_timesteps=remaining, callback=callback, reset_num_timesteps=ckpt is None,
                progress_bar=_has_progress_bar())
    final = run_dir / f"{args.algo}_final.zip"
    model.save(final)
    venv.close()
    return final


def evaluate(path: str, env_id: str, episodes: int, seed: int, preset: str | None) -> dict:
    from stable_baselines3 import PPO, SAC

    algo_cls = SAC if "sac" in Path(path).name else PPO
    model = algo_cls.load(path)
    kwargs = {"config": offroad_env.env_preset(preset)} if preset else {}
    env = gym.make(env_id, **kwargs)
    successes, summaries = [], []
    for ep in range(episodes):
        obs, _ = env.reset(seed=seed + ep)
        done = False
        while not done:
            action, _ = model.predict(obs, deterministic=True)
            obs, _, term, trunc, info = env.step(action)
            done = term or trunc
        successes.append(float(info.get("success", False)))
        summaries.append(info["motion_episode"])
    env.close()
    mean = {k: float(np.nanmean([s[k] for s in summaries])) for k in summaries[0]}
    print(format_header())
    print(format_row(mean, float(np.mean(successes)), name=Path(path).stem))
    return {"success_rate": float(np.mean(successes)), "motion": mean}


def _has_tensorboard() -> bool:
    try:
        import tensorboard  # noqa: F401
    except ImportError:
        return False
    return True


def _has_progress_bar() -> bool:
    try:
        import rich  # noqa: F401
        import tqdm  # noqa: F401
    except ImportError:
        return False
    return True


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--algo", choices=("ppo", "sac"), default="ppo")
    parser.add_argument("--env", default="OffRoad-fast-v0")
    parser.add_argument("--preset", default=None, help="env preset instead of the id's (e.g. tiny)")
    parser.add_argument("--steps", type=int, default=200_000)
    parser.add_argument("--envs", type=int, default=2)
    parser.add_argument("--n-steps", type=int, default=512, help="PPO rollout length per env")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--run-dir", default="runs/sb3")
    parser.add_argument("--checkpoint-every", type=int, default=20_000)
    parser.add_argument("--resume", action="store_true")
    parser.add_argument("--evaluate", default=None, help="a saved model to evaluate instead of training")
    parser.add_argument("--episodes", type=int, default=3)
    args = parser.parse_args(argv)
    if args.evaluate:
        evaluate(args.evaluate, args.env, args.episodes, args.seed, args.preset)
        return
    final = train(args)
    print(f"saved {final}")
    evaluate(str(final), args.env, args.episodes, args.seed, args.preset)


if __name__ == "__main__":
    main()
