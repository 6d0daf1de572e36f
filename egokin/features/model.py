"""The flow CNN: optical flow -> D-dim embedding phi_t -> 6-D head velocity.

Kin_poly's image feature phi_t is the penultimate embedding of a CNN trained
to regress the head velocity from optical flow (ResNet-18 on PWC-Net flow in
the paper). `FlowNet` is a small ResNet of the same shape: a strided stem
(3x3, or a "patchify" k x k conv of stride k), one residual basic block per stage (each halving the resolution),
global average pooling, a dense layer to the D-dim embedding (ReLU) and a
linear head to the 6 standardized head-velocity numbers. GroupNorm instead
of BatchNorm keeps the model a pure function of (params, input), with no
batch statistics to carry or checkpoint.

Input convention (see `egokin.features.train.flow_window`): for frame t the
input is the flow stack flow[t+2-k .. t+1] (k = `flow_stack`, indices
clamped into the take) concatenated on channels, divided by a flow scale,
so that phi_t describes the camera motion from frame t to t+1, the same
time index as the forward-difference `head_vels[t]`.

Camera fusion (`camera_dim` > 0): the camera track's velocities over the
last few intervals (the VIO-like trajectory a deployed system has, standardized like the
targets and flattened, `egokin.features.train.camera_input`) go through a
small dense layer and join the pooled flow features before the embedding,
so phi_t carries the metric scale a monocular flow field lacks.
"""

from __future__ import annotations

from collections.abc import Sequence

import flax.linen as nn
import jax.numpy as jnp


def _groups(channels: int) -> int:
  """GroupNorm groups: up to 8, dividing `channels`."""
  for g in (8, 4, 2, 1):
    if channels % g == 0:
      return g
  return 1


class BasicBlock(nn.Module):
  """Residual block: two 3x3 convs (the first strided) + a 1x1 shortcut."""

  features: int
  strides: int = 2

  @nn.compact
  def __call__(self, x: jnp.ndarray) -> jnp.ndarray:
    s = (self.strides, self.strides)
    y = nn.Conv(self.features, (3, 3), s, padding="SAME", use_bias=False)(x)
    y = nn.relu(nn.GroupNorm(num_groups=_groups(self.features))(y))
    y = nn.Conv(self.features, (3, 3), padding="SAME", use_bias=False)(y)
    y = nn.GroupNorm(num_groups=_groups(self.features))(y)
    if x.shape[-1] != self.features or self.strides != 1:
      x = nn.Conv(self.features, (1, 1), s, use_bias=False)(x)
      x = nn.GroupNorm(num_groups=_groups(self.features))(x)
    return nn.relu(x + y)


class FlowNet(nn.Module):
  """Flow (B, H, W, C) -> (velocity (B, out_dim), embedding (B, embed_dim)).

  Attributes:
    widths: channels of the stem (first entry) and of each residual stage
      (the rest); every stage halves the resolution.
    embed_dim: D, the size of phi_t.
    out_dim: regressed outputs (6: head linear + angular velocity,
      standardized).
    stem_stride: the stem's stride: 2 (3x3 conv) or more (a k x k conv of
      stride k, "patchify", much cheaper on CPU).
    camera_dim: size of the camera-track input (6 x window); 0 for a
      flow-only network.
    camera_hidden: width of the camera branch's dense layer.
  """

  widths: Sequence[int] = (16, 32, 64, 128)
  embed_dim: int = 512
  out_dim: int = 6
  stem_stride: int = 2
  camera_dim: int = 0
  camera_hidden: int = 64

  def setup(self):
    s, k = self.stem_stride, max(3, self.stem_stride)
    self.stem = nn.Conv(self.widths[0], (k, k), (s, s), padding="SAME",
                        use_bias=False)
    self.stem_norm = nn.GroupNorm(num_groups=_groups(self.widths[0]))
    self.blocks = [BasicBlock(w) for w in self.widths[1:]]
    if self.camera_dim:
      self.camera_fc = nn.Dense(self.camera_hidden)
    self.embed = nn.Dense(self.embed_dim)
    self.head = nn.Dense(self.out_dim)

  def encode(self, x: jnp.ndarray,
             camera: jnp.ndarray | None = None) -> jnp.ndarray:
    """(B, H, W, C) scaled flow [+ (B, camera_dim) camera input] ->
    (B, embed_dim) embedding phi."""
    y = nn.relu(self.stem_norm(self.stem(x)))
    for block in self.blocks:
      y = block(y)
    g = jnp.mean(y, axis=(1, 2))
    if self.camera_dim:
      if camera is None or camera.shape[-1] != self.camera_dim:
        raise ValueError(f"FlowNet: expected a camera input of shape "
                         f"(B, {self.camera_dim}), got "
                         f"{None if camera is None else camera.shape}")
      g = jnp.concatenate([g, nn.relu(self.camera_fc(camera))], axis=-1)
    return nn.relu(self.embed(g))

  def __call__(self, x: jnp.ndarray, camera: jnp.ndarray | None = None
               ) -> tuple[jnp.ndarray, jnp.ndarray]:
    phi = self.encode(x, camera)
    return self.head(phi), phi


def make_model(widths: Sequence[int], embed_dim: int, out_dim: int = 6,
               stem_stride: int = 2, camera_dim: int = 0) -> FlowNet:
  if len(widths) < 1 or any(int(w) <= 0 for w in widths):
    raise ValueError(f"widths must be positive channel counts, got {widths}")
  if embed_dim <= 0:
    raise ValueError(f"embed_dim must be positive, got {embed_dim}")
  if stem_stride < 1:
    raise ValueError(f"stem_stride must be >= 1, got {stem_stride}")
  if camera_dim < 0:
    raise ValueError(f"camera_dim must be >= 0, got {camera_dim}")
  return FlowNet(tuple(int(w) for w in widths), int(embed_dim), int(out_dim),
                 int(stem_stride), int(camera_dim))
