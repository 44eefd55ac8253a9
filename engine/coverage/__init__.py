"""Spatial coverage games (SPEC §3, dissertation chapter 7): drones over a forest of any shape.

`field` discretises the target space (forest shape, tree density), `params` holds SPEC's constants,
`kernels` the coverage gradient theorem as autograd Functions, and `rewards` areal surveillance and
adversarial coverage on top of them; `game` puts both on the `Game` interface.
"""
