"""Trainers, as libraries: the PPO family in JAX (:mod:`.ppo`, MAPPO / IPPO; its
public names also in :mod:`.mappo`) and shared-parameter PPO with
Stable-Baselines3 (:mod:`.sb3_ppo`).  They take callbacks (progress, evaluation)
and write only their checkpoints; :mod:`mjmarl.tools.runs` builds the run folder and
``mjmarl train`` lists them.  Each is imported only when used, so torch and SB3
stay optional for the JAX trainers and vice versa.
"""
