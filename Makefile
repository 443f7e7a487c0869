# collar: the two commands are `make demo` and `make test`; both install what they need.
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed

.PHONY: test demo bench deps venv clean lint

deps:
	@bash .ci/install-postgis.sh
	@bash .ci/install-clients.sh

$(STAMP): pyproject.toml testing/pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e '.[dev]' -e testing
	$(PY) -m collar.jit
	touch $(STAMP)

venv: $(STAMP)

test: deps venv
	$(PY) -m pytest -q

demo: deps venv
	$(VENV)/bin/collar demo --out out/demo

# ruff (pyflakes, pycodestyle errors, isort, pyupgrade, bugbear) and mypy, as configured in pyproject.toml
lint: venv
	$(VENV)/bin/ruff check src testing tests bench
	$(VENV)/bin/mypy

bench: deps venv
	$(PY) -m pip install -q -e '.[dev,bench]'
	$(PY) bench/run.py --out bench/results.json

clean:
	rm -rf out build *.egg-info .pytest_cache
