# The paper's Fig. 7 boundary: region goal + R_MP against point goal without R_MP, Navigate under
# challenging init, 3 seeds each. mpahrl ablate --config experiments/navigate_region_vs_point.yaml
name: navigate_region_vs_point
base: navigate_ppo
overrides: [total_timesteps=500000]
arms:
  region_mp: [env.goal_mode=region, env.reward.enabled=true]
  point_base: [env.goal_mode=point, env.reward.enabled=false]
inits: [challenging]
warm_starts: {scratch: []}
seeds: [0, 1, 2]
results_dir: results
