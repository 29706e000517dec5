"""``mjmarl bench`` with peer simulators: LBF, RWARE, MPE2 and VMAS in the same run.

Peers are measured with the same agent count as each preset: LBF
``Foraging-15x15-{N}p-4f-v3``, RWARE ``rware-small-{N}ag-v2`` (gymnasium, one
env), MPE2 ``simple_spread`` (PettingZoo parallel, one env) and VMAS
``simple_spread`` (CPU, the same B values); with ``--backend mjx`` VMAS
``simple_spread``, ``transport`` and ``discovery`` (4 agents) on the GPU.  Each
preset's ``pettingzoo`` row carries ``peer_ratios``: ours / peer for LBF and
RWARE of its agent count and LBF 4p (the project's reference), those peers
stepped *in the same turns* as ours and the raw physics, so each ratio compares
one phase of the machine; the peer rows themselves are measured at the end::

    python benchmarks/peers.py picking-4ag delivery-tiny-2ag --num-envs 1024 --json

takes every option of ``mjmarl bench`` and prints its table or JSON.  Needs the
``bench`` extra (``pip install -e ".[bench]"``; ``torch==2.13.0`` on a CPU machine).
"""

from __future__ import annotations

import sys

from mjmarl.tools.bench import Row, format_row, timed, timed_turns

#: the LBF layout whose agent-steps/s the project's PettingZoo targets are set against
REFERENCE_PEER = "Foraging-15x15-4p-4f-v3"


def companion_peers(n_agents: int, cache: dict, log=print) -> dict:
    """{gymnasium id: step} of the gym peers measured in turns with a preset of
    ``n_agents`` agents: LBF and RWARE of that agent count and
    :data:`REFERENCE_PEER`, those that are installed and exist; ``cache`` keeps
    one env per id across presets (None for one that could not be made)."""
    ids = [f"Foraging-15x15-{n_agents}p-4f-v3", f"rware-small-{n_agents}ag-v2", REFERENCE_PEER]
    out = {}
    for env_id in dict.fromkeys(ids):
        if env_id not in cache:
            module = "lbforaging" if env_id.startswith("Foraging") else "rware"
            try:
                __import__(module)
                cache[env_id] = gym_peer_stepper(env_id)
            except Exception as e:  # not installed, or no layout of that size
                log(f"# {env_id} not measured in turns: {type(e).__name__}: {str(e)[:120]}")
                cache[env_id] = None
        if cache[env_id] is not None:
            out[env_id] = cache[env_id]
    return out


def gym_peer_stepper(env_id: str):
    """``step()`` of the peers' loop on a gymnasium peer (LBF,
    RWARE; its package imported): one step with ``action_space.sample()`` (a reset
    when all agents are done or truncated); returns the agent-steps it took."""
    import gymnasium as gym

    env = gym.make(env_id)
    env.reset(seed=0)
    env.action_space.seed(0)

    def step() -> int:
        a = env.action_space.sample()
        _, _, term, trunc, _ = env.step(a)
        done = all(term) if isinstance(term, (list, tuple)) else bool(term)
        if done or (all(trunc) if isinstance(trunc, (list, tuple)) else bool(trunc)):
            env.reset()
        return len(a)

    return step


def _gym_peer(env_id: str, steps: int, min_seconds: float) -> float:
    return timed_turns({env_id: gym_peer_stepper(env_id)}, steps, min_seconds)[env_id]


def _mpe_spread():
    """``(name, module)`` of mpe2's simple_spread: ``simple_spread_v4`` since mpe2
    1.2, ``simple_spread_v3`` before (ImportError without mpe2)."""
    import importlib

    import mpe2

    for version in ("v4", "v3"):
        name = f"simple_spread_{version}"
        try:
            return name, importlib.import_module(f"mpe2.{name}")
        except ImportError:
            continue
    raise ImportError(f"mpe2 {getattr(mpe2, '__version__', '?')} has no simple_spread_v4/v3")


def mpe_peer_stepper(spread, n_agents: int):
    """``step()`` of mpe2's simple_spread module ``spread`` (see _mpe_spread), N
    agents, discrete actions, ``action_space.sample()`` (a reset at episode end);
    returns the agent-steps it took."""
    env = spread.parallel_env(N=n_agents, max_cycles=100, continuous_actions=False)
    env.reset(seed=0)
    for a in env.possible_agents:
        env.action_space(a).seed(0)

    def step() -> int:
        acts = {a: env.action_space(a).sample() for a in env.agents}
        env.step(acts)
        if not env.agents:
            env.reset()
        return len(acts)

    return step


def _mpe_peer(spread, n_agents: int, steps: int, min_seconds: float) -> float:
    """Agent-steps/s of :func:`mpe_peer_stepper`."""
    return timed_turns({"mpe": mpe_peer_stepper(spread, n_agents)}, steps, min_seconds)["mpe"]


def _vmas_peer(
    n_agents: int,
    num_envs: int,
    steps: int,
    min_seconds: float,
    scenario: str = "simple_spread",
    device: str = "cpu",
) -> float:
    import torch
    import vmas

    env = vmas.make_env(
        scenario,
        num_envs=num_envs,
        device=device,
        n_agents=n_agents,
        continuous_actions=True,
        seed=0,
    )
    env.reset()
    gen = torch.Generator(device=device).manual_seed(0)
    shapes = [space.shape[-1] for space in env.action_space]

    def step():
        acts = [torch.rand((num_envs, k), generator=gen, device=device) * 2 - 1 for k in shapes]
        env.step(acts)
        if device != "cpu":
            torch.cuda.synchronize()

    step()
    return timed(step, steps, min_seconds) * num_envs * n_agents


#: VMAS scenarios measured on the GPU next to ``--backend mjx`` (4 agents each)
VMAS_GPU_SCENARIOS = ("simple_spread", "transport", "discovery")


def bench_vmas_gpu(num_envs_list, steps, min_seconds=1.0, log=print) -> list[Row]:
    """VMAS on CUDA (when torch sees a GPU, else CPU), 4 agents, random actions."""
    import torch

    device = "cuda" if torch.cuda.is_available() else "cpu"
    name = torch.cuda.get_device_name(0) if device == "cuda" else "cpu"
    rows = []
    for scenario in VMAS_GPU_SCENARIOS:
        for B in num_envs_list:
            try:
                rate = _vmas_peer(4, B, steps, min_seconds, scenario, device)
            except Exception as e:  # e.g. out of memory at the largest B
                log(f"# vmas {scenario} B={B}: {type(e).__name__}: {e}")
                if device == "cuda":
                    torch.cuda.empty_cache()
                continue
            rows.append(Row(f"{scenario}-4ag", "vmas", "batched", B, rate, device=name, n_agents=4))
            log(format_row(rows[-1]))
    return rows


def bench_peers(n_agents: int, num_envs_list, steps: int, min_seconds=1.0, log=print) -> list[Row]:
    """Peer simulators that are importable, same agent count, random actions."""
    rows: list[Row] = []
    peers = [
        ("lbforaging", f"Foraging-15x15-{n_agents}p-4f-v3", "lbforaging"),
        ("rware", f"rware-small-{n_agents}ag-v2", "rware"),
    ]
    for module, env_id, name in peers:
        try:
            __import__(module)
        except ImportError:
            log(f"# {name} not installed: skipped (pip install 'mjmarl[bench]')")
            continue
        try:
            rate = _gym_peer(env_id, steps, min_seconds)
        except Exception as e:  # an id missing for this agent count
            log(f"# {name} {env_id}: {e}")
            continue
        rows.append(Row(env_id, name, "gym", 1, rate, n_agents=n_agents))
    try:
        name, spread = _mpe_spread()
    except ImportError as e:
        log(f"# mpe2 skipped: {e}")
    else:
        rows.append(
            Row(
                f"{name}-{n_agents}ag",
                "mpe2",
                "pettingzoo",
                1,
                _mpe_peer(spread, n_agents, steps, min_seconds),
                n_agents=n_agents,
            )
        )
    try:
        import vmas  # noqa: F401

        for B in num_envs_list:
            rows.append(
                Row(
                    f"simple_spread-{n_agents}ag",
                    "vmas",
                    "batched",
                    B,
                    _vmas_peer(n_agents, B, steps, min_seconds),
                    n_agents=n_agents,
                )
            )
    except ImportError:
        log("# vmas not installed: skipped")
    return rows


class Peers:
    """The peer hooks of :func:`mjmarl.tools.bench.run` (one env per gym id, cached)."""

    def __init__(self):
        self.cache: dict = {}

    def companions(self, n_agents: int, log=print) -> dict:
        return companion_peers(n_agents, self.cache, log)

    def rows(self, n_agents, num_envs_list, steps, min_seconds, log=print) -> list[Row]:
        if n_agents > 16:
            log(f"# peers skipped for {n_agents} agents (no LBF/RWARE layout of that size)")
            return []
        return bench_peers(n_agents, num_envs_list, steps, min_seconds, log)

    def gpu_rows(self, num_envs_list, steps, min_seconds, log=print) -> list[Row]:
        try:
            return bench_vmas_gpu(num_envs_list, steps, min_seconds, log)
        except ImportError:
            log("# vmas not installed: skipped")
            return []


def main(argv=None) -> int:
    """``mjmarl bench ARGS`` with :class:`Peers`."""
    from mjmarl.tools import cli

    args = cli.build_parser().parse_args(["bench", *(sys.argv[1:] if argv is None else argv)])
    return cli.run_bench(args, peers=Peers())


if __name__ == "__main__":
    sys.exit(main())
