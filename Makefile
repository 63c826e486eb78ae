# swarm-map: the two commands a fresh machine needs are `make demo` and `make test`.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: all venv demo test test-fast lint bench clean deploy-deps

all: test

$(BIN)/python:
	$(PY) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip

# A run starts many Python processes, and where PYTHONDONTWRITEBYTECODE is set each would
# compile the editable install's modules again: compileall writes the bytecode once.
BYTECODE := $(BIN)/python -m compileall -q swarm world_server robot_agent

$(STAMP): $(BIN)/python pyproject.toml setup.py swarm/core/_kernels.pyx
	$(BIN)/python -m pip install --quiet -e '.[test,cluster]'
	touch $(STAMP)

venv: $(STAMP)
	$(BYTECODE)

demo: $(STAMP)
	$(BYTECODE)
	$(BIN)/swarm run

lint: $(STAMP)
	$(BIN)/ruff check swarm world_server robot_agent tests
	$(BIN)/mypy
	$(BIN)/lint-imports --no-cache

test: $(STAMP) lint deploy-deps
	$(BYTECODE)
	$(BIN)/python -m pytest -q --durations=25

test-fast: $(STAMP)
	$(BIN)/python -m pytest -q -m unit

bench: $(STAMP)
	$(BYTECODE)
	$(BIN)/swarm bench

clean:
	rm -rf $(VENV) build *.egg-info .pytest_cache runs

# --- deploy-deps: the system tools of the several-machines tests (tests/runtime/test_netns.py,
# tests/runtime/test_deploy.py): ip (iproute2), openssl, ssh and sshd (openssh). Installed with
# apt-get only when one is missing and we are root on a Debian-like system; otherwise a
# no-op (those tests then skip, saying why).
DEPLOY_TOOLS := ip openssl ssh ssh-keygen scp
deploy-deps:
	@missing=""; for t in $(DEPLOY_TOOLS); do command -v $$t >/dev/null 2>&1 || missing="$$missing $$t"; done; \
	[ -x /usr/sbin/sshd ] || missing="$$missing sshd"; \
	if [ -z "$$missing" ]; then exit 0; fi; \
	if [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then \
		echo "deploy-deps: installing iproute2 openssl openssh-client openssh-server (missing:$$missing)"; \
		{ apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends \
			iproute2 openssl openssh-client openssh-server >/dev/null; } \
			|| echo "deploy-deps: the install failed: the deploy tests will skip, saying why"; \
	else \
		echo "deploy-deps: missing$$missing (not root or no apt-get): the deploy tests will skip"; \
	fi
