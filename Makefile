# affinetrack developer commands. `make help` lists them.
# The Rust core builds and tests without Python (pyo3/numpy are behind the `python`
# feature, which maturin and build-dev switch on), so no LD_LIBRARY_PATH is needed.
PY ?= python3

.PHONY: help build-dev test test-rust test-python test-slow test-explore lint bench compare demo soak docs docs-main docs-tables docs-options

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

# Every generated table after a change of the defaults: `make -j2 docs` runs docs-main
# first and alone (benches/compare.py's frame rates: the KLT uses OpenCV's two threads, and
# beside another process it loses most of its speed), then docs-tables beside docs-options
# (each writes its own files; docs-tables writes docs/benchmarks.md's sections one after
# the other; docs-options reads docs/compare.md). Prose figures in README.md and
# docs/*.md are not generated: check them against the tables.
docs: docs-main docs-tables docs-options ## regenerate every generated table and page (make -j2 docs: docs-main alone, then docs-tables beside docs-options)

docs-main: ## README's tables, docs/compare.md, continuity, membership, ego-motion, object fovea, docs/demo_report.png
	$(PY) benches/compare.py --docs
	$(PY) benches/continuity.py --docs
	$(PY) benches/membership.py --docs
	$(PY) benches/egomotion.py --docs
	$(PY) benches/object_fovea.py --workers 1 --docs
	rm -rf compare-out/demo && affinetrack demo --out compare-out/demo
	cp compare-out/demo/report.png docs/demo_report.png

docs-tables: docs-main ## docs/benchmarks.md: the sensitivity table, the rank recheck and every sweep
	$(PY) benches/sensitivity.py --docs
	$(PY) benches/rank_recheck.py --docs
	$(PY) benches/sweep.py --param coherence_px --values 0,1,2,3 --docs
	$(PY) benches/sweep.py --param background_keep_px --values 0,0.5,1,2 --docs
	$(PY) benches/sweep.py --param robust_fit_residual --values 0,1.5,3,6 --docs
	$(PY) benches/sweep.py --param refine_blend --values 0.2,0.3,0.5,1 --docs
	$(PY) benches/sweep.py --param patch_size --values 7,9,11,13 --docs
	$(PY) benches/sweep.py --param harris_sigma_d --values 0.7,1.0,1.5 --docs
	$(PY) benches/sweep.py --param harris_sigma_i --values 1.0,1.5,2.0 --docs
	$(PY) benches/sweep.py --param admit_frames --values 2,3,4,5 --docs
	$(PY) benches/sweep.py --param admit_chi2 --values 0.5,1,2 --docs
	$(PY) benches/sweep.py --param refine_drop_window --values 0,13,15,17,19 --docs

# One option beside the defaults: the whole comparison with it, then the page's tables
# from that run and docs/compare.md (benches/side_by_side.py; refine_table.py for refine.md).
# $(call option_page,KEY=VALUE,marker,page,label): docs/page.md from docs/page_compare.md.
OPTION = $(PY) benches/compare.py --repeat 1 --config
define option_page
	$(OPTION) $(1) --out compare-out/$(2)
	cp compare-out/$(2)/compare.md docs/$(3)_compare.md
	$(PY) benches/side_by_side.py --other docs/$(3)_compare.md --doc docs/$(3).md --marker $(2) --default-label "defaults" --other-label "$(4)"
endef
docs-options: docs-main ## the option pages: docs/refine.md, new_track_search.md, refine_blend.md, search_running_mean.md, coherence.md, refine_drop.md
	$(OPTION) refine_window=0 --out compare-out/refine0
	cp compare-out/refine0/compare.md docs/refine_compare.md
	$(PY) benches/refine_table.py
	$(call option_page,search_new_tracks=false,newsearch,new_track_search,search_new_tracks False)
	$(call option_page,refine_blend=1,blend,refine_blend,refine_blend 1)
	$(call option_page,search_running_mean=true,runningmean,search_running_mean,search_running_mean)
	$(call option_page,coherence_px=0,coherence,coherence,coherence_px 0)
	$(call option_page,refine_drop=false,refinedrop,refine_drop,refine_drop False)
