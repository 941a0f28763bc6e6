# The two commands of the README's quick start.
.PHONY: setup reproduce test lint docs

# What setup.sh installed (pip freeze of .venv), written as its last step: the targets below run
# setup.sh only where .venv lacks it (a fresh clone) or pyproject.toml / setup.sh / the torch
# route changed since; `./setup.sh` itself always reinstalls.
STAMP := .venv/.setup-stamp

setup: $(STAMP)

$(STAMP): pyproject.toml setup.sh tools/torch_cpu.sh
	./setup.sh

# main job: regenerate the paper's figures and the results table (quick budget)
reproduce: $(STAMP)
	.venv/bin/mas-rukf reproduce

# lint, format check, type check, the default test suite, then the API reference
test: $(STAMP)
	.venv/bin/ruff check .
	.venv/bin/ruff format --check .
	.venv/bin/mypy
	.venv/bin/python -m pytest -q -n 2
	.venv/bin/python docs/build_api.py

# the API reference from the docstrings (pdoc) into build/api/; fails on any warning
docs: $(STAMP)
	.venv/bin/python docs/build_api.py

lint:
	.venv/bin/ruff check --fix .
	.venv/bin/ruff format .
