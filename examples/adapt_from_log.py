"""Adapt a trained NoRML policy from a recorded log of (s, a, s'), without rewards.

    python -m examples.adapt_from_log [--run RUN_DIR] [--quick] [--out DIR]    # from the repo root

Without --run it first meta-trains the glider family of examples/custom_env.py into DIR/run.
Then, for each motor wiring below, it plays the meta-policy in the Gymnasium env, saves the
(s, a, s') of those episodes to DIR/log-N.npz (rewards are not kept: the robot's log has none),
adapts from the file with `norml.deploy.load` + `read_transitions`, and compares the returns
of the meta-policy and the adapted policy on the same starts.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import gymnasium
import numpy as np

import examples.custom_env  # noqa: F401  (registers glider-flipped and examples/GliderFlipped-v0)
import norml
from norml.deploy import load, read_transitions

ENV = "examples.custom_env:glider-flipped"
# the two motors' gains: each wiring is one task (a negative gain is a motor wired backwards)
WIRINGS = ([1.0, 1.0], [-1.0, 1.0], [1.2, -0.8], [-0.7, -1.3])


def play(env, policy, episodes: int, deterministic: bool, seed: int):
    """Run `episodes` episodes; return the (s, a, s') arrays [K, H, ...] and the returns."""
    rng = np.random.default_rng(seed)  # the exploration noise, when not deterministic
    s, a, s_next, returns = [], [], [], []
    for episode in range(episodes):
        observation, _ = env.reset(seed=seed + episode)
        rows, total, done = [], 0.0, False
        while not done:
            action = policy.act(observation, deterministic=deterministic, rng=rng)
            next_observation, reward, terminated, truncated, _ = env.step(action)
            rows.append((observation, action, next_observation))
            total, observation, done = total + reward, next_observation, terminated or truncated
        s.append([r[0] for r in rows]), a.append([r[1] for r in rows]), s_next.append([r[2] for r in rows])
        returns.append(total)
    return np.array(s), np.array(a), np.array(s_next), returns  # the glider never terminates: [K, H]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--run", help="a trained run directory of glider-flipped (default: train one)")
    parser.add_argument("--quick", action="store_true", help="3 training iterations: a smoke test, not a result")
    parser.add_argument("--out", default="runs/adapt-from-log", help="where the run, logs and policies go")
    args = parser.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)

    run_dir = args.run
    if run_dir is None:
        run_dir = out / "run"
        norml.train(ENV, "norml", out=run_dir, seed=100, force=True, **({"iterations": 3} if args.quick else {}))
    agent = load(run_dir)  # an Agent: the latest checkpoint's meta-policy and NoRML's inner step
    episodes = agent.config.rollouts_per_task  # as many episodes as training adapts from

    before, after = [], []
    for n, gains in enumerate(WIRINGS):
        env = gymnasium.make("examples/GliderFlipped-v0", task=gains)
        # 1. the log: the exploring meta-policy's transitions, as a robot would record them
        s, a, s_next, _ = play(env, agent.policy, episodes, deterministic=False, seed=1000 * n)
        log = out / f"log-{n}.npz"
        np.savez(log, observations=s, actions=a, next_observations=s_next)
        # 2. adapt from the file alone: NoRML's learned advantage replaces the reward
        policy = agent.adapt(**read_transitions(log))
        policy.save(out / f"adapted-{n}", force=True)  # norml.load(DIR) reads it back
        # 3. compare on the same starts, without exploration noise
        *_, pre = play(env, agent.policy, 5, deterministic=True, seed=10_000)
        *_, post = play(env, policy, 5, deterministic=True, seed=10_000)
        before.append(np.mean(pre)), after.append(np.mean(post))
        print(f"gains {gains}: {s.shape[0] * s.shape[1]} transitions; return {before[-1]:7.2f} -> {after[-1]:7.2f}")
    print(f"mean over wirings: meta-policy {np.mean(before):.2f}, adapted from the log {np.mean(after):.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
