# Entry points: `make demo` (simulate, measure and calibrate a small field) and `make test`
# (everything CI runs). Both set up what they need on a fresh machine.

PYTHON ?= python3
VENV := .venv
VPY := $(VENV)/bin/python
CPP_BUILD := build/cpp
JOBS ?= 2

.PHONY: test demo system-deps venv install cpp-build cpp-test python-test clean

test: cpp-test typecheck docs python-test

system-deps:
	bash scripts/install_system_deps.sh

$(VPY):
	$(PYTHON) -m venv $(VENV)
	$(VPY) -m pip install --quiet --upgrade pip

venv: system-deps $(VPY)

# Build and install the Python package (and its test dependencies) into the venv.
install: venv
	$(VPY) -m pip install --quiet ".[test]"

cpp-build: system-deps
	cmake -S . -B $(CPP_BUILD) -DLENSMC_BUILD_TESTS=ON -DCMAKE_BUILD_TYPE=Release
	cmake --build $(CPP_BUILD) -j $(JOBS)

cpp-test: cpp-build
	ctest --test-dir $(CPP_BUILD) --output-on-failure -j $(JOBS)

python-test: install
	cd tests/python && ../../$(VPY) -m pytest -q

.PHONY: typecheck docs stubs

# mypy --strict on python/lensmc; the modules not annotated yet are listed in pyproject.toml.
typecheck: install
	$(VPY) -m mypy

# The manual, from the installed package, into build/docs; any warning fails the build.
# A fresh build (-E) so that warnings of unchanged pages are reported every time.
docs: install
	$(VPY) -m sphinx -W --keep-going -q -E -b html docs build/docs

# Regenerate python/lensmc/_core.pyi after a change to the bindings.
stubs: install
	$(VPY) scripts/generate_core_stub.py

demo: install
	$(VPY) -m lensmc.demo

clean:
	rm -rf build $(VENV)
