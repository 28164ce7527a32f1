#!/usr/bin/env bash
# `make test`: the suite on every core this process may use. Tests marked `serial` (they compare
# training time with a budget, or drive a browser with timeouts) would be disturbed by a neighbour, so
# the others run first, in parallel (pytest-xdist, one torch thread per worker), and the serial ones
# after, alone. Arguments replace the default `tests` in both runs (e.g. one file). Exit status: the
# first failing run's; a run that selects no test counts as passed.
set -uo pipefail
cd "$(dirname "$0")/.."
workers="${SPARSEPOSE_TEST_WORKERS:-$(nproc)}"
targets=("$@")
[ "${#targets[@]}" -eq 0 ] && targets=(tests)
status=0
run() {
  "$@"
  local code=$?
  [ "$code" -eq 5 ] && code=0  # pytest: no test selected
  [ "$status" -eq 0 ] && status=$code
}
echo "sparsepose tests: parallel part on $workers worker(s)"
run env OMP_NUM_THREADS=1 .venv/bin/python -m pytest -q -ra --durations=15 -n "$workers" -m "not serial" "${targets[@]}"
echo "sparsepose tests: serial part"
run .venv/bin/python -m pytest -q -ra --durations=10 -m serial "${targets[@]}"
exit "$status"
