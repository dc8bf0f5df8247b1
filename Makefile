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
	@echo "compiling the kernels every service uses into numba's cache (a minute or two once)"
	$(BIN)/rockwalk warmup --quiet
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

# the flagship: the dual-quad-cable field deployment (docker/config/field-dual-quad-cable.toml)
# in SITL, two PX4 quadrotors flown through MAVSDK against the PX4 emulator (take off,
# pre-tension, tip, swing up, walk 90 s, stop, raise, slacken, land). The other settings:
# `rockwalk sitl --setting S` (their UR10 arms through ur_rtde, or a PX4 quadrotor), or
# `--robot-type sim` (the emulator-free robot)
sitl: $(STAMP)
	$(BIN)/rockwalk sitl --setting dual-quad-cable --duration 90 --out runs/sitl

# Two runs: everything but the real-time SITL on two workers, then the SITL walk alone (it runs
# the services in real time and must not share the cores with other tests).
test: $(STAMP) $(TOOLS)
	$(BIN)/python -m pytest -q -n 2 --dist loadgroup -m "not slow and not sitl" --durations=10
	$(BIN)/python -m pytest -q -m "sitl and not slow"

# bench_*.py: a script's folder is first on Python's path, so no bench may be named like a
# package (bench/estimator.py would be imported as the estimator package)
bench: $(STAMP)
	@for b in bench/bench_*.py; do echo "== $$b"; $(BIN)/python $$b --json || exit 1; done

lint: $(STAMP)
	$(BIN)/ruff check .

clean:
	rm -rf $(VENV) runs out
