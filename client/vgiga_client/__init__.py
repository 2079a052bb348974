"""Python SDK and command line for the vgiga grasp-detection service (no torch, no pybullet)."""
