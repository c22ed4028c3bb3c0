# Set-up, tests and demo on a machine without a ROS apt repository: everything goes into .venv.
# `make test` and `make demo` create and fill .venv on first use; later runs reuse it (stamps).

PYTHON  ?= python3.11
# The ROS 2 distribution of the venv's wheels: jazzy (the default, .venv) or kilted (.venv-kilted).
ROS_DISTRO ?= jazzy
ifeq ($(wildcard requirements/$(ROS_DISTRO)/ros.txt),)
$(error ROS_DISTRO=$(ROS_DISTRO): no requirements/$(ROS_DISTRO)/; choose jazzy or kilted)
endif
ifeq ($(ROS_DISTRO),jazzy)
VENV    ?= .venv
else
VENV    ?= .venv-$(ROS_DISTRO)
endif
PY      := $(VENV)/bin/python
BUILD   := build/$(ROS_DISTRO)/spanmorph_msgs
REQ     := requirements/$(ROS_DISTRO)
SHARE   := $(VENV)/share

# DDS discovery never leaves loopback, for every target (see README, "Networking").
export ROS_AUTOMATIC_DISCOVERY_RANGE ?= LOCALHOST
export PYTHONDONTWRITEBYTECODE := 1

MSG_SRC := msg_defs/CMakeLists.txt msg_defs/package.xml $(wildcard msg_defs/msg/*.msg)

.PHONY: setup test lint colcon demo bench clean distclean

setup: $(VENV)/.stamp-package

$(VENV)/.stamp-deps: $(REQ)/ros.txt $(REQ)/build.txt requirements/dev.txt
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --disable-pip-version-check \
	    -r $(REQ)/ros.txt -r $(REQ)/build.txt -r requirements/dev.txt
	touch $@

# spanmorph_msgs (rosidl, ament_cmake) is generated and installed into the venv prefix.
$(VENV)/.stamp-msgs: $(VENV)/.stamp-deps $(MSG_SRC)
	mkdir -p $(dir $(BUILD)); V=$$(cd $(VENV) && pwd); \
	AMENT_PREFIX_PATH=$$V PATH=$$V/bin:$$PATH cmake -S msg_defs -B $(BUILD) \
	    -DCMAKE_PREFIX_PATH=$$V -DCMAKE_INSTALL_PREFIX=$$V -DPython3_EXECUTABLE=$$V/bin/python \
	    -DBUILD_TESTING=OFF > $(BUILD).configure.log 2>&1 || { cat $(BUILD).configure.log; exit 1; }; \
	AMENT_PREFIX_PATH=$$V PATH=$$V/bin:$$PATH $(MAKE) -s -C $(BUILD) -j2 install > $(BUILD).build.log 2>&1 \
	    || { tail -n 60 $(BUILD).build.log; exit 1; }
	touch $@

SHARE_FILES := $(shell find config launch -type f)
$(VENV)/.stamp-package: $(VENV)/.stamp-msgs setup.py setup.cfg package.xml $(SHARE_FILES)
	$(PY) -m pip install --quiet --disable-pip-version-check --no-deps --no-build-isolation -e .
	@# setup.cfg puts executables in lib/spanmorph_ros (where `ros2 run` looks); expose them on PATH too.
	for exe in $(VENV)/lib/spanmorph_ros/*; do ln -sf ../lib/spanmorph_ros/$${exe##*/} $(VENV)/bin/; done
	@# The editable install skips data_files: register the package in the venv's ament index the way
	@# colcon's install does (marker, package.xml, config, launch under share/), linked to this tree.
	@# Real directories with a link per file: `ros2 launch` walks share/ with os.walk, which does not
	@# follow directory links.
	rm -rf $(SHARE)/spanmorph_ros
	mkdir -p $(SHARE)/ament_index/resource_index/packages $(SHARE)/spanmorph_ros
	cp resource/spanmorph_ros $(SHARE)/ament_index/resource_index/packages/spanmorph_ros
	R=$$(pwd); for f in package.xml $(SHARE_FILES); do \
	    mkdir -p $(SHARE)/spanmorph_ros/$$(dirname $$f) && ln -sf $$R/$$f $(SHARE)/spanmorph_ros/$$f; done
	@# ament_index_python reads AMENT_PREFIX_PATH: every interpreter of the venv defaults it to the venv.
	echo 'import os, sys; os.environ.setdefault("AMENT_PREFIX_PATH", sys.prefix)' \
	    > $$($(PY) -c 'import sysconfig; print(sysconfig.get_paths()["purelib"])')/spanmorph_ament_prefix.pth
	grep -q AMENT_PREFIX_PATH $(VENV)/bin/activate || \
	    echo 'export AMENT_PREFIX_PATH="$${AMENT_PREFIX_PATH:-$$VIRTUAL_ENV}"' >> $(VENV)/bin/activate
	touch $@

# ruff (style, imports, annotations, cyclomatic complexity <= 14) and mypy on the package (setup.cfg).
lint: setup
	$(PY) -m ruff check .
	$(PY) -m mypy

# TESTS selects what `make test` runs (default: the whole suite), e.g. TESTS="test/unit".
TESTS ?= test
test: setup lint
	$(PY) -m pytest $(TESTS)

# The colcon build of both packages against this venv's ROS, as the README's colcon section says.
colcon: setup
	bash .ci/colcon.sh $(VENV)

# The closed-loop demo: the simulated 6 bar rig tracks the paper's sine span input (Fig 15 style)
# for DEMO_SECONDS, recorded to bags/demo_<UTC time>/, then the Fig 15 stage plot beside the bag
# (from 5 s on: the joints first travel from their start-up stops).
DEMO_SECONDS ?= 30
demo: setup
	@bag=bags/demo_$$(date -u +%Y%m%dT%H%M%SZ); \
	$(VENV)/bin/spanmorph bringup --sim --record --bag $$bag --duration $(DEMO_SECONDS) \
	    --set span_command:profile.kind:=sine && \
	$(VENV)/bin/spanmorph bag info $$bag && \
	$(VENV)/bin/spanmorph plot $$bag -o $$bag/fig15.png --start 5

bench: setup
	for b in bench/*.py; do $(PY) $$b || exit 1; done

clean:
	rm -rf build .pytest_cache .ruff_cache

distclean: clean
	rm -rf .venv .venv-*
