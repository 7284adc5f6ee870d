#!/usr/bin/env bash
# GPU check of idapbc's batch engine and sweep (about 5-10 minutes on one GPU).
#
#   pip install -e . "jax[cuda12]"       # once, on the GPU machine
#   OUT=/some/dir bash benchmarks/gpu_check.sh
#   python benchmarks/gpu_check.py --dry-run    # on a CPU: checks the script against this idapbc
#
# Writes gpu_check.txt and gpu_check.json (and the sweep's summary.json / plots under sweep/)
# to $OUT if set, else to benchmarks/build/gpu_check/.  Exit status 1 if the GPU results
# disagree with simulate() or a diverging sample is not reported on its own.
set -uo pipefail
cd "$(dirname "$0")/.."
DEST="${OUT:-benchmarks/build/gpu_check}"
mkdir -p "$DEST"
LOG="$DEST/gpu_check.txt"
: > "$LOG"
{
    echo "== $(date -u) on $(hostname)"
    command -v nvidia-smi >/dev/null && nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv
    python -c "import jax; print('jax', jax.__version__, jax.devices())"
} 2>&1 | tee -a "$LOG"

status=0
timeout 480 python benchmarks/gpu_check.py --out "$DEST" 2>&1 | tee -a "$LOG" || status=1

# the same sweep on the JAX engine (vmapped diffrax, one chunk of 10 000 trajectories per call)
echo "== idapbc sweep on the GPU" | tee -a "$LOG"
rm -rf "$DEST/sweep"
( time timeout 240 idapbc sweep acrobot --controller ida-pbc --param friction=0:4 --n 20000 \
      --chunk-size 10000 --engine jax --out "$DEST/sweep" --no-progress ) 2>&1 | tee -a "$LOG" || status=1
exit $status
