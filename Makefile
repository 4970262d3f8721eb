# Two commands on a fresh machine: `make demo` and `make test`.
PYTHON ?= python3.11
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
# mypy reads the sources as the installed `agentpkg.*` names through a tree of links (make lint)
TYPECHECK := build/typecheck
# the stack `make demo` runs: any example works (make demo DEMO_STACK=examples/xarm6_stack.toml)
DEMO_STACK ?= examples/panda_stack.toml

.PHONY: install demo test lint bench clean

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip setuptools wheel

# Re-installs only when pyproject.toml changes; the editable install picks up code changes.
$(STAMP): pyproject.toml | $(BIN)/python
	$(BIN)/pip install -q -e '.[train,test,ros2]'
	touch $(STAMP)

install: $(STAMP)

demo: install
	$(BIN)/python -m agentpkg.runtime.demo $(DEMO_STACK)

test: install
	$(BIN)/python -m pytest -q

# ruff (lint and import order), mypy (the data model and the client) and vulture (dead code), as CI runs them
lint: install
	$(BIN)/ruff check manifests registry_server client runtime agents agentpkg bench tests
	$(BIN)/python -m tests.typecheck_tree $(TYPECHECK)
	cd $(TYPECHECK) && $(CURDIR)/$(BIN)/mypy --config-file $(CURDIR)/pyproject.toml -p agentpkg.manifests -p agentpkg.client
	$(BIN)/vulture manifests registry_server client runtime agents agentpkg tests/vulture_allow.py --min-confidence 80

bench: install
	$(BIN)/python -m bench

clean:
	rm -rf $(VENV) build *.egg-info
