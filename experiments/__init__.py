"""Experiments: scenario generation, the online simulator behind ``tpmp plan``, reproduction."""
