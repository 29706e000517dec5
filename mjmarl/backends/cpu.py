"""CPU backend: MuJoCo's C engine steps every env of the batch.

The physics state of env b is its ``mjSTATE_INTEGRATION`` row (float64):
time, qpos, qvel, act, warm-start, ctrl, mocap poses, ...  An
:class:`mujoco.batch.Batch` steps all rows on a thread pool per call (no
Python loop over envs or substeps), bit-identical to stepping one ``MjData``
per env.  The rows travel in the engine's state as a NumPy array, so
``step(state, ...)`` is a function of its inputs: the same rows and controls
give the same result whatever was stepped before.
"""

from __future__ import annotations

import os

import mujoco
import numpy as np
from mujoco import batch as mjbatch

_SPEC = mujoco.mjtState.mjSTATE_INTEGRATION
_W = mujoco.mjtWarning
#: warnings MuJoCo raises when it resets a simulation that blew up
_BAD_WARNINGS = [
    int(w) for w in (_W.mjWARN_BADQPOS, _W.mjWARN_BADQVEL, _W.mjWARN_BADQACC, _W.mjWARN_BADCTRL)
]
# consecutive in mjtWarning, so the batch's counters of them are one strided view
_BAD_SLICE = slice(_BAD_WARNINGS[0], _BAD_WARNINGS[-1] + 1)
assert _BAD_WARNINGS == list(range(_BAD_SLICE.start, _BAD_SLICE.stop))


class CpuPhysics:
    """Steps ``num_envs`` copies of ``model`` with ``substeps`` mj_steps per call."""

    def __init__(self, model: mujoco.MjModel, num_envs: int, substeps: int, threads: int | None):
        self.model = model
        self.num_envs = num_envs
        self.substeps = substeps
        self.threads = int(threads or os.cpu_count() or 1)
        self.batch = mjbatch.Batch(model, num_envs, nthread=min(self.threads, num_envs))
        self.rows = self.batch.state  # live (B, nstate) float64
        comp = self.batch._b.state_component

        def sl(bit):
            off, size = comp(int(bit))
            return slice(off, off + size)

        S = mujoco.mjtState
        self.sl_time = sl(S.mjSTATE_TIME)
        self.sl_qpos = sl(S.mjSTATE_QPOS)
        self.sl_qvel = sl(S.mjSTATE_QVEL)
        self.sl_ctrl = sl(S.mjSTATE_CTRL)
        self.sl_mocap = sl(S.mjSTATE_MOCAP_POS)
        data = mujoco.MjData(model)
        mujoco.mj_resetData(model, data)
        self.default_row = np.empty(self.rows.shape[1], np.float64)
        mujoco.mj_getState(model, data, self.default_row, _SPEC)
        # live view of the bad-state warning counters (B, 4), and their bytes and
        # per-env sums after the last step (only this object steps the batch, so
        # they are also the counters before the next one)
        self._bad_count = self.batch.warning[:, _BAD_SLICE, 1]
        self._bad_bytes = self._bad_count.tobytes()
        self._bad_before = self._bad_count.sum(1)
        assert self.sl_qvel.start == self.sl_qpos.stop  # qpos then qvel: one slice
        self.sl_qv = slice(self.sl_qpos.start, self.sl_qvel.stop)

    def initial(self, qpos: np.ndarray, mocap_pos: np.ndarray) -> np.ndarray:
        """Rows (B, nstate) of envs at rest with the given qpos and mocap positions."""
        rows = np.empty_like(self.rows)
        rows[...] = self.default_row  # (broadcast_to().copy() is several times slower)
        rows[:, self.sl_qpos] = qpos
        rows[:, self.sl_mocap] = mocap_pos.reshape(len(rows), -1)
        return rows

    def step(self, rows: np.ndarray, ctrl: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
        """Rows after ``substeps`` physics steps with controls ``ctrl`` (B, nu), and
        a (B,) bool of the envs whose physics diverged in them, or None when none did.

        MuJoCo C resets an ``MjData`` by itself when a value turns NaN or exceeds
        1e10 (and zeroes all controls on one bad control), raising a warning
        counter: a rise of the bad-qpos/qvel/qacc/ctrl counters flags the env, so
        such a silent reset is never passed off as a normal step.  The counters are
        compared as bytes first (one memcmp; their per-env sums cost ~1.6 us at
        B = 1 and ~43 us at B = 1024) and summed only when some changed.
        """
        self.rows[...] = rows
        self.rows[:, self.sl_ctrl] = ctrl
        self.batch.step(nstep=self.substeps)
        now = self._bad_count.tobytes()
        warned = None
        if now != self._bad_bytes:
            after = self._bad_count.sum(1)
            warned = after > self._bad_before
            self._bad_before, self._bad_bytes = after, now
        return self.rows.copy(), warned

    def merge(self, rows, done, any_done: bool, qpos_reset, mocap_pos) -> np.ndarray:
        """Next rows: envs that are ``done`` (``any_done``: ``done.any()``, which the
        caller has already computed) restart at ``qpos_reset``; mocap updated."""
        if any_done:
            rows = rows.copy() if not rows.flags.writeable else rows
            rows[done] = self.default_row
            rows[done, self.sl_qpos] = qpos_reset[done]
        rows[:, self.sl_mocap] = mocap_pos.reshape(len(rows), -1)
        return rows

    def with_mocap(self, rows, mocap_pos) -> np.ndarray:
        """A copy of ``rows`` with the mocap poses set (the pre-reset final state)."""
        rows = rows.copy()
        rows[:, self.sl_mocap] = mocap_pos.reshape(len(rows), -1)
        return rows

    def replace(self, rows, env: int | slice, *, qpos=None, qvel=None) -> np.ndarray:
        """A copy of ``rows`` with qpos/qvel of ``env`` replaced (for tests, tools)."""
        rows = rows.copy()
        if qpos is not None:
            rows[env, self.sl_qpos] = qpos
        if qvel is not None:
            rows[env, self.sl_qvel] = qvel
        return rows

    def to_mjdata(self, rows: np.ndarray, env: int, data: mujoco.MjData) -> mujoco.MjData:
        """Write env ``env``'s state into ``data`` and run mj_forward (for rendering)."""
        mujoco.mj_setState(self.model, data, np.ascontiguousarray(rows[env]), _SPEC)
        mujoco.mj_forward(self.model, data)
        return data
