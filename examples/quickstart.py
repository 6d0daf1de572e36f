"""egokin in a few minutes on a CPU: scene, motion, renders, metrics, estimate.

    python examples/quickstart.py [--out out/quickstart]

1. Build a MuJoCo scene: the humanoid and a chair.
2. Synthesize two motion clips (sit, walk) into a motion library.
3. Render a few head-camera frames of the sitting clip (skipped without a
   headless GL backend).
4. Compute the pose metrics (E_root, E_cam, MPJPE, E_acc, FS) of a noisy
   prediction against the ground truth.
5. Evaluate one take as the paper's tables do (plus PT and S_inter), on the
   shipped demo clip (assets/demo).
6. If the shipped models are there (assets/kinpoly, assets/uhc), estimate the
   demo clip's motion from its video, camera track and chair pose.

Each step prints what it made; files go to --out.
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

import egokin


def step(title: str) -> None:
  print(f"\n== {title}")


def main(out: str = "out/quickstart", estimate: bool = True) -> dict:
  """Runs the walk-through; returns what it computed (for the test)."""
  start = time.time()
  os.makedirs(out, exist_ok=True)
  results = {}

  step("1. a scene: humanoid + chair")
  scene = egokin.build_scene(["chair"])
  print(f"nq={scene.model.nq} (the chair is static), {scene.model.ngeom} "
        f"geoms, chair geoms {scene.ids.object_geoms['chair'].tolist()}")

  step("2. two synthetic clips")
  lib = egokin.synthesize_library(2, seed=0, kinds=("sit", "walk"),
                                  min_seconds=2, max_seconds=3)
  for i, name in enumerate(lib.names):
    print(f"{name}: {int(lib.lengths[i])} frames at 30 fps, split "
          f"{lib.split[i]}")
  results["clips"] = lib.names
  sit = next(i for i, n in enumerate(lib.names) if n.startswith("sit"))
  clip = lib.clip(sit)  # host arrays: qpos (T, 76), obj_pose (T, 7), ...

  step("3. head-camera frames")
  from egokin.observe import render
  try:
    take = egokin.Take("sit", clip["qpos"][::30][:4], ("chair",),
                       clip["obj_pose"][::30][:4, None])
    ego, third = egokin.render_take(egokin.build_take_scene(take, seed=0),
                                    take, 64, 64, third_person=True)
    import cv2
    sheet = np.concatenate([np.concatenate(list(ego), 1),
                            np.concatenate(list(third), 1)], 0)
    path = os.path.join(out, "frames.png")
    cv2.imwrite(path, cv2.cvtColor(sheet, cv2.COLOR_RGB2BGR))
    print(f"{len(ego)} egocentric + third-person frames -> {path}")
    results["frames"] = path
  except render.RenderBackendError as e:
    print(f"skipped: {e}")

  step("4. metrics of a noisy prediction")
  rng = np.random.default_rng(0)
  gt_qpos = np.asarray(clip["qpos"], np.float64)
  pred_qpos = gt_qpos.copy()
  pred_qpos[:, :3] += 0.05 * rng.standard_normal(3)  # a constant offset
  pred_qpos[:, 7:] += 0.05 * rng.standard_normal(pred_qpos[:, 7:].shape)
  from egokin import demo
  pred, gt = demo.motion_arrays(pred_qpos), demo.motion_arrays(gt_qpos)
  metrics = egokin.compute_metrics(pred, gt)  # egokin.metrics.compute_all
  for k, v in metrics.items():
    print(f"{k:>16}: {v:8.3f}")
  results["metrics"] = metrics

  step("5. one take evaluated (demo clip: sit on a chair)")
  take = egokin.demo_take()
  noisy = np.array(take["qpos"])
  noisy[:, 7:] += 0.03 * rng.standard_normal(noisy[:, 7:].shape)
  row = egokin.evaluate_take(noisy, take, take["obj_pose_gt"])
  print({k: (round(v, 3) if isinstance(v, float) else v)
         for k, v in row.items()})
  results["evaluation"] = row

  step("6. estimation from the demo video")
  have = all(os.path.isdir(os.path.join(os.path.dirname(demo.DEMO_DIR), d))
             for d in ("kinpoly", "uhc"))
  if not estimate or not have:
    print("skipped: the shipped models (assets/kinpoly, assets/uhc) are "
          "not in this checkout" if estimate else "skipped (estimate=False)")
  else:
    files = demo.demo_files()
    est = egokin.estimate_video(files["video"], files["camera"], "chair",
                                files["object"])
    row = egokin.evaluate_take(est["qpos"], take, est.get("obj_pose"))
    paths = egokin.write_demo_outputs(os.path.join(out, "demo"), take, est,
                                      row, files["video"])
    print(f"MPJPE {row['mpjpe']:.1f} mm, S_inter {row['success']}; page "
          f"{paths['page']}")
    results["estimate"] = row
  print(f"\ndone in {time.time() - start:.0f} s; outputs in {out}/")
  return results


if __name__ == "__main__":
  parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  parser.add_argument("--out", default="out/quickstart")
  main(parser.parse_args().out)
