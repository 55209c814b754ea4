"""Low-level imitation policy (paper section 5): a PPO-trained physics tracker.

reference.py  clips -> ReferenceBank (flat frame tensors of valid runs, FK on the simulated body)
env.py        ImitationEnv: batched observation, eq. 2-7 reward, PD + residual actions, termination
train.py      `tennislab imitate train` (stages pretrain / finetune, resume, residual annealing)
correct.py    `tennislab imitate correct` (corrected dataset, per-clip MPJPE and falls, Table 3 metrics)
bench.py      `tennislab bench imitate`
"""
