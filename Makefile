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
	rm -rf bags/door_approach_lod4 && mkdir -p build && $(VENV)/bin/cityar import data/citygml/lod4_building_v2.gml --db build/bags_lod4.sqlite --replace && $(VENV)/bin/cityar simulate build/bags_lod4.sqlite --scenario door-approach --out bags/door_approach_lod4 --seed 7 --width 640 --height 480 --fps 10 --light good

clean:
	rm -rf build out .pytest_cache
