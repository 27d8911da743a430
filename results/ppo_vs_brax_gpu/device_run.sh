#!/bin/bash
# Issue 44 item 4 on the workplace's device (the `run` tool): benchmarks/ppo_vs_brax.py at Brax's scale (2048
# environments, Brax's batch_size) on one GPU, ours (seeds vmapped) and Brax's ppo.train (seeds one after the other)
# in one process per environment, Brax's later seeds loading the first's compiled programs from the cache.
#   usage, in the repo root there: [ENVS="ip idp"] [REACHER_STEPS=9830400 NUM_EVALS=7] bash results/ppo_vs_brax_gpu/device_run.sh <seconds, e.g. 560>
#   carry: .whl44 (what the device's image lacks, at pyproject's pins: brax 0.14.2, jaxopt 0.8.5, ml_collections
#          1.1.0, mujoco 4.0.1, mujoco-core, mujoco-studio, mujoco-mjx 3.17.0, glfw, trimesh, PyOpenGL; 30 MB)
#   it writes $OUT/<env>/ (the benchmark's log.txt, results.json, summary.md/csv, ppo_vs_brax.png) and $OUT/status.txt
B=${1:-560}
T0=$(date +%s)
python3 -m pip install -q --no-index --no-deps --no-compile --no-cache-dir --upgrade --target /tmp/site .whl44/*.whl || exit 1
export PYTHONPATH=/tmp/site:$PWD PYTHONUNBUFFERED=1
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader | tee $OUT/gpu.txt
python3 -c "import jax, brax, mujoco; print('jax', jax.__version__, 'brax', brax.__version__, 'mujoco', mujoco.__version__, jax.devices())" | tee -a $OUT/gpu.txt || exit 1
declare -A CMD=(  # the budgets of docs/ppo_vs_brax.md "At Brax's scale on a GPU": 12, 36 and 12 updates
  [ip]="--envs inverted_pendulum --steps 1966080"
  [idp]="--envs inverted_double_pendulum --steps 5898240"
  [reacher]="--envs reacher --steps ${REACHER_STEPS:-19660800}"
)
for e in ${ENVS:-ip idp reacher}; do
  left=$(( B - ($(date +%s) - T0) ))
  [ $left -gt 60 ] || { echo "$e: no time left" | tee -a $OUT/status.txt; break; }
  t0=$(date +%s)
  echo "$e: python benchmarks/ppo_vs_brax.py ${CMD[$e]} --seeds 3 --num-envs 2048 --num-evals ${NUM_EVALS:-13} --eval-envs 128 --compile-cache /tmp/jaxcache --out <out>/$e" >> $OUT/status.txt
  timeout $left python3 benchmarks/ppo_vs_brax.py ${CMD[$e]} --seeds 3 --num-envs 2048 --num-evals ${NUM_EVALS:-13} --eval-envs 128 \
    --compile-cache /tmp/jaxcache --out $OUT/$e 2>&1 | tr '\r' '\n' | grep -v '^\s*$' | tee $OUT/$e.log | tail -25
  echo "$e rc=${PIPESTATUS[0]} ran $(( $(date +%s) - t0 ))s" | tee -a $OUT/status.txt
done
echo "total $(( $(date +%s) - T0 ))s"
