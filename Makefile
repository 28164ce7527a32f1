# The two commands of the README: `make demo` and `make test`. Both set up everything first.
# `make test` (scripts/test.sh) runs the tests in parallel, then the serial ones, and lists the slowest
# of each part, so the suite's time can be kept in check from any CI log.
.PHONY: setup demo test

setup:
	scripts/setup.sh

demo: setup
	scripts/demo.sh

test: setup
	scripts/test.sh
