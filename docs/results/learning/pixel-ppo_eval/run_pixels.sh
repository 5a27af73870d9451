#!/bin/bash
# learnpix: the pixel PPO seeds, one at a time, with a hook between them (transfer evaluation).
cd /work/wt/learnpix
export OMP_NUM_THREADS=1 PYTHONPATH=/work/wt/learnpix
for S in 0 1 2; do
  python -m benchmarks.train --env vs_env/FreeCamera-v3 --preprocessing pixels-v1 --action twist --vector 16 \
    --n-steps 64 --batch-size 256 --n-epochs 4 --shaping log --env-kwargs '{"time_limit": 10.0}' \
    --steps 1000000000 --time-budget 11 --eval-every 200000 --eval-episodes 30 --eval-backend vector \
    --seed $S --out out/pixel-ppo_s$S --quiet > out/pixel-ppo_s$S.log 2>&1
  if [ -x out/between.sh ]; then out/between.sh $S > out/between_$S.log 2>&1; fi
done
echo done > out/run_pixels.done
