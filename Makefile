# rowsight-ecu: `make demo` runs the main job, `make test` runs the whole test suite.
# Both create .venv and install the project first.

PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed-stamp

.PHONY: demo test test-unit test-vcan firmware toolchain testtools bench clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[test]'
	touch $@

demo: $(STAMP)
	$(BIN)/ecu simulate

# The AVR toolchain and simavr for the firmware tests (installed with apt when root).
toolchain:
	@if [ -x tools/install-avr-toolchain ]; then tools/install-avr-toolchain || \
	  echo "make: AVR toolchain missing and not root: firmware tests will be skipped"; fi

# Command-line tools the tests use (tshark for the bus-log check, chromium for the UI browser
# test), with apt when root.
testtools:
	@tools/install-test-tools || echo "make: tshark or chromium missing and not root: the tests that need them will be skipped"

test: $(STAMP) toolchain testtools
	$(BIN)/python -m pytest

test-unit: $(STAMP)
	$(BIN)/python -m pytest tests/unit

test-vcan: $(STAMP)
	$(BIN)/python -m pytest -p no:cacheprovider tests/vcan

firmware: toolchain
	$(MAKE) -C firmware

clean:
	rm -rf build firmware/build .pytest_cache
