# Two commands on a fresh machine: `make run` and `make test` (each sets up .venv if missing).
PYTHON ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: run test check lint audit lock bench clean

$(STAMP): pyproject.toml requirements-dev.lock
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	# torch first and pinned: it is the CPU build on this machine's disk; anything looser pulls CUDA.
	$(BIN)/pip install --quiet --disable-pip-version-check torch==2.13.0
	# Everything else exactly as locked, each file checked against its hash; then the project alone.
	$(BIN)/pip install --quiet --disable-pip-version-check --require-hashes --no-deps -r requirements-dev.lock
	$(BIN)/pip install --quiet --disable-pip-version-check --no-deps -e .
	$(BIN)/pip check
	# The browser tests drive Debian's chromium: Playwright cannot download one here.
	command -v chromium >/dev/null || (apt-get update -qq && apt-get install -y -qq chromium) \
		|| echo "no chromium: the browser tests will be skipped (fail under CI)"
	# tests/test_deploy.py checks docker-compose.yml with the real binary (Debian's; no engine needed)
	command -v docker-compose >/dev/null || (apt-get update -qq && apt-get install -y -qq docker-compose) \
		|| echo "no docker-compose: its config check will be skipped"
	# ... and drives compose's TLS proxy config through the real nginx (Debian's nginx-light)
	command -v nginx >/dev/null || test -x /usr/sbin/nginx || (apt-get update -qq && apt-get install -y -qq --no-install-recommends nginx-light) \
		|| echo "no nginx: the proxy test will be skipped (fail under CI)"
	touch $(STAMP)

run: $(STAMP)
	$(BIN)/interplay serve

test: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/mypy
	$(BIN)/python -m pytest -q -n 2 --dist loadfile --durations=15

# The edit loop: lint, types and the tests not marked slow (the thesis-number runs, fault drills,
# fuzzers, the browser), in a few minutes; `make test` runs them all.
check: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/mypy
	$(BIN)/python -m pytest -q -n 2 --dist loadfile -m "not slow"

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/mypy

# Known vulnerabilities in the locked releases, from PyPI's advisory pages (skipped, saying so,
# where those are out of reach, as on the build machine: scripts/audit.py).
audit: $(STAMP)
	$(BIN)/python -m scripts.audit

# Rewrite the hashed locks from the venv (after changing pyproject.toml): needs PyPI.
lock: $(STAMP)
	$(BIN)/python -m scripts.lock

bench: $(STAMP)
	$(BIN)/python bench/load.py

clean:
	rm -rf $(VENV) .data
