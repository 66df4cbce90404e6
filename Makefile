# The two commands of the README: `make demo` (the main job) and `make test`.
# Each creates .venv if missing and installs the package (which compiles the
# C library through cffi) before running.
PYTHON ?= python3
VENV   := .venv
VPY    := $(VENV)/bin/python
STAMP  := $(VENV)/.installed
CSRC   := $(shell find refsolver/csrc -name '*.c' -o -name '*.h')
PYTEST_ARGS ?=
# the default suite on two pytest-xdist workers (one file per worker at a
# time, so each file's module fixtures run once; tests/conftest.py gives each
# worker one OpenMP thread): measured in docs/testing.md
XDIST := -n 2 --dist loadfile

.PHONY: demo demo-quick demo-cloud demo-faded test test-slow bench install clean

demo: $(STAMP)
	$(VENV)/bin/clustertrace demo --out out

demo-quick: $(STAMP)
	$(VENV)/bin/clustertrace demo --out out --quick

# the earlier, smaller default run (docs/default-problem.md)
demo-cloud: $(STAMP)
	$(VENV)/bin/clustertrace demo --out out --run cloud

# the default run's region with faces that fade out (docs/default-problem.md)
demo-faded: $(STAMP)
	$(VENV)/bin/clustertrace demo --out out --run faded

test: $(STAMP)
	$(VPY) -m pytest $(XDIST) $(PYTEST_ARGS)

# the larger runs, kept out of `make test`
test-slow: $(STAMP)
	$(VPY) -m pytest -m slow $(PYTEST_ARGS)

bench: $(STAMP)
	for b in benchmarks/bench_*.py; do $(VPY) $$b || exit 1; done

install: $(STAMP)

$(STAMP): pyproject.toml setup.py refsolver/_build_ffi.py $(CSRC)
	test -x $(VPY) || $(PYTHON) -m venv $(VENV)
	$(VPY) -m pip install --quiet --disable-pip-version-check -e '.[test,bench]'
	touch $(STAMP)

clean:
	rm -rf $(VENV) build *.egg-info refsolver/_refsolver.* out
	find refsolver/csrc -name '*.o' -delete
