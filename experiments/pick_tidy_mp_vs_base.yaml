# MP-aug against baseline (same config, R_MP on / off) for pick (tidy) under challenging init,
# from scratch and from BC of the scripted expert (first: mpahrl collect-demos --config pick_ppo
# target=... --episodes 64 --out outputs/demos/pick_tidy). mpahrl ablate --config experiments/pick_tidy_mp_vs_base.yaml
name: pick_tidy_mp_vs_base
base: pick_ppo
overrides: [total_timesteps=500000]
arms:
  mp: [env.reward.enabled=true]
  base: [env.reward.enabled=false]
inits: [challenging]
warm_starts:
  scratch: []
seeds: [0]
results_dir: results
