"""Numerics at the bottom: Lie groups, the communication channel, passivity observers/controllers, drift,
the geometric PD, reference trajectories, scans, the energy audit and verdicts. Imports nothing above."""
