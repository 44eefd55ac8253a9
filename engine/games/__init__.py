"""Games behind one interface (`engine.games.base.Game`) and a registry to build them by name."""
