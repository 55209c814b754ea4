"""Low-level imitation policy (paper section 5): a PPO-trained physics tracker.

reference.py  clips -> ReferenceBank (flat frame tensors of valid runs, FK on the simulated body)
tracking.py   observation and action map of one player (shared by training and the tracker)
env.py        ImitationEnv: reference frames, eq. 2-7 reward, termination, resets
tracker.py    LowLevelTracker: a trained policy driving a player of any BatchedSim to given frames
train.py      `tennislab imitate train` (stages pretrain / finetune, resume, residual annealing)
correct.py    `tennislab imitate correct` (corrected dataset, per-clip MPJPE and falls, Table 3 metrics)
bench.py      `tennislab bench imitate`
"""
