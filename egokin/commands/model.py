"""`egokin model export PATH [--objects chair,box,...]`: write a scene MJCF."""

from __future__ import annotations

import argparse


def _parse_objects(text: str) -> list[str]:
  return [t.strip() for t in text.split(",") if t.strip()] if text else []


def _parse_pose(text: str) -> tuple[str, list[float]]:
  name, _, values = text.partition("=")
  try:
    nums = [float(v) for v in values.split(",")]
  except ValueError:
    raise ValueError(f"--pose {text!r}: expected NAME=x,y,z,qw,qx,qy,qz") from None
  return name.strip(), nums


def _export(args: argparse.Namespace) -> int:
  from egokin.model import scene as scene_lib
  poses = dict(_parse_pose(p) for p in args.pose)
  scene = scene_lib.export(args.path, _parse_objects(args.objects), poses)
  m = scene.model
  print(f"wrote {args.path}: nq={m.nq} nv={m.nv} nu={m.nu} nbody={m.nbody} "
        f"ngeom={m.ngeom} humanoid mass={m.body_mass[scene.ids.body].sum():.1f} kg "
        f"objects={list(scene.objects)}")
  print(f"view it with: python -m mujoco.viewer --mjcf={args.path}")
  return 0


def register(subparsers) -> None:
  p = subparsers.add_parser("model", help="the humanoid / scene MJCF")
  sub = p.add_subparsers(dest="model_command", metavar="SUBCOMMAND")
  sub.required = True
  e = sub.add_parser("export", help="write the humanoid (+ objects) as MJCF")
  e.add_argument("path", help="output .xml")
  e.add_argument("--objects", default="",
                 help="comma-separated: chair,box,obstacle,platform")
  e.add_argument("--pose", action="append", default=[],
                 help="NAME=x,y,z,qw,qx,qy,qz (object base pose; repeatable)")
  e.set_defaults(func=_export)
