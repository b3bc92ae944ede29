#!/usr/bin/env bash
# The paper-size quality check in one GPU call: does the paper-size DMBN, trained with our recipe, beat
# template matching (pixel-NN / latent-NN retrieval) on the published test split?
#
#   PYTHONPATH=$PWD bash benchmarks/gpu_quality.sh <data2020 dir> <report dir> \
#       [train_seconds=330] [steps=20000] [extra --config.* flags ...]
#
# From a source tree's root: imports the published data (<data2020 dir>, the raw folder with
# <demo>/<action>/) into a scratch workdir, trains the paper config (experiments/configs/dmbn.py:
# 128x128, the recipe, bfloat16, s2d decoder tail and encoder stem) for `steps` steps or until
# `train_seconds` of wall time (compiles included) have passed, whichever comes first (the
# cosine decay is laid out over `steps`; stopping early leaves it undecayed, and the report says
# at which step it stopped), restores the best validation checkpoint and evaluates it on val and
# test conditioned on ONE image just before contact (experiments/exp_ablation.py, variant
# 'recipe'). Prints and writes <report dir>/gpu_quality.md: DMBN vs pixel-NN vs latent-NN vs the
# training mean, image and joint MSE (mean ± sd over episodes) on val and test, and in how many
# test episodes each beats pixel-NN. Refuses a report dir that already holds a report.
# CPU smoke (tiny model, seconds): DMBN_QUALITY_CONFIG=tiny bash benchmarks/gpu_quality.sh ...
set -euo pipefail

if [[ $# -lt 2 ]]; then
  echo "usage: $0 <data2020 dir> <report dir> [train_seconds] [steps] [--config.* ...]" >&2
  exit 2
fi
DATA=$1
OUT=$2
SECONDS_BUDGET=${3:-330}
STEPS=${4:-20000}
shift $(( $# < 4 ? $# : 4 ))
PY=${PYTHON:-python3}
VARIANT=${DMBN_QUALITY_CONFIG:-paper}

if [[ ! -d "$DATA" ]]; then
  echo "error: published data folder $DATA does not exist" >&2
  exit 2
fi
if [[ -e "$OUT/gpu_quality.md" ]]; then
  echo "error: $OUT/gpu_quality.md exists; give another report dir" >&2
  exit 2
fi
mkdir -p "$OUT"
WORK=$(mktemp -d "${TMPDIR:-/tmp}/dmbn_quality.XXXXXX")
LOG="$OUT/gpu_quality.log"
export PYTHONPATH="$PWD${PYTHONPATH:+:$PYTHONPATH}"
export JAX_COMPILATION_CACHE_DIR=${JAX_COMPILATION_CACHE_DIR:-$WORK/jax_cache}

flags=(
  --workdir="$WORK"
  --config="experiments/configs/experiments.py:$VARIANT"
  --variants=recipe
  --train_steps="$STEPS"
  --config.dmbn.data.source=reference
  --config.dmbn.data.reference_src="$DATA"
  --config.dmbn.train.time_limit_s="$SECONDS_BUDGET"
  --config.dmbn.train.progress=False
)
if [[ $VARIANT == paper ]]; then
  flags+=(
    --config.dmbn.model.dtype=bfloat16
    --config.dmbn.model.upsample_conv=s2d
    --config.dmbn.model.encoder_stem=s2d
    --config.dmbn.train.eval_every=2500
    --config.dmbn.train.checkpoint_every=2500
  )
fi
flags+=("$@")

start=$(date +%s)
set +e
"$PY" -m experiments.exp_ablation "${flags[@]}" 2>&1 | tee "$LOG"
rc=${PIPESTATUS[0]}
set -e
wall=$(( $(date +%s) - start ))
run="$WORK/ablation/recipe"
table="$WORK/results/ablation/ablation.md"

{
  echo "# Paper-size DMBN vs retrieval on the published data"
  echo
  echo "- command: \`bash benchmarks/gpu_quality.sh <data2020> <out> $SECONDS_BUDGET $STEPS $*\`"
  echo "- commit: $(git rev-parse --short HEAD 2>/dev/null || echo unknown); exit status $rc; wall ${wall} s"
  echo "- device: $("$PY" -c 'import jax; d = jax.devices()[0]; print(d.platform, d.device_kind)' 2>/dev/null || echo unknown)"
  echo "- trained: $(grep -o 'stopped at step [0-9]* of [0-9]*' "$LOG" | tail -1 || true)" \
    "$(ls "$run/checkpoints" 2>/dev/null | tr '\n' ' ' | sed 's/^/checkpoints at steps /')" \
    "$(ls "$run/best" 2>/dev/null | tr '\n' ' ' | sed 's/^/; best (by val loss) at step /')"
  echo "- train.time_limit_s $SECONDS_BUDGET (from the loop's start, compiles included), steps $STEPS"
  echo "- query: ONE image just before contact -> the whole trajectory; image MSE per pixel value"
  echo "  in [0, 1], joint MSE per value (rad); mean ± sd over episodes; '< pixel-NN': test episodes"
  echo "  in which the row's error is below pixel-NN's. Chosen on val, test reported."
  echo
  if [[ -f $table ]]; then cat "$table"; else echo "no table: the run failed (see gpu_quality.log)"; fi
  echo
  echo "## last validation records of the run"
  echo
  echo '```'
  grep '"split": "val"' "$run/metrics.jsonl" 2>/dev/null | tail -3 || true
  echo '```'
} > "$OUT/gpu_quality.md.tmp"
mv "$OUT/gpu_quality.md.tmp" "$OUT/gpu_quality.md"
cat "$OUT/gpu_quality.md"
exit "$rc"
