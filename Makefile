# Set-up is part of every target: a fresh clone needs only `make run` or `make test`.
# The venvs' interpreter: Debian's python3.11 where it can make a venv (PGO and LTO,
# libpython built in: the tick's p50 9-12 % lower than in pyenv's 3.11.7, docs/speed_history.md;
# its venv module is the python3.11-venv package), else the python3 on the PATH.
# `make PYTHON=...` picks another.
DEBIAN_PYTHON := /usr/bin/python3.11
ifeq ($(origin PYTHON),undefined)
DEBIAN_VENV_OK := $(shell $(DEBIAN_PYTHON) -c 'import ensurepip, venv' 2>/dev/null && echo yes)
PYTHON := $(if $(DEBIAN_VENV_OK),$(DEBIAN_PYTHON),python3)
endif
VENV := .venv
PY := $(VENV)/bin/python
ARGS ?=

# franka-sim (the FCI simulator the FCI driver's tests talk to) in a venv of its own: its
# pins (numpy 1.26, mujoco 3.2) differ from the project's. Its robot model is the local
# models/fr3_sim.xml (FR3_MJCF), so nothing is downloaded at run time.
SIM_VENV := .venv-franka-sim

# ROS 2 (the !Ros2Driver station) in a venv of its own: the ros2 extra's wheels name their
# modules as Debian's ROS 1 packages do (geometry_msgs, ...), which .venv has on its path.
ROS2_VENV := .venv-ros2

.PHONY: run test bench lint ros2

# Debian's ROS 1 Python packages (python3-rospy & co., .ci/run installs them) live in
# $(DEBIAN_DIST); a .pth appends that folder to the venv's path, after the venv's own
# packages, so rospy imports here (a missing folder is skipped). Written after pip install,
# so that pip does not count Debian's packages as installed.
DEBIAN_DIST := /usr/lib/python3/dist-packages

$(VENV)/.installed: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e '.[test]'
	echo $(DEBIAN_DIST) > "$$($(PY) -c 'import sysconfig; print(sysconfig.get_path("purelib"))')/debian_dist_packages.pth"
	touch $@

$(SIM_VENV)/.installed:
	$(PYTHON) -m venv $(SIM_VENV)
	$(SIM_VENV)/bin/python -m pip install -q franka-sim==1.1.7
	touch $@

$(ROS2_VENV)/.installed: pyproject.toml
	$(PYTHON) -m venv $(ROS2_VENV)
	$(ROS2_VENV)/bin/python -m pip install -q --upgrade pip
	$(ROS2_VENV)/bin/python -m pip install -q -e '.[ros2]' pytest==9.2.0
	touch $@

ros2: $(ROS2_VENV)/.installed  ## .venv-ros2: the package with ROS 2 Jazzy (rclpy, Fast DDS)

run: $(VENV)/.installed  ## the default scenario (Experiment 1); more with ARGS="..."
	$(VENV)/bin/sewb run $(ARGS)

test: $(VENV)/.installed $(SIM_VENV)/.installed $(ROS2_VENV)/.installed  ## the test suite
	$(PY) -m pytest

bench: $(VENV)/.installed  ## the tick benchmark
	$(PY) benchmarks/tick.py $(ARGS)

lint: $(VENV)/.installed
	$(VENV)/bin/ruff check sewb_drake tests benchmarks
