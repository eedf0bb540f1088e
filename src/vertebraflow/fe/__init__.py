"""Finite-element models: bone material from the CT (Bonemat-style) and Abaqus/Gmsh/FEBio export."""
