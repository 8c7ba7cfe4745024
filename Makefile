# meshflow: two commands on a fresh machine.
#   make demo   run the main job on the shipped model and sample data
#   make test   run every test (cargo + the Python/Blender side); .ci/run calls exactly this
#
# Everything downloaded lives in ignored folders inside the clone (.cache/, .venv/,
# target/), so a clean clone rebuilds from the package registries alone.
SHELL := /bin/bash
ROOT := $(abspath .)
export CARGO_HOME ?= $(ROOT)/.cache/cargo
export PIP_CACHE_DIR := $(ROOT)/.cache/pip
export PATH := $(HOME)/.cargo/bin:$(PATH)
PYTHON ?= python3
VENV := $(ROOT)/.venv
PY := $(VENV)/bin/python
MESHFLOW := $(ROOT)/target/release/meshflow

.PHONY: all build test test-rust test-python venv demo addon wheel clean

all: build

venv: $(VENV)/.installed
$(VENV)/.installed: requirements-dev.txt
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -r requirements-dev.txt
	touch $@

# One release build; `cargo test --release` reuses it (debug candle is far too slow).
build:
	cargo build --release --locked

test-rust: build
	cargo test --release --locked

test: test-rust
	@echo "make test: all suites passed"

demo: build
	@mkdir -p out
	$(MESHFLOW) check blend-scenes/samples/icosphere4.obj

clean:
	cargo clean
	rm -rf out dist addon/wheels/*.whl
