"""Deployment: norml.load, Agent.adapt from recorded transitions, AdaptedPolicy, `norml adapt/rollout`."""

import json
import operator

import gymnasium
import jax
import numpy as np
import pytest

import norml
from norml.cli import main
from norml.deploy import AdaptedPolicy, Agent, DeployError, read_transitions
from norml.learner import Hyperparams, MetaLearner
from norml.training import train

TINY = dict(num_tasks=3, rollouts_per_task=4, eval_every=0, checkpoint_every=0, iterations_per_call=10, iterations=3)


@pytest.fixture
def fresh_agent(small_config):
    """fresh_agent(env, algo, **fields): an Agent over freshly initialized meta-parameters (no
    training needed to test the API)."""

    def make(env="point-shaped", algo="norml", **overrides):
        config = small_config(TINY, env=env, algo=algo, **overrides)
        learner = MetaLearner.from_config(config)
        return Agent(jax.jit(learner.init)(jax.random.key(config.seed), Hyperparams.from_config(config)), config)

    return make


# The tests of the module's run (a training) run on one xdist worker (`--dist loadgroup`),
# so that the module fixture is built once.
RUN_DIR_GROUP = pytest.mark.xdist_group("deploy-run-dir")


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory, small_config):
    out = tmp_path_factory.mktemp("deploy") / "run"
    train(small_config(TINY), out)
    return out


def training_batch(agent):
    """The D_train batch and adapted parameters the next training iteration would compute."""
    learner, state = agent.learner, agent.state
    _, task_key, train_key, _, _ = jax.random.split(state.key, 5)  # as in MetaLearner.iteration
    tasks = learner.env.sample_tasks(task_key, agent.config.num_tasks)
    batch = jax.jit(lambda p, t, k: learner.sample(p, t, k, per_task_params=False))(
        state.params["policy"], tasks, train_key
    )
    return jax.device_get(batch), jax.jit(learner.adapt_tasks)(state.params, state.hyperparams, batch)


def assert_trees_equal(a, b):
    la, lb = jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)
    assert jax.tree_util.tree_structure(a) == jax.tree_util.tree_structure(b)
    for x, y in zip(la, lb, strict=True):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


@pytest.mark.slow
@RUN_DIR_GROUP
def test_adapting_from_recorded_transitions_reproduces_training_exactly(run_dir):
    agent = norml.load(run_dir)
    assert isinstance(agent, Agent) and agent.iteration == 3 and agent.config.algo == "norml"
    batch, adapted = training_batch(agent)
    for m in range(agent.config.num_tasks):
        t = batch.transitions
        policy = agent.adapt(t.observations[m], t.actions[m], t.next_observations[m], valid=t.valid[m])
        assert policy.adapted
        # bitwise: the same program as training (vmapped over its M task slots)
        assert_trees_equal(policy.params, jax.tree_util.tree_map(operator.itemgetter(m), adapted))
    # a flat [N, ...] batch of the same transitions: the same step, up to float32 rounding
    flat = agent.adapt(*(a[0].reshape(-1, a.shape[-1]) for a in (t.observations, t.actions, t.next_observations)))
    for x, y in zip(jax.tree_util.tree_leaves(flat.params), jax.tree_util.tree_leaves(adapted), strict=True):
        np.testing.assert_allclose(np.asarray(x), np.asarray(y[0]), rtol=1e-5, atol=1e-6)


def test_reward_based_adaptation_reproduces_training_exactly(fresh_agent):
    agent = fresh_agent(algo="maml")
    batch, adapted = training_batch(agent)
    t = batch.transitions
    policy = agent.adapt(
        t.observations[1], t.actions[1], t.next_observations[1], rewards=batch.rewards[1], valid=t.valid[1]
    )
    assert_trees_equal(policy.params, jax.tree_util.tree_map(lambda a: a[1], adapted))


def recorded(n=6, obs=2, act=2, seed=0):
    rng = np.random.default_rng(seed)
    return rng.normal(size=(n, obs)), rng.normal(size=(n, act)), rng.normal(size=(n, obs))


@pytest.mark.parametrize("algo", ["norml", "maml-laf"])
def test_reward_free_algorithms_refuse_rewards(algo, fresh_agent):
    agent = fresh_agent(algo=algo)
    assert not agent.needs_rewards
    with pytest.raises(DeployError, match="rewards are not used by " + algo):
        agent.adapt(*recorded(), rewards=np.zeros(6))
    assert agent.adapt(*recorded()).adapted


@pytest.mark.parametrize("algo", ["maml", "maml-offset"])
def test_reward_based_algorithms_require_rewards(algo, fresh_agent):
    agent = fresh_agent(algo=algo)
    assert agent.needs_rewards
    with pytest.raises(DeployError, match=f"{algo} adapts from rewards: pass rewards="):
        agent.adapt(*recorded())
    with pytest.raises(DeployError, match="rewards has leading shape"):
        agent.adapt(*recorded(), rewards=np.zeros(5))
    assert agent.adapt(*recorded(), rewards=-np.arange(6.0)).adapted


def test_dr_returns_its_meta_policy(fresh_agent):
    agent = fresh_agent(algo="dr")
    policy = agent.adapt(*recorded())
    assert not policy.adapted
    assert_trees_equal(policy.params, agent.params["policy"])
    with pytest.raises(DeployError, match="rewards are not used by dr"):
        agent.adapt(*recorded(), rewards=np.zeros(6))


def test_bad_inputs_are_clear_errors_naming_the_argument(fresh_agent):
    agent = fresh_agent()
    obs, act, nxt = recorded()
    cases = [
        ((obs[:, :1], act, nxt), {}, r"observations must have shape \(N, 2\) or \(K, H, 2\), got \(6, 1\)"),
        ((obs, act[:5], nxt), {}, r"actions has leading shape \(5,\), but observations have \(6,\)"),
        ((obs, act, nxt[None]), {}, "next_observations has leading shape"),
        ((obs.ravel(), act, nxt), {}, "observations must have shape"),
        ((obs.astype(str), act, nxt), {}, "observations must hold numbers"),
        ((obs, [[1, "a"]] * 6, nxt), {}, "actions must hold numbers"),
        ((obs, act, np.where(np.eye(6, 2) > 0, np.nan, nxt)), {}, r"next_observations has 2 non-finite"),
        ((obs, act * np.inf, nxt), {}, "actions has 12 non-finite"),
        ((obs[:0], act[:0], nxt[:0]), {}, "observations is empty"),
        ((obs, act, nxt), {"valid": np.zeros(6, bool)}, "valid marks no transition"),
        ((obs, act, nxt), {"valid": np.full(6, 2)}, "valid must be booleans"),
        ((obs, act, nxt), {"valid": np.ones(5, bool)}, r"valid must have shape \(6,\)"),
    ]
    for args, kwargs, message in cases:
        with pytest.raises(ValueError, match=message):
            agent.adapt(*args, **kwargs)
    with pytest.raises(ValueError, match=r"observation must have shape \(2,\)"):
        agent.policy.act(np.zeros(3))
    with pytest.raises(ValueError, match="observation has non-finite"):
        agent.policy.act(np.array([0.0, np.nan]))


def test_read_transitions_returns_the_file_s_arrays_for_adapt(tmp_path, fresh_agent):
    obs, act, nxt = recorded(6)
    valid = np.array([True] * 5 + [False])
    np.savez(tmp_path / "log.npz", observations=obs, actions=act, next_observations=nxt, valid=valid)
    arrays = read_transitions(tmp_path / "log.npz")
    assert sorted(arrays) == ["actions", "next_observations", "observations", "valid"]
    for name, expected in (("observations", obs), ("actions", act), ("next_observations", nxt), ("valid", valid)):
        np.testing.assert_array_equal(arrays[name], expected)
        assert arrays[name].dtype == expected.dtype  # as stored: adapt checks and converts
    agent = fresh_agent()
    assert_trees_equal(agent.adapt(**arrays).params, agent.adapt(obs, act, nxt, valid=valid).params)
    np.save(tmp_path / "one.npy", obs)
    with pytest.raises(DeployError, match="is a single .npy array"):
        read_transitions(tmp_path / "one.npy")


def test_adapted_policy_save_load_round_trip_and_refusals(tmp_path, fresh_agent):
    agent = fresh_agent()
    obs, act, nxt = recorded()
    valid = np.array([1, 1, 1, 1, 0, 0])  # 0/1 integers work as a mask
    policy = agent.adapt(obs, act, nxt, valid=valid)
    assert policy.source["transitions"] == 4
    out = policy.save(tmp_path / "adapted")
    loaded = norml.load(out)
    assert isinstance(loaded, AdaptedPolicy) and loaded.adapted and loaded.config == agent.config
    assert_trees_equal(loaded.params, policy.params)
    x = np.array([0.3, -0.2], np.float32)
    np.testing.assert_array_equal(loaded.act(x), policy.act(x))
    a, b = loaded.act(x, deterministic=False, rng=7), policy.act(x, deterministic=False, rng=7)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, policy.act(x))
    assert policy.act(np.stack([x, x])).shape == (2, 2)

    with pytest.raises(DeployError, match="already exists"):
        policy.save(out)
    policy.save(out, force=True)  # replaces a policy directory whole
    (tmp_path / "other").mkdir()
    with pytest.raises(DeployError, match="not an adapted-policy directory"):
        policy.save(tmp_path / "other", force=True)
    with pytest.raises(DeployError, match="no checkpoints"):
        norml.load(out, checkpoint=3)

    # a tampered parameter file is refused
    data = bytearray((out / "policy.npz").read_bytes())
    data[-100] ^= 1
    (out / "policy.npz").write_bytes(bytes(data))
    with pytest.raises(DeployError, match="corrupted or was modified"):
        norml.load(out)
    # a matching hash over different arrays (or a changed config) is refused too
    policy.save(out, force=True)
    meta = json.loads((out / "policy.json").read_text())
    meta["config"]["policy_hidden"] = [8]
    (out / "policy.json").write_text(json.dumps(meta))
    with pytest.raises(DeployError, match=r"\[.mean.\]\[0\]\[.b.\] is float32\[50\], expected float32\[8\]"):
        norml.load(out)
    (out / "policy.json").write_text("{not json")
    with pytest.raises(DeployError, match="not valid JSON"):
        norml.load(out)


def test_act_in_a_gymnasium_loop_on_cartpole_with_an_unseen_bias(fresh_agent):
    agent = fresh_agent("cartpole-sensor")
    env = gymnasium.make("norml/CartpoleSensorBias-v0", bias=0.1)  # training draws |b| <= 10 deg
    rng = np.random.default_rng(0)
    episodes = []
    for episode in range(3):  # record with the meta-policy, stochastically
        observation, _ = env.reset(seed=episode)
        steps, done = [], False
        while not done:
            action = agent.policy.act(observation, deterministic=False, rng=rng)
            next_observation, _, terminated, truncated, _ = env.step(action)
            steps.append((observation, action, next_observation))
            observation, done = next_observation, terminated or truncated
        episodes.append(steps)
    s, a, s2 = (np.array([step[i] for ep in episodes for step in ep]) for i in range(3))
    policy = agent.adapt(s, a, s2)  # (s, a, s') only
    assert policy.adapted and policy.source["transitions"] == len(s)
    observation, _ = env.reset(seed=10)
    total, done = 0.0, False
    while not done:
        action = policy.act(observation)
        assert action.shape == (1,) and action.dtype == np.float32
        observation, reward, terminated, truncated, _ = env.step(action)
        total, done = total + reward, terminated or truncated
    assert total >= 1.0
    env.close()


def run_cli(args, capsys):
    code = main([str(a) for a in args])
    out, err = capsys.readouterr()
    return code, out, err


@RUN_DIR_GROUP
def test_cli_adapt_then_rollout(run_dir, tmp_path, capsys):
    env = gymnasium.make("norml/MovePoint-v0", rotation=2.0)
    agent = norml.load(run_dir)
    obs, act, nxt = [], [], []
    observation, _ = env.reset(seed=0)
    for _ in range(10):
        action = agent.policy.act(observation, deterministic=False, rng=1)
        next_observation, *_ = env.step(action)
        obs.append(observation), act.append(action), nxt.append(next_observation)
        observation = next_observation
    transitions = tmp_path / "log.npz"
    np.savez(transitions, observations=np.array(obs), actions=np.array(act), next_observations=np.array(nxt))
    out = tmp_path / "adapted"
    code, stdout, _ = run_cli(["adapt", run_dir, "--transitions", transitions, "--out", out], capsys)
    assert code == 0 and "adapted from 10 transitions" in stdout
    expected = agent.adapt(np.array(obs), np.array(act), np.array(nxt))
    assert_trees_equal(norml.load(out).params, expected.params)

    code, stdout, _ = run_cli(["rollout", out, "--env", "point-shaped", "--task", "2.0", "--episodes", "2"], capsys)
    assert code == 0
    lines = stdout.splitlines()
    assert lines[0].startswith("adapted policy (norml") and "rotation=2.0" in lines[0]
    returns = [float(line.split("return ")[1].split()[0]) for line in lines if line.startswith("episode")]
    assert len(returns) == 2 and "mean return over 2 episode(s)" in lines[-1]
    code, stdout, _ = run_cli(
        ["rollout", run_dir, "--task", "0.5", "--episodes", "1", "--stochastic", "--seed", "3"], capsys
    )
    assert code == 0 and stdout.startswith("meta-policy (norml")


@RUN_DIR_GROUP
def test_cli_user_errors_are_one_line_and_change_nothing(run_dir, tmp_path, capsys):
    obs, act, nxt = recorded(6)
    good = tmp_path / "good.npz"
    np.savez(good, observations=obs, actions=act, next_observations=nxt)
    files = {
        "missing.npz": dict(observations=obs, actions=act),
        "nan.npz": dict(observations=obs * np.nan, actions=act, next_observations=nxt),
        "shape.npz": dict(observations=obs, actions=act[:, :1], next_observations=nxt),
        "rewards.npz": dict(observations=obs, actions=act, next_observations=nxt, rewards=np.zeros(6)),
        "extra.npz": dict(observations=obs, actions=act, next_observations=nxt, dones=np.zeros(6)),
        "object.npz": dict(observations=np.array([None] * 6), actions=act, next_observations=nxt),
    }
    for name, arrays in files.items():
        np.savez(tmp_path / name, **arrays)
    (tmp_path / "junk.npz").write_bytes(b"not a zip")
    existing = tmp_path / "existing"
    existing.mkdir()
    (existing / "keep.txt").write_text("mine")
    new = tmp_path / "new"
    cases = [
        (["adapt", run_dir, "--transitions", tmp_path / "missing.npz", "--out", new], "lacks next_observations"),
        (["adapt", run_dir, "--transitions", tmp_path / "nan.npz", "--out", new], "observations has 12 non-finite"),
        (["adapt", run_dir, "--transitions", tmp_path / "shape.npz", "--out", new], "actions must have shape"),
        (["adapt", run_dir, "--transitions", tmp_path / "rewards.npz", "--out", new], "rewards are not used by norml"),
        (["adapt", run_dir, "--transitions", tmp_path / "extra.npz", "--out", new], "unknown arrays dones"),
        (["adapt", run_dir, "--transitions", tmp_path / "object.npz", "--out", new], "not a readable .npz"),
        (["adapt", run_dir, "--transitions", tmp_path / "junk.npz", "--out", new], "not a readable .npz"),
        (["adapt", run_dir, "--transitions", tmp_path / "none.npz", "--out", new], "does not exist"),
        (["adapt", run_dir, "--transitions", good, "--out", existing], "already exists"),
        (["adapt", run_dir, "--transitions", good, "--out", existing, "--force"], "not an adapted-policy directory"),
        (["adapt", run_dir, "--checkpoint", 99, "--transitions", good, "--out", new], "no checkpoint at iteration 99"),
        (["adapt", tmp_path, "--transitions", good, "--out", new], "no checkpoint in"),
        (["adapt", run_dir, "--out", new], "the following arguments are required: --transitions"),
        (["rollout", run_dir, "--task", "x"], "--task must be a finite number"),
        (["rollout", run_dir, "--task", "nan"], "--task must be a finite number"),
        (["rollout", run_dir, "--env", "cartpole-sensor", "--task", "0.1"], "trained on point-shaped"),
        (["rollout", run_dir, "--env", "halfcheetah-motor", "--task", "2"], "is 0 (motors as built) or 1"),
        (["rollout", run_dir, "--env", "moon", "--task", "1"], "unknown env 'moon'"),
        (["rollout", run_dir, "--env", "cartpole-sensor", "--task", "0.1,0.2"], "is one number"),
        (["rollout", run_dir, "--task", "1", "--episodes", "0"], "--episodes must be >= 1"),
        (["rollout", run_dir, "--task", "1", "--deterministic", "--stochastic"], "not allowed with argument"),
    ]
    for args, message in cases:
        code, stdout, stderr = run_cli(args, capsys)
        assert code == 2, (args, stdout, stderr)
        assert stderr.startswith("norml: error: ") and message in stderr, (args, stderr)
        assert len(stderr.strip().splitlines()) == 1 and "Traceback" not in stderr
    assert not new.exists()
    assert sorted(p.name for p in existing.iterdir()) == ["keep.txt"] and (existing / "keep.txt").read_text() == "mine"


# ---------------------------------------------------------------------------------- record
def test_record_returns_episode_shaped_transitions_that_adapt_takes_as_they_are(fresh_agent):
    agent = fresh_agent("cartpole-sensor")
    env = gymnasium.make("norml/CartpoleSensorBias-v0", bias=0.1)
    data = norml.record(agent, env, episodes=3, seed=4)
    assert sorted(data) == ["actions", "next_observations", "observations", "valid"]  # norml refuses rewards
    k, h = data["valid"].shape
    assert k == 3 and data["observations"].shape == (3, h, 4) and data["actions"].shape == (3, h, 1)
    assert h == data["valid"].sum(axis=1).max()  # H: the longest episode
    for episode in range(3):  # valid up to the end of each episode, zeros after
        steps = int(data["valid"][episode].sum())
        assert data["valid"][episode, :steps].all() and not data["observations"][episode, steps:].any()
        np.testing.assert_array_equal(
            data["observations"][episode, 1:steps], data["next_observations"][episode, : steps - 1]
        )
    again = norml.record(agent.policy, env, episodes=3, seed=4)  # an Agent records with its meta-policy
    for name in data:
        np.testing.assert_array_equal(again[name], data[name])
    assert agent.adapt(**data).source["transitions"] == int(data["valid"].sum())
    with_rewards = norml.record(agent, env, episodes=3, seed=4, rewards=True)
    steps = data["valid"].sum(axis=1)
    expected = (np.arange(h) < steps[:, None] - 1).astype(np.float32)  # 1 per step alive, 0 on the failing one
    np.testing.assert_array_equal(with_rewards["rewards"], expected)
    short = norml.record(agent, env, episodes=2, max_steps=5, deterministic=True)
    assert short["valid"].shape == (2, 5) and short["valid"].all()
    env.close()


def test_record_gives_rewards_to_algorithms_that_adapt_from_them(fresh_agent):
    agent = fresh_agent(algo="maml")
    env = gymnasium.make("norml/MovePoint-v0", rotation=1.0)
    data = norml.record(agent, env, episodes=2)
    assert data["rewards"].shape == data["valid"].shape == (2, 10)
    assert agent.adapt(**data).adapted
    env.close()


def test_record_refuses_bad_input_naming_it(fresh_agent):
    agent = fresh_agent()
    point = gymnasium.make("norml/MovePoint-v0", rotation=1.0)
    cartpole = gymnasium.make("norml/CartpoleSensorBias-v0")
    with pytest.raises(DeployError, match="episodes must be an integer >= 1, got 0"):
        norml.record(agent, point, 0)
    with pytest.raises(
        DeployError, match=r"trained on point-shaped \(2 observations, 2 actions\); the env has 4 and 1"
    ):
        norml.record(agent, cartpole, 1)
    with pytest.raises(DeployError, match="needs an AdaptedPolicy or an Agent"):
        norml.record(lambda observation: observation, point, 1)
    with pytest.raises(DeployError, match="max_steps must be"):
        norml.record(agent, point, 1, max_steps=0)


def test_written_transitions_read_back_and_an_existing_file_is_kept(tmp_path, fresh_agent):
    from norml.deploy import write_transitions

    agent = fresh_agent()
    data = norml.record(agent, gymnasium.make("norml/MovePoint-v0", rotation=1.0), episodes=2, seed=1)
    path = write_transitions(tmp_path / "log.npz", data)
    arrays = read_transitions(path)
    assert sorted(arrays) == sorted(data)
    assert_trees_equal(agent.adapt(**arrays).params, agent.adapt(**data).params)
    before = path.read_bytes()
    with pytest.raises(DeployError, match="already exists"):
        write_transitions(path, {k: v[:1] for k, v in data.items()})
    assert path.read_bytes() == before
    write_transitions(path, {k: v[:1] for k, v in data.items()}, force=True)
    assert read_transitions(path)["valid"].shape == (1, 10)
    with pytest.raises(DeployError, match="must end in .npz"):
        write_transitions(tmp_path / "log.txt", data)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["log.npz"]  # no temporary file left


@RUN_DIR_GROUP
def test_cli_record_then_adapt_equals_adapting_the_recorded_arrays(run_dir, tmp_path, capsys):
    log = tmp_path / "log.npz"
    args = ["record", run_dir, "--task", "2.0", "--episodes", "3", "--seed", "5", "--out", log]
    code, stdout, _ = run_cli(args, capsys)
    assert code == 0, stdout
    assert stdout.startswith("meta-policy (norml") and "rotation=2.0" in stdout
    assert len([line for line in stdout.splitlines() if line.startswith("episode")]) == 3
    assert "wrote" in stdout and "30 transitions of 3 episode(s), without rewards" in stdout
    agent = norml.load(run_dir)
    expected = norml.record(agent, gymnasium.make("norml/MovePoint-v0", rotation=2.0), episodes=3, seed=5)
    arrays = read_transitions(log)
    assert sorted(arrays) == sorted(expected)
    for name in expected:
        np.testing.assert_array_equal(arrays[name], expected[name])
    out = tmp_path / "adapted"
    assert run_cli(["adapt", run_dir, "--transitions", log, "--out", out], capsys)[0] == 0
    assert_trees_equal(norml.load(out).params, agent.adapt(**expected).params)

    # an existing file is refused and left as it is, unless --force
    before = log.read_bytes()
    code, _, stderr = run_cli(args[:-1] + [log], capsys)
    assert code == 2 and "already exists; choose another file or pass --force" in stderr
    assert log.read_bytes() == before
    code, stdout, _ = run_cli([*args, "--force", "--rewards", "--episodes", "1"], capsys)
    assert code == 0 and "with rewards" in stdout and read_transitions(log)["rewards"].shape == (1, 10)


@RUN_DIR_GROUP
def test_cli_record_errors_are_one_line_and_write_nothing(run_dir, tmp_path, capsys):
    (tmp_path / "adir.npz").mkdir()
    cases = [
        (["--out", tmp_path / "log.txt"], "must end in .npz"),
        (["--out", tmp_path / "adir.npz"], "is a directory"),
        (["--out", tmp_path / "new.npz", "--episodes", "0"], "--episodes must be >= 1"),
        (["--out", tmp_path / "new.npz", "--env", "cartpole-sensor"], "trained on point-shaped"),
        (["--out", tmp_path / "new.npz", "--env", "moon"], "unknown env 'moon'"),
        (["--task", "x", "--out", tmp_path / "new.npz"], "--task must be a finite number"),
        ([], "the following arguments are required: --out"),
    ]
    for extra, message in cases:
        args = ["record", run_dir, *([] if "--task" in extra else ["--task", "1.0"]), *extra]
        code, stdout, stderr = run_cli(args, capsys)
        assert code == 2, (args, stdout, stderr)
        assert stderr.startswith("norml: error: ") and message in stderr, (args, stderr)
        assert len(stderr.strip().splitlines()) == 1
    assert sorted(p.name for p in tmp_path.iterdir()) == ["adir.npz"]


def test_a_task_outside_the_training_tasks_is_run_with_a_one_line_warning(fresh_agent, tmp_path, capsys):
    meta = fresh_agent("cartpole-sensor").policy.save(tmp_path / "meta")
    warning = (
        "norml: warning: --task 7 lies outside the tasks cartpole-sensor trains on: "
        "bias 7 is outside the training range [-0.1745, 0.1745]"
    )
    for command in (["rollout", meta], ["record", meta, "--out", tmp_path / "log.npz", "--force"]):
        code, stdout, stderr = run_cli([*command, "--task", "7", "--episodes", "1"], capsys)
        assert code == 0 and stderr.splitlines() == [warning], (command, stderr)
        assert "bias=7.0" in stdout.splitlines()[0]
        code, _, stderr = run_cli([*command, "--task", "0.17", "--episodes", "1"], capsys)
        assert code == 0 and stderr == ""  # within +-10 degrees: no warning
    point = fresh_agent().policy.save(tmp_path / "point")
    code, _, stderr = run_cli(["rollout", point, "--task", "7", "--episodes", "1"], capsys)
    assert code == 0 and stderr == ""  # the point trains on every angle
