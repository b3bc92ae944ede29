#!/usr/bin/env bash
# A paper-size sweep in short GPU calls: each call imports the published data on its own machine
# (nothing outlives a call), runs its shards of the sweep in DMBN_SWEEP_PROCS processes at once on
# the one GPU, and leaves the shard files and a log per process in <out dir> (shards.tgz:
# <workdir>/<sweep>/shards/*.json). Untar the calls' shards.tgz into <workdir>/<sweep> here and
# merge: python -m experiments.exp_<sweep> --workdir=<workdir> --merge (same --config flags).
#
# DMBN_SWEEP picks the sweep (default missing_modality), its shards:
#   missing_modality  5.2  one per model kind, training-set size and seed (30 at paper size)
#   horizon           5.3  one per model kind (dmbn-all, mvae-all: 2)
#   long_term         5.1  one (its one DMBN)
#   ablation          the ablation, one per variant (9 at paper size)
#
#   PYTHONPATH=$PWD MUJOCO_GL=egl DMBN_SWEEP=horizon DMBN_SWEEP_PROCS=2 \
#     bash benchmarks/gpu_sweep_shards.sh <data2020 dir> <out dir> <size> <call c> <calls C> \
#     [--config.* / command flags ...]
#
# Call c of C runs shards (c*P + k)/(C*P) for k < P (P = DMBN_SWEEP_PROCS), one process each:
# every shard runs in exactly one call. size 'paper' also sets bfloat16 for the DMBN.
# DMBN_SWEEP_BUDGET_S (default 520): the shards are stopped that many seconds after the start
# (a stopped shard leaves no file: a later call with the same c reruns it), and what finished
# is packed. CPU smoke (tiny): bash benchmarks/gpu_sweep_shards.sh <data2020> /tmp/s tiny 0 2
set -euo pipefail

if [[ $# -lt 5 ]]; then
  echo "usage: $0 <data2020 dir> <out dir> <size> <call c> <calls C> [--config.* ...]" >&2
  exit 2
fi
DATA=$1 OUT=$2 SIZE=$3 CALL=$4 CALLS=$5
shift 5
PY=${PYTHON:-python3}
SWEEP=${DMBN_SWEEP:-missing_modality}
case $SWEEP in
  missing_modality | horizon | long_term | ablation) ;;
  *)
    echo "error: DMBN_SWEEP must be missing_modality, horizon, long_term or ablation, got '$SWEEP'" >&2
    exit 2
    ;;
esac
CMD=experiments.exp_$SWEEP
PROCS=${DMBN_SWEEP_PROCS:-1}
BUDGET=${DMBN_SWEEP_BUDGET_S:-520}  # s from the start to the packing (a 9-minute call)
if [[ ! -d "$DATA" ]]; then
  echo "error: published data folder $DATA does not exist" >&2
  exit 2
fi
for v in "$PROCS" "$CALLS"; do
  if ! [[ $v =~ ^[1-9][0-9]*$ ]]; then
    echo "error: DMBN_SWEEP_PROCS and <calls> must be positive integers, got '$v'" >&2
    exit 2
  fi
done
if ! [[ $CALL =~ ^[0-9]+$ ]] || (( CALL >= CALLS )); then
  echo "error: <call> must be 0..$((CALLS - 1)), got '$CALL'" >&2
  exit 2
fi
mkdir -p "$OUT"
WORK=${DMBN_SWEEP_WORKDIR:-$(mktemp -d "${TMPDIR:-/tmp}/dmbn_sweep.XXXXXX")}
mkdir -p "$WORK"
export PYTHONPATH="$PWD${PYTHONPATH:+:$PYTHONPATH}" PYTHONUNBUFFERED=1
export DMBN_REFERENCE_DATA=$DATA
export JAX_COMPILATION_CACHE_DIR=${JAX_COMPILATION_CACHE_DIR:-$WORK/jax_cache}
# Several processes share the GPU: memory on demand, not 75 % of it each.
export XLA_PYTHON_CLIENT_PREALLOCATE=${XLA_PYTHON_CLIENT_PREALLOCATE:-false}
flags=(--config="experiments/configs/experiments.py:$SIZE" --workdir="$WORK")
if [[ $SIZE == paper ]]; then
  flags+=(--config.dmbn.model.dtype=bfloat16)
fi
flags+=("$@")
LOG="$OUT/gpu_sweep_shards.log"
began=$(date +%s)
echo "$SWEEP: call $CALL of $CALLS, $PROCS processes, flags: ${flags[*]}" | tee "$LOG"
# --list imports the published data into <workdir>/data once, before the processes start.
"$PY" -m "$CMD" "${flags[@]}" --list >> "$LOG" 2>&1
echo "data ready in $(( $(date +%s) - began )) s" | tee -a "$LOG"
left=$(( BUDGET - ($(date +%s) - began) ))
if (( left < 30 )); then echo "error: no time left for the shards" | tee -a "$LOG"; exit 1; fi
pids=()
n=$(( CALLS * PROCS ))
for (( k = 0; k < PROCS; k++ )); do
  timeout "$left" "$PY" -m "$CMD" "${flags[@]}" \
    --shard="$(( CALL * PROCS + k ))/$n" > "$OUT/shard_$k.log" 2>&1 &
  pids+=($!)
done
status=0
for pid in "${pids[@]}"; do wait "$pid" || status=$?; done
echo "shards done in $(( $(date +%s) - began )) s (exit $status)" | tee -a "$LOG"
grep -h "^shard \|^exp_$SWEEP" "$OUT"/shard_*.log | tee -a "$LOG" || true
tar czf "$OUT/shards.tgz" -C "$WORK/$SWEEP" shards
exit "$status"
