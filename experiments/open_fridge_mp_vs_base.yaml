# MP-aug against baseline (same config, R_MP on / off) for Open (SetTable's fridge) under
# challenging init, zeta observed (env.observe_reference), 200 k steps per cell (CPU budget;
# the config names 2 M, MS-HAB 15-50 M), from scratch and from a DAPG start: BC of DART demos
# of the scripted expert, then PPO with the demos' NLL kept as a decaying term (the recipe of
# results/reference_obs_open_drawer/ppo_dapg64). The fridge expert tolerates less action noise
# than the drawer's (0.05 against 0.1). First:
#   mpahrl collect-demos --config open_ppo env.target=1 env.observe_reference=true --episodes 48 --action-noise 0.05 --out outputs/demos/open_fridge_n005
# then: mpahrl ablate --config experiments/open_fridge_mp_vs_base.yaml --jobs 2
name: open_fridge_mp_vs_base
base: open_ppo
overrides: [total_timesteps=200000, env.target=1, env.observe_reference=true]
arms:
  mp: [env.reward.enabled=true]
  base: [env.reward.enabled=false]
inits: [challenging]
warm_starts:
  scratch: []
  dapg: [demos.path=outputs/demos/open_fridge_n005, demos.bc_epochs=500, demos.bc_fit_std=true, demos.rl_log_std=-2.3,
         demos.value_warmup_rollouts=4, demos.reg_steps=64, demos.reg_lr=3e-4, demos.reg_decay=0.99,
         eval.at_start=true, ppo.learning_rate=3e-5, ppo.target_kl=0.05]
seeds: [0, 1, 2]
results_dir: results
