"""Environments: MJCF domains, task specs, the cost task, Gymnasium and vector adapters."""
