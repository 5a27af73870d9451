#!/bin/bash
# learnpix, between pixel seeds: the seed's 200-episode evaluation on default-pixels (evaluate.py keeps the error series);
# after seed 1: the free-camera reference of the transfer (arm@v3's episodes on the free camera).
cd /work/wt/learnpix
export OMP_NUM_THREADS=1 PYTHONPATH=/work/wt/learnpix
S=$1
echo "uptime start: $(uptime)"
python docs/results/learning/pixel-ppo_eval/evaluate.py out/eval_pixel-ppo_s$S pixel-ppo-s$S=out/pixel-ppo_s$S/policy.zip 200
echo "uptime after eval: $(uptime)"
if [ "$S" = 1 ]; then
  python -m benchmarks.cli --suite arm@v3 --env vs_env/FreeCamera-v2 --controllers planned-ibvs,ppo,bc-dagger,residual-ppo \
    --episodes 200 --backend vector --no-figures --quiet --out out/transfer-free-on-arm-episodes
  echo "uptime after free-camera reference: $(uptime)"
fi
exit 0
