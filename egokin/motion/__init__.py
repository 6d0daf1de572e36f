"""Motion data: clips, the device-side library, the synthesizer, and loaders
for AMASS and the authors' dataset.

    clip = egokin.motion.load_amass("walk.npz")           # (T, 76) at 30 fps
    lib = egokin.motion.synthesize_library(20, seed=0)    # procedural motion
    qpos = egokin.motion.smpl_to_qpos(pose_aa, trans)     # SMPL -> humanoid
"""

from egokin.motion.amass import import_amass_dir, load_amass, read_amass
from egokin.motion.authors import (ACTIONS, AuthorsDataset,
                                   read_authors_dataset, validate_take,
                                   write_authors_dataset)
from egokin.motion.clip import MotionClip, compute_qvel
from egokin.motion.library import MotionLibrary, from_clips, load, save
from egokin.motion.resample import resample_qpos, resample_smpl
from egokin.motion.smpl import qpos_to_smpl, smpl_to_qpos
from egokin.motion.synth import synthesize, synthesize_library

__all__ = [
    "ACTIONS", "AuthorsDataset", "MotionClip", "MotionLibrary",
    "compute_qvel", "from_clips", "import_amass_dir", "load", "load_amass",
    "qpos_to_smpl", "read_amass", "read_authors_dataset", "resample_qpos",
    "resample_smpl", "save", "smpl_to_qpos", "synthesize",
    "synthesize_library", "validate_take", "write_authors_dataset",
]
