"""gcs: not built yet (see issues)."""
