# affinetrack developer commands. `make help` lists them.
# The Rust core builds and tests without Python (pyo3/numpy are behind the `python`
# feature, which maturin and build-dev switch on), so no LD_LIBRARY_PATH is needed.
PY ?= python3

.PHONY: help build-dev test test-rust test-python test-slow test-explore lint bench compare demo soak docs

help: ## show this help
	@grep -E '^[a-z-]+:.*## ' $(MAKEFILE_LIST) | awk -F':.*## ' '{printf "  make %-12s %s\n", $$1, $$2}'

build-dev: ## build the extension in place (release) for PYTHONPATH=python work
	cargo build --release --features extension-module
	cp target/release/libaffinetrack.so python/affinetrack/_core.abi3.so

# The Rust tests compile and run beside pytest (the two overlap where pytest waits on
# subprocesses, Ray or I/O; ~10 s less than one after the other on 2 cores); cargo's
# output is printed after pytest's, and the target fails if either fails.
test: ## the suite: cargo test beside pytest on the installed package
	@t0=$$(date +%s); log=$$(mktemp); \
	( $(MAKE) --no-print-directory test-rust > $$log 2>&1; echo $$? > $$log.rc ) & \
	$(MAKE) --no-print-directory test-python; py=$$?; wait; \
	echo "--- make test-rust (ran beside pytest) ---"; cat $$log; rs=$$(cat $$log.rc); \
	rm -f $$log $$log.rc; echo "make test: pytest exit $$py, cargo test exit $$rs, $$(( $$(date +%s) - t0 )) s"; \
	[ $$py -eq 0 ] && [ $$rs -eq 0 ]

# `--release` shares the dependencies maturin built for `pip install .` (same profile, and
# the release profile has no LTO); the core needs no Python, so pyo3 is not built again.
test-rust: ## Rust unit and property tests (pure Rust; the fuzz is in make test-slow)
	cargo test --release --lib

test-slow: ## Rust unit and property tests plus the 300-case fuzz (tests/fuzz_core.rs)
	cargo test --release --lib --tests

test-explore: ## the Python suite with fresh random property examples (make test repeats fixed ones)
	HYPOTHESIS_PROFILE=explore $(PY) -m pytest -q -n auto --dist worksteal tests

# worksteal: an idle worker takes tests still queued on the other, so the suite does not
# end waiting for one worker's last long tests (parity, goldens, batch).
test-python: ## Python tests, one worker per core (needs `pip install '.[test]'` first)
	$(PY) -m pytest -q -n auto --dist worksteal tests

lint: ## rustfmt, clippy (core, and with the bindings), ruff
	cargo fmt --check
	cargo clippy --release --all-targets -- -D warnings
	cargo clippy --release --lib --features python -- -D warnings
	$(PY) -m ruff check python tests benches
	$(PY) -m ruff format --check python tests benches

bench: ## criterion benches of the core against the 25 Hz budget
	cargo bench --bench core

compare: ## affinetrack vs OpenCV KLT on the built-in scene and ../shared/data
	$(PY) benches/compare.py

demo: ## the built-in demo
	affinetrack demo

soak: ## 100 000-frame soak: RSS and the track store stay bounded (benches/soak.py)
	$(PY) benches/soak.py

docs: ## regenerate the README's tables, docs/compare.md, the sensitivity table, docs/egomotion.md, docs/demo_report.png
	$(PY) benches/compare.py --docs
	$(PY) benches/sensitivity.py --docs
	$(PY) benches/egomotion.py --docs
	rm -rf compare-out/demo && affinetrack demo --out compare-out/demo
	cp compare-out/demo/report.png docs/demo_report.png
