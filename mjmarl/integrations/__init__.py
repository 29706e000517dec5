"""Adapters of mjmarl's envs to other projects' training interfaces.

Each module imports its client package when it is imported itself (never from
here), so ``import mjmarl`` needs none of them:

- :mod:`mjmarl.integrations.jaxmarl`: JaxMARL's ``MultiAgentEnv`` over the MJX
  backend (``pip install 'mjmarl[jaxmarl]'``).
"""
