"""Quality of synthesized clips with the project's own metrics.

FS: `egokin.metrics.foot_skating` on the SMPL-ordered body positions.
PT: C MuJoCo: the clip's scene (`clip_scene`) is built once, and per frame the
humanoid qpos (and the push box's free joint, from `obj_pose`) is set,
`mj_forward` runs, and the humanoid-vs-scene contact depths go through
`egokin.metrics.penetration` (5 mm tolerance).

Object poses in clips: `obj_pose[:, k]` is the base pose on the floor for the
chair, obstacle and platform, and the box's own free-joint pose (centre) for
the push box; the box's table stands where the box was at frame 0.
"""

from __future__ import annotations

import mujoco
import numpy as np

from egokin import kinematics, metrics
from egokin.model import objects as objs
from egokin.model import scene as scene_lib
from egokin.motion.clip import MotionClip
from egokin.motion.synth import gait, ik

BOX_ABOVE_BASE = objs.TABLE_HEIGHT + objs.PUSH_BOX_HALF[2]


def scene_poses(obj_names, obj_pose0) -> dict[str, np.ndarray]:
  """Scene base poses from the first frame of a clip's `obj_pose` (K, 7)."""
  poses = {}
  for name, p in zip(obj_names, np.asarray(obj_pose0, np.float64)):
    p = p.copy()
    if name == "box":
      p[2] -= BOX_ABOVE_BASE
    poses[name] = p
  return poses


def clip_scene(clip: MotionClip) -> scene_lib.Scene:
  """The scene of a clip, objects placed as in its first frame."""
  poses = ({} if clip.obj_pose is None
           else scene_poses(clip.obj_names, clip.obj_pose[0]))
  return scene_lib.build_scene(clip.obj_names, poses)


def penetration_depths(clip: MotionClip, scene=None) -> np.ndarray:
  """(T, C) humanoid-vs-scene penetration depths (m), zero padded."""
  scene = clip_scene(clip) if scene is None else scene
  m, d = scene.model, mujoco.MjData(scene.model)
  box_k = clip.obj_names.index("box") if "box" in clip.obj_names else -1
  per_frame = []
  for t in range(clip.num_frames):
    d.qpos[:76] = clip.qpos[t]
    if box_k >= 0:
      a = scene.ids.box_qpos_adr
      d.qpos[a:a + 7] = clip.obj_pose[t, box_k]
    mujoco.mj_forward(m, d)
    per_frame.append(metrics.contact_depths_from_mjdata(
        m, d, scene.ids.human_geom_mask, scene.ids.scene_geom_mask))
  return metrics.pad_depths(per_frame)


def foot_skating(clip: MotionClip) -> float:
  """FS (mm) of a clip."""
  return float(metrics.foot_skating(kinematics.to_smpl_order(clip.body_pos)))


def penetration(clip: MotionClip, scene=None) -> float:
  """PT (mm) of a clip."""
  return float(metrics.penetration(penetration_depths(clip, scene)))


def lowest_foot_corner(qpos: np.ndarray) -> np.ndarray:
  """(T,) height (m) of the lowest corner of the four foot boxes."""
  pos, mats = ik.forward_kinematics(qpos)
  low = np.full(len(qpos), np.inf)
  for side in gait.SIDES:
    for body_id, key in ((gait.ANKLE_IDS[side], "Ankle"),
                         (gait.TOE_IDS[side], "Toe")):
      c = pos[:, body_id, None] + np.einsum(
          "tij,kj->tki", mats[:, body_id], gait.FOOT_CORNERS[(side, key)])
      low = np.minimum(low, c[..., 2].min(-1))
  return low


def measure(clip: MotionClip) -> dict[str, float]:
  """{"fs_mm", "pt_mm", "min_foot_z_mm"} of one clip."""
  return {"fs_mm": foot_skating(clip), "pt_mm": penetration(clip),
          "min_foot_z_mm": float(lowest_foot_corner(clip.qpos).min() * 1e3)}
