#!/usr/bin/env bash
# The mirror study in short GPU calls: each call collects the data on its own machine (nothing
# outlives a call), runs its shards of the study (experiments/mirror_shard.py) in DMBN_MIRROR_PROCS
# processes at once on the one GPU, and leaves the shard files and a log in <out dir>
# (shards.tgz: <workdir>/shards/*.json and the figures). Untar the calls' shards.tgz into one
# workdir here and merge: python -m experiments.mirror_merge --config=... --workdir=<it>.
#
#   PYTHONPATH=$PWD MUJOCO_GL=egl DMBN_MIRROR_PROCS=4 \
#       bash benchmarks/gpu_mirror_shards.sh <out dir> <size> <call c> <calls C> [--config.* ...]
#
# Call c of C runs shards (c*P + k)/(C*P) for k < P (P = DMBN_MIRROR_PROCS), one process each:
# every shard runs in exactly one call. size 'paper' also sets bfloat16 for both models.
# DMBN_MIRROR_BUDGET_S (default 520): the shards are stopped that many seconds after the start,
# and what finished is packed. A shard stopped before its shard file leaves its resumable run
# in <out dir>/runs_<k>/mirror_runs.tar.part* (experiments/mirror_pack.py, about 37 MB at paper
# size); a later call of the same shards with DMBN_MIRROR_RESUME=<a carried folder holding
# those parts, or runs_<k> folders of them> unpacks them after the collection and resumes them
# (a 50k-step shard on an H100: two calls).
# The workdir is the same path in every call (DMBN_MIRROR_WORKDIR, default /tmp/dmbn_mirror):
# a run's config records its dataset's path.
# CPU smoke (tiny, 2 calls x 3 processes): bash benchmarks/gpu_mirror_shards.sh /tmp/s tiny 0 2
set -euo pipefail

if [[ $# -lt 4 ]]; then
  echo "usage: $0 <out dir> <size> <call c> <calls C> [--config.* ...]" >&2
  exit 2
fi
OUT=$1 SIZE=$2 CALL=$3 CALLS=$4
shift 4
PY=${PYTHON:-python3}
PROCS=${DMBN_MIRROR_PROCS:-1}
BUDGET=${DMBN_MIRROR_BUDGET_S:-520}  # s from the start to the packing (a 9-minute call)
for v in "$PROCS" "$CALLS"; do
  if ! [[ $v =~ ^[1-9][0-9]*$ ]]; then
    echo "error: DMBN_MIRROR_PROCS and <calls> must be positive integers, got '$v'" >&2
    exit 2
  fi
done
if ! [[ $CALL =~ ^[0-9]+$ ]] || (( CALL >= CALLS )); then
  echo "error: <call> must be 0..$((CALLS - 1)), got '$CALL'" >&2
  exit 2
fi
mkdir -p "$OUT"
WORK=${DMBN_MIRROR_WORKDIR:-${TMPDIR:-/tmp}/dmbn_mirror}
RESUME=${DMBN_MIRROR_RESUME:-}
if [[ -n $RESUME && ! -d $RESUME ]]; then
  echo "error: DMBN_MIRROR_RESUME=$RESUME is not a folder" >&2
  exit 2
fi
mkdir -p "$WORK"
export PYTHONPATH="$PWD${PYTHONPATH:+:$PYTHONPATH}" PYTHONUNBUFFERED=1
export JAX_COMPILATION_CACHE_DIR=${JAX_COMPILATION_CACHE_DIR:-$WORK/jax_cache}
# Several processes share the GPU: memory on demand, not 75 % of it each.
export XLA_PYTHON_CLIENT_PREALLOCATE=${XLA_PYTHON_CLIENT_PREALLOCATE:-false}
flags=(--config="experiments/configs/mirror.py:$SIZE" --workdir="$WORK")
if [[ $SIZE == paper ]]; then
  flags+=(--config.models.image_joint.model.dtype=bfloat16
          --config.models.image_only.model.dtype=bfloat16)
fi
flags+=("$@")
LOG="$OUT/gpu_mirror_shards.log"
began=$(date +%s)
echo "call $CALL of $CALLS, $PROCS processes, flags: ${flags[*]:1}" | tee "$LOG"
"$PY" -m experiments.mirror_train "${flags[@]}" --kinds= >> "$LOG" 2>&1
echo "collected in $(( $(date +%s) - began )) s" | tee -a "$LOG"
if [[ -n $RESUME ]]; then  # the folder itself or its subfolders (an earlier call's runs_<k>)
  for d in "$RESUME" "$RESUME"/*/; do
    if [[ -f $d/mirror_runs.tar.part000 ]]; then
      "$PY" -m experiments.mirror_pack "${flags[@]}" --unpack="$d" 2>&1 | tee -a "$LOG"
    fi
  done
fi
# The shards stop (SIGTERM: a checkpoint is saved, the shard file is not written) when the
# call's budget runs out, so that what finished is always packed.
left=$(( BUDGET - ($(date +%s) - began) ))
if (( left < 30 )); then echo "error: no time left for the shards" | tee -a "$LOG"; exit 1; fi
pids=()
n=$(( CALLS * PROCS ))
for (( k = 0; k < PROCS; k++ )); do
  timeout "$left" "$PY" -m experiments.mirror_shard "${flags[@]}" \
    --shard="$(( CALL * PROCS + k ))/$n" > "$OUT/shard_$k.log" 2>&1 &
  pids+=($!)
done
status=0
for pid in "${pids[@]}"; do wait "$pid" || status=$?; done
echo "shards done in $(( $(date +%s) - began )) s (exit $status)" | tee -a "$LOG"
grep -h "^shard \|^mirror_shard" "$OUT"/shard_*.log | tee -a "$LOG" || true
tar czf "$OUT/shards.tgz" -C "$WORK" shards
if (( status != 0 )); then  # carry the stopped shards' runs to the next call
  for (( k = 0; k < PROCS; k++ )); do
    "$PY" -m experiments.mirror_pack "${flags[@]}" --shard="$(( CALL * PROCS + k ))/$n" \
      --pack_dir="$OUT/runs_$k" 2>&1 | tee -a "$LOG" || true
  done
fi
exit "$status"
