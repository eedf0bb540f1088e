"""The stacked spine: level order, the multiblock model, intervertebral discs."""
