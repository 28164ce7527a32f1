#!/usr/bin/env bash
# The pose-free pipeline on the bundled example, with a CPU-sized budget: estimate the poses of the
# 3 training photos, train sparsepose, place the 2 held-out photos by aligning to the example's ground
# truth, render a short RGB + depth video, evaluate the held-out views, say where everything is.
# Usage: scripts/demo.sh [extra ns-train options]
set -euo pipefail
cd "$(dirname "$0")/.."
export PATH="$PWD/.venv/bin:$PATH"
# Many small tensor operations: one thread per process is faster on a small CPU.
export OMP_NUM_THREADS="${OMP_NUM_THREADS:-1}"
# nerfstudio's commands import code that torch warns about before they load the plugin (which then
# silences the rest in-process): the same narrow filters from the start; the caller's own come last and win.
PYTHONWARNINGS="$(python sparsepose_method/quiet_warnings.py)${PYTHONWARNINGS:+,$PYTHONWARNINGS}"
export PYTHONWARNINGS

OUT="${SPARSEPOSE_DEMO_OUT:-outputs/demo}"
STAMP="$(date +%Y%m%d-%H%M%S)"
STEPS="${SPARSEPOSE_DEMO_STEPS:-600}"

ns-train sparsepose \
  --output-dir "$OUT" --experiment-name fern --timestamp "$STAMP" \
  --max-num-iterations "$STEPS" --steps-per-save "$STEPS" --vis tensorboard \
  --pipeline.progress-eval-points 3 \
  --pipeline.datamanager.train-num-rays-per-batch 1024 \
  "$@" \
  sparsepose-data --data examples/fern/images --test-poses-from examples/fern --test-views 0 2 \
  --max-image-side 252

RUN="$OUT/fern/sparsepose/$STAMP"
DEPTH_RANGE=$(sparsepose-export depth-range --load-config "$RUN/config.yml" | tail -n 1)
# shellcheck disable=SC2086
ns-render interpolate --load-config "$RUN/config.yml" --pose-source train \
  --interpolation-steps 6 --frame-rate 12 --rendered-output-names rgb depth \
  --colormap-options.colormap turbo $DEPTH_RANGE --output-format video --output-path "$RUN/renders/interpolate.mp4"
ns-eval --load-config "$RUN/config.yml" --output-path "$RUN/eval.json" --render-output-path "$RUN/eval_renders"
sparsepose-eval-nvs --load-config "$RUN/config.yml" --refine-steps 100 --json "$RUN/eval_pose_free.json"

echo
echo "sparsepose demo finished. Outputs:"
echo "  scene prior (poses, depth, cloud) : examples/fern/images/.sparsepose/"
echo "  run config, plan, checkpoints     : $RUN/config.yml, $RUN/plan.json, $RUN/nerfstudio_models/"
echo "  error against training time       : $RUN/progress.csv"
echo "  rendered video (rgb | depth)      : $RUN/renders/interpolate.mp4"
echo "  held-out metrics (ns-eval)        : $RUN/eval.json, renders in $RUN/eval_renders/"
echo "  held-out metrics, pose-free protocol with and without test-time pose refinement: $RUN/eval_pose_free.json"
echo "  open the viewer                   : .venv/bin/ns-viewer --load-config $RUN/config.yml"
