"""The humanoid, objects and scenes as MuJoCo models, generated from constants."""

from egokin.model.objects import OBJECTS, ObjectInfo
from egokin.model.scene import (PhysicsOptions, Scene, SceneIds, build_scene,
                                export, scene_xml)

__all__ = ["OBJECTS", "ObjectInfo", "PhysicsOptions", "Scene", "SceneIds",
           "build_scene", "export", "scene_xml"]
