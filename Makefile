# The two commands a new user runs (see README): `make demo` and `make test`.
# Each one bootstraps .venv from scratch with only python3 and pip.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo paper test test-vcan lint bench clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -e '.[test]'
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/wirearm demo

paper: $(STAMP)
	$(BIN)/wirearm paper --out out/paper

# pytest on every CPU (pytest-xdist), one test file per worker at a time (--dist loadgroup, one
# group per file: tests/conftest.py), so a file's shared lock-step runs (module fixtures) are
# made once (the lock-step tests are deterministic wherever they run); the files whose tests
# share nothing (SPREAD_OVER_WORKERS) go test by test to whichever worker is free, so no long
# file runs alone at the end. Then, alone on the machine, the tests judged against the wall
# clock, which the other workers' load would skip.
test: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/mypy
	$(BIN)/pytest -q -n auto --dist loadgroup -m "not realtime"
	$(BIN)/pytest -q -m realtime

# The vcan tier (tests/vcan) on a real SocketCAN stack: natively where vcan0 exists, otherwise
# in a QEMU guest (tools/run-in-vcan-vm; --setup installs qemu and fetches its kernel once).
VCAN_PYTEST := $(BIN)/pytest -q -m vcan tests/vcan
# The tier took 298-341 s on this 2-core host at load ~1 (271-313 s of pytest; TCG guest, thirteen
# wirearm start-ups, 29-36 s to RUN per controller+plant pair) and 600-710 s at load 4-5 (9 min
# 45 s before the guest cached its 9p shares); the VM's default 900 s leaves no margin there.
VCAN_TIMEOUT_S ?= 1800
# Byte-code compiled on the host first (a second or two): what no host run has imported yet
# would otherwise be compiled in the guest, under emulation.
PY_SOURCES := controller drivers firmware_host sim tests
test-vcan: $(STAMP)
	@if [ -e /sys/class/net/vcan0 ]; then \
		echo "vcan0 exists: running the vcan tier natively"; \
		WIREARM_REQUIRE_VCAN=1 $(VCAN_PYTEST); \
	else \
		$(BIN)/python -m compileall -q $(PY_SOURCES) && \
		tools/run-in-vcan-vm --setup && tools/run-in-vcan-vm --timeout $(VCAN_TIMEOUT_S) -- $(VCAN_PYTEST); \
	fi

bench: $(STAMP)
	$(BIN)/python -m benchmarks.run_all

clean:
	rm -rf $(VENV) out .pytest_cache .mypy_cache .ruff_cache
