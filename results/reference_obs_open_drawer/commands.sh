set -e
cd /work/train
export PYTHONPATH=/work/train
M=/work/main/.venv/bin/mpahrl
$M collect-demos --config open_ppo env.observe_reference=true env.cache_dir=/tmp/dart/cache --episodes 32 --action-noise 0.1 --out /tmp/ref/demos_n01
$M train --no-progress --config open_ppo algo=bc env.observe_reference=true demos.path=/tmp/ref/demos_n01 demos.bc_epochs=50 demos.bc_fit_std=true env.cache_dir=/tmp/dart/cache --out /tmp/ref/bc_n01_e50
$M train --no-progress --config open_ppo algo=bc env.observe_reference=true demos.path=/tmp/ref/demos_n01 demos.bc_epochs=500 demos.bc_fit_std=true env.cache_dir=/tmp/dart/cache --out /tmp/ref/bc_n01_e500
