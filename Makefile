# HAIL developer entry points. Every target sets up .venv first when needed (tools/setup_venv.sh).
# All ROS traffic stays on loopback unless you opt in (see docs/remote.md).
export ROS_AUTOMATIC_DISCOVERY_RANGE ?= LOCALHOST
VENV := .venv
PY := $(VENV)/bin/python
OUT ?= out/demo

.PHONY: setup test lint demo bench clean

setup:
	@bash tools/setup_venv.sh

lint: setup
	$(VENV)/bin/ruff check src test bench tools examples

test: lint
	$(PY) -m pytest $(PYTEST_ARGS)

# The main job: a short HAIL trial on the emulated bench (see the README); writes $(OUT)/bag and
# $(OUT)/report. A previous $(OUT) is moved aside, never overwritten.
demo: setup
	@if [ -e $(OUT) ]; then mv $(OUT) $(OUT).$$(date +%Y%m%d-%H%M%S); fi
	$(VENV)/bin/hail trial uuv_lwv_3kt_hail_demo --bench emulated --timing lockstep --duration 60 --out $(OUT)

bench: setup
	@for b in bench/bench_*.py; do echo "== $$b"; $(PY) $$b || exit 1; done

clean:
	rm -rf $(VENV) out build install log src/*/build src/*/*.egg-info
