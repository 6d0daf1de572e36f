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


def data_sizes(mx) -> dict:
  """{'contacts': candidate contacts, 'rows': constraint rows} of an MJX
  model (the shapes of `mjx.make_data`, which the solver works on)."""
  d = physics.make_mjx_data(mx)
  impl = d._impl  # mjx 3.17 keeps contact / efc arrays on the impl
  return {"contacts": int(impl.contact.dist.shape[0]),
          "rows": int(impl.efc_J.shape[0])}


def model_sizes(objects: Sequence[str] = ()) -> dict:
  """Candidate contacts and constraint rows of the humanoid + `objects`
  scene, with `physics.put_model`'s settings for the default device."""
  scene = build_scene(tuple(objects))
  return {"objects": list(objects),
          **data_sizes(physics.put_model(scene.model))}


def grouped_sizes(env) -> dict:
  """Per-group sizes of a `GroupedImitationEnv` and their average over its
  envs (weights: the envs each group runs)."""
  groups = []
  for objs, sub, n in zip(env.group_objects, env.envs, env.env_counts):
    groups.append({"objects": list(objs), "envs": int(n),
                   **data_sizes(sub.mx)})
  w = np.asarray([g["envs"] for g in groups], np.float64)
  avg = {k: float(np.dot(w, [g[k] for g in groups]) / w.sum())
         for k in ("contacts", "rows")}
  return {"groups": groups, "mean_contacts": avg["contacts"],
          "mean_rows": avg["rows"], "envs": int(w.sum())}
