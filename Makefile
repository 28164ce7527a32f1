# The two commands of the README: `make demo` and `make test`. Both set up everything first.
.PHONY: setup demo test

setup:
	scripts/setup.sh

demo: setup
	scripts/demo.sh

test: setup
	.venv/bin/python -m pytest -q -ra tests
