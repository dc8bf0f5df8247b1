# rockwalk — the two commands are `make sitl` (the main job) and `make test`.
PY ?= python3.11
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: sitl test bench lint clean venv

venv: $(STAMP)

$(STAMP): pyproject.toml requirements.lock
	@command -v $(PY) >/dev/null 2>&1 || { echo "need $(PY) (Python 3.11) on PATH"; exit 1; }
	@test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q -c requirements.lock -e ".[dev]"
	@touch $(STAMP)

# Tools the tests use from Debian: docker-compose validates the compose files (the tests skip
# with a clear message where it cannot be installed).
TOOLS := $(VENV)/.tools
$(TOOLS): | $(STAMP)
	@if ! command -v docker-compose >/dev/null 2>&1; then \
	  if [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then \
	    echo "installing docker-compose (Debian) to validate the compose files"; \
	    (apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq \
	      docker-compose) >/dev/null 2>&1 || echo "could not install docker-compose"; \
	  else echo "docker-compose missing and not root: the compose tests will be skipped"; fi; \
	fi
	@touch $@

# single-arm-caging on the emulator-free sim robot (it walks every time); the same setting on a
# UR10 through ur_rtde against the UR controller emulator is `rockwalk sitl` (robot type auto),
# which still ends in a protective stop in about 1 run of 5 (docs/ur.md)
sitl: $(STAMP)
	$(BIN)/rockwalk sitl --setting single-arm-caging --robot-type sim --duration 75 --out runs/sitl

# Two runs: everything but the real-time SITL on two workers, then the SITL walk alone (it runs
# the services in real time and must not share the cores with other tests).
test: $(STAMP) $(TOOLS)
	$(BIN)/python -m pytest -q -n 2 --dist loadgroup -m "not slow and not sitl"
	$(BIN)/python -m pytest -q -m "sitl and not slow"

bench: $(STAMP)
	@for b in bench/*.py; do echo "== $$b"; $(BIN)/python $$b --json || exit 1; done

lint: $(STAMP)
	$(BIN)/ruff check .

clean:
	rm -rf $(VENV) runs out
