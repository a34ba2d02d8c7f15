"""Stable-Baselines3 glue: the algorithms by name, the safety callback, the native vector env adapter and the
training wrappers. Nothing here reads a config: :mod:`training.builders` assembles these from one."""
