# Navigate with SB3 PPO (mpahrl train --config navigate_ppo); MS-HAB's hyperparameters,
# CPU-scale changes said per field. Override any key: mpahrl train --config navigate_ppo seed=1 env.reward.enabled=false
algo: ppo
total_timesteps: 2000000
seed: 0
n_envs: 2                 # MS-HAB: 189 gpu envs; here one cpu worker process per core
vec_env: subproc
device: cpu
torch_threads: 1          # 2 cores: one thread per process (rl_cpu_probe.md pitfall 7)
normalize_obs: true       # VecNormalize on the 42-D state (MS-HAB feeds raw state to a Linear)
env:
  env_id: mpahrl/NavigateSubtask-v0
  layouts: [0, 1]         # train layouts, one per worker (a worker keeps its scene); 8 and 9 are val
  task: set_table
  target: 0
  init: challenging       # the paper's challenging initialization
  reward_mode: normalized_dense
  rules:
    arm_control: stow     # the env servos torso and arm to rest, the policy drives the base (see
                          # NavigateConfig.arm_control): with the arm in the action a 300 k-step PPO
                          # reached G_r in 0.77 of eval steps but robot_rest in 0.03, never a success
  goal_mode: region       # G_r of the next subtask; "point" for the Fig. 7 baseline
  reward:
    enabled: true         # R_MP on (the MP-aug arm); set false for the baseline
  n_spawns: 64
  spawn_seed: 0
  cache_dir: outputs
  build_caches: true
ppo:
  learning_rate: 3.0e-4   # MS-HAB
  n_steps: 1024           # per worker: 2 x 1024 = 2048 per update (MS-HAB 189 x 100 = 18900)
  batch_size: 256         # 8 minibatches per epoch (MS-HAB 16)
  n_epochs: 8             # MS-HAB script
  gamma: 0.99             # MS-HAB 0.95; 0.99 is the discount the reward design is tested at
  gae_lambda: 0.9         # MS-HAB
  clip_range: 0.2
  ent_coef: 0.0
  vf_coef: 0.5
  max_grad_norm: 0.5
  target_kl: 0.2          # MS-HAB
  net_arch: [256, 256]    # MS-HAB: 256-unit heads on a 256-D state encoding; no cameras here
  log_std_init: -0.5      # MS-HAB
  ortho_init: true
eval:
  every_steps: 50000
  episodes: 5    # per val layout, deterministic actions, reset seeds 0..N-1
  layouts: [8, 9]
  spawn_seed: 1           # held-out spawns (training uses spawn set 0)
checkpoint:
  every_steps: 25000
  keep: 3
