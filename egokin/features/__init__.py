"""Learned optical-flow features phi_t: a small ResNet regressing the head
velocity from flow; its penultimate embedding is the per-frame feature."""

from egokin.features.extract import Encoder
from egokin.features.extract import default_checkpoint
from egokin.features.extract import encode_flow
from egokin.features.extract import load_encoder
from egokin.features.extract import video_features
from egokin.features.extract import write_dataset_features
from egokin.features.extract import write_video_features
from egokin.features.model import FlowNet
from egokin.features.train import FeatureConfig
from egokin.features.train import apply_overrides
from egokin.features.train import evaluate
from egokin.features.train import export_checkpoint
from egokin.features.train import flow_window
from egokin.features.train import load_config
from egokin.features.train import restore_checkpoint
from egokin.features.train import train as train_features

__all__ = [
    "Encoder", "FeatureConfig", "FlowNet", "apply_overrides",
    "default_checkpoint", "encode_flow", "evaluate", "export_checkpoint",
    "flow_window", "load_config", "load_encoder", "restore_checkpoint",
    "train_features", "video_features", "write_dataset_features",
    "write_video_features",
]
