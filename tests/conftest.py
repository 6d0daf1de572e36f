"""Shared fixtures: models are built once per session and shared by tests."""

import os

os.environ.setdefault("JAX_PLATFORMS", "cpu")

import pytest  # noqa: E402


@pytest.fixture(scope="session")
def humanoid_scene():
  from egokin.model import build_scene
  return build_scene()


@pytest.fixture(scope="session")
def chair_scene():
  from egokin.model import build_scene
  return build_scene(["chair"])
