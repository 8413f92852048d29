# Two entry points for a new user: `make run` (main job) and `make test` (test suite).
# Both create the virtual environment and build the ROS 2 interfaces on first use.
PYTHON ?= python3.11
VENV := .venv
PY := $(VENV)/bin/python
DEPS_STAMP := $(VENV)/.deps-installed
MSGS_STAMP := $(VENV)/.msgs-built
MSGS_SRC := $(wildcard msgs_spec/*.xml msgs_spec/CMakeLists.txt msgs_spec/msg/*.msg)
RUN_ARGS ?=

.PHONY: run test setup bench clean-venv

run: setup
	$(PY) scripts/main.py $(RUN_ARGS)

test: setup
	$(PY) -m pytest -q --durations=15 -m "" tests

setup: $(MSGS_STAMP)

$(DEPS_STAMP): requirements.txt pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	rm -f $(VENV)/lib/python*/site-packages/coverage_project.pth     # the old sys.path hook, no longer written
	$(PY) -m pip install -q -r requirements.txt     # pip install -e .[build,test]: packages + commands
	touch $@

$(MSGS_STAMP): $(DEPS_STAMP) $(MSGS_SRC) scripts/build_msgs.sh
	bash scripts/build_msgs.sh $(VENV)
	touch $@

bench: setup
	$(PY) scripts/bench_geometry.py

clean-venv:
	rm -rf $(VENV) build/msgs_spec
