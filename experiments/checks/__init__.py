"""Checks of the guarantees and references, printed as tables (no assertion)."""
