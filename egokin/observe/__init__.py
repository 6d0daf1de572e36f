"""Egocentric observations: head-camera renders, camera trajectories, object
pose inputs and optical flow (host-side numpy / OpenCV / MuJoCo)."""

from egokin.observe.camera import CAMERA_ERROR_PRESETS
from egokin.observe.camera import CameraErrorConfig
from egokin.observe.camera import Trajectory
from egokin.observe.camera import camera_error_preset
from egokin.observe.camera import estimate_head_pose
from egokin.observe.camera import head_velocities
from egokin.observe.camera import read_trajectory
from egokin.observe.camera import resample_poses
from egokin.observe.camera import write_trajectory
from egokin.observe.flow import FlowConfig
from egokin.observe.flow import compute_flow
from egokin.observe.flow import video_flow
from egokin.observe.flow import video_flows
from egokin.observe.objects import OBJECT_NOISE_PRESETS
from egokin.observe.objects import ObjectNoiseConfig
from egokin.observe.objects import estimate_object_pose
from egokin.observe.objects import load_object_poses
from egokin.observe.objects import object_state
from egokin.observe.objects import parse_pose_string
from egokin.observe.objects import read_object_csv
from egokin.observe.render import DOMAINS
from egokin.observe.render import Palette
from egokin.observe.render import RenderBackendError
from egokin.observe.render import RoomConfig
from egokin.observe.render import Take
from egokin.observe.render import build_take_scene
from egokin.observe.render import render_frames
from egokin.observe.render import render_take
from egokin.observe.render import select_gl_backend
from egokin.observe.render import takes_from_library
from egokin.observe.render import write_take_videos
from egokin.observe.video import read_video
from egokin.observe.video import video_writer

__all__ = [
    "CAMERA_ERROR_PRESETS", "CameraErrorConfig", "DOMAINS", "FlowConfig",
    "OBJECT_NOISE_PRESETS", "ObjectNoiseConfig", "Palette", "RenderBackendError",
    "RoomConfig", "Take",
    "Trajectory", "build_take_scene", "camera_error_preset", "compute_flow",
    "estimate_head_pose",
    "estimate_object_pose", "head_velocities", "load_object_poses",
    "object_state", "parse_pose_string", "read_object_csv",
    "read_trajectory", "read_video", "render_frames", "render_take",
    "resample_poses",
    "select_gl_backend", "takes_from_library", "video_flow", "video_flows",
    "video_writer", "write_take_videos", "write_trajectory",
]
