"""Pure mathematics: Bernstein algebra, the target density, measurement models, the FIM and
trajectory values. Imports nothing of the package above it."""
