"""Surfaces and volume meshes: readers, watertightness checks, tetrahedral meshing."""
