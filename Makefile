# vtav-sitl: `make sitl` runs the full stack, `make test` runs every test that needs no root or docker.
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
DURATION ?= 0
SCENARIO ?= hover
SOAK_MIN ?= 60
TEST_WORKERS ?= 2

.PHONY: sitl test test-unit test-sitl test-docker golden bench soak docs lint clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[test,view]'
	touch $(STAMP)

sitl: $(STAMP)
	$(VENV)/bin/vtav sitl --scenario $(SCENARIO) --duration $(DURATION)

# the tests on TEST_WORKERS workers (a test file stays on one), then those judged by a real-time loop's tail
# alone; both halves run, and the first failure's status is the result. The runs a test process flies itself
# start warm (vtav/runner/warm.py; VTAV_WARM_STARTS=0: cold). The web viewer's browser test needs Debian's
# chromium: installed here when it is missing and the user is root (as CI runs); otherwise that test says how
test: $(STAMP)
	@command -v chromium >/dev/null 2>&1 || [ "$$(id -u)" != 0 ] || { echo "installing chromium for the browser test"; \
	apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium >/dev/null; }
	@export VTAV_WARM_STARTS=$${VTAV_WARM_STARTS:-1}; first=0; second=0; \
	$(PY) -m pytest -m "not docker and not serial" -q -n $(TEST_WORKERS) --dist loadfile --durations=15 || first=$$?; \
	$(PY) -m pytest -m "serial and not docker" -q || second=$$?; \
	[ $$first -ne 0 ] && exit $$first; exit $$second

test-unit: $(STAMP)
	$(PY) -m pytest -m unit -q

test-sitl: $(STAMP)
	$(PY) -m pytest -m sitl -q

test-docker: $(STAMP)
	$(PY) -m pytest -m docker -q tests/compose

# rewrite the golden files (tests/golden/*.json) from what the code does now and print what changed
# (docs/testing.md, "Golden tests": only for a change meant to alter behaviour, its commit says why)
golden: $(STAMP)
	$(PY) -m tests.golden.regenerate

bench: $(STAMP)
	$(PY) -m bench.lockstep
	$(PY) -m bench.stage_budget
	$(PY) -m bench.loop_gaps
	$(PY) -m bench.param_binding
	$(PY) -m bench.zenoh_roundtrip
	$(PY) -m bench.events
	$(PY) -m bench.column_logs
	$(PY) -m bench.warm_start
	$(PY) -m bench.sweep_throughput

# the hover in real time for SOAK_MIN minutes with a ground station at work, judged by its tail (vtav/runner/soak.py)
soak: $(STAMP)
	$(PY) -m vtav.runner.soak --duration $$(( $(SOAK_MIN) * 60 ))

docs: $(STAMP)
	$(PY) -m autopilot.params.docs

lint: $(STAMP)
	$(VENV)/bin/ruff check .

clean:
	rm -rf $(VENV) runs .pytest_cache
