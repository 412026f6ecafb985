"""Visualisation: meshcat scenes, the episode explorer and matplotlib plots."""
