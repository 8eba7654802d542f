# shiftstack: `make demo` renders and denoises the built-in scene; `make test` runs every test.
# Both set up everything they need in .venv (Python packages and the compiled core).

PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
OUT ?= out/demo
OUT_BENCH ?= out/bench.json
DEMO_SCENE ?= grille
export VIRTUAL_ENV := $(abspath $(VENV))

.PHONY: all venv build demo test test-rust test-python bench bench-rust llvm clean help

all: demo

help:
	@echo "make demo   render $(DEMO_SCENE) (256x256, K=16 frames x 4 spp) and denoise it into $(OUT)/"
	@echo "make test   build, then run the Rust and Python tests"
	@echo "make bench  time the filter next to Open Image Denoise (writes $(OUT_BENCH))"
	@echo "make llvm   install Debian's libllvm19 (optional: Mitsuba's faster llvm_ad_rgb variant)"

$(VENV)/.deps: requirements.txt pyproject.toml
	@command -v cargo >/dev/null || { echo "error: cargo (Rust) is needed to build the core: https://rustup.rs" >&2; exit 1; }
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -r requirements.txt
	touch $@

venv: $(VENV)/.deps

# maturin builds the Rust core into python/shiftstack/_core and installs the package in
# editable mode; cargo's incremental build makes this quick when nothing changed.
build: venv
	$(VENV)/bin/maturin develop --release --quiet

demo: build
	$(VENV)/bin/shiftstack render $(DEMO_SCENE) --frames 16 --spp 4 --width 256 \
		--reference-spp 1024 --out $(OUT)/stack
	$(VENV)/bin/shiftstack denoise $(OUT)/stack --out $(OUT)/denoised.exr \
		--png $(OUT)/denoised.png --noisy-png $(OUT)/noisy.png
	@echo "wrote $(OUT)/noisy.png (plain average), $(OUT)/denoised.png, $(OUT)/denoised.exr"

test-rust:
	cargo test -p shiftstack-core --release --quiet

test-python: build
	$(PY) -m pytest -q

test: test-rust test-python

bench: build
	@mkdir -p $(dir $(OUT_BENCH))
	$(VENV)/bin/shiftstack bench --json $(OUT_BENCH)

bench-rust:
	cargo bench -p shiftstack-core --bench kernel

llvm:
	apt-get update -qq && apt-get install -y -qq libllvm19

clean:
	rm -rf $(VENV) target out python/shiftstack/_core*.so
