# Entry points: `make demo` (simulate, measure and calibrate a small field) and `make test`
# (everything CI runs). Both set up what they need on a fresh machine.

PYTHON ?= python3
VENV := .venv
VPY := $(VENV)/bin/python
CPP_BUILD := build/cpp
JOBS ?= 2

.PHONY: test demo system-deps venv install cpp-build cpp-test python-test sanitize clean

test: cpp-test sanitize typecheck docs python-test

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

# The C++ tests under AddressSanitizer + UndefinedBehaviorSanitizer, then the threaded tests
# under ThreadSanitizer; each in its own build tree. Left out under the sanitizers: the two
# tests that install the library for a non-instrumented downstream project, and the
# statistical tests that repeat, for a minute of a Release build each, code paths that the
# quicker tests already run (under ASan they would add about 15 minutes to CI).
ASAN_BUILD := build/asan-ubsan
TSAN_BUILD := build/tsan
SANITIZE_SKIP := ^(find_package_consumer|example_measure_one_galaxy|Measure\.IsolatedGalaxies.*|Measure\.JointFitOfTwoOverlappingGalaxies|Measure\.DifferentSeedsDescribeTheSamePosterior|TemplateBank\.NearlyUntruncatedExponentialMatchesClosedForm|TemplateBank\.InterpolationAccuracyOfDefaultBank)$$
SAN_ENV := ASAN_OPTIONS=detect_leaks=1:strict_string_checks=1:check_initialization_order=1 \
	UBSAN_OPTIONS=print_stacktrace=1:halt_on_error=1 TSAN_OPTIONS=halt_on_error=1:second_deadlock_stack=1

sanitize: system-deps
	cmake -S . -B $(ASAN_BUILD) -DLENSMC_BUILD_TESTS=ON -DCMAKE_BUILD_TYPE=RelWithDebInfo \
		-DLENSMC_SANITIZE=address,undefined
	cmake --build $(ASAN_BUILD) -j $(JOBS)
	$(SAN_ENV) ctest --test-dir $(ASAN_BUILD) --output-on-failure -j $(JOBS) -E '$(SANITIZE_SKIP)'
	cmake -S . -B $(TSAN_BUILD) -DLENSMC_BUILD_TESTS=ON -DCMAKE_BUILD_TYPE=RelWithDebInfo \
		-DLENSMC_SANITIZE=thread
	cmake --build $(TSAN_BUILD) -j $(JOBS) --target test_render
	$(SAN_ENV) ctest --test-dir $(TSAN_BUILD) --output-on-failure -R 'Thread'

python-test: install
	cd tests/python && ../../$(VPY) -m pytest -q

# The fuzz targets of the FITS loaders and the run directory readers for FUZZ_SECONDS (the suite
# runs a short pass of them in test_fuzz_loaders.py).
FUZZ_SECONDS ?= 600
.PHONY: fuzz
fuzz: install
	cd tests/python && ../../$(VPY) fuzz_loaders.py --seconds $(FUZZ_SECONDS)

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
