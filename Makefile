# Two commands do all the set-up on a fresh clone (Python 3.11, pip, make):
#   make render   -> installs into .venv, renders the default job (Cornell box, path-traced reference)
#   make test     -> installs into .venv, runs the test suite
PYTHON ?= python3.11
VENV   ?= .venv
BIN     = $(VENV)/bin
STAMP   = $(VENV)/.installed

.PHONY: install render test test-slow bench clean clean-cache

$(STAMP): pyproject.toml
	@command -v $(PYTHON) >/dev/null 2>&1 || { echo "error: $(PYTHON) not found (set PYTHON=...)"; exit 1; }
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[test]'
	touch $(STAMP)

install: $(STAMP)

render: $(STAMP)
	$(BIN)/reuse-torch render cornell_box --method path --spp 256 --seed 0 --out results/render

test: $(STAMP)
	$(BIN)/python -m pytest

test-slow: $(STAMP)
	$(BIN)/python -m pytest -m slow

bench: $(STAMP)
	$(BIN)/python scripts/bench_tracer.py
	$(BIN)/python scripts/bench_path.py

clean: clean-cache
	rm -rf $(VENV) build *.egg-info

# the compiled kernels: numba's (numba-<source digest> in the cache directory, and any left beside the sources
# by an earlier version or a NUMBA_CACHE_DIR of one's own) and the native ones. Since numba's cache is keyed by the
# package's whole source (README, Method M13), no edit needs this; it frees the disk
clean-cache:
	find reuse_torch tests scripts -name '*.nbi' -delete -o -name '*.nbc' -delete
	for d in "$${REUSE_TORCH_CACHE:-$${XDG_CACHE_HOME:-$$HOME/.cache}/reuse_torch}" "$${TMPDIR:-/tmp}/reuse_torch-$$(id -u)"; do \
	    [ -d "$$d" ] && find "$$d" -maxdepth 1 -name '*-????????????????.so' -delete || true; \
	    [ -d "$$d" ] && find "$$d" -mindepth 1 -maxdepth 1 -type d -name 'numba-*' -exec rm -rf {} + || true; done
