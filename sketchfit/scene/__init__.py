"""Scenes: calibrated views plus a point cloud (COLMAP, VisualSFM, synthetic)."""

from sketchfit.scene.camera import CAMERA_MODELS, Camera, Projection, View
from sketchfit.scene.loader import load_scene
from sketchfit.scene.scene import Scene, Tracks

__all__ = ["CAMERA_MODELS", "Camera", "Projection", "View", "Scene", "Tracks", "load_scene"]
