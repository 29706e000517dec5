"""benchmarks/gpu_profile.py: kernels are attributed to the right MJX stage and file."""

import importlib.util
from pathlib import Path
from types import SimpleNamespace as NS

ROOT = Path(__file__).resolve().parents[2]
spec = importlib.util.spec_from_file_location(
    "mjmarl_gpu_profile", ROOT / "benchmarks" / "gpu_profile.py"
)
prof = importlib.util.module_from_spec(spec)
spec.loader.exec_module(prof)

# the layout of a compiled module's HLO text (jax >= 0.10): stack frames in tables,
# instructions point at them with stack_frame_id
HLO = """HloModule jit_run, is_scheduled=true
FileNames
1 "/work/main/mjmarl/tools/bench.py"
2 "/site/mujoco/mjx/_src/math.py"
3 "/site/mujoco/mjx/_src/collision_primitive.py"
4 "/site/mujoco/mjx/_src/solver.py"
FunctionNames
1 "run"
FileLocations
1 {file_name_id=1 function_name_id=1 line=4 end_line=4 column=2 end_column=24}
2 {file_name_id=2 function_name_id=1 line=3 end_line=3 column=33 end_column=49}
3 {file_name_id=3 function_name_id=1 line=9 end_line=9 column=1 end_column=9}
4 {file_name_id=4 function_name_id=1 line=7 end_line=7 column=1 end_column=9}
StackFrames
1 {file_location_id=1 parent_frame_id=1}
2 {file_location_id=3 parent_frame_id=1}
3 {file_location_id=2 parent_frame_id=2}
4 {file_location_id=4 parent_frame_id=1}
%fused_computation.7 (p: f32[4]) -> f32[4] {
  %p = f32[4]{0} parameter(0)
  ROOT %m.1 = f32[4]{0} multiply(%p, %p), metadata={op_name="jit(run)/while/body/step/forward/solve/while/body/mul" stack_frame_id=4}
}
ENTRY %main (a: f32[4]) -> f32[4] {
  %a = f32[4]{0} parameter(0)
  %loop_fusion.3 = f32[4]{0} sine(%a), metadata={op_name="jit(run)/while/body/closed_call/vmap()/step/forward/fwd_position/sin" stack_frame_id=3}
  %input_fusion.7 = f32[4]{0} fusion(%loop_fusion.3), kind=kLoop, calls=%fused_computation.7
  ROOT %add.2 = f32[4]{0} add(%input_fusion.7, %a), metadata={op_name="jit(run)/add" stack_frame_id=1}
}
"""  # noqa: E501


def test_instructions_map_to_scope_and_innermost_non_helper_mjx_file():
    src = prof._hlo_sources(HLO)
    # math.py is a helper: the caller's file (collision_primitive.py) names the kernel
    assert src["loop_fusion.3"] == "forward/fwd_position:collision_primitive.py"
    # a fusion without metadata takes its fused computation's root's
    assert src["input_fusion.7"] == "forward/solve:solver.py"
    assert src["add.2"] == "(outside mjx.step):-"


def test_scope_drops_transform_wrappers_and_the_primitive():
    assert prof._scope("jit(run)/while/body/vmap()/step/forward/solve/while/body/mul") == (
        "forward/solve"
    )
    assert prof._scope("jit(run)/step/implicit/_advance/add") == "implicit/_advance"
    assert prof._scope("jit(run)/random_bits") == "(outside mjx.step)"


def _profile(lines_by_plane):
    planes = [
        NS(
            name=p,
            lines=[
                NS(name=ln, events=[NS(name=n, duration_ns=d) for n, d in evs]) for ln, evs in ls
            ],
        )
        for p, ls in lines_by_plane
    ]
    return NS(planes=planes)


def test_device_ops_prefer_the_xla_ops_line_and_sum_repeats():
    pd = _profile(
        [
            ("/host:CPU", [("python", [("loop_fusion.3", 9e9)])]),  # host lines never count
            (
                "/device:GPU:0",
                [
                    ("XLA Ops", [("loop_fusion.3", 2e6), ("loop_fusion.3", 1e6), ("add.2", 5e5)]),
                    ("Stream #7(Compute)", [("loop_fusion_3", 3e6)]),  # same kernels again
                ],
            ),
        ]
    )
    ops, totals, used = prof._device_ops(pd)
    assert ops == {"loop_fusion.3": 3e-3, "add.2": 5e-4}
    assert used == "/device:GPU:0:XLA Ops"
    assert totals["/device:GPU:0:Stream #7(Compute)"] == 3e-3


def test_without_an_xla_ops_line_the_busiest_stream_is_used():
    pd = _profile(
        [
            (
                "/device:GPU:0",
                [
                    ("Stream #1(MemcpyH2D)", [("memcpy", 1e3)]),
                    ("Stream #7(Compute)", [("loop_fusion_3", 3e6), ("add_2", 1e6)]),
                ],
            )
        ]
    )
    ops, _, used = prof._device_ops(pd)
    assert used.endswith("Stream #7(Compute)")
    assert ops == {"loop_fusion_3": 3e-3, "add_2": 1e-3}


def test_finish_doc_writes_the_whole_doc_atomically(tmp_path, capsys):
    import json
    import time

    from mjmarl.tools import bench

    out = tmp_path / "r.json"
    out.write_text("old")
    doc = {"rows": [{"a": 1}], "skipped": ["x B=1"]}
    assert bench.finish_doc(doc, str(out), time.perf_counter()) == 0
    back = json.loads(out.read_text())
    assert back["rows"] == [{"a": 1}] and back["wall_s"] >= 0
    assert "skipped: ['x B=1']" in capsys.readouterr().out
    assert [p.name for p in tmp_path.iterdir()] == ["r.json"]  # no temporary left behind
