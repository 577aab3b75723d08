"""Simulation backends for MuJoCo robots: C MuJoCo in one batched host call, or MJX.

A backend steps one MJCF model (`ModelSpec`) by `frame_skip` substeps per env step:

* `mujoco-batch`: C MuJoCo through `mujoco.batch.Batch`, entered through `jax.pure_callback`.
  The step stays a pure function of (state, ctrl): the state carries the simulator's float64
  integration state losslessly, as the bits of every float64 in two uint32 words (JAX runs
  float32; a float64 -> float32 -> float64 round trip every step would drift from C MuJoCo).
  `vmap_method="broadcast_all"` turns the vmaps over rollouts and tasks into ONE host call per
  time step over all M*K environments, which the Batch steps on `threads` threads.
* `mjx`: MuJoCo MJX in JAX (float32; optional extra `norml[mjx]`, imported on first use).

Both return a `SimOutput`: qpos (nq,), qvel (nv,), the finite-difference rate of qpos over the
step (nq,) computed at the simulator's precision, and the MjData `fields` the model spec asks
for (after the step: derived fields lag one substep, as after mj_step; with
`rne_post_constraint`, mj_rnePostConstraint is run first, as Gymnasium's MuJoCo envs do).
Nothing imports MuJoCo before a model is needed (tracing a step).
"""

from __future__ import annotations

import functools
import re
import threading
import warnings
from dataclasses import dataclass, field
from typing import Any, NamedTuple, Protocol

import jax
import jax.numpy as jnp
import numpy as np

BACKENDS = ("mujoco-batch", "mjx")


class ModelSpec(Protocol):
    """What a backend needs of a robot description (see `norml.envs.mujoco_robot.RobotSpec`)."""

    @property
    def name(self) -> str:
        """The robot's name."""

    @property
    def frame_skip(self) -> int:
        """Physics steps per env step."""

    @property
    def fields(self) -> tuple[str, ...]:
        """MjData fields returned after each step (and at reset by `forward`)."""

    @property
    def rne_post_constraint(self) -> bool:
        """Whether mj_rnePostConstraint runs before `fields` are read, as in Gymnasium's MuJoCo envs."""

    def load_model(self) -> Any:
        """The compiled MjModel."""


# ---------------------------------------------------------------------------- the model
@functools.cache
def load_mjcf(path: str) -> Any:
    """The compiled MjModel of the MJCF file at `path`; identical in every array to `from_xml_path`.

    A compiler `settotalmass` (deprecated in MuJoCo 4, which warns on every load and writes
    MUJOCO_LOG.TXT into the working directory) is applied after compilation instead, as the
    warning advises; the resulting model arrays are bit-identical. Cached per path.
    """
    import mujoco

    with open(path) as f:
        xml = f.read()
    match = re.search(r'\s+settotalmass="([^"]*)"', xml)
    if match is None:
        return mujoco.MjModel.from_xml_path(path)  # relative includes/meshes resolve next to the file
    model = mujoco.MjModel.from_xml_string(xml[: match.start()] + xml[match.end() :])
    mujoco.mj_setTotalmass(model, float(match.group(1)))
    mujoco.mj_setConst(model, mujoco.MjData(model))
    return model


# ---------------------------------------------------------------------------- float64 <-> uint32 bits
def f32_to_f64_bits(x: jax.Array) -> jax.Array:
    """The float64 value of each float32 of x (..., n) as little-endian uint32 words: shape (..., 2n).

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
    """(..., n) float64 -> (..., 2n) uint32 words, exactly (the inverse of f64_bits_to_numpy)."""
    x = np.ascontiguousarray(x, dtype="<f8")
    return x.view(np.uint32).reshape(*x.shape[:-1], 2 * x.shape[-1])


# ---------------------------------------------------------------------------- backends
class SimOutput(NamedTuple):
    """What a backend's `step` returns for one simulation."""

    state: Any  # the backend's simulator state (a pytree)
    qpos_before: jax.Array  # (nq,) float32, before the step
    qpos: jax.Array  # (nq,) float32
    qvel: jax.Array  # (nv,) float32
    qpos_rate: jax.Array  # (nq,): (qpos after - qpos before) / (frame_skip * timestep), at simulator precision
    fields: tuple[jax.Array, ...]  # the spec's MjData fields after the step, float32, MjData's shapes


class _Layout(NamedTuple):
    """Where the carried part of an mjSTATE_INTEGRATION row sits (the row is in mj_getState order)."""

    columns: np.ndarray | slice  # the carried columns of the row
    size: int  # carried float64 values per simulation
    qpos: int  # offset of qpos within the carried values
    qvel: int


def _field_shapes(spec: ModelSpec) -> list[tuple[int, ...]]:
    import mujoco

    data = mujoco.MjData(spec.load_model())
    return [tuple(getattr(data, name).shape) for name in spec.fields]


@dataclass(frozen=True)
class MujocoBatchBackend:
    """C MuJoCo via mujoco.batch.Batch, one host call per time step for the whole batch.

    Carried state: the mjSTATE_INTEGRATION row minus its user inputs (mjSTATE_USER: ctrl and
    applied forces, which the env sets or never uses), i.e. time, qpos, qvel, act, history,
    warmstart, plugin and plasticity state, as float64 bits. The solver warmstart is part of
    it, so trajectories are bit-identical to a plain MjData stepped with mj_step.

    Equal (and hashed alike) when of the same class with the same (spec, threads).
    """

    name = "mujoco-batch"

    spec: ModelSpec
    threads: int = 0
    # outside the identity (not compared, hashed or shown): nsim -> Batch, built on first use; the
    # lock (a Batch must not be used from two threads at once); the model's sizes and env-step
    # duration, set when `model` first loads
    _batches: dict[int, Any] = field(init=False, default_factory=dict, compare=False, hash=False, repr=False)
    _lock: threading.Lock = field(init=False, default_factory=threading.Lock, compare=False, hash=False, repr=False)
    nq: int = field(init=False, compare=False, hash=False, repr=False)
    nv: int = field(init=False, compare=False, hash=False, repr=False)
    nu: int = field(init=False, compare=False, hash=False, repr=False)
    dt: float = field(init=False, compare=False, hash=False, repr=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "threads", int(self.threads))

    @functools.cached_property
    def model(self):
        """The compiled MjModel, loaded on first use; sets `nq`, `nv`, `nu` and `dt`."""
        model = self.spec.load_model()
        for key, value in (("nq", model.nq), ("nv", model.nv), ("nu", model.nu)):
            object.__setattr__(self, key, value)
        object.__setattr__(self, "dt", self.spec.frame_skip * model.opt.timestep)
        return model

    @functools.cached_property
    def layout(self) -> _Layout:
        """Where the carried state sits in an mjSTATE_INTEGRATION row of `model`."""
        import mujoco

        model = self.model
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

            # rnePostConstraint needs each simulation's whole MjData after the step
            persistent = self.spec.rne_post_constraint
            batch = mujoco.batch.Batch(self.model, nsim, self.threads, persistent=persistent)
            self._batches[nsim] = batch
        return batch

    def init_state(self, qpos: jax.Array, qvel: jax.Array) -> jax.Array:
        """(nq,), (nv,) float32 -> the carried row as bits (2S,) uint32; time, warmstart etc. 0 (mj_resetData)."""
        lay = self.layout
        row = jnp.zeros((lay.size,), jnp.float32)
        row = row.at[lay.qpos : lay.qpos + self.nq].set(qpos).at[lay.qvel : lay.qvel + self.nv].set(qvel)
        return f32_to_f64_bits(row)

    def decode(self, bits) -> tuple[np.ndarray, np.ndarray]:
        """A state's bits (..., 2S) -> its float64 (qpos (..., nq), qvel (..., nv))."""
        lay = self.layout
        row = f64_bits_to_numpy(np.asarray(bits))
        return row[..., lay.qpos : lay.qpos + self.nq], row[..., lay.qvel : lay.qvel + self.nv]

    def _read_fields(self, batch, shape) -> list[np.ndarray]:
        if self.spec.rne_post_constraint:
            import mujoco

            data = mujoco.MjData(self.model)
            out = [np.empty((batch.nsim, *np.shape(getattr(data, f))), np.float32) for f in self.spec.fields]
            for i in range(batch.nsim):
                batch.get_data(i, data)
                mujoco.mj_rnePostConstraint(self.model, data)
                for values, name in zip(out, self.spec.fields, strict=True):
                    values[i] = getattr(data, name)
        else:
            out = [np.asarray(batch.bind(name), np.float32) for name in self.spec.fields]
        return [v.reshape(*shape, *v.shape[1:]) for v in out]

    def _host_step(self, bits, ctrl, done):
        """Host side: bits (..., 2S) uint32, ctrl (..., nu), done (...) -> new bits, qpos, qvel, qpos rate, fields.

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
            batch.ctrl[:] = np.asarray(ctrl, np.float64).reshape(nsim, self.nu)
            try:
                if len(live) == nsim:
                    batch.step(nstep=self.spec.frame_skip)
                elif len(live):
                    batch.step(live, nstep=self.spec.frame_skip)
            except mujoco.batch.SimulationError as exc:  # raising in a pure_callback is undefined in JAX
                warnings.warn(
                    f"{self.spec.name}: MuJoCo failed in some simulations, which keep their state: {exc}",
                    stacklevel=1,
                )
            new = np.array(batch.state[:, lay.columns])
            fields = self._read_fields(batch, shape) if self.spec.fields else []
        qpos = new[:, lay.qpos : lay.qpos + self.nq]
        qvel = new[:, lay.qvel : lay.qvel + self.nv]
        rate = (qpos - rows[:, lay.qpos : lay.qpos + self.nq]) / self.dt
        return (
            numpy_to_f64_bits(new).reshape(*shape, 2 * lay.size),
            rows[:, lay.qpos : lay.qpos + self.nq].astype(np.float32).reshape(*shape, self.nq),
            qpos.astype(np.float32).reshape(*shape, self.nq),
            qvel.astype(np.float32).reshape(*shape, self.nv),
            rate.astype(np.float32).reshape(*shape, self.nq),
            tuple(fields),
        )

    def _host_forward(self, bits):
        """Host side: bits (..., 2S) -> the spec's fields after mj_forward at those states."""
        lay = self.layout
        shape = bits.shape[:-1]
        rows = f64_bits_to_numpy(np.asarray(bits).reshape(-1, 2 * lay.size))
        with self._lock:
            batch = self._batch(rows.shape[0])
            batch.state[:, lay.columns] = rows
            batch.forward()
            return tuple(self._read_fields(batch, shape))

    def _field_structs(self):
        return tuple(jax.ShapeDtypeStruct(s, jnp.float32) for s in _field_shapes(self.spec))

    def step(self, state: jax.Array, ctrl: jax.Array, done: jax.Array) -> SimOutput:
        """One env step of one simulation (vmaps batch it): state (2S,), ctrl (nu,), done () bool."""
        lay = self.layout

        def f32(*s):
            return jax.ShapeDtypeStruct(s, jnp.float32)

        out_shapes = (
            jax.ShapeDtypeStruct((2 * lay.size,), jnp.uint32),
            f32(self.nq),
            f32(self.nq),
            f32(self.nv),
            f32(self.nq),
            self._field_structs(),
        )
        # broadcast_all: nested vmaps become one call on the full [M, K, ...] batch
        bits, qpos_before, qpos, qvel, rate, fields = jax.pure_callback(
            self._host_step, out_shapes, state, ctrl.astype(jnp.float32), done, vmap_method="broadcast_all"
        )
        return SimOutput(bits, qpos_before, qpos, qvel, rate, tuple(fields))

    def forward(self, state: jax.Array) -> tuple[jax.Array, ...]:
        """The spec's fields at `state` (after mj_forward): the values before the first step."""
        if not self.spec.fields:
            return ()
        fields = jax.pure_callback(self._host_forward, self._field_structs(), state, vmap_method="broadcast_all")
        return tuple(fields)


class MjxState(NamedTuple):
    """MJX's simulator state of one simulation."""

    qpos: jax.Array  # (nq,)
    qvel: jax.Array  # (nv,)
    qacc_warmstart: jax.Array  # the solver's initial guess, carried as C MuJoCo does


@dataclass(frozen=True)
class MjxBackend:
    """MuJoCo MJX (float32) in pure JAX; the optional extra `norml[mjx]`.

    Equal (and hashed alike) when of the same class with the same spec.
    """

    name = "mjx"

    spec: ModelSpec
    # the env-step duration, set when MJX first loads the model (outside the identity)
    dt: float = field(init=False, compare=False, hash=False, repr=False)

    @functools.cached_property
    def _mjx(self):
        try:
            from mujoco import mjx
        except ImportError as exc:
            raise ImportError("sim_backend 'mjx' needs mujoco-mjx: pip install 'norml[mjx]'") from exc
        host_model = self.spec.load_model()
        object.__setattr__(self, "dt", self.spec.frame_skip * host_model.opt.timestep)
        # often first used inside a trace (a program's eval_shape): the cached model and data
        # template must be concrete arrays, not that trace's tracers, or every later trace fails
        with jax.ensure_compile_time_eval():
            model = mjx.put_model(host_model)
            return mjx, model, mjx.make_data(model)

    def init_state(self, qpos, qvel) -> MjxState:
        """The state at qpos (nq,), qvel (nv,), with a zero warm start."""
        return MjxState(qpos, qvel, jnp.zeros_like(qvel))

    def _data(self, state: MjxState, ctrl=None):
        mjx, model, template = self._mjx
        data = template.replace(qpos=state.qpos, qvel=state.qvel, qacc_warmstart=state.qacc_warmstart)
        return data if ctrl is None else data.replace(ctrl=ctrl)

    def _fields(self, data) -> tuple[jax.Array, ...]:
        mjx, model, _ = self._mjx
        if self.spec.fields and self.spec.rne_post_constraint:
            data = mjx.rne_postconstraint(model, data)
        return tuple(getattr(data, name).astype(jnp.float32) for name in self.spec.fields)

    def step(self, state: MjxState, ctrl, done) -> SimOutput:
        """One env step (frame_skip MJX steps) of one simulation: ctrl (nu,); `done` is unused."""
        del done  # vectorized: finished episodes are stepped and masked by the rollout
        mjx, model, _ = self._mjx
        data = jax.lax.fori_loop(0, self.spec.frame_skip, lambda _, d: mjx.step(model, d), self._data(state, ctrl))
        rate = (data.qpos - state.qpos) / self.dt
        new = MjxState(data.qpos, data.qvel, data.qacc_warmstart)
        return SimOutput(new, state.qpos, data.qpos, data.qvel, rate, self._fields(data))

    def forward(self, state: MjxState) -> tuple[jax.Array, ...]:
        """The spec's fields at `state` (after mjx.forward): the values before the first step."""
        if not self.spec.fields:
            return ()
        mjx, model, _ = self._mjx
        return self._fields(mjx.forward(model, self._data(state)))


def resolve_backend(name: str) -> str:
    """ "auto" -> mjx on an accelerator, else mujoco-batch; other names are checked."""
    if name == "auto":
        return "mjx" if jax.default_backend() != "cpu" else "mujoco-batch"
    if name not in BACKENDS:
        raise ValueError(f"unknown sim_backend {name!r}; choose auto, {', '.join(BACKENDS)}")
    return name


def make_backend(spec: ModelSpec, name: str, threads: int = 0) -> MujocoBatchBackend | MjxBackend:
    """The backend `name` (resolved) for `spec`; cheap: MuJoCo loads when a step is traced."""
    return MujocoBatchBackend(spec, threads) if resolve_backend(name) == "mujoco-batch" else MjxBackend(spec)
