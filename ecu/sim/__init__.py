"""Simulation: synthetic scenes with ground truth, dynamics, tractor and controller emulators."""
