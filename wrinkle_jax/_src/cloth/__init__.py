"""Simulated cloth scenes: mesh states (state.py), physics (sim.py), rendering (render.py), labels."""
