"""Scene assembly with ``mujoco.MjSpec``: arena, walls, robots, mocap props.

Parts come from ``assets/*.xml`` and are attached with a name prefix
(``robot0/``, ``wall1/``, ``item3/`` ...), as dm_control's soccer attaches
players.  Names are resolved to ids once, by the task, from the compiled model.
"""

from __future__ import annotations

import math

import mujoco

from mjmarl.util.paths import assets_dir

WALL_THICKNESS = 0.1
WALL_HALF_HEIGHT = 0.15
#: where removed props (collected items, dead drones) are parked: far below
#: the floor, out of reach of every collision geom
PARK_Z = -10.0
#: constraint solvers by config name (``CommonConfig.solver``)
SOLVERS = {"newton": mujoco.mjtSolver.mjSOL_NEWTON, "cg": mujoco.mjtSolver.mjSOL_CG}


#: names of the arena's four wall geoms (what a lidar sees of the arena)
WALL_GEOMS = tuple(f"wall{i}/box" for i in range(4))


def load_part(name: str) -> mujoco.MjSpec:
    """An MjSpec of ``assets/<name>.xml``."""
    return mujoco.MjSpec.from_file(str(assets_dir() / f"{name}.xml"))


def arena_spec(
    size: tuple[float, float],
    *,
    timestep: float,
    iterations: int,
    ls_iterations: int,
    solver: str = "newton",
    wall_height: float = 2 * WALL_HALF_HEIGHT,
) -> mujoco.MjSpec:
    """Arena of ``size`` = (width, depth) metres centred on the origin, with walls.

    The overview camera is placed so that the whole arena fits its field of view.
    """
    spec = load_part("arena")
    spec.copy_during_attach = True
    spec.option.timestep = timestep
    spec.option.iterations = iterations
    spec.option.ls_iterations = ls_iterations
    spec.option.solver = SOLVERS[solver]
    w, d = size
    hw, hd = w / 2, d / 2
    spec.geom("floor").size = [hw + 1.0, hd + 1.0, 0.1]
    t = WALL_THICKNESS / 2
    walls = [
        ((0.0, hd + t), (hw + 2 * t, t)),
        ((0.0, -hd - t), (hw + 2 * t, t)),
        ((hw + t, 0.0), (t, hd)),
        ((-hw - t, 0.0), (t, hd)),
    ]
    part = load_part("wall")
    for i, ((x, y), (sx, sy)) in enumerate(walls):
        frame = spec.worldbody.add_frame(pos=[x, y, 0.0])
        spec.attach(part, prefix=f"wall{i}/", frame=frame)
        geom = spec.geom(f"wall{i}/box")
        geom.size = [sx, sy, wall_height / 2]
        geom.pos = [0.0, 0.0, wall_height / 2]
    cam = spec.camera("overview")
    fovy = math.radians(cam.fovy)
    height = 1.1 * max(hw, hd) / math.tan(fovy / 2) + wall_height
    cam.pos = [0.0, 0.0, height]
    spec.visual.global_.offwidth = 640
    spec.visual.global_.offheight = 640
    return spec


def attach(spec: mujoco.MjSpec, part: mujoco.MjSpec, prefix: str, pos=(0.0, 0.0, 0.0)):
    """Attach ``part`` to the world body at ``pos`` with a name prefix."""
    frame = spec.worldbody.add_frame(pos=list(pos))
    spec.attach(part, prefix=prefix, frame=frame)
