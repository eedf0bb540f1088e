"""Surfaces and volumes from a mask: marching cubes, constrained Delaunay (TetGen/fTetWild), decimation."""
