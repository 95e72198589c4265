"""agent: not built yet (see issues)."""
