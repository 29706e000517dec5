"""Throughput benchmarks: ``mjmarl bench``.

Every figure is **agent-steps per second** with uniformly random actions
(agent-steps = env control steps x agents); a preset with a camera also gets
``camera_frames_per_s`` (one camera per agent: B x N x env-steps/s).  For the
batched paths the same scene's *raw physics* is measured too: ``mujoco.rollout``
with the same thread count and substeps, the controls random actions give through the task's action
mapping, no task logic, state carried from call to call like the env's;
``ratio`` = ours / raw.  The two are measured in alternating turns (about
0.1 s or one call each, ``--min-seconds`` and ``--steps`` for each in all), so
that the speed drift of a shared machine between minutes touches both alike.
The ``pettingzoo`` row is the ``parallel_env`` path at B = 1 (its raw figure:
one thread, B = 1).

Peer simulators (LBF, RWARE, MPE2, VMAS) are not part of the package:
``python benchmarks/peers.py`` runs this module's benchmark with them (see
:func:`run`'s ``peers``).

``--backend mjx`` measures our step as a ``lax.scan`` rollout of ``--steps``
control steps per jitted call (random actions drawn on the device), against
the same scene's raw ``vmap(mjx.step)`` x substeps rollout at the same B; rows
also carry the first call's compile time, the device's peak memory so far in
the run (B values are measured in increasing order) and the device name.
``--backend warp`` measures the same fused step on MuJoCo Warp (through MJX's
``impl="warp"``) against the same vmapped raw rollout of Warp's physics.
``benchmarks/gpu.py --native`` adds MuJoCo Warp's own CUDA-graph loop of the
scene (:func:`raw_warp_native`), upstream's speed without JAX.

A camera preset (or ``--set camera=rgb``) on ``--backend warp`` is timed by
:func:`timed_steps` instead (``--steps`` pure steps per jitted call keeping only
the last observation: a rollout's trajectory of every step's images does not
fit on a card at large B); its ``camera_frames_per_s`` is B x N cameras x
steps/s, as on the CPU.
"""

from __future__ import annotations

import contextlib
import os
import time
from dataclasses import asdict, dataclass
from functools import partial

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import rollout as mj_rollout

from mjmarl.backends import supporting
from mjmarl.engine import make_batch, task_controls
from mjmarl.engine.multidevice import device_kind


@dataclass
class Row:
    preset: str
    backend: str
    path: str
    num_envs: int
    agent_steps_per_s: float
    raw_agent_steps_per_s: float | None = None
    ratio: float | None = None
    compile_s: float | None = None  # MJX: first-call compile time of the step
    peak_gpu_mem_mb: float | None = None  # MJX: device peak memory so far in this run
    device: str | None = None  # MJX / VMAS: the device that ran it
    compiles: int | None = (
        None  # MJX: compiled versions of the rollout after the run (1 = no recompile)
    )
    peer_ratios: dict | None = None  # pettingzoo rows with --peers: ours / peer, same turns
    raw_native_agent_steps_per_s: float | None = None  # warp: MuJoCo Warp's own graph loop
    # with a camera (one per agent): rendered camera frames/s = B x N x env-steps/s
    camera_frames_per_s: float | None = None
    n_agents: int = 0  # for the table's env-steps/s column; not in the JSON

    def as_dict(self) -> dict:
        d = asdict(self)
        del d["n_agents"]
        return {k: v for k, v in d.items() if v is not None or k in _ALWAYS}


_ALWAYS = ("raw_agent_steps_per_s", "ratio")


def timed(step, n_steps: int, min_seconds: float) -> float:
    """Steps per second of ``step()`` over at least n_steps calls and min_seconds."""
    n = 0
    t0 = time.perf_counter()
    while True:
        step()
        n += 1
        dt = time.perf_counter() - t0
        if n >= n_steps and dt >= min_seconds:
            return n / dt


def timed_turns(steps: dict, n_steps: int, min_seconds: float, turn_seconds: float = 0.1):
    """Units/s of each ``steps[name]()`` (which returns the units, e.g.
    agent-steps, it took), measured in turns: each turn calls one function for
    ``turn_seconds`` (at least once), in the order A B B A A B ...; it ends once
    every function has had ``n_steps`` calls and ``min_seconds`` in all."""
    names = list(steps)
    calls = dict.fromkeys(names, 0)
    units = dict.fromkeys(names, 0)
    spent = dict.fromkeys(names, 0.0)
    turn = 0
    while any(calls[k] < n_steps or spent[k] < min_seconds for k in names):
        order = names if turn % 2 == 0 else names[::-1]
        for k in order:
            t0 = time.perf_counter()
            while True:
                units[k] += steps[k]()
                calls[k] += 1
                dt = time.perf_counter() - t0
                if dt >= turn_seconds:
                    break
            spent[k] += dt
        turn += 1
    return {k: units[k] / spent[k] for k in names}


@contextlib.contextmanager
def raw_physics_loop(env, threads: int):
    """``step()`` of ``mujoco.rollout`` on the env's scene, same B and substeps,
    returning the agent-steps it took (B x agents).

    The controls are, as in :func:`raw_mjx`, what random actions give through the
    task's action mapping at the first state, held for the substeps of a control
    step as the env holds them (uniform controls over every ctrlrange would send
    coverage's drones below the floor, where they stop colliding and step faster
    than in any episode)."""
    model = env.task.model
    B, sub = env.num_envs, env.task.substeps
    spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
    state0, _ = env.reset(jax.random.PRNGKey(0))
    data = mujoco.MjData(model)
    rows = np.empty((B, mujoco.mj_stateSize(model, spec)))
    for b in range(B):
        env.physics.to_mjdata(state0.phys, b, data)
        mujoco.mj_getState(model, data, rows[b], spec)
    controls = raw_controls(env, state0)
    nthread = min(threads, B)
    datas = [mujoco.MjData(model) for _ in range(nthread)]
    holder = {"state": rows, "i": 0}
    units = B * env.n_agents
    with mj_rollout.Rollout(nthread=nthread if nthread > 1 else 0) as ro:

        def step() -> int:
            st, _ = ro.rollout(model, datas, holder["state"], controls[holder["i"] % 8], nstep=sub)
            holder["state"] = st[:, -1]
            holder["i"] += 1
            return units

        yield step


def raw_controls(env, state, n: int = 8, seed: int = 0) -> list[np.ndarray]:
    """``n`` (B, substeps, nu) float64 control sequences for :func:`raw_physics_loop`:
    the env's controls for random actions at ``state`` (``BatchEnv.controls``),
    each held for the substeps of one control step."""
    sub = env.task.substeps
    rng = np.random.default_rng(seed)
    return [
        np.repeat(np.asarray(env.controls(state, a), np.float64)[:, None, :], sub, axis=1)
        for a in _random_actions(env.action_space, env.action_shape, rng, n=n)
    ]


def _random_actions(space, shape, rng, n=16):
    lo = np.broadcast_to(space.low, shape)
    hi = np.broadcast_to(space.high, shape)
    return [rng.uniform(lo, hi).astype(np.float32) for _ in range(n)]


def batched_stepper(env):
    """``step()`` of ``mjmarl bench``'s batched loop on ``env`` (a warmed-up
    BatchEnv): one step with the next of a fixed pool of random actions (auto-reset
    inside); returns the agent-steps it took (B x agents)."""
    acts = _random_actions(env.action_space, env.action_shape, np.random.default_rng(0))
    holder = {"s": env.reset(jax.random.PRNGKey(1))[0], "i": 0}
    units = env.num_envs * env.n_agents

    def step() -> int:
        holder["s"] = env.step(holder["s"], acts[holder["i"] % len(acts)])[0]
        holder["i"] += 1
        return units

    return step


def bench_batched(preset, num_envs, steps, threads, min_seconds=1.0, **overrides) -> Row:
    env = make_batch(preset, num_envs, threads=threads, **overrides).warmup()
    step = batched_stepper(env)
    with raw_physics_loop(env, threads) as raw_step:
        for _ in range(3):
            step()
        raw_step()
        rate = timed_turns({"ours": step, "raw": raw_step}, steps, min_seconds)
    ours, raw = rate["ours"], rate["raw"]
    return Row(
        preset,
        "cpu",
        "batched",
        num_envs,
        ours,
        raw,
        ours / raw,
        camera_frames_per_s=camera_frames(env, ours),
        n_agents=env.n_agents,
    )


def camera_frames(env, agent_steps_per_s: float) -> float | None:
    """Camera frames/s of a BatchEnv at ``agent_steps_per_s`` (every agent renders
    one camera per step), or None without a camera."""
    return agent_steps_per_s if getattr(env, "camera", None) is not None else None


def pettingzoo_stepper(env):
    """``step()`` of ``mjmarl bench``'s PettingZoo loop on ``env`` (a reset
    ``parallel_env``): one step with the next of a fixed pool of random actions
    (a reset at each episode end); returns the agent-steps it took."""
    rng = np.random.default_rng(0)
    # one pool per agent, of its own (its group's) space
    agents = env.possible_agents
    per_agent = [
        _random_actions(env.action_space(a), env.action_space(a).shape, rng) for a in agents
    ]
    pool = [dict(zip(agents, acts, strict=True)) for acts in zip(*per_agent, strict=True)]
    holder = {"i": 0}

    def step() -> int:
        a = pool[holder["i"] % len(pool)]
        holder["i"] += 1
        n = len(env.agents)
        env.step({ag: a[ag] for ag in env.agents})
        if not env.agents:
            env.reset()
        return n

    return step


def bench_pettingzoo(preset, steps, min_seconds=1.0, peers=None, **overrides) -> Row:
    """The ``pettingzoo`` row of ``preset``; ``peers`` ({name: step} of
    :func:`gym_peer_stepper`) take the same turns and give ``peer_ratios``."""
    from mjmarl import parallel_env

    env = parallel_env(preset, **overrides)
    env.core.warmup()
    env.reset(seed=0)
    step = pettingzoo_stepper(env)
    peers = dict(peers or {})
    with raw_physics_loop(env.core, 1) as raw_step:
        for _ in range(10):
            step()
        raw_step()
        rate = timed_turns({"ours": step, "raw": raw_step, **peers}, steps, min_seconds)
    ours, raw = rate["ours"], rate["raw"]
    ratios = {name: ours / rate[name] for name in peers} or None
    return Row(
        preset,
        "cpu",
        "pettingzoo",
        1,
        ours,
        raw,
        ours / raw,
        peer_ratios=ratios,
        camera_frames_per_s=camera_frames(env.core, ours),
        n_agents=env.core.n_agents,
    )


# ------------------------------------------------------------------ MJX


def run_meta(**extra) -> dict:
    """The card(s), the date and the versions of a benchmark run (plus ``extra``)."""
    import datetime
    import platform

    from mjmarl import __version__

    kinds = [device_kind(d) for d in jax.devices()]
    return {
        "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        "device": kinds[0],
        "devices": kinds,
        "platform": jax.devices()[0].platform,
        "device_count": jax.device_count(),
        "process_count": jax.process_count(),
        "jax": jax.__version__,
        "mujoco": mujoco.__version__,
        "mjmarl": __version__,
        "python": platform.python_version(),
        "xla_flags": os.environ.get("XLA_FLAGS", ""),
        **extra,
    }


def finish_doc(doc: dict, path: str, t0: float) -> int:
    """End a benchmark script's run: record its wall time, write ``doc``, say so."""
    from mjmarl.util.atomic import write_json

    doc["wall_s"] = time.perf_counter() - t0
    write_json(path, doc)
    print(f"# done in {doc['wall_s']:.0f} s; skipped: {doc['skipped']}", flush=True)
    return 0


def _device_name() -> str:
    d = jax.devices()[0]
    return f"{d.platform}:{device_kind(d)}"


def peak_mb() -> float | None:
    stats = jax.devices()[0].memory_stats() or {}
    peak = stats.get("peak_bytes_in_use")
    return None if peak is None else peak / 2**20


def timed_calls(call, min_seconds: float) -> float:
    """Calls per second of a jitted ``call()`` (blocked until ready), >= min_seconds."""
    jax.block_until_ready(call())
    n, t0 = 0, time.perf_counter()
    while True:
        jax.block_until_ready(call())
        n += 1
        dt = time.perf_counter() - t0
        if dt >= min_seconds and n >= 2:
            return n / dt


def jax_random_policy(env):
    if env.discrete:
        k = env.action_space.n
        return lambda obs, key: jax.random.randint(key, env.action_shape, 0, k, jnp.int32)
    lo = jnp.asarray(np.broadcast_to(env.action_space.low, env.action_shape))
    hi = jnp.asarray(np.broadcast_to(env.action_space.high, env.action_shape))
    return lambda obs, key: jax.random.uniform(key, env.action_shape, jnp.float32, lo, hi)


def raw_mjx(env, chunk: int, min_seconds: float) -> float:
    """Agent-steps/s of the same scene under plain ``vmap(mjx.step)`` x substeps, same B.

    No task logic, ``chunk`` control steps per jitted ``lax.scan`` call, the MJX
    model passed as an argument, as :func:`bench_device` does for ours.  The controls
    are what random actions give through the task's action mapping at the first
    state (not uniform over every ctrlrange: random lift commands in delivery would
    press every lift plate into the shelves and make the solver work harder than
    in any episode).
    """
    call, _ = raw_mjx_call(env, chunk)
    return timed_calls(call, min_seconds) * chunk * env.num_envs * env.n_agents


def raw_mjx_call(env, chunk: int, model=None, substeps: int | None = None):
    """``(call, run)`` of :func:`raw_mjx`: ``call()`` advances the batch ``chunk``
    control steps; ``run(m, d, task_state, key)`` is the jitted rollout.

    ``model`` (a ``mujoco.MjModel`` of the same scene, e.g. with other options;
    default: the env's) and ``substeps`` (default: the env's) let
    ``benchmarks/gpu_profile.py`` time variants of the physics.
    """
    phys = env.physics
    state, _ = env.reset(jax.random.PRNGKey(0))
    d0 = state.phys
    m = phys.mjx_model
    if model is not None:  # fresh data of that model (its constraint buffers may differ)
        m = phys.mjx.put_model(model, device=phys.device, impl=phys.impl)
        data0 = phys.mjx.make_data(m, device=phys.device, impl=phys.impl)
        d0 = phys.reset_batch(data0, d0.qpos, d0.mocap_pos)
    policy = jax_random_policy(env)
    act = jax.vmap(partial(task_controls, env.task))

    @jax.jit
    def run(m, d, ts, key):
        def body(d, key):
            ctrl = act(ts, policy(None, key))
            return jax.vmap(lambda x, c: phys.step_one(m, x, c, substeps))(d, ctrl), None

        d, _ = jax.lax.scan(body, d, jax.random.split(key, chunk))
        return d

    holder = {"d": d0, "k": jax.random.PRNGKey(1), "run": run}

    def call():
        holder["k"], sub = jax.random.split(holder["k"])
        holder["d"] = holder["run"](m, holder["d"], state.task, sub)
        return holder["d"]

    call.args = lambda: (m, holder["d"], state.task, holder["k"])
    call.holder = holder  # holder["run"] may be swapped for run's compiled executable
    return call, run


def timed_rollouts(sim, policy, steps: int, min_seconds: float) -> tuple[float, float]:
    """``(rollout calls/s, compile s)`` of ``sim.rollout`` (a BatchEnv or a sharded one).

    The first call (compile + one run) is timed apart; the rest chain each
    rollout's state into the next for at least ``min_seconds``."""
    state, obs = sim.reset(jax.random.PRNGKey(1))
    t0 = time.perf_counter()
    jax.block_until_ready(sim.rollout(state, obs, policy, steps, jax.random.PRNGKey(2)))
    first = time.perf_counter() - t0
    holder = {"s": state, "o": obs, "k": jax.random.PRNGKey(3)}

    def call():
        holder["k"], sub = jax.random.split(holder["k"])
        holder["s"], holder["o"], _ = sim.rollout(holder["s"], holder["o"], policy, steps, sub)
        return holder["o"]

    rate = timed_calls(call, min_seconds)
    return rate, max(first - 1.0 / rate, 0.0)


def timed_steps(env, policy, steps: int, min_seconds: float):
    """``(calls/s, compile s, compiled versions)`` of a jitted ``lax.scan`` of ``steps``
    ``env.pure_step`` calls under ``policy(obs, key) -> actions`` that carries the
    state and the last observation only (no trajectory), the first call (compile +
    one run) timed apart, as :func:`timed_rollouts` does.  For camera envs, whose
    images of every step a rollout's trajectory would hold."""
    sim = env.sim

    @jax.jit
    def run(sim, state, obs, key):
        def body(carry, k):
            st, ob = carry
            st, ob, *_ = env.pure_step(sim, st, policy(ob, k))
            return (st, ob), None

        (state, obs), _ = jax.lax.scan(body, (state, obs), jax.random.split(key, steps))
        return state, obs

    state, obs = env.reset(jax.random.PRNGKey(1))
    t0 = time.perf_counter()
    holder = {"c": jax.block_until_ready(run(sim, state, obs, jax.random.PRNGKey(2)))}
    first = time.perf_counter() - t0
    keys = {"k": jax.random.PRNGKey(3)}

    def call():
        keys["k"], sub = jax.random.split(keys["k"])
        holder["c"] = run(sim, *holder["c"], sub)
        return holder["c"][1]

    rate = timed_calls(call, min_seconds)
    return rate, max(first - 1.0 / rate, 0.0), run._cache_size()


def native_warp(env, chunk: int):
    """``run()``: ``chunk`` control steps of the env's scene under MuJoCo Warp itself,
    same B (set ctrl, then ``substeps`` x ``mujoco_warp.step``), without JAX, MJX's
    FFI or any task logic; compiled (first call done) and not yet captured.

    Same buffers as the env's physics (``naconmax``, ``njmax``, determinism), same
    first state and controls as :func:`raw_physics_loop` (random actions through
    the task's action mapping, 8 sets cycled).  ``run.device`` is Warp's device.
    """
    import warp as wp
    from mujoco_warp import make_data, put_model
    from mujoco_warp import step as mjw_step

    phys = env.physics
    state0, _ = env.reset(jax.random.PRNGKey(0))
    device = wp.get_device("cuda:0" if phys.device.platform == "gpu" else "cpu")
    with wp.ScopedDevice(device):
        m = put_model(phys.model)
        m.opt.deterministic = phys.deterministic
        m.opt.warn_overflow = phys.failures
        d = make_data(phys.model, nworld=env.num_envs, naconmax=phys.naconmax, njmax=phys.njmax)
        d.qpos.assign(np.asarray(state0.phys.qpos, np.float32))
        if phys.model.nmocap:
            d.mocap_pos.assign(np.asarray(state0.phys.mocap_pos, np.float32))
        ctrls = [wp.array(c[:, 0].astype(np.float32)) for c in raw_controls(env, state0)]
    sub = env.task.substeps

    def run():
        with wp.ScopedDevice(device):
            for i in range(chunk):
                wp.copy(d.ctrl, ctrls[i % len(ctrls)])
                for _ in range(sub):
                    mjw_step(m, d)

    run()  # compiles every kernel before any capture
    wp.synchronize()
    run.device, run.model, run.data = device, m, d
    return run


def raw_warp_native(env, chunk: int, min_seconds: float) -> float:
    """Agent-steps/s of :func:`native_warp`'s loop, captured as one CUDA graph per
    ``chunk`` steps on a GPU (as ``mjwarp-testspeed`` runs it): upstream's speed for
    the scene.  :func:`raw_mjx` on ``backend="warp"`` is the same kernels through MJX.
    """
    import warp as wp

    run = native_warp(env, chunk)
    launch = run
    if run.device.is_cuda:
        with wp.ScopedDevice(run.device), wp.ScopedCapture() as capture:
            run()
        graph = capture.graph
        launch = lambda: wp.capture_launch(graph)  # noqa: E731
    launch()
    wp.synchronize()
    n, t0 = 0, time.perf_counter()
    while True:
        launch()
        wp.synchronize()
        n += 1
        dt = time.perf_counter() - t0
        if dt >= min_seconds and n >= 2:
            return n / dt * chunk * env.num_envs * env.n_agents


def bench_device(
    preset, num_envs, steps, min_seconds=1.0, backend="mjx", native=False, **overrides
) -> Row:
    """Our fused step on a device backend (``mjx``, ``warp``: a rollout of ``steps``
    steps per call, random actions) vs the same physics under plain
    ``vmap(step)`` (:func:`raw_mjx`); ``native`` (Warp only) adds upstream's own
    loop (:func:`raw_warp_native`) as ``raw_native_agent_steps_per_s``."""
    env = make_batch(preset, num_envs, backend=backend, **overrides)
    camera = env.task.camera
    if camera is None:
        rate, compile_s = timed_rollouts(env, jax_random_policy(env), steps, min_seconds)
        compiles = env.compile_counts()["rollout"]
    else:
        rate, compile_s, compiles = timed_steps(env, jax_random_policy(env), steps, min_seconds)
    ours = rate * steps * num_envs * env.n_agents
    raw = raw_mjx(env, steps, min_seconds)
    native_rate = raw_warp_native(env, steps, min_seconds) if native else None
    return Row(
        preset,
        backend,
        "rollout",
        num_envs,
        ours,
        raw,
        ours / raw,
        compile_s=compile_s,
        peak_gpu_mem_mb=peak_mb(),
        device=_device_name(),
        compiles=compiles,
        raw_native_agent_steps_per_s=native_rate,
        camera_frames_per_s=camera_frames(env, ours),
        n_agents=env.n_agents,
    )


def run(
    presets,
    num_envs_list,
    steps,
    threads=None,
    peers=None,
    min_seconds=1.0,
    log=print,
    backend="cpu",
    progress=None,
    **overrides,
) -> list[Row]:
    """All rows of one ``mjmarl bench`` invocation.

    ``peers`` (optional) adds peer simulators, as ``benchmarks/peers.py`` does:
    ``peers.companions(n_agents, log)`` gives ``{name: step}`` loops measured in
    the same turns as each preset's PettingZoo row (its ``peer_ratios``), and
    ``peers.rows(n_agents, num_envs_list, steps, min_seconds, log)`` (CPU) or
    ``peers.gpu_rows(num_envs_list, steps, min_seconds, log)`` (MJX) the peer rows
    at the end.  ``progress(line)``, if given, is called before each measurement
    (which preset, path and B, k of n), so a long run shows where it is."""
    threads = int(threads or os.cpu_count() or 1)
    rows: list[Row] = []
    paths = [("rollout", B) for B in num_envs_list]
    on_device = backend in supporting("pure")  # mjx, warp: jitted rollouts
    if not on_device:
        paths = [("pettingzoo", 1)] + [("batched", B) for B in num_envs_list]
    total = len(presets) * len(paths)
    count = iter(range(1, total + 1))

    def measuring(preset, path, B):
        if progress is not None:
            progress(
                f"# [{next(count)}/{total}] {preset} {backend} {path} B={B}: "
                f"building, warming up, measuring >= {min_seconds:g} s ..."
            )

    if on_device:
        for preset in presets:
            for B in num_envs_list:
                measuring(preset, "rollout", B)
                try:
                    rows.append(bench_device(preset, B, steps, min_seconds, backend, **overrides))
                except Exception as e:  # out of device memory at a large B
                    log(f"# {preset} {backend} B={B}: {type(e).__name__}: {str(e)[:300]}")
                    continue
                log(format_row(rows[-1]))
        if peers is not None:
            rows += peers.gpu_rows(num_envs_list, 50, min_seconds, log)
        return rows
    agent_counts: set[int] = set()  # of the presets as run (--set n_agents=... included)
    for preset in presets:
        measuring(preset, "pettingzoo", 1)
        companions = None
        if peers is not None:
            n_agents = make_batch(preset, 1, **overrides).n_agents
            agent_counts.add(n_agents)
            companions = peers.companions(n_agents, log)
        rows.append(bench_pettingzoo(preset, steps, min_seconds, companions, **overrides))
        log(format_row(rows[-1]))
        if rows[-1].peer_ratios:
            same = ", ".join(f"{v:.2f}x {k}" for k, v in rows[-1].peer_ratios.items())
            log(f"# {preset} pettingzoo, in the same turns: {same}")
        for B in num_envs_list:
            measuring(preset, "batched", B)
            rows.append(bench_batched(preset, B, steps, threads, min_seconds, **overrides))
            log(format_row(rows[-1]))
    if peers is not None:
        for n in sorted(agent_counts):
            for row in peers.rows(n, num_envs_list, steps, min_seconds, log):
                rows.append(row)
                log(format_row(row))
    return rows


HEADER = (
    f"{'preset':<28} {'backend':<10} {'path':<10} {'B':>6} {'env-steps/s':>12} "
    f"{'agent-steps/s':>14} {'raw agent-st/s':>14} {'ratio':>6} {'compile s':>9} {'peak MiB':>9}"
)


def format_row(r: Row) -> str:
    raw = f"{r.raw_agent_steps_per_s:14.0f}" if r.raw_agent_steps_per_s else f"{'-':>14}"
    ratio = f"{r.ratio:6.2f}" if r.ratio else f"{'-':>6}"
    env_rate = f"{r.agent_steps_per_s / r.n_agents:12.0f}" if r.n_agents else f"{'-':>12}"
    comp = f"{r.compile_s:9.1f}" if r.compile_s is not None else f"{'-':>9}"
    mem = f"{r.peak_gpu_mem_mb:9.0f}" if r.peak_gpu_mem_mb is not None else f"{'-':>9}"
    return (
        f"{r.preset:<28} {r.backend:<10} {r.path:<10} {r.num_envs:>6} {env_rate} "
        f"{r.agent_steps_per_s:14.0f} {raw} {ratio} {comp} {mem}"
    )
