"""Adapters that let other MARL libraries run mjmarl presets unmodified.

Each module targets one client library (``benchmarl``: a BenchMARL task class;
``jaxmarl``: JaxMARL's ``MultiAgentEnv`` interface) and imports that library at
its top, so this package imports nothing by itself: import the module of the
library you use, e.g. ``from mjmarl.integrations import benchmarl``.
"""
