# The two commands of the README: `make demo` and `make test`. Both set up everything first.
# `make test` lists its 25 slowest tests, so the suite's time can be kept in check from any CI log.
.PHONY: setup demo test

setup:
	scripts/setup.sh

demo: setup
	scripts/demo.sh

test: setup
	.venv/bin/python -m pytest -q -ra --durations=25 tests
