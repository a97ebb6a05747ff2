"""Simulation of the touch episodes: objects, contact and rendering."""
