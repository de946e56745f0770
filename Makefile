# The two set-up commands: `make run` and `make test`. Both bootstrap .venv
# from nothing but python3.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
# The browser tests drive Debian's chromium (/usr/bin/chromium) through Playwright.
BROWSER_STAMP := $(VENV)/.browser

.PHONY: run lint test test-fast test-fuzz bench range clean

$(STAMP): pyproject.toml setup.py
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -e '.[test]'
	touch $(STAMP)

run: $(STAMP)
	$(BIN)/hytaq-sitl $(ARGS)

# Static checks; the files mypy checks are listed in pyproject.toml ([tool.mypy] files).
lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/mypy

# Debian's chromium for the browser tests, installed once when missing (CI runs as root).
$(BROWSER_STAMP): $(STAMP)
	@command -v chromium >/dev/null 2>&1 || \
		(apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium >/dev/null) || \
		echo "chromium not installed: the browser tests will be skipped" >&2
	@command -v chromium >/dev/null 2>&1 && touch $(BROWSER_STAMP) || true

# Everything: lint first, then the whole suite.
test: lint $(BROWSER_STAMP)
	$(BIN)/python -m pytest -q $(PYTEST_ARGS)

# The inner loop: no emulator process, no third-party client, nothing slow.
test-fast: $(STAMP)
	$(BIN)/python -m pytest -q -m "not e2e and not peer and not slow" $(PYTEST_ARGS)

# The fuzz tests for longer: HYTAQ_FUZZ_EXAMPLES examples each (the suite runs a
# few hundred); an input that fails is written to tests/fuzz_corpus/<target>/.
HYTAQ_FUZZ_EXAMPLES ?= 20000
test-fuzz: $(STAMP)
	HYTAQ_FUZZ_EXAMPLES=$(HYTAQ_FUZZ_EXAMPLES) HYTAQ_FUZZ_RECORD=1 $(BIN)/python -m pytest -q \
		--hypothesis-show-statistics --durations=0 tests/test_fuzz_*.py $(PYTEST_ARGS)

bench: $(STAMP)
	$(BIN)/python tools/bench.py

range: $(STAMP)
	$(BIN)/python tools/range_analysis.py

clean:
	rm -rf $(VENV) build dist *.egg-info
