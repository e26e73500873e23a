# MP-aug against baseline (same config, R_MP on / off) for open (fridge) under challenging init,
# from scratch and from BC of the scripted expert (first: mpahrl collect-demos --config open_ppo
# env.init=challenging env.target=1 --episodes 64 --out outputs/demos/open_fridge). mpahrl ablate --config experiments/open_fridge_mp_vs_base.yaml
name: open_fridge_mp_vs_base
base: open_ppo
overrides: [total_timesteps=500000, env.target=1]
arms:
  mp: [env.reward.enabled=true]
  base: [env.reward.enabled=false]
inits: [challenging]
warm_starts:
  scratch: []
  bc: [demos.path=outputs/demos/open_fridge, demos.bc_epochs=50, eval.at_start=true]
seeds: [0, 1, 2]
results_dir: results
