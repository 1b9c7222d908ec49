# The two commands of the README: `make run` (main job) and `make test` (the suite).
# Both create/refresh .venv first (scripts/bootstrap.sh is a no-op when up to date).
SHELL := /bin/bash
PY := .venv/bin/python
SCENARIO ?= spheres_full_body_elbow_up
DURATION ?=
PYTEST_ARGS ?=

.PHONY: venv run test bench lint

venv:
	@scripts/bootstrap.sh

run: venv
	@$(PY) -m cell.cli main $(if $(SCENARIO),--scenario $(SCENARIO)) $(if $(DURATION),--duration $(DURATION))

test: venv
	@scripts/run_tests.sh $(PYTEST_ARGS)

bench: venv
	@$(PY) -m cell.cli bench

lint: venv
	@$(PY) -m pytest -q test/test_lint.py
