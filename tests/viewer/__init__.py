"""Tests of the Open3D viewer (offscreen rendering, the window under Xvfb, its geometry)."""
