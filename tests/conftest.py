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


def require_gl():
  """The headless GL backend (EGL / OSMesa) rendering tests need. Without
  one the test is skipped, unless EGOKIN_REQUIRE_GL=1 (CI sets it: there a
  missing renderer is a failure, not a silent skip of every render test)."""
  from egokin.observe import render
  try:
    return render.select_gl_backend()
  except render.RenderBackendError as e:
    if os.environ.get("EGOKIN_REQUIRE_GL") == "1":
      pytest.fail(f"EGOKIN_REQUIRE_GL=1 but no headless GL backend: {e}")
    pytest.skip(f"no headless GL backend: {e}")
