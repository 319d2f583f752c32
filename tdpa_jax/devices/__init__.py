"""The loop's device and environment models: Euclidean (1-DoF/n-DoF) and Cartesian (SE(3)) haptic devices,
scripted operators, walls and the sampled PD. Imports ``core`` only."""
