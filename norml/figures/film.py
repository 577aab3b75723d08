"""Fig. 6c: film strips of the half cheetah's gait with swapped hips, fine-tuned NoRML against DR.

For each chosen run (norml, dr), the latest checkpoint's meta-policy collects the run's
rollouts_per_task rollouts on the swapped held-out task and adapts from them (dr does not
adapt); the adapted policy then runs once, deterministically (its mean action), in the
Gymnasium cheetah with swapped hips for the run's horizon H (or until it falls). The figure's
data keeps the simulator state (qpos, qvel) of `FILM_FRAMES` steps evenly spaced over the
episode; drawing renders them offscreen (norml.envs.render) as one row of frames per run.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from norml.figures.runs import Run, load_checkpoint, paper_name

FILM_FRAMES = 8
SWAPPED_TASK = 1  # the cheetah's held-out tasks alternate (not swapped, swapped)


def film_strip_data(run: Run, learners, seed: int, frames: int = FILM_FRAMES) -> dict:
    """The states of `frames` evenly spaced steps of the adapted policy's deterministic episode
    on the swapped task: {"steps": [frames], "qpos": [frames, 9], "qvel": [frames, 9], ...}."""
    import jax

    from norml.deploy import AdaptedPolicy
    from norml.envs.gymnasium_cheetah import HalfCheetahMotorEnv

    state, iteration = load_checkpoint(run)
    c = run.config
    learner = learners.learner(c)
    heldout = learner.env.heldout_tasks(max(c.eval_tasks, SWAPPED_TASK + 1))
    swapped = jax.tree_util.tree_map(lambda a: a[SWAPPED_TASK : SWAPPED_TASK + 1], heldout)

    def build(learner):
        def fn(params, hyper, key):
            data = learner.sample(params["policy"], swapped, key, per_task_params=False)
            return learner.adapt_tasks(params, hyper, data)

        return jax.jit(fn)

    program = learners.get(c, "film_strips", build)
    adapted = jax.device_get(program(state.params, state.hyperparams, jax.random.key(seed)))
    policy = AdaptedPolicy(c, jax.tree_util.tree_map(lambda a: a[0], adapted), adapted=learner.algorithm.adapts)
    env = HalfCheetahMotorEnv(swap=True)
    observation, _ = env.reset(seed=seed)
    qpos, qvel, total = [env.data.qpos.copy()], [env.data.qvel.copy()], 0.0
    for _ in range(c.horizon):
        observation, reward, terminated, _, _ = env.step(policy.act(observation, deterministic=True))
        qpos.append(env.data.qpos.copy())
        qvel.append(env.data.qvel.copy())
        total += reward
        if terminated:
            break
    env.close()
    steps = np.unique(np.linspace(0, len(qpos) - 1, frames).round().astype(int))
    return {
        "run": run.name,
        "algo": run.algo,
        "seed": run.seed,
        "env": run.env,
        "iteration": iteration,
        "adapt_rollouts": c.rollouts_per_task,
        "episode_steps": len(qpos) - 1,
        "return": float(total),
        "distance": float(qpos[-1][0] - qpos[0][0]),
        "steps": steps.tolist(),
        "qpos": np.asarray(qpos)[steps].tolist(),
        "qvel": np.asarray(qvel)[steps].tolist(),
    }


def film_strip_figure_data(env: str, chosen: dict[str, Run], learners, seed: int) -> dict:
    """film_strip_data of each chosen run (algo -> run)."""
    per_algo = {algo: film_strip_data(r, learners, seed) for algo, r in chosen.items()}
    return {"figure": "film_strips", "env": env, "seed": seed, "task": "swapped hips", "algorithms": per_algo}


def render_strip(run_data: dict) -> list[np.ndarray]:
    """The frames (H, W, 3) uint8 of one run's recorded states."""
    from norml.envs import halfcheetah as hc
    from norml.envs.render import MujocoFrames

    frames = MujocoFrames(hc.load_model(), width=320, height=240)
    try:
        return [frames.frame(q, v) for q, v in zip(run_data["qpos"], run_data["qvel"], strict=True)]
    finally:
        frames.close()


def draw_film_strips(data: dict, out: Path, name: str) -> list[str]:
    """One row of frames per run, labelled with the algorithm and each frame's step."""
    from norml.figures.plots import _pyplot, _save

    plt = _pyplot()
    rows = list(data["algorithms"].items())
    columns = max(len(d["steps"]) for _, d in rows)
    fig, axes = plt.subplots(len(rows), columns, figsize=(1.8 * columns, 1.6 * len(rows)), squeeze=False)
    for r, (algo, d) in enumerate(rows):
        images = render_strip(d)
        for j, ax in enumerate(axes[r]):
            ax.set_xticks([]), ax.set_yticks([])
            if j < len(images):
                ax.imshow(images[j])
                ax.set_title(f"t = {d['steps'][j]}", fontsize=7)
            else:
                ax.axis("off")
        axes[r][0].set_ylabel(paper_name(algo), fontsize=9)
    fig.suptitle(f"{data['env']}: gait with swapped hips (adapted policy, deterministic)", fontsize=9)
    return _save(fig, out, name)


def film_strip_lines(data: dict, name: str) -> list[str]:
    """The report.md section of the film strips `name`: each run's episode as markdown lines."""
    from norml.figures.summary import fmt, markdown_table

    about = "one deterministic episode of each adapted policy (dr: its meta-policy) on the swapped task"
    lines = [f"### {data['env']}", "", f"![{name}]({name}.png) (data: `{name}.json`; {about})", ""]
    lines += markdown_table(
        ["run", "iteration", "episode steps", "return", "distance (m)", "frames at steps"],
        [
            [
                f"{paper_name(d['algo'])} seed {d['seed']}",
                str(d["iteration"]),
                str(d["episode_steps"]),
                fmt(d["return"]),
                fmt(d["distance"]),
                ", ".join(map(str, d["steps"])),
            ]
            for d in data["algorithms"].values()
        ],
    )
    return [*lines, ""]
