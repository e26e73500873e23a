# Navigate with SB3 SAC (mpahrl train --config navigate_sac); MS-HAB's hyperparameters,
# CPU-scale changes said per field. Override any key: mpahrl train --config navigate_sac seed=1 env.reward.enabled=false
algo: sac
total_timesteps: 300000
seed: 0
n_envs: 1                 # SAC's cost is its gradient steps (~13 ms each here), not the env
vec_env: dummy
device: cpu
torch_threads: 1
normalize_obs: true
env:
  env_id: mpahrl/NavigateSubtask-v0
  layouts: [0]            # one worker, one scene; 8 and 9 are val
  task: set_table
  target: 0
  init: challenging
  reward_mode: normalized_dense
  rules:
    arm_control: stow     # the env servos torso and arm to rest, the policy drives the base (see
                          # NavigateConfig.arm_control): with the arm in the action a 300 k-step PPO
                          # reached G_r in 0.77 of eval steps but robot_rest in 0.03, never a success
  goal_mode: region       # G_r of the next subtask; "point" for the Fig. 7 baseline
  reward:
    enabled: true
  n_spawns: 64
  spawn_seed: 0
  cache_dir: outputs
  build_caches: true
sac:
  learning_rate: 3.0e-4   # MS-HAB (actor, critic, temperature)
  buffer_size: 1000000    # MS-HAB
  learning_starts: 5000   # MS-HAB init_steps (random actions)
  batch_size: 512         # MS-HAB
  tau: 0.005              # MS-HAB
  gamma: 0.99             # MS-HAB 0.95; 0.99 is the discount the reward design is tested at
  train_freq: 1
  gradient_steps: 1       # MS-HAB: 1 update per vectorised step; here 1 per env step
  ent_coef: auto_0.1      # MS-HAB initial temperature 0.1, target entropy -13
  net_arch: [256, 256, 256]  # MS-HAB
  save_replay_buffer: false
eval:
  every_steps: 50000
  episodes: 5
  layouts: [8, 9]
  spawn_seed: 1
checkpoint:
  every_steps: 25000
  keep: 3
