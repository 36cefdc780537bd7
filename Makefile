# pssfarm: two commands do all of the set-up on a fresh Debian 12 machine.
#   make test   set up, then run the test suite
#   make demo   set up, start a local farm, render scenes/door-gap through it (see README)
# Everything lives in .venv at the repository root.

VENV   := .venv
PY     := $(VENV)/bin/python
PIP    := $(VENV)/bin/pip
STAMP  := $(VENV)/.installed

# Dr.Jit's LLVM back end needs LLVM >= 19 (see MITSUBA_NOTES): point it at Debian's libllvm19.
export DRJIT_LIBLLVM_PATH ?= $(firstword $(wildcard /usr/lib/x86_64-linux-gnu/libLLVM.so.19.1 /usr/lib/*/libLLVM.so.19*))

.PHONY: setup system-deps test faults compose-test multihost-test partitions soak demo clean

setup: system-deps $(STAMP)

system-deps:
	@bash scripts/ensure-system-deps.sh

$(STAMP): pyproject.toml
	test -x $(PY) || python3 -m venv $(VENV)
	$(PIP) install -q --upgrade pip
	$(PIP) install -q -e '.[test,bench]'
	touch $(STAMP)

# The suite, then each package's line coverage (pytest-cov; the farm processes the tests start
# are not traced: their code is covered by the in-process tests of the same modules).
# Two processes share the machine (pytest-xdist, a file per process: module fixtures stay shared);
# the tests that assert on wall-clock time run after them, alone.
test: setup
	$(PY) -m pytest -q -n 2 --dist loadfile -m "not serial" --cov --cov-report=
	$(PY) -m pytest -q -m serial --cov --cov-append --cov-report=term:skip-covered

# Random kill -9 trials against a local `pssfarm up` (PSSFARM_FAULT_TRIALS, default 20): minutes.
faults: setup
	PSSFARM_FAULTS=1 $(PY) -m pytest -q -s tests/faults

# The compose stack for real (tests/compose/): images on a base made here from Debian's packages,
# host networking only, a worker container killed mid-job. Needs root or a running Docker daemon.
# Where Docker cannot run (no root to install it, dockerd refused to start) it is skipped, saying why.
compose-test: setup
	@bash scripts/ensure-docker.sh; rc=$$?; \
	if [ $$rc -eq 2 ]; then echo "compose-test skipped: Docker cannot run on this machine (above)"; exit 0; fi; \
	[ $$rc -eq 0 ] || exit $$rc; \
	PSSFARM_COMPOSE_TEST=1 $(PY) -m pytest -q -s -p no:cacheprovider tests/compose

# The farm across hosts on one machine (tests/multihost): Redis, the API, the compositor and two
# workers each in a network namespace of its own, joined by a switch of the test's own; a worker,
# the compositor and the API cut off mid-work, workers on slow lossy links. Needs root (skipped,
# saying why, where namespaces cannot be made). About 7 minutes.
multihost-test: setup
	PSSFARM_MULTIHOST=1 $(PY) -m pytest -q -s -rs -p no:cacheprovider tests/multihost/test_partitions.py

# Random partitions (PSSFARM_PARTITION_TRIALS, default 20, of 10-90 s each) on the same lab: tens of minutes.
partitions: setup
	PSSFARM_MULTIHOST=1 $(PY) -m pytest -q -s -rs -p no:cacheprovider tests/multihost/test_partition_trials.py

# The soak on the same lab: random jobs, cancels, resubmits, kills and partitions for
# PSSFARM_SOAK_S seconds (default 3600), then every frame, memory and Redis's keys checked.
soak: setup
	PSSFARM_MULTIHOST=1 $(PY) -m pytest -q -s -rs -p no:cacheprovider tests/multihost/test_soak.py

# A local farm (`pssfarm up`) renders scenes/door-gap over HTTP; frames and stats land in out/.
demo: setup
	$(PY) -m cli.demo

clean:
	rm -rf $(VENV) out .pytest_cache
