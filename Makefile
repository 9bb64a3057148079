# Two entry points for a fresh machine: `make demo` and `make test` (see README.md).
# Everything the project needs is installed here: Debian packages when missing, Python packages into .venv.

PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
APT_PACKAGES := libusb-1.0-0 libosmesa6 chromium
export MUJOCO_GL := osmesa
export PYOPENGL_PLATFORM := osmesa

.PHONY: demo test lint format system-deps venv bench-perception clean

# Debian packages: open3d imports libusb, MuJoCo renders offscreen through OSMesa, the browser tests drive Chromium.
system-deps:
	@missing=""; for p in $(APT_PACKAGES); do dpkg -s $$p >/dev/null 2>&1 || missing="$$missing $$p"; done; \
	if [ -n "$$missing" ]; then \
	  echo "installing Debian packages:$$missing"; \
	  SUDO=$$( [ "$$(id -u)" = 0 ] || echo sudo ); \
	  $$SUDO apt-get update -qq && DEBIAN_FRONTEND=noninteractive $$SUDO apt-get install -y -qq $$missing; \
	fi

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip

# The stamp is rebuilt when pyproject.toml changes.
$(VENV)/.installed: pyproject.toml | $(BIN)/python
	$(BIN)/pip install -q -e '.[dev]'
	touch $@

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

clean:
	rm -rf $(VENV) .pytest_cache .ruff_cache
