"""The batched functional environment (DESIGN §1).

``make_batch(name, num_envs=B)`` returns a :class:`BatchEnv` with

- ``reset(key) -> (state, obs)``
- ``step(state, actions) -> (state, obs, reward, terminated, truncated, info)``

over ``B`` envs of ``N`` agents: ``actions`` is ``(B, N, A)``, ``obs`` is
``(B, N, D)``, ``reward``/``terminated`` are ``(B, N)``, ``truncated`` is
``(B,)``.  The state is an immutable :class:`EnvState` pytree; ``step`` never
modifies its inputs.

**Cameras.**  A task with agent cameras (config ``camera``, :attr:`BatchEnv.camera`)
returns ``obs`` and ``info["final_obs"]`` as dicts: ``"state"`` (B, N, D) float32
and the images (``"rgb"`` uint8 (B, N, H, W, 3), ``"depth"`` float32 (B, N, H, W, 1),
``"segmentation"`` uint8 (B, N, H, W, 1), as configured; see
:mod:`mjmarl.sensors.camera`), rendered from the physics state that the returned
state (for ``final_obs``: the final state) holds.  CPU backend only.

**Layout.**  :mod:`.core` holds what every backend shares, written once for one
env (reset, post-physics task step, divergence masking, auto-reset, rollouts);
:mod:`.batch` the front (validation, spaces, options); each backend is a module
of :mod:`mjmarl.backends`, picked by name from its registry.

**Auto-reset.**  An env whose episode ends in a step (every agent terminated,
or ``max_steps`` reached) is reset inside that step: ``obs`` and the returned
state belong to the new episode, and ``info["final_obs"]`` /
``info["final_global_state"]`` hold the observation reached by the step
*before* the reset (for envs that did not reset they equal ``obs`` /
``state.global_state``), so trainers can bootstrap truncated episodes.
``info["done"]`` (B,) flags the envs that reset and ``info["episode_return"]``
(B, N) their finished episodes' returns; ``info["final_state"]`` is the state
reached before any reset (the returned state itself when no env reset), for
rendering and recording the last step of an episode.  ``info["reward_terms"]``
holds the named reward terms (they sum to ``reward``) and ``info["events"]`` the
task's events of the step.  ``make_batch(..., autoreset=False)`` (CPU) leaves
ended envs at their final state instead.

**Physics divergence.**  An env whose physics blows up in a step (a NaN or
inf, a joint speed above ``divergence_qvel``, or on the CPU a MuJoCo warning
that it reset the simulation) has that step undone and its episode truncated
and reset: no reward, no events, ``info["diverged"]`` (B,) flags it and
``state.divergences`` (B,) counts each env's divergences over all episodes.
Observations therefore never hold NaN.

**Randomness** comes only from the JAX PRNG keys in the state: ``reset(key)``
with one key splits it into B env keys (``jax.random.split(key, B)``); a
``(B, 2)`` array of keys is used as is, so env i of a batch equals a single env
reset with key ``keys[i:i+1]``.

**Validation.**  ``step`` checks ``actions`` (shape, numeric dtype, finite
values) and raises ``ValueError`` naming the problem; values outside the action
box are clipped.  ``step_unchecked`` is the fast path: it assumes a finite
float32 array of shape (B, N, A) and performs no checks.
"""

from mjmarl.engine.batch import (
    BatchEnv,
    UnsupportedError,
    check_n_steps,
    check_seed,
    make_batch,
    seed_key,
)
from mjmarl.engine.core import EnvState, scan_rollout, task_controls

__all__ = [
    "BatchEnv",
    "EnvState",
    "UnsupportedError",
    "check_n_steps",
    "check_seed",
    "make_batch",
    "scan_rollout",
    "seed_key",
    "task_controls",
]
