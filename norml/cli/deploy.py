"""`norml adapt`, `norml rollout` and `norml record`: the deployment commands (see norml/deploy.py)."""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

from norml.cli.common import CliError, require_positive


def _gymnasium_envs() -> str:
    """`name (--task: meaning)` for every registered env with a Gymnasium id."""
    from norml import envs

    shown = [(n, envs.spec(n).gymnasium) for n in envs.names()]
    return "; ".join(f"{name} (--task: {gym.task_meaning})" for name, gym in shown if gym is not None)


def add_parsers(sub) -> None:
    adapt = sub.add_parser(
        "adapt",
        help="adapt a trained policy from recorded transitions (no rewards for norml)",
        description=(
            "Adapt the meta-policy of run DIR from transitions recorded anywhere and save the adapted "
            "policy. FILE.npz holds observations [N, obs] (physical units), actions [N, act], "
            "next_observations [N, obs] (or [K, H, ...] episode-shaped), and optionally valid [N] or "
            "[K, H] and rewards (required by maml and maml-offset, refused by norml and maml-laf: they "
            "adapt without rewards). A flat [N, ...] batch counts as one episode."
        ),
    )
    adapt.add_argument("run_dir", metavar="DIR", help="run directory (with checkpoints)")
    adapt.add_argument(
        "--transitions", required=True, metavar="FILE.npz", help="recorded transitions (norml record writes them)"
    )
    adapt.add_argument("--out", required=True, metavar="ADAPTED_DIR", help="new directory for the adapted policy")
    adapt.add_argument("--checkpoint", type=int, metavar="STEP", help="checkpoint iteration (default: the latest)")
    adapt.add_argument("--force", action="store_true", help="replace an existing adapted-policy directory")
    adapt.set_defaults(func=run_adapt)

    rollout = sub.add_parser(
        "rollout",
        help="run a policy in a Gymnasium env and print its returns",
        description=(
            "Run the meta-policy of a run directory, or an adapted policy written by 'norml adapt', "
            "in one of the Gymnasium envs under one task and print each episode's return."
        ),
    )
    _add_policy_env_task(rollout)
    rollout.add_argument("--episodes", type=int, default=5, metavar="N", help="episodes (default 5)")
    rollout.add_argument("--seed", type=int, default=0, metavar="S", help="seed of resets and action noise")
    rollout.add_argument(
        "--checkpoint", type=int, metavar="STEP", help="checkpoint of a run directory (default: the latest)"
    )
    mode = rollout.add_mutually_exclusive_group()
    mode.add_argument(
        "--deterministic",
        dest="deterministic",
        action="store_true",
        default=True,
        help="act with the mean action (the default)",
    )
    mode.add_argument("--stochastic", dest="deterministic", action="store_false", help="sample actions")
    rollout.add_argument(
        "--video",
        metavar="FILE.mp4",
        help="also write every episode's frames, one after another, as an mp4 (needs the extra norml[video]; "
        "rendering is headless: MUJOCO_GL=egl by default without a display)",
    )
    rollout.set_defaults(func=run_rollout)

    rec = sub.add_parser(
        "record",
        help="run a policy in a Gymnasium env and save its transitions for 'norml adapt'",
        description=(
            "Run the meta-policy of a run directory, or an adapted policy, in one of the Gymnasium envs "
            "under one task and write the transitions to FILE.npz, which 'norml adapt DIR --transitions "
            "FILE.npz' reads: observations, actions, next_observations [K, H, ...] and valid [K, H] (False "
            "after an episode ended; H is the longest episode), and rewards [K, H] where the policy's "
            "algorithm adapts from them (maml, maml-offset; --rewards / --no-rewards to choose). Actions "
            "are sampled (--deterministic: the mean action), as training explores before adapting."
        ),
    )
    _add_policy_env_task(rec)
    rec.add_argument(
        "--episodes",
        type=int,
        metavar="N",
        help="episodes (default: the run's rollouts_per_task, what its training adapted from)",
    )
    rec.add_argument("--out", required=True, metavar="FILE.npz", help="the transitions file to write (new)")
    rec.add_argument("--force", action="store_true", help="replace an existing --out file")
    rec.add_argument("--seed", type=int, default=0, metavar="S", help="seed of resets and action noise")
    rec.add_argument(
        "--checkpoint", type=int, metavar="STEP", help="checkpoint of a run directory (default: the latest)"
    )
    rec.add_argument("--deterministic", action="store_true", help="act with the mean action (default: sample)")
    rec.add_argument(
        "--rewards",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="keep the rewards in the file (default: where the policy's algorithm adapts from them)",
    )
    rec.set_defaults(func=run_record)


def _add_policy_env_task(parser) -> None:
    """The arguments `rollout` and `record` share: the policy, its env and the task."""
    parser.add_argument("policy", metavar="DIR_OR_ADAPTED", help="run directory or adapted-policy directory")
    parser.add_argument(
        "--env",
        help="a registered env with a Gymnasium id, or MODULE:NAME (default: the policy's): " + _gymnasium_envs(),
    )
    parser.add_argument(
        "--task",
        required=True,
        metavar="VALUE",
        help="the task in the env's units: V, or V1,V2,... for several (one outside the env's training "
        "tasks runs, with a warning naming their range)",
    )


def run_adapt(args) -> int:
    from norml.deploy import AdaptedPolicy, Agent, is_policy_dir, load, read_transitions

    out = Path(args.out)
    if out.exists() and not args.force:
        raise CliError(f"--out {str(out)!r} already exists; choose another directory or pass --force")
    if out.exists() and not is_policy_dir(out):
        raise CliError(f"--out {str(out)!r} exists and is not an adapted-policy directory; it is left as it is")
    arrays = read_transitions(args.transitions)
    agent = load(args.run_dir, args.checkpoint)
    if isinstance(agent, AdaptedPolicy):
        raise CliError(f"{args.run_dir!r} is an adapted policy; adapt from the run directory it came from")
    assert isinstance(agent, Agent)
    policy = agent.adapt(**arrays)
    policy.save(out, force=args.force)
    used = policy.source.get("transitions", 0)
    what = "returned its meta-policy (dr does not adapt)" if not policy.adapted else f"adapted from {used} transitions"
    print(f"{agent.config.algo} on {agent.config.env}, iteration {agent.iteration}: {what}\n  wrote {out}")
    return 0


def _task_value(env_name: str, gym, text: str):
    """The value of --task for `gymnasium.make`: a number (a list for the generic adapter)."""
    try:
        values = [float(part) for part in text.split(",")]
    except ValueError:
        values = [math.nan]
    if not all(math.isfinite(v) for v in values):
        raise CliError(f"--task must be a finite number (or numbers separated by commas), got {text!r}")
    if gym.entry_point is None:  # the generic adapter checks the count against the env's task
        return values
    if len(values) != 1:
        raise CliError(f"--task for {env_name} is one number ({gym.task_meaning}), got {text!r}")
    if gym.task_kwarg == "swap":
        if values[0] not in (0.0, 1.0):
            raise CliError(f"--task for {env_name} is 0 (motors as built) or 1 (swapped), got {text!r}")
        return bool(values[0])
    return values[0]


def _policy_and_env(args, render: bool):
    """The policy of args.policy (args.checkpoint) and the Gymnasium env of --env (default: the
    policy's) under --task, checked against each other: (policy, env, its Gymnasium id, the
    task keyword, the task value)."""
    import gymnasium

    from norml import envs
    from norml.deploy import Agent, load

    if args.env is not None:
        envs.spec(args.env)  # an unknown env fails before the policy loads
    loaded = load(args.policy, args.checkpoint)
    policy = loaded.policy if isinstance(loaded, Agent) else loaded
    env_name = args.env or policy.config.env
    gym = envs.spec(env_name).gymnasium
    if gym is None:
        raise CliError(f"env {env_name!r} has no Gymnasium id; register it with gymnasium='ns/Name-v0' to roll it out")
    task = _task_value(env_name, gym, args.task)
    kwargs = dict(gym.kwargs)
    if gym.entry_point is None and env_name == policy.config.env:
        kwargs["env_kwargs"] = policy.config.env_options  # the options the policy was trained with
    if render:
        kwargs["render_mode"] = "rgb_array"
    try:
        env = gymnasium.make(gym.id, **{gym.task_kwarg: task}, **kwargs)
    except ValueError as exc:  # a task the env cannot take, or an env norml cannot draw
        if render and "render_mode" in str(exc):
            raise CliError(f"--video: {exc}") from None
        raise CliError(f"--task {args.task}: {exc}") from None
    obs_size, act_size = gymnasium.spaces.flatdim(env.observation_space), gymnasium.spaces.flatdim(env.action_space)
    if (obs_size, act_size) != (policy.observation_size, policy.action_size):
        env.close()
        raise CliError(
            f"the policy was trained on {policy.config.env} ({policy.observation_size} observations, "
            f"{policy.action_size} actions); {env_name} has {obs_size} and {act_size}"
        )
    outside = getattr(env.unwrapped, "task_outside_training", None)  # norml's Gymnasium envs have it
    why = outside() if outside is not None else None
    if why is not None:  # allowed (a test beyond training is a fair question), but never silently
        print(f"norml: warning: --task {args.task} lies outside the tasks {env_name} trains on: {why}", file=sys.stderr)
    return policy, env, gym.id, gym.task_kwarg, task


def run_rollout(args) -> int:
    import numpy as np

    from norml.statistics import mean_and_half_width

    require_positive("--episodes", args.episodes)
    if args.video is not None:  # a bad path or a missing extra fails before anything runs
        from norml.envs.video import require_video_extra, video_path_problem

        problem = video_path_problem(args.video)
        if problem is not None:
            raise CliError(problem)
        require_video_extra()
    policy, env, gym_id, task_kwarg, task = _policy_and_env(args, render=args.video is not None)
    kind = "adapted policy" if policy.adapted else "meta-policy"
    mode = "deterministic" if args.deterministic else "stochastic"
    print(f"{kind} ({policy.config.algo}, trained on {policy.config.env}) in {gym_id} with {task_kwarg}={task}, {mode}")
    rng = np.random.default_rng(args.seed)
    try:
        if args.video is None:
            returns = _episodes(env, policy, args, rng, None)
        else:
            from norml.envs.video import VideoWriter

            with VideoWriter(args.video, env.metadata.get("render_fps", 30)) as video:
                returns = _episodes(env, policy, args, rng, video.append)
            print(f"wrote {args.video} ({video.frames} frames at {video.fps:g} fps)")
    finally:
        env.close()
    mean, half_width = mean_and_half_width(returns)
    ci = f" +- {half_width:.4f} (95 % CI)" if math.isfinite(half_width) else ""
    print(f"mean return over {len(returns)} episode(s): {mean:.4f}{ci}")
    return 0


def run_record(args) -> int:
    from norml.algorithms import get_algorithm
    from norml.deploy import record, transitions_path_problem, write_transitions

    if args.episodes is not None:
        require_positive("--episodes", args.episodes)
    out = Path(args.out)
    if out.is_file() and not args.force:  # before anything runs
        raise CliError(f"--out {str(out)!r} already exists; choose another file or pass --force")
    problem = transitions_path_problem(out, force=True)  # its name and kind; existence is checked above
    if problem is not None:
        raise CliError(f"--out {problem}")
    policy, env, gym_id, task_kwarg, task = _policy_and_env(args, render=False)
    episodes = args.episodes if args.episodes is not None else policy.config.rollouts_per_task
    rewards = args.rewards if args.rewards is not None else get_algorithm(policy.config.algo).needs_rewards_to_adapt
    kind = "adapted policy" if policy.adapted else "meta-policy"
    mode = "deterministic" if args.deterministic else "stochastic"
    print(f"{kind} ({policy.config.algo}, trained on {policy.config.env}) in {gym_id} with {task_kwarg}={task}, {mode}")
    try:
        data = record(policy, env, episodes, seed=args.seed, deterministic=args.deterministic, rewards=True)
    finally:
        env.close()
    for k, (valid, reward) in enumerate(zip(data["valid"], data["rewards"], strict=True)):
        print(f"episode {k + 1}: return {float(reward.sum()):.4f} ({int(valid.sum())} steps)")
    if not rewards:
        del data["rewards"]
    write_transitions(args.out, data, force=args.force)
    kept = "with rewards" if rewards else "without rewards"
    print(f"wrote {args.out}: {int(data['valid'].sum())} transitions of {episodes} episode(s), {kept}")
    return 0


def _episodes(env, policy, args, rng, frame_sink) -> list[float]:
    """Run args.episodes episodes, printing each return; every frame (after each reset and
    each step) goes to `frame_sink` when one is given. Returns the episodes' returns."""
    returns = []
    for episode in range(args.episodes):
        observation, _ = env.reset(seed=args.seed if episode == 0 else None)
        if frame_sink is not None:
            frame_sink(env.render())
        total, steps, done = 0.0, 0, False
        while not done:
            action = policy.act(observation, deterministic=args.deterministic, rng=rng)
            observation, reward, terminated, truncated, _ = env.step(action)
            if frame_sink is not None:
                frame_sink(env.render())
            total += float(reward)
            steps += 1
            done = terminated or truncated
        returns.append(total)
        print(f"episode {episode + 1}: return {total:.4f} ({steps} steps)")
    return returns
