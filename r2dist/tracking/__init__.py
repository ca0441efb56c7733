"""r2dist."""
