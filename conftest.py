"""The doctests of the physics systems need MuJoCo (the ``physics`` extra): skip them without it."""

import importlib.util

collect_ignore = [] if importlib.util.find_spec("mujoco") else ["sknhgp/_physics.py"]
