"""The forest security game (SPEC §2; dissertation §3.3.4, chapters 5–6): the game and its presets,
capture sets, exact exploitability and best-response oracles, ring baselines, DLP, the double
oracle, DeepFP's forest wiring, reweighting, the CNN and amortised policies, and its job handlers."""
