# Two commands do everything on a fresh machine: `make demo` and `make test`.
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

.PHONY: install test demo bench bench-env bench-physics bench-agent bench-search bench-profile clean

install: $(STAMP)

# torch==2.13.0 first: the exact pin takes the CPU wheel on disk (a looser one downloads CUDA).
$(STAMP): pyproject.toml setup.py
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet torch==2.13.0
	$(PY) -m pip install --quiet -e ".[dev,physics,cluster,distributed]"
	touch $(STAMP)

test: install
	$(PY) -m pytest -n 2 --dist loadgroup

demo: install
	$(PY) -m binpack.demo

bench: bench-env bench-physics bench-agent bench-search bench-profile

bench-env: install
	$(PY) benchmarks/bench_env.py --out benchmarks/results/env.json

bench-physics: install
	$(PY) benchmarks/bench_physics.py --out benchmarks/results/physics.json

bench-agent: install
	$(PY) benchmarks/bench_agent.py --out benchmarks/results/agent.json

bench-search: install
	$(PY) benchmarks/bench_search.py --out benchmarks/results/search.json

bench-profile: install
	$(PY) benchmarks/profile_training.py --out benchmarks/results/profile.json
	$(PY) benchmarks/profile_update.py --compile --out benchmarks/results/profile-update.json

clean:
	rm -rf $(VENV) outputs multirun .pytest_cache .hypothesis
