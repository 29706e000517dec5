"""The PPO family in JAX (MAPPO / IPPO), split as Brax's ``agents/ppo``.

:mod:`.args` (options), :mod:`.networks`, :mod:`.losses`, :mod:`.gae`,
:mod:`.normalize`, :mod:`.state` (setup, train state, acting), :mod:`.learn`
(one update), :mod:`.rollout` (CPU loop, MJX scan, :class:`~.rollout.Runner`),
:mod:`.train` (the loop, with a progress callback) and :mod:`.checkpoint`.
The public names are gathered in :mod:`mjmarl.algos.mappo`; this package imports
nothing, so its modules import each other without a circle.
"""
