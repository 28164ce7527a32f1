#!/usr/bin/env bash
# Train sparsepose on the bundled example with a CPU-sized budget, render a short sequence, and say
# where everything is. Usage: scripts/demo.sh [extra ns-train options]
set -euo pipefail
cd "$(dirname "$0")/.."
export PATH="$PWD/.venv/bin:$PATH"

OUT="${SPARSEPOSE_DEMO_OUT:-outputs/demo}"
STAMP="$(date +%Y%m%d-%H%M%S)"
STEPS="${SPARSEPOSE_DEMO_STEPS:-300}"

ns-train sparsepose \
  --output-dir "$OUT" --experiment-name fern --timestamp "$STAMP" \
  --max-num-iterations "$STEPS" --steps-per-save "$STEPS" --vis tensorboard \
  --pipeline.datamanager.train-num-rays-per-batch 1024 \
  --pipeline.model.log2-hashmap-size 16 \
  "$@" \
  sparsepose-data --data examples/fern --test-views 0 2 --train-views 3 --max-image-side 252

RUN="$OUT/fern/sparsepose/$STAMP"
ns-render interpolate --load-config "$RUN/config.yml" --pose-source eval \
  --interpolation-steps 4 --downscale-factor 2 --frame-rate 8 \
  --rendered-output-names rgb depth --output-format video --output-path "$RUN/renders/interpolate.mp4"
ns-eval --load-config "$RUN/config.yml" --output-path "$RUN/eval.json" --render-output-path "$RUN/eval_renders"

echo
echo "sparsepose demo finished. Outputs:"
echo "  run config + checkpoints : $RUN/config.yml, $RUN/nerfstudio_models/"
echo "  rendered video (rgb|depth): $RUN/renders/interpolate.mp4"
echo "  test-view metrics (PSNR/SSIM): $RUN/eval.json"
echo "  test-view renders        : $RUN/eval_renders/"
echo "  open the viewer          : .venv/bin/ns-viewer --load-config $RUN/config.yml"
