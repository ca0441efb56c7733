"""Sweeps: many r2dist runs on Ray Tune, compared on the same held-out scenes (docs/ablations.md)."""
