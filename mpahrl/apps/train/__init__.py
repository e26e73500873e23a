"""Training the subtask skills: ``mpahrl train`` (SB3 PPO / SAC), checkpoints that survive a
kill, held-out evaluation, ``mpahrl evaluate-policy``. Configs: ``configs/<subtask>_<algo>.yaml``."""
