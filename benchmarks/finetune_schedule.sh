#!/bin/bash
# Fine-tuning schedule check (docs/experiments/finetune-schedule.md): the production job at r_col 2.5 %
# with three schedules x two seeds, each model then scored on the target unit's test recordings.
# Run from the repository root with data/transfer (fleet sim fleet --config pipelines/sim/fleets/transfer.toml)
# and the transfer experiment's all-sources baseline in runs/transfer/models; then
#   .venv/bin/python benchmarks/finetune_schedule_table.py
set -e
PY=${PY:-.venv/bin/python}
D=data/transfer
B=runs/transfer/models/baseline-all-sources-s0-892aad44c4af5840
W=runs/finetune-schedule
man() { $PY -c "import json,sys; m=json.load(open('$D/manifest.json')); print(' '.join('$D/'+r['path'] for r in m['recordings'] if (r['role'],r['split'],r['scenario'])==tuple(sys.argv[1:4])))" "$@"; }
UP=$(man target upload free_motion); POOL=$(man source pool collision_session)
TEST="$(man target test collision_session) $(man target test free_motion)"
run() {  # name batch lr threads seed
  out=$W/$1-s$5; mkdir -p $W
  t0=$(date +%s.%N)
  $PY -m fleet.cli finetune --baseline $B $(printf -- '--target %s ' $UP) $(printf -- '--source-collisions %s ' $POOL) \
      --out $out --collision-ratio 0.025 --batch-size $2 --lr $3 --threads $4 --seed $5 > $out.log 2>&1 || true
  echo "$1 seed $5: $(echo "$(date +%s.%N) - $t0" | bc) s" | tee -a $W/times.txt
  for cf in 1 3; do $PY -m fleet.cli evaluate --model $out/detector $TEST --threshold 0.99 --cf-ms $cf --json $out-test-cf$cf.json > /dev/null; done
}
for seed in 0 1; do
  run b512-lr2e-4 512 2e-4 1 $seed
  run b2048-lr8e-4 2048 8e-4 2 $seed
  run b2048-lr4e-4 2048 4e-4 2 $seed
done
