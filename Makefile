# Two set-up commands (see README): `make demo` runs the main job, `make test` runs the tests.
# Each creates .venv from pyproject.toml (pinned by constraints.txt) when it is missing.

PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
export MUJOCO_GL ?= egl

.PHONY: demo synthetic-demo test bench system-deps

$(STAMP): pyproject.toml constraints.txt
	@$(MAKE) --no-print-directory system-deps
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -c constraints.txt -e '.[dev,ray]'
	touch $(STAMP)

# Mesa's software EGL for headless MuJoCo rendering; installed only when missing (Debian, as root).
system-deps:
	@if ! ldconfig -p 2>/dev/null | grep -q 'libEGL.so.1'; then \
		echo "installing libegl1 libegl-mesa0 libgl1-mesa-dri"; \
		apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq libegl1 libegl-mesa0 libgl1-mesa-dri; \
	fi

# The main job: the pixels-to-torques sweep on dm-control's cart-pole and the pixel swing-up, reduced to
# minutes (see README).
demo: $(STAMP)
	$(BIN)/p2t sweep --preset main --out runs/main
	$(BIN)/p2t swingup --preset main --out runs/swingup-main

synthetic-demo: $(STAMP)
	$(BIN)/python -m p2t.experiments.demo

test: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/python -m pytest

bench: $(STAMP)
	$(BIN)/python benchmarks/fit_speed.py
	$(BIN)/python benchmarks/fit_speed.py --cpu-paths
	$(BIN)/python benchmarks/admm_step_profile.py
	$(BIN)/python benchmarks/held_out_sparse.py
	$(BIN)/python benchmarks/render_speed.py
	$(BIN)/python benchmarks/collect_speed.py
	$(BIN)/python benchmarks/policy_latency.py
	$(BIN)/python benchmarks/revision_speed.py
