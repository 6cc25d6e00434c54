# affinetrack developer commands. `make help` lists them.
PY ?= python3
PYLIB := $(shell $(PY) -c 'import sysconfig; print(sysconfig.get_config_var("LIBDIR"))')
export LD_LIBRARY_PATH := $(PYLIB):$(LD_LIBRARY_PATH)

.PHONY: help build-dev test test-rust test-python test-slow lint bench compare demo soak

help: ## show this help
	@grep -E '^[a-z-]+:.*## ' $(MAKEFILE_LIST) | awk -F':.*## ' '{printf "  make %-12s %s\n", $$1, $$2}'

build-dev: ## build the extension in place (release) for PYTHONPATH=python work
	cargo build --release --features extension-module
	cp target/release/libaffinetrack.so python/affinetrack/_core.abi3.so

test: test-rust test-python ## the suite: cargo test, then pytest on the installed package

# `--release` shares the dependencies maturin built for `pip install .` (same profile, and
# the release profile has no LTO, so nothing but pyo3 and proptest is compiled again).
test-rust: ## Rust unit and property tests; the fuzz at 100 cases (make test-slow: 300)
	PROPTEST_CASES=100 cargo test --release --lib --tests

test-slow: ## the Rust property tests and fuzz at their full case counts (~3x longer)
	cargo test --release --lib --tests

test-python: ## Python tests (needs `pip install '.[test]'` first)
	$(PY) -m pytest -q tests

lint: ## rustfmt, clippy, ruff
	cargo fmt --check
	cargo clippy --release --all-targets --features bench -- -D warnings
	ruff check python tests benches
	ruff format --check python tests benches

bench: ## criterion benches of the core against the 25 Hz budget
	cargo bench --features bench --bench core

compare: ## affinetrack vs OpenCV KLT on the built-in scene and ../shared/data
	$(PY) benches/compare.py

demo: ## the built-in demo
	affinetrack demo

soak: ## 100 000-frame soak: RSS and the track store stay bounded (benches/soak.py)
	$(PY) benches/soak.py
