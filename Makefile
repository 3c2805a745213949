# bhm_nodes: set-up, demo and tests. Every target sets up what it needs first, idempotently:
# a second `make setup` with nothing changed does no work.
SHELL := /bin/bash
PYTHON ?= python3.11
VENV := .venv
PY := $(VENV)/bin/python
PIP := $(PY) -m pip --disable-pip-version-check
MSG_BUILD := build/bhm_msgs
# The venv is the ROS install prefix: the wheels put share/, lib/ and include/ into it.
ROS_ENV := AMENT_PREFIX_PATH=$(abspath $(VENV)) CMAKE_PREFIX_PATH=$(abspath $(VENV)) \
           PATH=$(abspath $(VENV))/bin:$$PATH

MSG_FILES := $(wildcard msg_schemas/bhm_msgs/msg/*.msg) msg_schemas/bhm_msgs/CMakeLists.txt \
             msg_schemas/bhm_msgs/package.xml
PKG_FILES := setup.py setup.cfg package.xml resource/bhm_nodes \
             $(shell find bhm_nodes config bags -type f -not -name '*.pyc' -not -name '*.so' \
                 2>/dev/null)

.PHONY: setup demo test test-fast bench bench-rcl-floor bags lock clean

setup: $(VENV)/.stamp-pkg

$(PY):
	@command -v $(PYTHON) >/dev/null || { echo "error: $(PYTHON) not found (Python 3.11 is required)"; exit 1; }
	$(PYTHON) -m venv $(VENV)

$(VENV)/.stamp-deps: requirements/base.in requirements/lock.txt | $(PY)
	$(PIP) install --quiet -r requirements/base.in -c requirements/lock.txt
	touch $@

$(VENV)/.stamp-msgs: $(MSG_FILES) $(VENV)/.stamp-deps
	mkdir -p $(MSG_BUILD)
	cd $(MSG_BUILD) && $(ROS_ENV) cmake $(CURDIR)/msg_schemas/bhm_msgs -DBUILD_TESTING=OFF \
	    -DCMAKE_INSTALL_PREFIX=$(abspath $(VENV)) -DPython3_EXECUTABLE=$(abspath $(PY)) >cmake.log \
	    || { cat cmake.log; exit 1; }
	$(ROS_ENV) $(MAKE) -C $(MSG_BUILD) -j2 install >$(MSG_BUILD)/make.log \
	    || { tail -50 $(MSG_BUILD)/make.log; exit 1; }
	touch $@

# The C extensions (bhm_nodes/ros/_sample_loop.c, bhm_nodes/core/_fast_tracker.c) are built
# twice: into the venv by pip, and in place for the tests and tools that run the checkout's
# sources (pytest puts them first). They are optional for pip (a machine that cannot build them
# still gets the package: the nodes fall back to rclpy, the tracker to its Python path), not
# here: both builds are checked.
$(VENV)/.stamp-pkg: $(PKG_FILES) $(VENV)/.stamp-msgs
	$(ROS_ENV) $(PIP) install --quiet --no-deps --no-build-isolation .
	$(ROS_ENV) $(PY) setup.py --quiet build_ext --inplace --build-temp build/ext >build/ext.log 2>&1 \
	    || { cat build/ext.log; exit 1; }
	cd /tmp && $(abspath $(PY)) -c 'import bhm_nodes.ros._sample_loop, bhm_nodes.core._fast_tracker' \
	    || { echo 'error: the C extensions were not built into the venv'; cat $(CURDIR)/build/ext.log; exit 1; }
	$(PY) -c 'import bhm_nodes.ros._sample_loop, bhm_nodes.core._fast_tracker' \
	    || { echo 'error: the in-place C extensions were not built'; cat build/ext.log; exit 1; }
	rm -rf build/lib build/bdist* bhm_nodes.egg-info
	@# The compiled kernels (numba) into their caches, installed and in place: nodes start warm.
	cd /tmp && $(abspath $(PY)) -m bhm_nodes.models.compile
	$(PY) -m bhm_nodes.models.compile
	touch $@

demo: setup
	$(VENV)/bin/bhm-demo

test: setup
	$(PY) -m pytest -n 2

test-fast: setup
	$(PY) -m pytest tests/unit

# Speed figures as `name: value` lines (ratios against baselines run in the same process).
bench: setup
	$(PY) bench/bench.py
	bash bench/rcl_floor/build.sh $(VENV) build/rcl_floor
	$(PY) bench/latency.py --executor events --compare-floor --repeats 3

# The floor of a compiled node: bench/latency.py with a C node on rcl (stand-in filter) in place of
# `estimator` (needs cc and a shared libpython, as this Python has).
bench-rcl-floor: setup
	bash bench/rcl_floor/build.sh $(VENV) build/rcl_floor
	$(PY) bench/latency.py --node-command build/rcl_floor/run.sh

# Regenerate the shipped sample bag (needs only the project's own dependencies).
bags: setup
	$(PY) -m bhm_nodes.tools.make_sample_bag --output bags/sample_flight

lock:
	rm -rf /tmp/bhm-lock-venv && $(PYTHON) -m venv /tmp/bhm-lock-venv
	/tmp/bhm-lock-venv/bin/pip install --quiet -r requirements/base.in
	{ echo '# Exact versions of every Python package the project installs (make setup).'; \
	  echo "# Regenerate with 'make lock' after changing requirements/base.in."; \
	  /tmp/bhm-lock-venv/bin/pip list --format=freeze --exclude pip --exclude setuptools \
	    | grep -v -E '^(action_msgs|ament_cmake_test|builtin_interfaces|diagnostic_msgs|geometry_msgs|lifecycle_msgs|rcl_interfaces|rclpy|rcutils|rmw_dds_common|rosgraph_msgs|rosidl_[a-z_]+|sensor_msgs|service_msgs|std_msgs|type_description_interfaces|unique_identifier_msgs)=='; \
	} > requirements/lock.txt

clean:
	rm -rf $(VENV) build
