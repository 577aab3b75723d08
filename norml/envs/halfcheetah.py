"""Half cheetah with swapped hips (paper section 7.2): `halfcheetah-motor`.

Gymnasium's `half_cheetah.xml`, frame skip 5 (dt = 0.05 s). Observation (14): qpos[2:] and
qvel[2:] (pitch, six joint angles, pitch rate, six joint velocities). The policy's action is
clipped to [-1, 1]; when the task says swap, actions 0 (back thigh) and 3 (front thigh) are
exchanged before simulation. Reward = forward velocity - 0.05 ||a||^2 + 1 (a = the clipped
action); the episode ends when cos(pitch) < 0.8; H = 1000, discount 0.99. Reset noise as
gymnasium's HalfCheetah: qpos0 + U(-0.1, 0.1), qvel0 + 0.1 N(0, 1), drawn in JAX from the reset
key, so every backend starts from the same states.

Simulation backends (config.sim_backend; "auto" = mjx on an accelerator, else mujoco-batch):

* `mujoco-batch`: C MuJoCo through `mujoco.batch.Batch`, entered through `jax.pure_callback`.
  The step stays a pure function of (state, action): the env state carries the simulator's
  float64 integration state losslessly, as the bits of every float64 in two uint32 words (JAX
  runs float32; a float64 -> float32 -> float64 round trip every step would drift from C
  MuJoCo). `vmap_method="broadcast_all"` turns the vmaps over rollouts and tasks into ONE host
  call per time step over all M*K environments, which the Batch steps on `sim_threads` threads.
* `mjx`: MuJoCo MJX in JAX (float32; optional extra `norml[mjx]`, imported on first use).

Nothing imports MuJoCo before a model is needed (tracing a step, or a Gymnasium env made).
"""

from __future__ import annotations

import functools
import importlib.util
import os
import re
import threading
import time
import warnings
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from norml.envs.base import Env, StepResult, clip_action

FRAME_SKIP = 5
TIMESTEP = 0.01  # half_cheetah.xml's opt.timestep; checked when the model is loaded
DT = FRAME_SKIP * TIMESTEP
CTRL_COST = 0.05
ALIVE_BONUS = 1.0
MIN_COS_PITCH = 0.8
RESET_NOISE = 0.1
SWAPPED = (0, 3)  # back thigh, front thigh
HORIZON = 1000
DISCOUNT = 0.99
NQ = NV = 9
NU = 6
PITCH = 2  # qpos index of the root's rotation about y
BACKENDS = ("mujoco-batch", "mjx")


# ---------------------------------------------------------------------------- the model
def model_path() -> str:
    """gymnasium's half_cheetah.xml (found without importing gymnasium or MuJoCo)."""
    spec = importlib.util.find_spec("gymnasium")
    if spec is None or not spec.submodule_search_locations:
        raise ImportError("halfcheetah-motor needs gymnasium's MuJoCo assets: pip install 'gymnasium[mujoco]'")
    return os.path.join(spec.submodule_search_locations[0], "envs", "mujoco", "assets", "half_cheetah.xml")


@functools.lru_cache(maxsize=1)
def load_model():
    """The compiled MjModel; identical in every array to compiling the XML as gymnasium does.

    The XML's `settotalmass` is deprecated in MuJoCo 4 and warns on every load (and writes
    MUJOCO_LOG.TXT into the working directory), so it is applied after compilation instead, as
    the warning advises; the resulting model arrays are bit-identical.
    """
    import mujoco

    with open(model_path()) as f:
        xml = f.read()
    match = re.search(r'\s+settotalmass="([^"]*)"', xml)
    if match is None:
        model = mujoco.MjModel.from_xml_string(xml)
    else:
        model = mujoco.MjModel.from_xml_string(xml[: match.start()] + xml[match.end() :])
        mujoco.mj_setTotalmass(model, float(match.group(1)))
        mujoco.mj_setConst(model, mujoco.MjData(model))
    if (model.nq, model.nv, model.nu, model.na) != (NQ, NV, NU, 0) or model.opt.timestep != TIMESTEP:
        raise RuntimeError(f"unexpected half_cheetah.xml at {model_path()}: sizes or timestep changed")
    return model


def swap_thighs(action, swap):
    """Exchange actions 0 and 3 where `swap` (works for jax and numpy, any batch shape)."""
    i, j = SWAPPED
    xp = jnp if isinstance(action, jax.Array) else np
    order = np.arange(action.shape[-1])
    order[i], order[j] = j, i
    return xp.where(xp.asarray(swap, bool)[..., None], action[..., order], action)


# ---------------------------------------------------------------------------- float64 <-> uint32 bits
def f32_to_f64_bits(x: jax.Array) -> jax.Array:
    """The float64 value of each float32 of x as little-endian uint32 words: shape (..., 2n).

    Pure integer arithmetic, so it runs without x64. Subnormal float32 (|x| < 1.2e-38) become
    zero, as XLA's CPU arithmetic flushes them anyway; inf/nan are not expected here.
    """
    b = jax.lax.bitcast_convert_type(x.astype(jnp.float32), jnp.uint32)
    sign = b & jnp.uint32(0x80000000)
    exponent = (b >> 23) & jnp.uint32(0xFF)
    mantissa = b & jnp.uint32(0x7FFFFF)
    normal = exponent != 0
    hi = sign | jnp.where(normal, ((exponent + jnp.uint32(1023 - 127)) << 20) | (mantissa >> 3), jnp.uint32(0))
    lo = jnp.where(normal, (mantissa & jnp.uint32(7)) << 29, jnp.uint32(0))
    return jnp.stack([lo, hi], axis=-1).reshape(*x.shape[:-1], 2 * x.shape[-1])


def f64_bits_to_numpy(bits) -> np.ndarray:
    """(..., 2n) uint32 words -> (..., n) float64, exactly."""
    bits = np.ascontiguousarray(bits, dtype=np.uint32)
    return bits.view("<f8").reshape(*bits.shape[:-1], bits.shape[-1] // 2)


def numpy_to_f64_bits(x) -> np.ndarray:
    x = np.ascontiguousarray(x, dtype="<f8")
    return x.view(np.uint32).reshape(*x.shape[:-1], 2 * x.shape[-1])


# ---------------------------------------------------------------------------- backends
class SimOutput(NamedTuple):
    state: Any  # the backend's simulator state (a pytree)
    qpos: jax.Array  # (9,) float32
    qvel: jax.Array  # (9,) float32
    forward_velocity: jax.Array  # root x displacement / DT, computed at the simulator's precision


class _Layout(NamedTuple):
    """Where the carried part of an mjSTATE_INTEGRATION row sits (the row is in mj_getState order)."""

    columns: np.ndarray | slice  # the carried columns of the row
    size: int  # carried float64 values per simulation
    qpos: int  # offset of qpos within the carried values
    qvel: int


class MujocoBatchBackend:
    """C MuJoCo via mujoco.batch.Batch, one host call per time step for the whole batch.

    Carried state: the mjSTATE_INTEGRATION row minus its user inputs (mjSTATE_USER: ctrl and
    applied forces, which the env sets or never uses), i.e. time, qpos, qvel, act, history,
    warmstart, plugin and plasticity state, as float64 bits. The solver warmstart is part of
    it, so trajectories are bit-identical to a plain MjData stepped with mj_step.
    """

    name = "mujoco-batch"

    def __init__(self, threads: int = 0):
        self.threads = int(threads)
        self._batches: dict[int, Any] = {}  # nsim -> Batch, built on first use
        self._lock = threading.Lock()  # a Batch must not be used from two threads at once

    def __hash__(self):
        return hash((type(self), self.threads))

    def __eq__(self, other):
        return type(other) is type(self) and other.threads == self.threads

    @functools.cached_property
    def layout(self) -> _Layout:
        import mujoco

        model = load_model()
        full = int(mujoco.mjtState.mjSTATE_INTEGRATION)
        carried = full & ~int(mujoco.mjtState.mjSTATE_USER)
        columns: list[int] = []
        offsets: dict[int, int] = {}
        for bit in (1 << k for k in range(full.bit_length())):
            if carried & bit:
                start = mujoco.mj_stateSize(model, full & (bit - 1))
                offsets[bit] = len(columns)
                columns.extend(range(start, start + mujoco.mj_stateSize(model, bit)))
        cols = np.asarray(columns)
        contiguous = np.array_equal(cols, np.arange(cols[0], cols[0] + len(cols)))
        return _Layout(
            slice(int(cols[0]), int(cols[-1]) + 1) if contiguous else cols,
            len(cols),
            offsets[int(mujoco.mjtState.mjSTATE_QPOS)],
            offsets[int(mujoco.mjtState.mjSTATE_QVEL)],
        )

    def _batch(self, nsim: int):
        batch = self._batches.get(nsim)
        if batch is None:
            import mujoco.batch

            batch = self._batches[nsim] = mujoco.batch.Batch(load_model(), nsim, self.threads)
        return batch

    def init_state(self, qpos: jax.Array, qvel: jax.Array) -> jax.Array:
        lay = self.layout
        row = jnp.zeros((lay.size,), jnp.float32)
        row = row.at[lay.qpos : lay.qpos + NQ].set(qpos).at[lay.qvel : lay.qvel + NV].set(qvel)
        return f32_to_f64_bits(row)  # time, warmstart etc. start at 0, as after mj_resetData

    def _host_step(self, bits, ctrl, done):
        """Host side: bits (..., 2S) uint32, ctrl (..., 6), done (...) -> new bits, qpos, qvel, x velocity.

        Finished episodes are absorbing: they are not simulated (the rollout masks them anyway),
        so a batch whose episodes end early costs only its live simulations.
        """
        import mujoco.batch

        lay = self.layout
        shape = ctrl.shape[:-1]
        rows = f64_bits_to_numpy(np.asarray(bits).reshape(-1, 2 * lay.size))
        nsim = rows.shape[0]
        live = np.flatnonzero(~np.asarray(done, bool).reshape(nsim))
        with self._lock:
            batch = self._batch(nsim)
            batch.state[:, lay.columns] = rows
            batch.ctrl[:] = np.asarray(ctrl, np.float64).reshape(nsim, NU)
            try:
                if len(live) == nsim:
                    batch.step(nstep=FRAME_SKIP)
                elif len(live):
                    batch.step(live, nstep=FRAME_SKIP)
            except mujoco.batch.SimulationError as exc:  # raising in a pure_callback is undefined in JAX
                warnings.warn(
                    f"halfcheetah: MuJoCo failed in some simulations, which keep their state: {exc}", stacklevel=1
                )
            new = np.array(batch.state[:, lay.columns])
        qpos = new[:, lay.qpos : lay.qpos + NQ]
        qvel = new[:, lay.qvel : lay.qvel + NV]
        x_velocity = (qpos[:, 0] - rows[:, lay.qpos]) / DT
        return (
            numpy_to_f64_bits(new).reshape(*shape, 2 * lay.size),
            qpos.astype(np.float32).reshape(*shape, NQ),
            qvel.astype(np.float32).reshape(*shape, NV),
            x_velocity.astype(np.float32).reshape(shape),
        )

    def step(self, state: jax.Array, ctrl: jax.Array, done: jax.Array) -> SimOutput:
        def f32(*s):
            return jax.ShapeDtypeStruct(s, jnp.float32)

        out_shapes = (jax.ShapeDtypeStruct(state.shape, jnp.uint32), f32(NQ), f32(NV), f32())
        # broadcast_all: nested vmaps become one call on the full [M, K, ...] batch
        bits, qpos, qvel, vx = jax.pure_callback(
            self._host_step, out_shapes, state, ctrl.astype(jnp.float32), done, vmap_method="broadcast_all"
        )
        return SimOutput(bits, qpos, qvel, vx)


class MjxState(NamedTuple):
    qpos: jax.Array
    qvel: jax.Array
    qacc_warmstart: jax.Array  # the solver's initial guess, carried as C MuJoCo does


class MjxBackend:
    """MuJoCo MJX (float32) in pure JAX; the optional extra `norml[mjx]`."""

    name = "mjx"

    def __hash__(self):
        return hash(type(self))

    def __eq__(self, other):
        return type(other) is type(self)

    @functools.cached_property
    def _mjx(self):
        try:
            from mujoco import mjx
        except ImportError as exc:
            raise ImportError("sim_backend 'mjx' needs mujoco-mjx: pip install 'norml[mjx]'") from exc
        model = mjx.put_model(load_model())
        return mjx, model, mjx.make_data(model)

    def init_state(self, qpos, qvel) -> MjxState:
        return MjxState(qpos, qvel, jnp.zeros_like(qvel))

    def step(self, state: MjxState, ctrl, done) -> SimOutput:
        del done  # vectorized: finished episodes are stepped and masked by the rollout
        mjx, model, template = self._mjx
        data = template.replace(qpos=state.qpos, qvel=state.qvel, qacc_warmstart=state.qacc_warmstart, ctrl=ctrl)
        data = jax.lax.fori_loop(0, FRAME_SKIP, lambda _, d: mjx.step(model, d), data)
        vx = (data.qpos[0] - state.qpos[0]) / DT
        return SimOutput(MjxState(data.qpos, data.qvel, data.qacc_warmstart), data.qpos, data.qvel, vx)


def resolve_backend(name: str) -> str:
    if name == "auto":
        return "mjx" if jax.default_backend() != "cpu" else "mujoco-batch"
    if name not in BACKENDS:
        raise ValueError(f"unknown sim_backend {name!r}; choose auto, {', '.join(BACKENDS)}")
    return name


# ---------------------------------------------------------------------------- the env
class CheetahTask(NamedTuple):
    swap: jax.Array  # 1.0 (or True): back and front thigh actions exchanged


class CheetahState(NamedTuple):
    sim: Any  # the backend's simulator state
    done: jax.Array  # bool: the episode has terminated; the state is then absorbing


class HalfCheetahMotorEnv(Env):
    name = "halfcheetah-motor"
    observation_size = 14
    action_size = NU
    horizon = HORIZON
    discount = DISCOUNT

    def __init__(self, backend: str = "auto", threads: int = 0):
        self.backend_name = resolve_backend(backend)
        self.threads = int(threads)
        # cheap: the backends load MuJoCo only when a step is traced
        self.backend = MujocoBatchBackend(self.threads) if self.backend_name == "mujoco-batch" else MjxBackend()

    def __hash__(self) -> int:
        return hash((type(self), self.backend_name, self.threads))

    def __eq__(self, other) -> bool:
        return type(other) is type(self) and (other.backend_name, other.threads) == (self.backend_name, self.threads)

    def __repr__(self) -> str:
        return f"HalfCheetahMotorEnv(backend={self.backend_name!r}, threads={self.threads})"

    def sample_tasks(self, key, num_tasks):
        """Half swapped, half normal, in an order shuffled by `key`.

        With an odd `num_tasks`, the odd task out is swapped or normal with probability 1/2.
        """
        order_key, odd_key = jax.random.split(key)
        half = num_tasks // 2
        swap = jnp.concatenate([jnp.ones(half), jnp.zeros(half)])
        if num_tasks % 2:
            swap = jnp.concatenate([swap, jax.random.bernoulli(odd_key, 0.5, (1,)).astype(jnp.float32)])
        return CheetahTask(jax.random.permutation(order_key, swap))

    def heldout_tasks(self, num_tasks):
        """Normal, swapped, normal, ...: both tasks (there are only two) for num_tasks >= 2."""
        return CheetahTask((jnp.arange(num_tasks) % 2).astype(jnp.float32))

    def reset(self, key, task):
        del task  # both tasks share the start distribution
        pos_key, vel_key = jax.random.split(key)
        model = load_model()
        qpos = jnp.asarray(model.qpos0, jnp.float32) + jax.random.uniform(
            pos_key, (NQ,), minval=-RESET_NOISE, maxval=RESET_NOISE
        )
        qvel = RESET_NOISE * jax.random.normal(vel_key, (NV,))  # qvel0 is zero
        return CheetahState(self.backend.init_state(qpos, qvel), jnp.zeros((), bool)), observation(qpos, qvel)

    def step(self, state, action, task):
        a = clip_action(action)
        out = self.backend.step(state.sim, swap_thighs(a, task.swap), state.done)
        pitch = out.qpos[PITCH]
        reward = out.forward_velocity - CTRL_COST * jnp.sum(jnp.square(a), axis=-1) + ALIVE_BONUS
        terminated = jnp.cos(pitch) < MIN_COS_PITCH
        info = {"pitch": pitch, "forward_velocity": out.forward_velocity}
        next_state = CheetahState(out.state, state.done | terminated)
        return StepResult(next_state, observation(out.qpos, out.qvel), reward, terminated, info)

    def normalize_observation(self, observation):
        # identity, as the reference: its observations are unbounded, so its range scaling skipped them
        return observation


def observation(qpos, qvel):
    """qpos[2:] and qvel[2:]: no root x/z position, no linear root velocity."""
    xp = jnp if isinstance(qpos, jax.Array) else np
    return xp.concatenate([qpos[..., 2:], qvel[..., 2:]], axis=-1)


def make(sim_backend: str = "auto", sim_threads: int = 0) -> HalfCheetahMotorEnv:
    """The registry's factory (env_kwargs sim_backend and sim_threads)."""
    return HalfCheetahMotorEnv(sim_backend, sim_threads)


# ---------------------------------------------------------------------------- benchmark helper
def raw_batch_throughput(
    num_envs: int = 200, steps: int = 200, threads: int = 0, seed: int = 0, control_std: float | None = None
) -> float:
    """Env-steps/s of mujoco.batch.Batch alone: num_envs cheetahs, frame skip 5, random controls.

    No learning and no JAX: the ceiling for the mujoco-batch backend on this machine. Controls
    are U(-1, 1), or clip(control_std * N(0, 1)) when given. The cost of a step depends on the
    gait (contacts): a near-still cheetah (std 0.15, as an initial policy) simulates ~20 % slower
    than one driven by U(-1, 1), so compare with training at a matching control scale.
    """
    import mujoco.batch

    rng = np.random.default_rng(seed)
    batch = mujoco.batch.Batch(load_model(), num_envs, threads)
    batch.qpos[:] = rng.uniform(-RESET_NOISE, RESET_NOISE, (num_envs, NQ))
    batch.qvel[:] = RESET_NOISE * rng.standard_normal((num_envs, NV))
    if control_std is None:
        controls = rng.uniform(-1.0, 1.0, (steps, num_envs, NU))
    else:
        controls = np.clip(control_std * rng.standard_normal((steps, num_envs, NU)), -1.0, 1.0)
    batch.step(nstep=FRAME_SKIP)  # warm-up (thread pool, first touch)
    start = time.perf_counter()
    for t in range(steps):
        batch.ctrl[:] = controls[t]
        batch.step(nstep=FRAME_SKIP)
    return num_envs * steps / (time.perf_counter() - start)


__all__ = [
    "CheetahTask",
    "CheetahState",
    "HalfCheetahMotorEnv",
    "MujocoBatchBackend",
    "MjxBackend",
    "load_model",
    "raw_batch_throughput",
    "swap_thighs",
    "observation",
]
