# Two commands set up a fresh machine: `make demo` and `make test` (see README.md).
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
APT_PACKAGES := gcc-avr avr-libc binutils-avr simavr libsimavr-dev libelf-dev pkg-config chromium gcc-arm-none-eabi

.PHONY: demo test venv test-venv system-packages bench datasets reference clean

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip

venv: $(BIN)/python
	$(BIN)/pip install --quiet -e .

test-venv: $(BIN)/python
	$(BIN)/pip install --quiet -e '.[test]'

# Debian packages the tests need (AVR toolchain and simulator for the generated C, the Arm
# cross-compiler for --target cortex-m, headless Chromium for the report); only as root.
system-packages:
	@if [ "$$(id -u)" = "0" ] && command -v apt-get >/dev/null; then \
	  missing=""; for p in $(APT_PACKAGES); do dpkg -s $$p >/dev/null 2>&1 || missing="$$missing $$p"; done; \
	  if [ -n "$$missing" ]; then \
	    echo "installing:$$missing"; \
	    apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq $$missing >/dev/null; \
	  fi; \
	else echo "not root: skipping apt-get of $(APT_PACKAGES)"; fi

# The main job on the embedded default dataset: the whole pipeline into generated/demo/, then an
# attacked log (S8, external controller attack) through the IDS.
demo: venv
	$(BIN)/idtool pipeline --out generated/demo --runs 4 --jobs 2
	$(BIN)/idtool simulate --scenario S8 --duration 30 --seed 2 -o generated/demo/S8.csv -o generated/demo/S8.log
	$(BIN)/idtool detect generated/demo/S8.log --calibration generated/demo/calibration.json --model generated/demo/model.json --localization generated/demo/localization.json

# ruff (configured in pyproject.toml) first: a finding fails the run before the suite starts.
# The suite on two workers, a test file each at a time (a file's fixtures are built once), the
# longest files first (tests/conftest.py).
test: test-venv system-packages
	$(BIN)/ruff check .
	$(BIN)/python -m pytest -n 2 --dist loadfile --no-loadscope-reorder

# The anchors run in a venv of their own so that their pins never touch idtool's.
.venv-bench/bin/python:
	$(PYTHON) -m venv .venv-bench
	.venv-bench/bin/pip install --quiet sippy_unipi==1.0.1 filterpy==2.0.0

bench: venv .venv-bench/bin/python
	$(BIN)/python bench/run.py
	$(BIN)/python bench/identify.py --sippy-python .venv-bench/bin/python
	$(BIN)/python bench/lane_keeping.py --sippy-python .venv-bench/bin/python
	$(BIN)/python bench/calibrate.py --bench-python .venv-bench/bin/python
	$(BIN)/python bench/localize.py
	$(BIN)/python bench/codegen.py
	$(BIN)/python bench/codegen.py --system lane_keeping
	-$(BIN)/python bench/monitor_soak.py  # these two exit 1 when a goal is missed: the rest still runs
	-$(BIN)/python bench/clocks.py
	$(BIN)/python bench/reader.py
	$(BIN)/python bench/model_testbed.py
	$(BIN)/python bench/assess.py
	$(BIN)/python bench/stealth.py
	$(BIN)/python bench/red_team.py
	$(BIN)/python bench/real_attacks.py
	$(BIN)/python bench/startup.py
	$(BIN)/python bench/measurements.py
	$(BIN)/python bench/check.py || true  # lists the figures that miss their goals

# Regenerate the committed reference logs with the commands written in datasets/*/README.md.
datasets: venv
	grep -h "^    idtool simulate" datasets/*/README.md | sed "s|^    idtool|$(BIN)/idtool|" | sh -e

# Rewrite docs/reference/cli.md from the parsers (tests/test_reference.py holds the page to them).
reference: venv
	$(BIN)/python docs/reference/write_cli.py

clean:
	rm -rf $(VENV) .pytest_cache
