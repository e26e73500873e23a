algo: ppo
total_timesteps: 200000
seed: 1
n_envs: 2
vec_env: subproc
device: cpu
torch_threads: 1
normalize_obs: true
env:
  env_id: mpahrl/OpenSubtask-v0
  layouts:
  - 0
  - 1
  task: set_table
  target: 1
  init: challenging
  reward_mode: normalized_dense
  goal_mode: null
  rules:
    discount: 0.99
  reward:
    enabled: false
  observe_reference: true
  n_spawns: 64
  spawn_seed: 0
  region: {}
  cache_dir: outputs
  build_caches: true
  sim_backend: cpu
ppo:
  learning_rate: 0.0003
  n_steps: 1024
  batch_size: 256
  n_epochs: 8
  gamma: 0.99
  gae_lambda: 0.9
  clip_range: 0.2
  ent_coef: 0.0
  vf_coef: 0.5
  max_grad_norm: 0.5
  target_kl: 0.2
  net_arch:
  - 256
  - 256
  log_std_init: -0.5
  log_std_init_groups: {}
  ortho_init: true
sac:
  learning_rate: 0.0003
  buffer_size: 1000000
  learning_starts: 5000
  batch_size: 512
  tau: 0.005
  gamma: 0.99
  train_freq: 1
  gradient_steps: 1
  ent_coef: auto_0.1
  net_arch:
  - 256
  - 256
  - 256
  save_replay_buffer: false
eval:
  every_steps: 25000
  episodes: 10
  layouts:
  - 8
  - 9
  spawn_seed: 1
  init: null
  at_start: false
checkpoint:
  every_steps: 25000
  keep: 3
demos:
  path: null
  extra_paths: []
  bc_epochs: 0
  bc_lr: 0.001
  bc_batch_size: 256
  bc_fit_std: true
  rl_log_std: null
  value_warmup_rollouts: 0
  replay: true
  reg_steps: 0
  reg_lr: 0.0001
  reg_decay: 0.97
