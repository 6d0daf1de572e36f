"""What objects cost MJX: candidate contacts and constraint rows per model.

MJX evaluates every candidate geom pair at every step and sizes its
constraint solver by the candidate contacts (active or not), so these two
sizes, fixed when the model is compiled, predict its cost per env.
`model_sizes` reads them from `mjx.make_data`; `grouped_sizes` averages them
over the envs of a `GroupedImitationEnv` (one MJX model per object group,
each group's share of the envs as the trainer gives it).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from egokin import physics
from egokin.model.scene import build_scene


def model_sizes(objects: Sequence[str] = ()) -> dict:
  """Candidate contacts and constraint rows of the humanoid + `objects`
  scene (`physics.jax_data_sizes`)."""
  scene = build_scene(tuple(objects))
  return {"objects": list(objects),
          **physics.jax_data_sizes(scene.model)}


def grouped_sizes(env) -> dict:
  """Per-group sizes of a `GroupedImitationEnv` and their average over its
  envs (weights: the envs each group runs)."""
  groups = []
  for objs, sub, n in zip(env.group_objects, env.envs, env.env_counts):
    groups.append({"objects": list(objs), "envs": int(n),
                   **physics.jax_data_sizes(sub.scene.model)})
  w = np.asarray([g["envs"] for g in groups], np.float64)
  avg = {k: float(np.dot(w, [g[k] for g in groups]) / w.sum())
         for k in ("contacts", "rows")}
  return {"groups": groups, "mean_contacts": avg["contacts"],
          "mean_rows": avg["rows"], "envs": int(w.sum())}
