"""Spatial coverage games (SPEC §3, dissertation chapter 7): drones over a forest of any shape.

`field` discretises the target space (forest shape, tree density), `rewards` holds areal
surveillance and adversarial coverage with gradients from the coverage gradient theorem.
"""
