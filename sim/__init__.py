"""Boat simulator: scenarios, world geometry, 3-DOF dynamics, sensors and the gymnasium env.

Importing ``sim`` registers ``uanoa/USVNav-v0`` (kwarg ``scenario=``: a shipped name or a path).
"""

from gymnasium.envs.registration import register, registry

ENV_ID = "uanoa/USVNav-v0"

if ENV_ID not in registry:
    register(id=ENV_ID, entry_point="sim.env:USVNavEnv", kwargs={"scenario": "primary"})
