"""OptGradFP and its baselines' settings on the forest game (dissertation §5.6.5, Table 5.1); the
algorithms themselves are game-generic (`engine/solvers/optgradfp.py`)."""

from __future__ import annotations

from dataclasses import replace

from engine.solvers.optgradfp import PolicyGradientConfig

_FOREST = PolicyGradientConfig(best_response_steps=10)
FOREST_SETTINGS: dict[str, PolicyGradientConfig] = {
    "optgradfp": replace(_FOREST, samples=25, batch=250, learning_rate=5e-4),
    "optgrad": replace(_FOREST, samples=50, batch=50, memory=50, learning_rate=5e-4),
    "stackgradfp": replace(
        _FOREST, samples=25, batch=250, learning_rate=1e-5, attacker_update="best_response"
    ),
    "stackgrad": replace(
        _FOREST, samples=50, batch=50, memory=50, learning_rate=5e-6, attacker_update="best_response"
    ),
    "ca": replace(
        _FOREST,
        samples=50,
        batch=50,
        memory=50,
        learning_rate=5e-6,
        defender_update="best_response",
        attacker_update="best_response",
    ),
}
"""Table 5.1 (one forest state, ep_max 400, β = 9/ep_max; E = 10,000 is every episode's 400·25).
Ours: OptGrad's row (the thesis gives only
E = n_s = n_b; the rest is OptGradFP's with CA's sampling) and 10 soft steps per emulated best
response (the thesis does not say; each costs a CNN step)."""
