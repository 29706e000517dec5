"""Golden trajectories: the code still produces what it produced at 205c7ec.

``tests/golden/record.py`` recorded, for every preset and both backends, 200
steps of fixed random actions (see its docstring).  Flags, events and the
PettingZoo wrapper's episode restarts must match exactly; rewards, observations,
global states and checksums within ``ATOL`` (the CPU backend's physics is MuJoCo
C in float64 and matches bit for bit in practice; the tolerance absorbs XLA
rounding a float32 result of the task logic differently), MJX's within
``MJX_ATOL`` (float32 physics that XLA compiles differently per processor).
"""

from __future__ import annotations

import numpy as np
import pytest

from ..conftest import preset_params
from ..golden.record import (
    batch_trajectory,
    golden_presets,
    mjx_presets,
    path,
    pettingzoo_trajectory,
)

#: presets whose MJX golden trajectory is checked by default: one per task, the
#: one with the most rules (cooperative levels, two-stage delivery, hazards and
#: deaths); ``pytest --all-presets`` checks every preset
MJX_GOLDEN_PRESETS = ("picking-4ag-coop", "delivery-small-4ag-twostage", "coverage-16ag-hazards")

#: absolute tolerance of float results (per element; checksums relative, RTOL)
ATOL = 1e-4
RTOL = 1e-5
#: MJX's: its physics runs in float32, and XLA's CPU code differs between processors
#: (the goldens were recorded on an Intel Xeon; on an AMD EPYC, 2026-12-21, one
#: global-state entry of delivery-small-4ag-twostage was 1.03e-4 off at step 162,
#: every flag and event the same)
MJX_ATOL = 1e-3


def _load(preset, backend):
    p = path(preset, backend)
    if not p.exists():
        pytest.fail(f"no golden file {p.name}: run python -m tests.golden.record")
    with np.load(p) as d:
        return {k: d[k] for k in d.files}


def _compare(got, want, atol=ATOL):
    assert sorted(got) == sorted(want), "the recorded arrays differ in name"
    for k in sorted(want):
        if want[k].dtype.kind in "biu":  # flags, events, restarts
            np.testing.assert_array_equal(got[k], want[k], err_msg=k)
        elif k.endswith("sum") or k.endswith("sums"):
            np.testing.assert_allclose(got[k], want[k], rtol=RTOL, err_msg=k)
        else:
            np.testing.assert_allclose(got[k], want[k], atol=atol, rtol=0, err_msg=k)


@pytest.mark.parametrize("preset", preset_params(golden_presets()))
def test_cpu_backend_matches_golden(preset):
    got = batch_trajectory(preset, "cpu")
    got.update(pettingzoo_trajectory(preset))
    _compare(got, _load(preset, "cpu"))


@pytest.mark.slow
@pytest.mark.parametrize("preset", mjx_presets())
def test_mjx_backend_matches_golden(preset, request):
    if preset not in MJX_GOLDEN_PRESETS and not request.config.getoption("--all-presets"):
        pytest.skip("MJX golden of the other presets: pytest --all-presets")
    _compare(batch_trajectory(preset, "mjx"), _load(preset, "mjx"), MJX_ATOL)
