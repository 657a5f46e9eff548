# Two commands set up a fresh machine: `make demo` and `make test` (see README.md).
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
APT_PACKAGES := gcc-avr avr-libc binutils-avr simavr libsimavr-dev libelf-dev pkg-config

.PHONY: demo test venv test-venv system-packages bench datasets clean

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip

venv: $(BIN)/python
	$(BIN)/pip install --quiet -e .

test-venv: $(BIN)/python
	$(BIN)/pip install --quiet -e '.[test]'

# Debian packages the tests need (AVR toolchain and simulator for the generated C); only as root.
system-packages:
	@if [ "$$(id -u)" = "0" ] && command -v apt-get >/dev/null; then \
	  missing=""; for p in $(APT_PACKAGES); do dpkg -s $$p >/dev/null 2>&1 || missing="$$missing $$p"; done; \
	  if [ -n "$$missing" ]; then \
	    echo "installing:$$missing"; \
	    apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq $$missing >/dev/null; \
	  fi; \
	else echo "not root: skipping apt-get of $(APT_PACKAGES)"; fi

# The main job on the embedded default dataset: simulate, identify, calibrate, localize, codegen (into generated/demo/).
demo: venv
	$(BIN)/idtool simulate --scenario S8 --duration 30 --seed 2 -o generated/demo/S8.csv -o generated/demo/S8.log
	$(BIN)/idtool identify -o generated/demo/model.json
	$(BIN)/idtool calibrate --pfa 1e-6 --model generated/demo/model.json -o generated/demo/calibration.json
	$(BIN)/idtool localize --runs 4 --jobs 2 --model generated/demo/model.json --calibration generated/demo/calibration.json -o generated/demo/localization.json
	$(BIN)/idtool codegen --target avr --model generated/demo/model.json --calibration generated/demo/calibration.json --localization generated/demo/localization.json -o generated/demo/avr

test: test-venv system-packages
	$(BIN)/python -m pytest

# The anchors run in a venv of their own so that their pins never touch idtool's.
.venv-bench/bin/python:
	$(PYTHON) -m venv .venv-bench
	.venv-bench/bin/pip install --quiet sippy_unipi==1.0.1 filterpy==2.0.0

bench: venv .venv-bench/bin/python
	$(BIN)/python bench/run.py
	$(BIN)/python bench/identify.py --sippy-python .venv-bench/bin/python
	$(BIN)/python bench/calibrate.py --bench-python .venv-bench/bin/python
	$(BIN)/python bench/localize.py
	$(BIN)/python bench/codegen.py

# Regenerate the committed reference logs with the commands written in datasets/dc_motor/README.md.
datasets: venv
	grep '^    idtool simulate' datasets/dc_motor/README.md | sed 's|^    idtool|$(BIN)/idtool|' | sh -e

clean:
	rm -rf $(VENV) .pytest_cache
