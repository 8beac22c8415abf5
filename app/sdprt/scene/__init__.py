"""Scenes: objects (meshes or primitives) with materials, static transforms and animation,
an environment light, a camera path and the point set, read from TOML files (scenes/*.toml)."""

from .file import load_scene, loads_scene, resolve
from .model import Camera, Environment, Material, Scene, SceneObject

__all__ = ["load_scene", "loads_scene", "resolve", "Scene", "SceneObject", "Material", "Environment", "Camera"]
