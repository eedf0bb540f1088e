"""The meshing stages' refusal: a surface or mesh they cannot build, in one line."""


class MeshingError(ValueError):
    """A surface, tetrahedral mesh or decimation that fails its checks (what failed and why)."""
