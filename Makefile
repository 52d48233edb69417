# One install, then go. `make compare` runs the main job, `make test` the test suite.
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.jaxsus-installed

.PHONY: install compare lint test test-min scripts-smoke bench bench-quick docs clean

$(STAMP): pyproject.toml jaxsus/_version.py
	python3 -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e ".[test,bench]"
	$(PY) -m jaxsus.contacts.native build
	touch $(STAMP)

install: $(STAMP)

compare: $(STAMP)
	$(VENV)/bin/jaxsus compare

lint: $(STAMP)
	$(VENV)/bin/ruff check .

# Lint first: a lint error fails the run before the (minutes-long) suite starts. Then one
# pytest-xdist worker per core (TEST_WORKERS), each test file whole on one worker (its
# module fixtures computed once), in tests/conftest.py's order, the slowest files first
# (xdist would otherwise reorder the files by their number of tests); the 20 slowest
# tests are listed at the end (docs/testing.md).
# A run whose only failures are crashed workers (tests/conftest.py writes their tests to
# tests/.crashed) runs those tests once more in one fresh process, after showing each
# worker's fatal-error traceback; a test that fails, or crashes again, fails the target.
TEST_WORKERS ?= 2
XDIST = -n $(TEST_WORKERS) --dist loadfile --no-loadscope-reorder
define RERUN_CRASHED
{ test -s tests/.crashed || exit 1; \
  echo "== a pytest worker crashed; no test failed. Its traceback:"; cat tests/.crash/*.log; \
  echo "== running the crashed test(s) once more in a fresh process:"; cat tests/.crashed; \
  $(1) -m pytest -p no:cacheprovider $(2) $$(cat tests/.crashed); }
endef

test: lint
	rm -f tests/.crashed
	$(PY) -m pytest $(XDIST) -m "not scripts" || $(call RERUN_CRASHED,$(PY))

# The experiment and benchmark scripts end to end at tiny sizes (their --quick and
# --cpu-smoke modes), as the notebooks are smoke-run: CI runs both.
scripts-smoke: $(STAMP)
	rm -f tests/.crashed
	$(PY) -m pytest $(XDIST) -m scripts || $(call RERUN_CRASHED,$(PY))

# The oldest versions pyproject.toml accepts (jax 0.6.1 is the first with
# jax.shard_map(check_vma=); equinox 0.12.2 the first that imports with it), in their
# own venv, over the physics, sharding and gradient tests.
VENV_MIN ?= .venv-min
MIN_PINS := jax==0.6.1 jaxlib==0.6.1 equinox==0.12.2 numpy==1.26.4 jaxtyping==0.2.36 \
	matplotlib==3.7.5 scipy==1.11.4 optax==0.2.4
MIN_TESTS := tests/test_dynamics.py tests/test_sharding.py tests/test_contact.py tests/test_native_contact.py \
	tests/test_architecture.py tests/test_gradients.py tests/test_lqr.py tests/test_tuning.py \
	tests/test_metric_selection.py

$(VENV_MIN)/.jaxsus-installed: pyproject.toml jaxsus/_version.py
	python3 -m venv $(VENV_MIN)
	$(VENV_MIN)/bin/python -m pip install -q --upgrade pip
	$(VENV_MIN)/bin/python -m pip install -q -e ".[test]" $(MIN_PINS)
	$(VENV_MIN)/bin/python -m jaxsus.contacts.native build
	touch $@

# It takes about 2 minutes. The oldest jaxlib once hung here for good (every thread waiting,
# no CPU; most likely its CPU runtime's cap of 32 queued programs per device, past which
# two-device programs deadlock: docs/performance.md, "Sharded runs"): a run with no end in 15
# minutes is stopped and run once more, so that a hang cannot stall CI. A failing test
# fails either way.
MIN_TIMEOUT ?= 900
MIN_PYTEST = timeout $(MIN_TIMEOUT) $(VENV_MIN)/bin/python -m pytest $(XDIST) \
	-p no:cacheprovider -W ignore::DeprecationWarning $(MIN_TESTS)

test-min: $(VENV_MIN)/.jaxsus-installed
	$(VENV_MIN)/bin/python -m pip list 2>/dev/null | grep -E "^(jax|jaxlib|equinox|numpy) "
	rm -f tests/.crashed; $(MIN_PYTEST); rc=$$?; if [ $$rc -eq 124 ]; then \
		echo "test-min: no end in $(MIN_TIMEOUT) s (a hang of the oldest jaxlib): once more"; \
		$(MIN_PYTEST); rc=$$?; fi; \
	if [ $$rc -ne 0 ] && [ -s tests/.crashed ]; then \
		$(call RERUN_CRASHED,$(VENV_MIN)/bin/python,-W ignore::DeprecationWarning); rc=$$?; fi; exit $$rc

# The documentation site: the API reference regenerated from the docstrings, the pages
# assembled with their generated tables, figures and executed notebooks (docs/build.py),
# then mkdocs in strict mode (a broken link fails) into site/. Installs its tools into
# the project's venv.
DOCS_STAMP := $(VENV)/.jaxsus-docs-installed
$(DOCS_STAMP): $(STAMP)
	$(PY) -m pip install -q "mkdocs>=1.6" "mkdocs-material>=9.5" "mkdocs-jupyter>=0.25"
	touch $@

docs: $(DOCS_STAMP)
	$(PY) docs/build.py

bench: $(STAMP)
	$(PY) benchmarks/bench.py

bench-quick: $(STAMP)
	$(PY) benchmarks/bench.py --quick --out benchmarks/out/quick

clean:
	rm -rf $(VENV) $(VENV_MIN) jaxsus_out .pytest_cache

# The notebooks (notebooks/NN_*.py, jupytext py:percent sources): `notebooks` regenerates
# every .ipynb from its source and executes it in full mode, writing the outputs in place
# (a few minutes); `notebooks-smoke` executes each with SMOKE_TEST=1 (small sizes),
# writes nothing and fails on any error (CI).
.PHONY: notebooks notebooks-smoke
NOTEBOOK_SOURCES := $(sort $(wildcard notebooks/[0-9][0-9]_*.py))

notebooks: $(STAMP)
	$(PY) notebooks/execute.py $(NOTEBOOK_SOURCES)

notebooks-smoke: $(STAMP)
	$(PY) notebooks/execute.py --smoke $(NOTEBOOK_SOURCES)
