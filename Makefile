# Two commands on a fresh machine: `make demo` and `make test`. Each creates .venv when missing.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test test-extended bench venv clean chromium

venv: $(STAMP)

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[test]'
	touch $(STAMP)

test: $(STAMP) chromium
	$(BIN)/ruff format --check .
	$(BIN)/ruff check .
	# Integration tests fly real processes on 2 cores: a test that fails is run once more, and the
	# build fails only if it fails again (pytest prints every rerun, so a flaky test stays visible).
	$(BIN)/python -m pytest -q -p no:cacheprovider --reruns 1 --reruns-delay 2 -m "not extended"

# The integration tests make test leaves out (pyproject.toml's `extended` marker).
test-extended: $(STAMP) chromium
	$(BIN)/python -m pytest -q -p no:cacheprovider --reruns 1 --reruns-delay 2 -m extended

chromium:
	sh scripts/ensure-chromium.sh

demo: $(STAMP)
	$(BIN)/couav demo

bench: $(STAMP)
	for b in bench/*.py; do $(BIN)/python -m bench.$$(basename $$b .py) || exit 1; done

clean:
	rm -rf $(VENV) build *.egg-info
