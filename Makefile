# The two commands of the README: `make demo` and `make test`. Both set up .venv on first use.
VENV ?= .venv
# .venv's interpreter: the distribution's /usr/bin/python3 when it is 3.11 or newer (Debian's optimised build, the
# interpreter linked into its executable: pure Python ran 1.36x faster here than in pyenv's default source build,
# and the pipeline's CPU per frame fell 7%, README "Dependencies"), else the python3 on PATH. A .venv made with
# another one is kept (setup says so); `make clean setup` remakes it.
ifeq ($(origin PYTHON),undefined)
PYTHON := $(shell /usr/bin/python3 -c 'import sys; sys.exit(sys.version_info < (3, 11))' 2>/dev/null \
	&& echo /usr/bin/python3 || echo python3)
endif
PY := $(VENV)/bin/python
OTHER_INTERPRETER = setup: $(VENV) is another interpreter's than $(PYTHON)'s; kept (make clean setup remakes it)
STAMP := $(VENV)/.installed

.PHONY: setup demo test test-fast test-interop lint clean

$(STAMP): pyproject.toml scripts/setup-system.sh
	bash scripts/setup-system.sh $(PYTHON)
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	@$(PY) -c 'import sys; sys.exit(sys.base_prefix != sys.argv[1])' \
		"$$($(PYTHON) -c 'import sys; print(sys.base_prefix)')" || echo "$(OTHER_INTERPRETER)"
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e '.[test]'
	$(VENV)/bin/mot3d compile  # numba's cache: no node's first start waits for the compiler
	touch $(STAMP)

setup: $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/mot3d demo

lint: $(STAMP)
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .

# mot3d compile first: after an edit of a compiled kernel its cache is stale, and the suite's first tracker
# would compile it (about a minute) while a replay waits for it at most --wait-timeout (60 s); cached, 1-2 s
test: lint
	$(VENV)/bin/mot3d compile
	$(PY) -m pytest -q

# the development lane: no node processes, no full reproduction matrix (about a minute)
test-fast: lint
	$(PY) -m pytest -q -m "not pipeline and not full"

# The Rust reference detector (examples/rust_detector/, written from schemas/ alone) against the real tracker and
# evaluator, with the checks the Python one passes in `make test` (mot3d conformance: every rule, and tracks identical
# to `mot3d track`). Not part of `make test`: it needs cargo, and its first build compiles zenoh (README: measured time).
KITTI ?= ../shared/kitti
RUST_DETECTOR := examples/rust_detector/target/release/rust_detector
test-interop: $(STAMP)
	@command -v cargo >/dev/null || { echo "make test-interop needs cargo (https://rustup.rs)"; exit 2; }
	@start=$$(date +%s); cd examples/rust_detector && cargo build --release --locked && \
		echo "rust_detector built in $$(( $$(date +%s) - start )) s"
	$(VENV)/bin/mot3d conformance --detector pointrcnn --data $(KITTI) --seqs 0000,0007 --quiet \
		--command "$(RUST_DETECTOR) --data $(KITTI) --seqs 0000,0007 --endpoint {endpoint} --wait-for tracker,evaluator"

clean:
	rm -rf $(VENV) out .pytest_cache
