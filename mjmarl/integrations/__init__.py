"""Adapters for the MARL libraries researchers already use (docs/integrations.md).

Each module imports its client package when it is imported itself (never from
``import mjmarl``): :mod:`~mjmarl.integrations.supersuit` (SuperSuit's vector
envs for SB3), :mod:`~mjmarl.integrations.benchmarl` (a BenchMARL task class) and
:mod:`~mjmarl.integrations.jaxmarl` (JaxMARL's functional ``MultiAgentEnv`` over
the MJX backend).  TorchRL needs no adapter: its ``PettingZooWrapper`` takes
:func:`mjmarl.parallel_env` as it is (``group_map=env.group_map`` gives one TorchRL
group per agent group of the task, which its default grouping by name prefix
also finds).
"""
