# Everything a fresh clone needs: `make pipeline` and `make test`.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
PROFILE ?= tiny
export MUJOCO_GL ?= egl

.PHONY: pipeline test bench lint screenshot clean-venv

# The venv is rebuilt when missing or when the dependency list or the pins change.
$(STAMP): pyproject.toml constraints.txt
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -c constraints.txt -e ".[dev,ray]"
	touch $(STAMP)

pipeline: $(STAMP)
	$(BIN)/xskill run --profile $(PROFILE)
	@echo "look at it: $(BIN)/xskill viz --run latest"

test: $(STAMP)
	$(BIN)/python -m pytest

bench: $(STAMP)
	$(BIN)/python bench/run_all.py

lint: $(STAMP)
	$(BIN)/ruff check xskill tests bench

# docs/viz.png: the recording of runs/latest in Rerun's web viewer, in headless Chromium (Debian's
# package driven by Playwright for Python; no browser download).
RRD ?= runs/latest/viz.rrd
screenshot: $(STAMP)
	test -x /usr/bin/chromium || (apt-get update && apt-get install -y chromium)
	$(BIN)/python -c "import playwright" 2>/dev/null || $(BIN)/python -m pip install --quiet playwright
	test -f $(RRD) || $(BIN)/xskill viz --run latest --save $(RRD)
	$(BIN)/python bench/screenshot.py $(RRD) --out docs/viz.png

clean-venv:
	rm -rf $(VENV)
