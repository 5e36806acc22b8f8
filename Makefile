# Two commands for a newcomer: `make demo` (set up, replay the bundled bag into the predictor,
# print a summary, write a picture) and `make test`.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: setup demo test clean bags

setup: $(STAMP)

$(STAMP): requirements.txt setup.py setup.cfg package.xml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -r requirements.txt
	$(BIN)/python -m pip install --quiet --no-deps --no-build-isolation -e .
	touch $(STAMP)

demo: setup
	$(BIN)/recog demo --out out/demo

test: setup
	$(BIN)/python -m pytest -q test

clean:
	rm -rf out build install log

bags: setup
	rm -rf out/bag_scenes bags/sumo_*_s100
	for family in roundabout intersection merge; do \
	  $(BIN)/recog synth --family $$family --seed 100 --minutes 2 --out out/bag_scenes || exit 1; done
	for scene in Roundabout Intersection Merging; do \
	  lower=$$(echo $$scene | tr A-Z a-z); \
	  $(BIN)/recog bag --root out/bag_scenes --scenario SUMO_$${scene}_s100 --file 0 \
	      --duration 90 --out bags/sumo_$${lower}_s100 || exit 1; done
