# The two commands: `make demo` (the main job) and `make test` (the suite). Both set up first.
VENV ?= $(CURDIR)/.venv
PY := $(VENV)/bin/python
export PYTHONDONTWRITEBYTECODE := 1

.PHONY: setup test demo lint format bench bags train-door-net clean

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

# The learned door stage's weights (src/.../absolute_pose/door_net.onnx): a head trained from the
# labelled photos in $(CITYAR_DOOR_PHOTOS) and the simulator's door images of the two shipped models
# with doors, on EfficientNet-Lite0's ImageNet backbone (its weights ship inside a package of
# scripts/door_net_requirements.txt); also leaves the held-out fold models in build/door_net for
# bench_real_door_photos.
TRAIN_VENV ?= $(CURDIR)/build/train-venv
# model:seed of the simulated door-image sets (door-images, 640×480, 120 doors + 80 door-free each).
DOOR_SIM_SETS := lod4:101 lod3:102 lod4:103 lod3:104 lod4:105 lod3:106
train-door-net: setup
	@test -d "$(CITYAR_DOOR_PHOTOS)/images" || { echo "train-door-net: set CITYAR_DOOR_PHOTOS to a folder with images/*.jpg and YOLO labels/*.txt"; exit 2; }
	test -x $(TRAIN_VENV)/bin/python || /usr/bin/python3 -m venv $(TRAIN_VENV)
	$(TRAIN_VENV)/bin/pip install -q -r scripts/door_net_requirements.txt
	rm -rf build/door_sim && mkdir -p build/door_sim
	$(VENV)/bin/cityar import data/citygml/lod4_building_v2.gml --db build/door_sim/lod4.sqlite
	$(VENV)/bin/cityar import data/citygml/Building_LOD3-EPSG25832.gml --db build/door_sim/lod3.sqlite
	for set in $(DOOR_SIM_SETS); do m=$${set%%:*}; s=$${set##*:}; $(VENV)/bin/cityar simulate build/door_sim/$$m.sqlite --scenario door-images --out build/door_sim/images/$${m}_s$$s --seed $$s --width 640 --height 480 --count 120 --door-free 80 || exit 1; done
	$(TRAIN_VENV)/bin/python scripts/train_door_net.py --photos "$(CITYAR_DOOR_PHOTOS)" --sim build/door_sim/images --out build/door_net --install

clean:
	rm -rf build out .pytest_cache
