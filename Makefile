# The two commands of the README's quick start.
.PHONY: setup reproduce test lint

setup:
	./setup.sh

# main job: regenerate the paper's figures and the results table (quick budget)
reproduce: setup
	.venv/bin/mas-rukf reproduce

# lint, format check, type check, then the default test suite
test: setup
	.venv/bin/ruff check .
	.venv/bin/ruff format --check .
	.venv/bin/mypy
	.venv/bin/python -m pytest -q -n 2

lint:
	.venv/bin/ruff check --fix .
	.venv/bin/ruff format .
