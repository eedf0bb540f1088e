"""The geometry every stage shares: image grids in patient mm (LPS), triangle and tetrahedral meshes."""
