"""The paper's baselines: PoseReg (kinematic) and EgoPose (physics-based).

Models and training live with the other stages (`egokin.policies.posereg`,
`egokin.train.posereg`, `egokin.envs.egopose`, `egokin.policies.egopose`,
`egokin.train.egopose`); `egokin.baselines.methods` registers both with
`egokin report`.
"""
