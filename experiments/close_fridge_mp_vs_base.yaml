# MP-aug against baseline (same config, R_MP on / off) for close (fridge) under challenging init,
# from scratch and from BC of the scripted expert (first: mpahrl collect-demos --config close_ppo
# target=... --episodes 64 --out outputs/demos/close_fridge). mpahrl ablate --config experiments/close_fridge_mp_vs_base.yaml
name: close_fridge_mp_vs_base
base: close_ppo
overrides: [total_timesteps=500000, env.target=1]
arms:
  mp: [env.reward.enabled=true]
  base: [env.reward.enabled=false]
inits: [challenging]
warm_starts:
  scratch: []
seeds: [0]
results_dir: results
