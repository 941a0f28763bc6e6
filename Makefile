# The two commands of the README's quick start.
.PHONY: setup reproduce test lint docs

setup:
	./setup.sh

# main job: regenerate the paper's figures and the results table (quick budget)
reproduce: setup
	.venv/bin/mas-rukf reproduce

# lint, format check, type check, the default test suite, then the API reference
test: setup
	.venv/bin/ruff check .
	.venv/bin/ruff format --check .
	.venv/bin/mypy
	.venv/bin/python -m pytest -q -n 2
	.venv/bin/python docs/build_api.py

# the API reference from the docstrings (pdoc) into build/api/; fails on any warning
docs: setup
	.venv/bin/python docs/build_api.py

lint:
	.venv/bin/ruff check --fix .
	.venv/bin/ruff format .
