"""MJX backend: agreement with the CPU backend, events, rollout, compile count.

MJX on CPU is slow to compile (~15-30 s per scene), so these tests are few:
one scripted episode per task, steering with a P-controller computed from the
CPU state and applying the same actions to both backends.  Physics agree to
float32 precision (MJX runs float32, MuJoCo C float64; MJX's convex collision
uses other algorithms than C), positions within ``POS_TOL`` metres; discrete
events agree exactly on these trajectories.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

import mjmarl

pytestmark = pytest.mark.slow

#: documented tolerance of CPU-vs-MJX positions over the first 60+ steps (metres)
POS_TOL = 2e-3
SEED = 3


def _wrap(a):
    return (a + np.pi) % (2 * np.pi) - np.pi


def ground_controller(env, state, targets, press):
    """Unicycle commands steering each robot of each env to ``targets`` (B, N, 2)."""
    qpos = env.qpos(state)
    xy = np.stack([qpos[:, env.task.robots.qpos[:, 0]], qpos[:, env.task.robots.qpos[:, 1]]], -1)
    yaw = qpos[:, env.task.robots.qpos[:, 2]]
    d = targets - xy
    heading = np.arctan2(d[..., 1], d[..., 0])
    err = _wrap(heading - yaw)
    dist = np.linalg.norm(d, axis=-1)
    w = np.clip(4.0 * err, -3.0, 3.0)
    v = np.clip(2.0 * dist, 0.0, 1.0) * np.clip(np.cos(err), 0.0, 1.0)
    return np.stack([v, w, press], -1).astype(np.float32)


def run_both(
    preset, n_steps, controller, teleport=None, compare_obs=True, backend="mjx", **overrides
):
    """Step a CPU and an MJX (or ``backend``) env (B = 2) with the same actions; compare
    every step.

    ``compare_obs=False`` compares the global state instead of observations: in
    delivery, equidistant shelves fill the nearest-shelf slots in an order that
    float32 vs float64 rounding may swap."""
    cpu = mjmarl.make_batch(preset, 2, **overrides)
    mjx = mjmarl.make_batch(preset, 2, backend=backend, **overrides)
    sc, oc = cpu.reset(jax.random.PRNGKey(SEED))
    sm, om = mjx.reset(jax.random.PRNGKey(SEED))
    np.testing.assert_allclose(np.asarray(om), oc, atol=1e-6)
    events = {k: 0 for k in ()}
    worst = 0.0
    for t in range(n_steps):
        if teleport is not None:
            sc, sm = teleport(t, cpu, sc, mjx, sm)
        a = controller(cpu, sc, t)
        sc, oc, rc, tc, trc, ic = cpu.step(sc, a)
        sm, om, rm, tm, trm, im = mjx.step(sm, jnp.asarray(a))
        worst = max(worst, float(np.abs(mjx.qpos(sm) - cpu.qpos(sc)).max()))
        assert worst < POS_TOL, f"step {t}: positions differ by {worst:.2e} m"
        for k, v in ic["events"].items():
            np.testing.assert_array_equal(np.asarray(im["events"][k]), np.asarray(v), err_msg=k)
            events[k] = events.get(k, 0) + int(np.sum(v))
        np.testing.assert_allclose(np.asarray(rm), rc, atol=1e-5)
        np.testing.assert_array_equal(np.asarray(tm), tc)
        np.testing.assert_array_equal(np.asarray(im["done"]), ic["done"])
        if compare_obs:
            np.testing.assert_allclose(np.asarray(om), oc, atol=5e-3)
        gs_m, gs_c = np.asarray(sm.global_state), np.asarray(sc.global_state)
        np.testing.assert_allclose(gs_m, gs_c, atol=5e-3)
    return events, worst


def picking_controller(env, state, t):
    """Every robot heads for the first present item and keeps pressing pick."""
    ts = state.task
    present = np.asarray(ts.present)
    items = np.asarray(ts.item_xy)
    first = np.argmax(present, axis=1)
    goal = items[np.arange(len(items)), first]
    targets = np.broadcast_to(goal[:, None, :], (env.num_envs, env.n_agents, 2))
    return ground_controller(env, state, targets, np.ones((env.num_envs, env.n_agents)))


def coverage_controller(env, state, t):
    """Drone i flies to target i; the last drone flies into the first hazard."""
    ts = state.task
    xy = np.stack([env.qpos(state)[:, env.task.drones.qpos[:, k]] for k in (0, 1)], -1)
    goals = np.asarray(ts.target_xy)[:, : env.n_agents].copy()
    goals[:, -1] = np.asarray(ts.hazard_xy)[:, 0]
    return np.clip(2.0 * (goals - xy), -1.0, 1.0).astype(np.float32)


def test_picking_agrees_and_collects():
    events, worst = run_both("picking-2ag-easy", 80, picking_controller)
    assert events["collected"] >= 2, events  # items were picked on both backends alike


COVERAGE_AGREEMENT = dict(n_hazards=1, agents_per_target=1, max_speed=1.0)


def test_coverage_agrees_covers_and_kills():
    events, worst = run_both("coverage-4ag", 70, coverage_controller, **COVERAGE_AGREEMENT)
    assert events["covered"] >= 2 and events["died"] == 2, events


def run_delivery(backend="mjx", n_steps=90):
    """Robot 0 drives under a requested shelf and loads it; at step 60 it is
    teleported (the same qpos on both backends) to the station, where it
    delivers; at step 80 back over the shelf's free slot, where it unloads.
    Returns :func:`run_both`'s event counts over ``n_steps`` steps."""
    B_, shelf = 2, {}

    def place(cpu, sc, mjx, sm, where):
        for b in range(B_):
            q = cpu.qpos(sc)[b].copy()
            q[cpu.task.robots.qpos[0, :2]] = where[b]
            sc = cpu.replace_phys(sc, b, qpos=q, qvel=np.zeros(cpu.task.model.nv))
            sm = mjx.replace_phys(sm, b, qpos=q, qvel=np.zeros(cpu.task.model.nv))
        return sc, sm

    def teleport(t, cpu, sc, mjx, sm):
        if t == 60:
            return place(cpu, sc, mjx, sm, [cpu.task.layout.stations[0]] * B_)
        if t == 80:
            return place(cpu, sc, mjx, sm, cpu.task.layout.slots[shelf["j"]])
        return sc, sm

    def controller(env, state, t):
        ts = state.task
        if "j" not in shelf:
            shelf["j"] = np.argmax(np.asarray(ts.requested), axis=1)  # a requested shelf per env
        qpos = env.qpos(state)
        here = np.stack([qpos[:, env.task.robots.qpos[:, k]] for k in (0, 1)], -1)
        targets = here.copy()  # robot 1 (and robot 0 after step 60) stays put
        press = np.zeros((B_, env.n_agents))
        home = env.task.layout.slots[shelf["j"]]
        carrying = np.asarray(ts.carried)[:, 0] >= 0
        if t < 60:
            targets[:, 0] = home
            press[:, 0] = (np.linalg.norm(here[:, 0] - home, axis=-1) < 0.08) & ~carrying
        elif t > 80:
            press[:, 0] = 1.0
        return ground_controller(env, state, targets, press)

    events, worst = run_both(
        "delivery-tiny-2ag",
        n_steps,
        controller,
        teleport=teleport,
        compare_obs=False,
        backend=backend,
    )
    return events


def test_delivery_agrees_loads_delivers_unloads():
    events = run_delivery()
    # pressing on after step 80 unloads and reloads the shelf every other step
    assert events["loaded"] >= 2 and events["delivered"] == 2, events
    assert events["unloaded"] >= 2 and events["returned"] == 2, events


def test_rollout_matches_steps_and_compiles_once():
    import chex

    env = mjmarl.make_batch("picking-2ag-easy", 3, backend="mjx", max_steps=7)
    state, obs = env.reset(jax.random.PRNGKey(0))

    def policy(o, k):
        return jax.random.uniform(k, env.action_shape, jnp.float32, -1.0, 1.0)

    # chex counts the policy's traces over every rollout below: the scan compiles once
    counted = chex.assert_max_traces(policy, n=1)
    s1, o1, traj = env.rollout(state, obs, counted, 10, jax.random.PRNGKey(1))
    assert traj["reward"].shape == (10, 3, 2) and traj["obs"].shape[:2] == (10, 3)
    assert bool(traj["done"][6].all()) and not bool(traj["done"][:6].any())  # max_steps = 7
    # the same actions through step() give the same trajectory
    s, o = state, obs
    for t in range(10):
        s, o, r, *_ = env.step(s, traj["actions"][t])
        np.testing.assert_allclose(np.asarray(r), np.asarray(traj["reward"][t]), atol=1e-6)
    np.testing.assert_allclose(np.asarray(o), np.asarray(o1), atol=1e-5)
    assert env.compile_counts()["step"] == 1  # one compile for reset-born and stepped states
    # no retrace after the first rollout: one from the stepped (auto-reset) state and
    # one with other keys reuse the compiled scan
    env.rollout(s1, o1, counted, 10, jax.random.PRNGKey(2))
    env.rollout(state, obs, counted, 10, jax.random.PRNGKey(3))
    chex.clear_trace_counter()


def test_mjx_model_carries_the_solver_option():
    from mujoco import mjx

    for solver, code in [
        ("newton", mujoco.mjtSolver.mjSOL_NEWTON),
        ("cg", mujoco.mjtSolver.mjSOL_CG),
    ]:
        env = mjmarl.make_batch("picking-2ag-easy", 2, solver=solver)
        assert env.task.model.opt.solver == code
        assert int(mjx.put_model(env.task.model).opt.solver) == int(code)


def test_mjx_rejects_wheeled_and_bad_impl():
    with pytest.raises(ValueError, match="wheeled"):
        mjmarl.make_batch("picking-2ag-easy", 2, backend="mjx", robot="wheeled")
    with pytest.raises(ValueError, match="impl"):
        mjmarl.make_batch("picking-2ag-easy", 2, backend="mjx", impl="cuda")


def test_backend_only_methods_name_the_backend_they_need():
    for option, value in (("reuse_outputs", True), ("autoreset", False)):
        with pytest.raises(
            ValueError, match=f"{option}={value} needs backend='cpu'.*runs on 'mjx'"
        ):
            mjmarl.make_batch("picking-2ag-easy", 2, backend="mjx", **{option: value})
    cpu_env = mjmarl.make_batch("picking-2ag-easy", 2)
    calls = {
        "sim": lambda: cpu_env.sim,
        "pure_step": lambda: cpu_env.pure_step(None, None, None),
        "pure_reset": lambda: cpu_env.pure_reset(None, None),
    }
    for what, call in calls.items():
        with pytest.raises(ValueError, match=f"{what} needs backend='mjx'.*runs on 'cpu'"):
            call()
    with pytest.raises(NotImplementedError):  # also one, for who catches that
        _ = cpu_env.sim


def test_mjx_validated_step_names_bad_actions():
    env = mjmarl.make_batch("picking-2ag-easy", 2, backend="mjx")
    state, _ = env.reset(jax.random.PRNGKey(0))
    with pytest.raises(ValueError, match="shape"):
        env.step(state, jnp.zeros((2, 3, 3)))
    bad = jnp.zeros(env.action_shape).at[1, 0, 2].set(jnp.nan)
    with pytest.raises(ValueError, match="env 1, agent 0"):
        env.step(state, bad)


def test_render_mjx_state_matches_cpu_frame():
    """render(state, env_index) copies one MJX env into an MjData: same picture as CPU."""
    from mjmarl.viz.render import FrameRenderer

    # the scene of test_coverage_agrees_covers_and_kills: its compiled MJX step
    # comes from the test run's compilation cache (tests/conftest.py)
    cpu = mjmarl.make_batch("coverage-4ag", 2, **COVERAGE_AGREEMENT)
    mjx = mjmarl.make_batch("coverage-4ag", 2, backend="mjx", **COVERAGE_AGREEMENT)
    sc, _ = cpu.reset(jax.random.PRNGKey(4))
    sm, _ = mjx.reset(jax.random.PRNGKey(4))
    a = np.full(cpu.action_shape, 0.5, np.float32)
    for _ in range(5):
        sc, *_ = cpu.step(sc, a)
        sm, *_ = mjx.step(sm, jnp.asarray(a))
    with FrameRenderer(cpu, 64, 64) as rc, FrameRenderer(mjx, 64, 64) as rm:
        fc, fm = rc.render(sc, 1), rm.render(sm, 1)
    assert fm.shape == (64, 64, 3) and fm.std() > 0
    assert np.abs(fc.astype(int) - fm.astype(int)).mean() < 1.0
