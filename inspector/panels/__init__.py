"""GUI panels of the inspector; each builds its controls in the current viser GUI container."""
