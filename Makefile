# The two commands: `make demo` (the main job) and `make test` (the suite). Both set up first.
VENV ?= $(CURDIR)/.venv
PY := $(VENV)/bin/python
export PYTHONDONTWRITEBYTECODE := 1

.PHONY: setup test demo lint format bench bags clean

setup:
	@bash scripts/setup.sh

test: setup
	$(PY) -m pytest

demo: setup
	$(VENV)/bin/cityar demo

lint: setup
	$(VENV)/bin/ruff check src test
	$(VENV)/bin/ruff format --check src test

format: setup
	$(VENV)/bin/ruff format src test
	$(VENV)/bin/ruff check --fix src test

bench: setup
	$(PY) -m pytest test/bench -s -p no:cacheprovider -o addopts="" -o python_files="bench_*.py" --timeout 3600 -W ignore::DeprecationWarning

bags: setup
	$(VENV)/bin/cityar simulate-shipped-bags

clean:
	rm -rf build out .pytest_cache
