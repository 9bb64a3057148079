# Two entry points for a fresh machine: `make demo` and `make test` (see README.md).
# Everything the project needs is installed here: Debian packages when missing, Python packages into .venv.

PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
LOCK := requirements.lock
APT_PACKAGES := libusb-1.0-0 libosmesa6 chromium openssl
export MUJOCO_GL := osmesa
export PYOPENGL_PLATFORM := osmesa

.PHONY: demo test lint format system-deps venv lock check-floors bench-perception clean extra-orbbec extra-azure-kinect \
	segmenter-data segmenter

# Debian packages: open3d imports libusb, MuJoCo renders offscreen through OSMesa, the browser tests drive Chromium,
# the TLS test makes a certificate with openssl.
system-deps:
	@missing=""; for p in $(APT_PACKAGES); do dpkg -s $$p >/dev/null 2>&1 || missing="$$missing $$p"; done; \
	if [ -n "$$missing" ]; then \
	  echo "installing Debian packages:$$missing"; \
	  SUDO=$$( [ "$$(id -u)" = 0 ] || echo sudo ); \
	  $$SUDO apt-get update -qq && DEBIAN_FRONTEND=noninteractive $$SUDO apt-get install -y -qq $$missing; \
	fi

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)

# Every package comes from the lock at its exact version and hash (pip, the dev tools and torch included);
# the project itself is installed on top, editable, without dependencies. The stamp is rebuilt when the lock
# or pyproject.toml changes.
$(VENV)/.installed: $(LOCK) pyproject.toml | $(BIN)/python
	$(BIN)/pip install -q --require-hashes --no-deps -r $(LOCK)
	$(BIN)/pip install -q --no-deps --no-build-isolation -e .
	touch $@

# Refresh the lock from pyproject.toml's ranges, keeping every pin that still fits. Upgrade one package:
# `make lock UPGRADE=viser` (after widening its range in pyproject.toml where needed); everything: UPGRADE=:all:.
lock: $(BIN)/python
	@[ -x $(BIN)/uv ] || $(BIN)/pip install -q "$$(grep -m1 '^uv==' $(LOCK) | cut -d' ' -f1)"
	$(BIN)/uv pip compile pyproject.toml --extra dev --generate-hashes --python $(BIN)/python \
	  --python-version 3.11 --python-platform x86_64-manylinux_2_36 --custom-compile-command "make lock" \
	  $(if $(filter :all:,$(UPGRADE)),--upgrade,$(if $(UPGRADE),--upgrade-package $(UPGRADE))) -o $(LOCK)

# The floors of pyproject.toml's ranges, installed together (uv's lowest-direct resolution) in .venv-floors,
# with the unit tests run against them (not part of `make test`: it takes about 10 minutes).
check-floors: system-deps
	[ -x .venv-floors/bin/python ] || $(PYTHON) -m venv .venv-floors
	@[ -x $(BIN)/uv ] || { echo "run make test first (it installs uv)"; exit 2; }
	$(BIN)/uv pip compile pyproject.toml --extra dev --python .venv-floors/bin/python --resolution lowest-direct \
	  --no-header -q -o .venv-floors/floors.txt
	.venv-floors/bin/pip install -q --no-deps -r .venv-floors/floors.txt
	.venv-floors/bin/pip install -q --no-deps --no-build-isolation -e .
	.venv-floors/bin/python -m pytest -q -m "not browser" \
	  --deselect tests/test_lock.py::test_the_installed_environment_matches_the_lock

venv: system-deps $(VENV)/.installed

demo: venv
	$(BIN)/seg2grasp serve

test: venv
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(BIN)/python -m pytest -q

lint: venv
	$(BIN)/ruff check . && $(BIN)/ruff format --check .

format: venv
	$(BIN)/ruff format . && $(BIN)/ruff check --fix .

bench-perception: venv
	$(BIN)/seg2grasp bench-perception

# The learned segmenter's recipe (docs/models.md): the randomised simulated frames, then the training that writes
# the shipped models/segmenter/model.pt. Both resume when interrupted (rerun the same target).
SEG_FRAMES ?= 852
SEG_EPOCHS ?= 6
segmenter-data: venv
	nice -n 10 $(BIN)/seg2grasp dataset --out data/seg/val --frames 160 --seed 1000000 --workers 2
	nice -n 10 $(BIN)/seg2grasp dataset --out data/seg/test --frames 400 --seed 1100000 --workers 2
	nice -n 10 $(BIN)/seg2grasp dataset --out data/seg/train --frames $(SEG_FRAMES) --seed 0 --workers 2

segmenter: segmenter-data
	nice -n 10 $(BIN)/seg2grasp train-segmenter --data data/seg/train --val data/seg/val --out data/runs/unet \
	  --epochs $(SEG_EPOCHS) --crop 160 --val-frames 8
	nice -n 10 $(BIN)/seg2grasp train-segmenter --data data/seg/train --val data/seg/val --out data/runs/unet2 \
	  --epochs 4 --crop 160 --val-frames 8 --lr 1e-3 --init data/runs/unet/model.pt
	nice -n 10 $(BIN)/seg2grasp train-segmenter --data data/seg/train --val data/seg/val --out data/runs/unet3 \
	  --epochs 6 --crop 224 --val-frames 8 --lr 5e-4 --init data/runs/unet2/model.pt --threads 1
	nice -n 10 $(BIN)/seg2grasp train-segmenter --data data/seg/train --val data/seg/val --out models/segmenter \
	  --epochs 8 --crop 256 --val-frames 8 --lr 3e-4 --init data/runs/unet3/model.pt --threads 1
	nice -n 10 $(BIN)/seg2grasp train-segmenter --data data/seg/train --val data/seg/val --out models/segmenter \
	  --calibrate --val-frames 40

clean:
	rm -rf $(VENV) .venv-floors .pytest_cache .ruff_cache

# Optional camera SDKs (docs/cameras.md), at the versions pyproject.toml's extras name. pyorbbecsdk2 without its
# declared dependencies (they would downgrade numpy and add a second OpenCV); pyk4a needs libk4a installed first.
EXTRA = $$($(BIN)/python -c 'import sys, tomllib; print(tomllib.load(open("pyproject.toml", "rb"))["project"]["optional-dependencies"][sys.argv[1]][0])'
extra-orbbec: $(VENV)/.installed
	$(BIN)/pip install --no-deps "$(EXTRA) orbbec)"
extra-azure-kinect: $(VENV)/.installed
	$(BIN)/pip install "$(EXTRA) azure-kinect)"
