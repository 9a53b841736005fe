# The two commands a fresh machine needs: `make demo` and `make test`. Both set up .venv first.
VENV := .venv
PY := $(VENV)/bin/python

.PHONY: setup demo test test-all lint clean

setup:
	@bash tools/setup.sh

demo: setup
	$(VENV)/bin/pipeline run train-eval --config configs/default.yaml

test: setup
	$(PY) -m pytest tests -q

test-all: setup
	$(PY) -m pytest tests -m ''

lint: setup
	$(VENV)/bin/ruff check common datagen model pipelines tests bench

clean:
	rm -rf $(VENV) .pytest_cache
